"""The paper's objective on stored data: ``method=paper``, ``paper_tuned``, ``no_filter``, ``random``.

The loop is shared by the registry's ``ours`` (the paper's step filter),
``no_filter`` and ``random`` entries, which differ only in their forget set
(:func:`~trl_unlearn.store.trajectories.split_forget_retain`'s rule, the config's ``split``).

Each step draws a forget batch from the split's forget steps and a retain batch
from its retain steps (uniformly, with replacement, seeded), marks them in the
``forget`` entry, and takes one Adam step on the sum of
:class:`~trl_unlearn.methods.objectives.BehavioralUnlearningLoss`'s terms. No
environment is stepped.

Gradient ascent has no floor, so with ``max_kl`` the loop watches the mean
KL(π0 ‖ π) over a fixed sample of stored states every ``check_every`` steps and,
once it passes ``max_kl``, goes back to the last checked parameters within it and
stops, with one warning line: the agent handed back is the last one that stayed
near the start on the data (docs/do_no_harm.md).
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives.value import GAE

from trl_unlearn.agents.agent import Agent, as_agent, policy_kl, policy_parameters
from trl_unlearn.common.errors import NonFiniteError
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import (
    DISCOUNT,
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    SEED,
    UNIT,
    checked_config,
    one_of,
    setting,
)
from trl_unlearn.methods.base import MethodContext, MethodOutcome, NextStep
from trl_unlearn.methods.objectives import BehavioralUnlearningLoss
from trl_unlearn.store.trajectories import SPLIT_RULES, ForgetRetainSplit, region_mask, split_forget_retain

__all__ = [
    "UnlearningConfig",
    "UnlearningResult",
    "UnlearningWarning",
    "compute_advantages",
    "run",
    "unlearn",
]

log = logging.getLogger("trl_unlearn")
CURVE_LOSSES = ("loss_forget", "loss_retain", "loss_anchor")

_BATCH_KEYS = ("observation", "action", "action_log_prob")


@dataclass
class UnlearningConfig:
    """Settings of :func:`unlearn`, the paper's objective; the schema of ``method=paper`` and its variants.

    The defaults are the paper's optimiser and batches with the nll form of the
    authors' public code; ``conf/method/paper.yaml`` adds the authors' alpha, and
    ``paper_tuned.yaml`` this project's measured settings.
    """

    name: str = "paper"
    """the registry entry that runs it (metrics.json's method): paper (the paper's step filter), no_filter, random"""
    split: str = setting("region_steps", one_of(*SPLIT_RULES))
    """the forget set: region_steps, the in-region steps of forget trajectories (paper); whole_trajectories, all
    their steps (no_filter); random_trajectories, as many trajectories drawn at random (random)"""
    steps: int = setting(500, NONNEGATIVE_INT)
    """Adam steps"""
    lr: float = setting(1e-5, POSITIVE)
    """Adam's learning rate"""
    alpha: float = setting(1.0, NONNEGATIVE)
    """weight of the retain term"""
    beta: float = setting(0.1, NONNEGATIVE)
    """weight of the anchor ‖θ - θ0‖²"""
    policy_loss: str = setting("nll", one_of("nll", "ppo"))
    """nll: the stored actions' negative log-likelihood; ppo: the clipped surrogate (BehavioralUnlearningLoss)"""
    forget_batch_size: int = setting(64, POSITIVE_INT)
    """forget steps per batch"""
    retain_batch_size: int = setting(64, POSITIVE_INT)
    """retain steps per batch"""
    gamma: float = setting(0.99, DISCOUNT)
    """GAE's discount (ppo form)"""
    gae_lambda: float = setting(0.95, UNIT)
    """GAE's lambda (ppo form)"""
    max_kl: float = setting(0.0, NONNEGATIVE)
    """stop at the last check whose mean KL(π0 ‖ π) on stored states was within this (0: off)"""
    check_every: int = setting(10, POSITIVE_INT)
    """steps between KL checks"""
    seed: int | None = setting(None, SEED)
    """batch draws and the random split (null: the run's seed; 0 outside a run)"""


@dataclass
class UnlearningResult:
    """What :func:`unlearn` did: ``kl_to_start`` is the mean KL(π0 ‖ π) on the probe of stored states
    for the agent handed back; ``stopped`` is None or why it stopped before ``config.steps``."""

    agent: Agent
    gradient_steps: int
    wall_time_s: float
    last_losses: dict = field(default_factory=dict)
    kl_to_start: float = 0.0
    stopped: str | None = None

    def __str__(self) -> str:
        stopped = f"; stopped: {self.stopped}" if self.stopped else ""
        return (
            f"unlearn took {self.gradient_steps:,} gradient steps (KL to the start {self.kl_to_start:.4f}){stopped}; "
            "evaluate the agent before keeping it: the paper's objective is not checked in the env"
        )


class UnlearningWarning(UserWarning):
    """:func:`unlearn` stopped early at its KL limit and handed back an earlier point."""


_PROBE = 4096


def _kl_to_start(agent: Agent, probe: torch.Tensor, start) -> float:
    return float(policy_kl(agent, probe, start).mean())


@torch.no_grad()
def compute_advantages(
    agent: Agent, steps: TensorDictBase, *, gamma: float, lmbda: float, chunk: int = 65_536
) -> torch.Tensor:
    """GAE advantages of every stored step under the agent's (frozen) critic.

    The store is flat, episode after episode; chunks are cut at episode ends so
    that no episode is split between two GAE calls.
    """
    estimator = GAE(gamma=gamma, lmbda=lmbda, value_network=agent.value, average_gae=False)
    done = steps["next", "done"].reshape(-1)
    ends = (done.nonzero().squeeze(-1) + 1).tolist()
    advantages = torch.empty(done.shape[0])
    start = 0
    while start < done.shape[0]:
        stop = next((end for end in ends if end - start >= chunk), done.shape[0])
        piece = (
            steps[start:stop]
            .select(
                "observation",
                ("next", "observation"),
                ("next", "reward"),
                ("next", "done"),
                ("next", "terminated"),
            )
            .to_tensordict()
        )
        estimator(piece)
        advantages[start:stop] = piece["advantage"].reshape(-1)
        start = stop
    return advantages


@library_entry_point
def unlearn(
    agent: Agent | TensorDictModuleBase,
    steps: TensorDictBase,
    split: ForgetRetainSplit,
    config: UnlearningConfig,
    *,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
    progress: bool = True,
) -> UnlearningResult:
    """Unlearn in place: ``config.steps`` gradient steps on the stored ``steps``.

    ``agent`` is an :class:`~trl_unlearn.agents.agent.Agent` or a discrete TorchRL actor
    (:meth:`~trl_unlearn.agents.agent.Agent.from_actor`; the ``ppo`` form needs an agent with a critic).

    ``on_step(step, agent, losses)`` is called at step 0 and every ``every``
    steps (and at the last), for curves and logging. A non-finite loss or
    parameter stops the loop with :class:`NonFiniteError`. With ``config.max_kl``
    the loop stops at its KL limit (see the module's docstring) and warns with
    an :class:`UnlearningWarning`.
    """
    agent = as_agent(agent)
    config = checked_config(config, UnlearningConfig, "unlearn")
    loss_module = BehavioralUnlearningLoss(
        agent.policy, alpha=config.alpha, beta=config.beta, policy_loss=config.policy_loss
    )
    keys = _BATCH_KEYS
    advantages = None
    if config.policy_loss == "ppo":
        advantages = compute_advantages(agent, steps, gamma=config.gamma, lmbda=config.gae_lambda)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr)
    seed = 0 if config.seed is None else config.seed
    generator = torch.Generator().manual_seed(seed)
    n_forget, n_retain = config.forget_batch_size, config.retain_batch_size
    forget_flag = torch.cat([torch.ones(n_forget, dtype=torch.bool), torch.zeros(n_retain, dtype=torch.bool)])
    losses: dict = {}
    if on_step is not None:
        on_step(0, agent, losses)
    probe = steps.get("observation")[
        torch.randint(len(steps), (min(_PROBE, len(steps)),), generator=torch.Generator().manual_seed(seed))
    ]
    start_policy = policy_parameters(agent, probe)
    checked_state = {k: v.clone() for k, v in agent.module.state_dict().items()}
    checked_step = 0
    stopped = None
    start = time.perf_counter()
    bar = progress_bar(total=config.steps, desc="unlearn", unit="step", enabled=progress)
    for step in range(1, config.steps + 1):
        forget_index = split.forget_index[
            torch.randint(split.forget_index.numel(), (n_forget,), generator=generator)
        ]
        retain_index = split.retain_index[
            torch.randint(split.retain_index.numel(), (n_retain,), generator=generator)
        ]
        index = torch.cat([forget_index, retain_index])
        batch = TensorDict({key: steps.get(key)[index] for key in keys}, batch_size=[index.numel()])
        batch.set("forget", forget_flag)
        if advantages is not None:
            batch.set("advantage", advantages[index].unsqueeze(-1))
        out = loss_module(batch)
        total = out["loss_forget"] + out["loss_retain"] + out["loss_anchor"]
        if not torch.isfinite(total):
            raise NonFiniteError(
                f"the unlearning loss became {total.item()} at step {step}; lower method.lr or "
                "raise method.beta (the unlearned agent was not written)"
            )
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        if not all(torch.isfinite(p).all() for p in agent.module.parameters()):
            raise NonFiniteError(
                f"a parameter became non-finite at step {step}; lower method.lr "
                "(the unlearned agent was not written)"
            )
        bar.update(1)
        if config.max_kl and (step % config.check_every == 0 or step == config.steps):
            kl = _kl_to_start(agent, probe, start_policy)
            if kl > config.max_kl:
                agent.module.load_state_dict(checked_state)
                stopped = (
                    f"stopped at step {step} of {config.steps}: the policy moved KL {kl:.3f} from the start on "
                    f"the stored states, past method.max_kl={config.max_kl}; handing back step {checked_step}"
                )
                warnings.warn(stopped, UnlearningWarning, stacklevel=2)
                break
            checked_state = {k: v.clone() for k, v in agent.module.state_dict().items()}
            checked_step = step
        if on_step is not None and (step % every == 0 or step == config.steps):
            losses = {key: float(value.detach()) for key, value in out.items()}
            on_step(step, agent, losses)
    bar.close()
    losses = {key: float(value.detach()) for key, value in out.items()} if config.steps else {}
    steps_taken = checked_step if stopped else config.steps
    if stopped and on_step is not None:
        on_step(steps_taken, agent, {})
    return UnlearningResult(
        agent,
        steps_taken,
        time.perf_counter() - start,
        losses,
        kl_to_start=_kl_to_start(agent, probe, start_policy),
        stopped=stopped,
    )


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``ours``, ``no_filter`` and ``random``: unlearning on the stored trajectories, no env step."""
    config = ctx.config
    steps, data_record = ctx.stored_data()
    split = split_forget_retain(
        steps["episode"],
        region_mask(steps, ctx.region),
        rule=config.split,
        min_region_fraction=ctx.run.data.min_region_fraction,
        forget_rule=ctx.run.data.forget_rule,
        forget_threshold=ctx.run.data.forget_threshold,
        min_retain_steps=config.retain_batch_size,
        seed=config.seed,
    )
    if split.retain_source != "retain_trajectories":
        log.warning(
            "only %d of %d stored trajectories stay out of the region (less than one retain "
            "batch): the retain batch is drawn from the %d out-of-region steps of all trajectories",
            split.retain_trajectories,
            split.total_trajectories,
            split.retain_index.numel(),
        )
    log.info(
        "forget set: %d steps of %d of the %d stored trajectories (rule %s); retain set: %d steps",
        split.forget_index.numel(),
        split.forget_trajectories,
        split.total_trajectories,
        split.rule,
        split.retain_index.numel(),
    )
    unlearned = ctx.agent.clone()
    curve, record = ctx.curve_recorder(CURVE_LOSSES)

    with warnings.catch_warnings():
        # A stop at the KL limit is reported in metrics.json and the summary instead.
        warnings.simplefilter("ignore", UnlearningWarning)
        result = unlearn(
            unlearned,
            steps,
            split,
            config,
            on_step=record,
            every=ctx.run.eval.every,
            progress=ctx.run.progress,
        )
    if result.stopped:
        log.warning("%s", result.stopped)
    extra = {
        "split": split.summary(),
        "kl_to_start": result.kl_to_start,
        "stopped": result.stopped,
        "data": data_record,
    }
    return MethodOutcome(unlearned, result.gradient_steps, 0, curve, extra)


def next_step(metrics: dict, harmed: bool) -> NextStep | None:
    """An agent the paper's objective made worse: the project's method checks its edit before handing it back."""
    if not harmed:
        return None
    return NextStep(
        "the project's method, which checks its edit in the env before handing it back (the paper's "
        "objective does not remove the behaviour at its setting: docs/results.md)",
        {"method": "ours"},
    )
