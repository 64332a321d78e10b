"""The stored-data unlearning loop shared by ``ours``, ``no_filter`` and ``random``.

Each step draws a forget batch from the split's forget steps and a retain batch
from its retain steps (uniformly, with replacement, seeded), marks them in the
``forget`` entry, and takes one Adam step on the sum of
:class:`~trl_unlearn.objectives.BehavioralUnlearningLoss`'s terms. No
environment is stepped.

Gradient ascent has no floor, so with ``max_kl`` the loop watches the mean
KL(π0 ‖ π) over a fixed sample of stored states every ``check_every`` steps and,
once it passes ``max_kl``, goes back to the last checked parameters within it and
stops, with one warning line: the agent handed back is the last one that stayed
near the start on the data (docs/do_no_harm.md).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives.value import GAE

from trl_unlearn.agents import Agent
from trl_unlearn.data import ForgetRetainSplit
from trl_unlearn.errors import UserError
from trl_unlearn.objectives import BehavioralUnlearningLoss
from trl_unlearn.progress import progress_bar

__all__ = ["UnlearningConfig", "UnlearningResult", "UnlearningWarning", "compute_advantages", "unlearn"]

_BATCH_KEYS = ("observation", "action", "action_log_prob")


@dataclass
class UnlearningConfig:
    """Settings of :func:`unlearn` (the paper's objective). ``conf/method/ours.yaml`` lists them for the CLI."""

    steps: int = 500  # Adam steps
    lr: float = 1e-5
    alpha: float = 1.0  # weight of the retain term
    beta: float = 0.1  # weight of the anchor ‖θ - θ0‖²
    policy_loss: Literal["nll", "ppo"] = "nll"  # see BehavioralUnlearningLoss
    forget_batch_size: int = 64
    retain_batch_size: int = 64
    gamma: float = 0.99  # GAE's discount (ppo form)
    gae_lambda: float = 0.95  # GAE's lambda (ppo form)
    max_kl: float = (
        0.0  # stop at the last check whose mean KL(π0 ‖ π) on stored states was within this (0: off)
    )
    check_every: int = 10  # steps between KL checks
    seed: int = 0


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


class UnlearningWarning(UserWarning):
    """:func:`unlearn` stopped early at its KL limit and handed back an earlier point."""


_PROBE = 4096


@torch.no_grad()
def _log_probs(agent: Agent, observation: torch.Tensor) -> torch.Tensor:
    dist = agent.policy.get_dist(TensorDict({"observation": observation}, [observation.shape[0]]))
    return torch.log_softmax(dist.logits, dim=-1)


def _kl_to_start(agent: Agent, probe: torch.Tensor, start: torch.Tensor) -> float:
    current = _log_probs(agent, probe)
    return float((start.exp() * (start - current)).sum(-1).mean())


class NonFiniteError(UserError):
    """A loss or parameter went NaN or Inf during unlearning."""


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


def unlearn(
    agent: Agent,
    steps: TensorDictBase,
    split: ForgetRetainSplit,
    config: UnlearningConfig,
    *,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
    progress: bool = True,
) -> UnlearningResult:
    """Unlearn in place: ``config.steps`` gradient steps on the stored ``steps``.

    ``on_step(step, agent, losses)`` is called at step 0 and every ``every``
    steps (and at the last), for curves and logging. A non-finite loss or
    parameter stops the loop with :class:`NonFiniteError`. With ``config.max_kl``
    the loop stops at its KL limit (see the module's docstring) and warns with
    an :class:`UnlearningWarning`.
    """
    loss_module = BehavioralUnlearningLoss(
        agent.policy, alpha=config.alpha, beta=config.beta, policy_loss=config.policy_loss
    )
    keys = _BATCH_KEYS
    advantages = None
    if config.policy_loss == "ppo":
        advantages = compute_advantages(agent, steps, gamma=config.gamma, lmbda=config.gae_lambda)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr)
    generator = torch.Generator().manual_seed(config.seed)
    n_forget, n_retain = config.forget_batch_size, config.retain_batch_size
    forget_flag = torch.cat([torch.ones(n_forget, dtype=torch.bool), torch.zeros(n_retain, dtype=torch.bool)])
    losses: dict = {}
    if on_step is not None:
        on_step(0, agent, losses)
    probe = steps.get("observation")[
        torch.randint(
            len(steps), (min(_PROBE, len(steps)),), generator=torch.Generator().manual_seed(config.seed)
        )
    ]
    start_log_prob = _log_probs(agent, probe)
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
            kl = _kl_to_start(agent, probe, start_log_prob)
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
        kl_to_start=_kl_to_start(agent, probe, start_log_prob),
        stopped=stopped,
    )
