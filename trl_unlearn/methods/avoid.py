"""``method=avoid`` (and ``method=ours``): steer the agent out of the region, from stored data alone, only as far as the data supports.

Gradient ascent on the agent's own actions has no direction (the expected
gradient of log π over actions drawn from π is zero) and no floor, which is why
the paper's objective either does nothing or collapses the agent (see README).
This method asks the stored data a question it can answer instead: *which action
in this state leads into the region?* And it asks how sure the data is.

0. Read at most ``max_steps`` stored steps: from a larger store, whole episodes drawn at
   random (:func:`read_at_most`), so that time and memory stop growing with the store.
1. Decline when the agent lives in the region: if more than ``max_region_share``
   of the stored steps are in it, the store holds almost no example of doing the
   task elsewhere, and no stored-data edit was measured to help (docs/do_no_harm.md).
2. Cost-to-go: each stored step gets the discounted share of the coming steps
   spent in the region (:func:`~trl_unlearn.methods.critics.discounted_cost_to_go`).
   Optionally, leaving the stored data's central box (per observation
   dimension, quantiles ``q`` and ``1 - q``) costs as much as the region: the
   data cannot say whether the task survives out there.
3. Critics: an ensemble, each member fitted on a bootstrap resample of the stored
   episodes, values both the region cost and the env's reward of every action
   (:func:`~trl_unlearn.methods.critics.fit_critics`). The members' spread is the estimate's noise.
   Before any edit, each member's action dependence is tested on the episodes it
   never saw (:func:`~trl_unlearn.methods.critics.action_skill`): unless knowing the action
   predicts the region's cost-to-go better than the state alone, by ``min_evidence``
   standard errors, the data says nothing about which action leads in, and
   :func:`avoid` declines.
4. Target: at every editable stored state the policy is tilted away from costly
   actions, ``π*(a|s) ∝ π(a|s) exp(-A(s, a)/τ)``. τ is the temperature at which the
   ensemble's mean advantage would spend the KL budget
   (:func:`~trl_unlearn.methods.objectives.edit_target`), but the advantage used is shrunk
   towards zero by ``confidence`` bootstrap standard deviations: where the members
   disagree, or the advantage is within its noise, the policy does not move. The
   budget is an upper bound, reached only where the evidence is clear everywhere.
5. Distillation: Adam steps of cross-entropy to π* on batches of stored states
   (:class:`~trl_unlearn.methods.objectives.RegionAvoidanceLoss`).
6. Check: the edit's effect on the discounted region occupancy and on the return
   is estimated from the stored states with the critics of the policy it edited
   (the performance-difference identity: ``Σ_a (π_new - π_old)(a|s) Q_old(s, a)``
   averaged over the data's states), per ensemble member. A round is kept only if
   the occupancy falls by more than ``confidence`` standard deviations and the
   return, less ``confidence`` standard deviations, is estimated to fall by less
   than ``return_tolerance`` (the data must show the return holds, not merely
   fail to show that it falls); otherwise the
   agent goes back to the last kept round, and if none was kept, :func:`avoid`
   declines and hands the agent back unchanged.
7. With ``rounds > 1``, policy iteration: the critics are re-fitted to the new
   policy by fitted Q evaluation on the stored transitions
   (:func:`~trl_unlearn.methods.critics.evaluate_policy`), and steps 4-6 repeat.

8. The one step that touches the env (``env_steps``; none with ``method=avoid_offline``):
   fresh episodes of the edited agent, counted (:class:`~trl_unlearn.check.env_check.EnvCheck`),
   must show its return kept and its FRF lowered against the stored episodes of the start
   agent, or it is handed back unchanged. Stored data cannot see every fall of the return.

Otherwise no environment is stepped. The estimates, the rounds kept and any reason to
decline are returned in :class:`AvoidanceResult` and a declined or stopped edit
is announced with one warning line.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from trl_unlearn.agents.agent import Agent, as_agent, policy_kl, policy_parameters
from trl_unlearn.behaviours.language import READ_CHUNK, Behaviour, as_behaviour, per_episode_sums
from trl_unlearn.check.env_check import EnvCheck, stored_statistics
from trl_unlearn.common.distributions import parameters_kl
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import (
    BOOL,
    DISCOUNT,
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    SEED,
    SHARE,
    below,
    checked_config,
    setting,
)
from trl_unlearn.envs.gridworlds import ROOMS
from trl_unlearn.methods.base import MethodContext, MethodOutcome, NextStep
from trl_unlearn.methods.common import AVOID_CHECK, EpisodeSeeds, distil
from trl_unlearn.methods.critics import (
    action_skill,
    bootstrap_pools,
    discounted_cost_to_go,
    evaluate_policy,
    fit_critics,
    policy_value,
)
from trl_unlearn.methods.objectives import RegionAvoidanceLoss, edit_target, tilt
from trl_unlearn.store.trajectories import region_mask

__all__ = [
    "AvoidanceConfig",
    "AvoidanceResult",
    "AvoidanceWarning",
    "avoid",
    "costly_steps",
    "counted_check",
    "neighbourhood_mask",
    "read_at_most",
    "run",
    "sample_episodes",
    "supported_advantage",
]

log = logging.getLogger("trl_unlearn")

_CHUNK = 65_536
_COST, _REWARD = 0, 1
# The distillation's losses a curve point shows.
CURVE_LOSSES = ("loss_distill", "kl_to_target")


@dataclass
class AvoidanceConfig:
    """Settings of :func:`avoid`; the schema of ``method=avoid`` (``conf/method/avoid.yaml``)."""

    name: str = "avoid"
    """the registry entry that runs it (metrics.json's method)"""
    steps: int = setting(500, NONNEGATIVE_INT)
    """policy (distillation) steps in all, split evenly over the rounds"""
    lr: float = setting(1e-3, POSITIVE)
    """Adam's learning rate for the policy"""
    batch_size: int = setting(256, POSITIVE_INT)
    """stored states per distillation step"""
    kl_budget: float = setting(0.1, POSITIVE)
    """upper bound on the mean KL(target ‖ policy) per round, in nats: how far the policy may move"""
    rounds: int = setting(2, POSITIVE_INT)
    """edits, each from the last kept policy, its critics re-fitted by fitted Q evaluation"""
    support_quantile: float = setting(0.01, below(0.5))
    """leaving the data's [q, 1-q] box (per dimension) costs like the region (0: off)"""
    beta: float = setting(0.0, NONNEGATIVE)
    """weight of the anchor ‖θ - θ0‖²; the KL budget already bounds the change"""
    cost_gamma: float = setting(0.99, DISCOUNT)
    """discount of the region occupancy-to-go and of the reward-to-go"""
    critic_steps: int = setting(3000, NONNEGATIVE_INT)
    """regression steps of each critic on the Monte-Carlo targets (counted apart in metrics.json)"""
    critics: int = setting(5, POSITIVE_INT)
    """ensemble members, each fitted on a bootstrap resample of the stored episodes"""
    critic_lr: float = setting(1e-3, POSITIVE)
    """Adam's learning rate for the critics"""
    critic_hidden: int = setting(64, POSITIVE_INT)
    """units per hidden layer of each critic (64: as good as 128 on the pool, at 0.60 of the time per step)"""
    evaluation_steps: int = setting(1000, NONNEGATIVE_INT)
    """fitted-Q-evaluation steps of the ensemble for each policy checked (0: no fitted-Q-evaluation check;
    before issue 19: 2,000 at lr 3e-4, the target refreshed every 100)"""
    evaluation_lr: float = setting(6e-4, POSITIVE)
    """Adam's learning rate for the fitted Q evaluation"""
    evaluation_target_every: int = setting(50, POSITIVE_INT)
    """steps between refreshes of the fitted Q evaluation's target network"""
    confidence: float = setting(1.0, NONNEGATIVE)
    """ensemble standard deviations an advantage, and a round's estimated effect, must clear"""
    min_evidence: float = setting(2.0, NONNEGATIVE)
    """standard errors by which the critics' out-of-bag action skill must exceed zero, or avoid declines (0: off)"""
    max_region_share: float = setting(0.9, SHARE)
    """decline when more of the stored steps than this lie in the region (the agent lives there)"""
    return_tolerance: float = setting(0.05, NONNEGATIVE)
    """a round is undone unless the data shows, by ``confidence`` SDs, that it costs less than this share of the return"""
    env_steps: int = setting(20_000, NONNEGATIVE_INT)
    """env steps (counted, never exceeded) of fresh episodes of the edited agent, sampled actions, that
    must show its return kept within return_tolerance and its FRF lowered, each by ``confidence``
    standard errors, or it is handed back unchanged; at least two episodes at the env's time limit
    (0: stored data alone, ``method=avoid_offline``). Read by the runner; from Python, pass
    ``avoid(env_check=EnvCheck(...))``"""
    env_check_deterministic: bool = setting(False, BOOL)
    """the env check also runs the most likely actions of the start and the edited agent, half of
    what it has left, on the same fresh episodes, and keeps the edit only if that return is kept too"""
    max_steps: int = setting(500_000, POSITIVE_INT)
    """stored steps avoid reads at most: from a larger store, whole episodes drawn at random (seeded; at
    least one, however long) up to this many, and every step of the method, the region's marks and the
    checks among them, reads those alone (500,000: 1,000 CartPole episodes, the default store, read
    whole; metrics.json's avoidance.read says what was read)"""
    action_samples: int = setting(16, POSITIVE_INT)
    """for a Box action: candidate actions drawn from the policy at each stored state, weighed by the
    critics and fitted to, weighted (as MPO does); a Discrete action's are all its actions"""
    seed: int | None = setting(None, SEED)
    """bootstrap resamples, critic initialisation and batch draws (null: the run's seed; 0 outside a run)"""


@dataclass
class AvoidanceResult:
    """What :func:`avoid` did and what it estimates, from the stored data alone.

    ``rounds`` holds one record per round tried: ``kl_target`` (the target's mean
    KL to the policy it edits), ``evidence`` (that KL over the budget: the share
    of the budget the data supported), ``occupancy_change`` and ``return_change``
    (the estimated change of the discounted region occupancy and the relative
    change of the return, with ``_se`` their ensemble spread) and ``kept``.
    ``declined`` is None or the one-line reason the agent was handed back unchanged.
    """

    agent: Agent
    gradient_steps: int
    critic_gradient_steps: int
    temperature: float
    critic_mse: float
    wall_time_s: float
    rounds_kept: int = 0
    declined: str | None = None
    kl_to_start: float = 0.0
    region_share: float = 0.0
    action_skill: dict = field(default_factory=dict)
    rounds: list[dict] = field(default_factory=list)
    env_check: dict | None = None
    """the counted env check of the edited agent (``env_steps``, ``passed``, the fresh episodes' figures)"""
    read: dict = field(default_factory=dict)
    """the ``episodes`` and ``steps`` read of those stored (``episodes_stored``, ``steps_stored``): fewer
    where the store holds more than ``max_steps``; every other figure here is of the steps read"""

    @property
    def env_steps(self) -> int:
        return self.env_check["env_steps"] if self.env_check else 0

    def __str__(self) -> str:
        spent = f"{self.gradient_steps:,} gradient steps, {self.env_steps:,} env steps"
        if self.declined:
            return f"avoid declined ({spent}): {self.declined}"
        checked = self.env_check
        check = (
            f"; checked on {checked['episodes']} fresh episodes: FRF {checked['frf']:.3f}, return "
            f"{checked['return_mean']:.1f}"
            if checked and "episodes" in checked
            else "; not checked in the env (method.env_steps=0)"
        )
        return f"avoid kept {self.rounds_kept} of {len(self.rounds)} rounds (KL to the start {self.kl_to_start:.4f}{check}; {spent})"

    def summary(self) -> dict:
        """The JSON-friendly record of the run (``metrics.json``'s ``avoidance`` entry)."""
        return {
            "temperature": self.temperature,
            "critic_mse": self.critic_mse,
            "rounds_kept": self.rounds_kept,
            "declined": self.declined,
            "kl_to_start": self.kl_to_start,
            "region_share": self.region_share,
            "action_skill": self.action_skill,
            "rounds": self.rounds,
            "env_check": self.env_check,
            "read": self.read,
        }


class AvoidanceWarning(UserWarning):
    """:func:`avoid` declined, or kept fewer rounds than asked: the agent moved less, or not at all."""


@dataclass
class _Candidates:
    """The actions weighed at each stored state of a ``Box``-action agent, which cannot all be listed.

    ``K`` are drawn from the start policy at each stored observation (``now``) and at the
    observation each step leads to (``next``), once. A policy's distribution on them is
    its likelihood ratio to the start, normalised over the ``K`` (self-normalised
    importance weights): the start's own is uniform. Each round stays within a KL budget of
    the policy before it, so the weights rest on a policy at most ``rounds`` budgets from the
    one that drew the candidates.
    """

    now: torch.Tensor
    """``[N, K, action_dim]``"""
    now_log_prob: torch.Tensor
    """``[N, K]``: their log-probabilities under the start policy"""
    next: torch.Tensor
    next_log_prob: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    @classmethod
    @torch.no_grad()
    def draw(
        cls, agent: Agent, observation: torch.Tensor, next_observation: torch.Tensor, k: int, seed: int
    ) -> _Candidates:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            now, now_log_prob = _draw_actions(agent, observation, k)
            after, after_log_prob = _draw_actions(agent, next_observation, k)
        low, high = (torch.tensor(agent.metadata[key]) for key in ("action_low", "action_high"))
        return cls(now, now_log_prob, after, after_log_prob, low, high)

    def log_probs(
        self, agent: Agent, observation: torch.Tensor, which: str, rows: torch.Tensor | None = None
    ):
        """The policy's log-weights ``[N, K]`` on the candidates at ``observation`` (``now`` or ``next``)."""
        actions, drawn = (self.now, self.now_log_prob) if which == "now" else (self.next, self.next_log_prob)
        if rows is not None:
            actions, drawn = actions[rows], drawn[rows]
        return torch.log_softmax(_log_likelihood(agent, observation, actions) - drawn, dim=-1)

    def inputs(self, critic_input: torch.Tensor, which: str) -> torch.Tensor:
        """The critics' inputs ``[N, K, d]``: each state beside each of its candidates, the action scaled to [-1, 1]."""
        actions = self.now if which == "now" else self.next
        expanded = critic_input.unsqueeze(1).expand(-1, actions.shape[1], -1)
        return torch.cat([expanded, self.scaled(actions)], -1)

    def scaled(self, action: torch.Tensor) -> torch.Tensor:
        return (2.0 * (action - self.low) / (self.high - self.low) - 1.0).to(action.dtype)


@torch.no_grad()
def _draw_actions(agent: Agent, observation: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    actions, log_probs = [], []
    for chunk in observation.split(max(1, _CHUNK // k)):
        dist = agent.policy.get_dist(TensorDict({"observation": chunk}, [chunk.shape[0]]))
        sample = dist.sample((k,))  # [K, n, action_dim]
        actions.append(sample.movedim(0, 1))
        log_probs.append(dist.log_prob(sample).movedim(0, 1))
    return torch.cat(actions), torch.cat(log_probs)


@torch.no_grad()
def _log_likelihood(agent: Agent, observation: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``log π(a_k|s)`` of candidates ``[N, K, action_dim]`` at ``observation`` ``[N, obs_dim]``: ``[N, K]``."""
    rows = max(1, _CHUNK // actions.shape[1])
    out = []
    for obs, act in zip(observation.split(rows), actions.split(rows), strict=True):
        dist = agent.policy.get_dist(TensorDict({"observation": obs}, [obs.shape[0]]))
        out.append(dist.log_prob(act.movedim(1, 0)).movedim(0, 1))
    return torch.cat(out)


def costly_steps(observation: torch.Tensor, in_region: torch.Tensor, support_quantile: float) -> torch.Tensor:
    """The steps that cost: in the region, or (with ``support_quantile``) outside the data's central box."""
    if not support_quantile:
        return in_region
    return in_region | outside_support(observation, observation, support_quantile)


def outside_support(stored: torch.Tensor, observation: torch.Tensor, support_quantile: float) -> torch.Tensor:
    """Whether each observation leaves the stored observations' ``[q, 1 - q]`` box (0: never)."""
    if not support_quantile:
        return torch.zeros(observation.shape[0], dtype=torch.bool)
    sample = stored[:: max(1, stored.shape[0] // 100_000)]  # torch.quantile caps its input size
    low = torch.quantile(sample, support_quantile, dim=0)
    high = torch.quantile(sample, 1.0 - support_quantile, dim=0)
    return ((observation < low) | (observation > high)).any(-1)


def supported_advantage(
    q: torch.Tensor, log_prob: torch.Tensor, confidence: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ensemble's mean advantage of each action, and that advantage shrunk towards zero by its noise.

    ``q`` is ``[members, N, n_actions]``. Each member's advantage is
    ``Q_m(s, a) - E_π[Q_m(s, ·)]``; the shrunk one is
    ``sign(Ā) max(|Ā| - confidence · sd, 0)``, ``sd`` the members' standard deviation.
    """
    advantage = q - (log_prob.exp() * q).sum(-1, keepdim=True)
    mean = advantage.mean(0)
    if q.shape[0] < 2 or not confidence:
        return mean, mean
    spread = advantage.std(0)
    return mean, mean.sign() * (mean.abs() - confidence * spread).clamp_min(0.0)


def _effect(q: torch.Tensor, old_log_prob: torch.Tensor, new_log_prob: torch.Tensor) -> torch.Tensor:
    """Each member's mean ``Σ_a (π_new - π_old)(a|s) Q_m(s, a, ·)`` over the states: ``[members, signals]``."""
    delta = (new_log_prob.exp() - old_log_prob.exp()).unsqueeze(-2)
    return (q * delta).sum(-1).mean(1)


def _decline(reason: str, stacklevel: int = 3) -> str:
    warnings.warn(reason, AvoidanceWarning, stacklevel=stacklevel)
    return reason


@library_entry_point
def avoid(
    agent: Agent | TensorDictModuleBase,
    steps: TensorDictBase,
    in_region: torch.Tensor | Behaviour | str,
    config: AvoidanceConfig,
    *,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
    progress: bool = True,
    editable: torch.Tensor | None = None,
    env_check: Callable[[TensorDictModuleBase], dict] | None = None,
) -> AvoidanceResult:
    """Steer ``agent`` (in place) away from the stored ``steps`` marked by ``in_region``.

    ``in_region`` is a step mask (a region's), or the :class:`~trl_unlearn.behaviours.language.Behaviour`
    that marks the steps. A behaviour that reads the action is costed exactly at every
    action of every stored state, and the critics learn only the cost still to come; one
    over time gives the critics its running state beside the observation, since the
    observation alone does not say whether the next step will be marked.

    ``agent`` is an :class:`~trl_unlearn.agents.agent.Agent` or a discrete TorchRL actor
    (:meth:`~trl_unlearn.agents.agent.Agent.from_actor`).

    ``editable`` (a step mask, by default every step) says at which stored states
    the policy may change; the KL budget is their mean KL. Returns what was done
    and estimated; when the data cannot support an edit the agent is left as it
    was, ``declined`` says why, and an :class:`AvoidanceWarning` is issued.

    ``env_check`` (an :class:`~trl_unlearn.check.env_check.EnvCheck`) is called on the edited
    policy once the stored data has kept a round; unless its record says ``passed``, the
    agent is handed back unchanged and declined.
    """
    agent = as_agent(agent)
    config = checked_config(config, AvoidanceConfig, "avoid")
    in_region, editable = _checked_marks(agent, steps, in_region, editable)
    if config.seed is None:
        config = replace(config, seed=0)
    start = time.perf_counter()
    # 0. Read at most max_steps stored steps.
    steps, in_region, editable, read_record = _read(steps, in_region, editable, config)
    in_region, behaviour, state = _marked(in_region, steps)
    region_share = float(in_region.float().mean())
    result = AvoidanceResult(agent, 0, 0, float("nan"), float("nan"), 0.0, region_share=region_share)
    result.read = read_record
    # 1. Decline when the agent lives in the region.
    if region_share > config.max_region_share:
        result.declined = _decline(
            f"the agent spends {region_share:.0%} of its stored steps in the region: the store holds almost no "
            "example of doing the task elsewhere, so no stored-data edit is supported; the agent is unchanged "
            "(env-budget options and their measured record: README, 'Methods, and which to use when')"
        )
        result.wall_time_s = time.perf_counter() - start
        return result
    # 2. Cost-to-go of each stored step; 3. the critics' inputs and their fit.
    data = _Stored.of(agent, steps, in_region, behaviour, state, config)
    edit = _Edit.fitted(agent, data, config, result, editable=editable, on_step=on_step, every=every)
    bar = progress_bar(total=config.steps, desc="avoid", unit="step", enabled=progress)
    for round_index, round_steps in enumerate(_split(config.steps, config.rounds)):
        log_prob = edit.log_probs(data.observation)
        q = edit.critics.predict(edit.now_input)
        # 3. (first round) Decline unless the critics' action dependence is shown on held-out episodes.
        if round_index == 0 and not edit.test_action_skill(q, log_prob):
            break
        q = edit.values(q, log_prob, round_index)
        # 4. The target, tilted away from costly actions within the KL budget.
        record, target, value = edit.tilted(q, log_prob, round_index)
        if record["kl_target"] < 1e-3 * config.kl_budget:
            record["kept"] = False
            break
        # 5. Distil it; 6. keep the round only if the data shows it lowers the occupancy and keeps
        # the return; 7. the kept round's critics, re-fitted to the new policy, serve the next.
        edit.distil_round(target, round_steps, bar)
        if not edit.check_round(record, q, log_prob, value, round_index):
            break
    bar.close()
    # 8. Check the edit on fresh episodes; hand the agent back.
    edit.conclude(env_check)
    result.wall_time_s = time.perf_counter() - start
    return result


def _checked_marks(
    agent: Agent,
    steps: TensorDictBase,
    in_region: torch.Tensor | Behaviour | str,
    editable: torch.Tensor | None = None,
) -> tuple[torch.Tensor | Behaviour, torch.Tensor | None]:
    """``in_region`` as a mask or a behaviour, and ``editable`` as a mask, after checking that there are
    stored steps and one boolean mark per step."""
    if not isinstance(steps, TensorDictBase) or steps.batch_dims == 0:
        raise UserError(
            f"avoid takes steps as a TensorDict of stored steps, got {type(steps).__name__}; give it the "
            "agent's stored episodes (stored_steps(collect_trajectories(agent.policy, env_id, folder)))"
        )
    if steps.shape[0] == 0:
        raise UserError(
            "avoid got no stored steps; give it the agent's stored episodes "
            "(stored_steps(collect_trajectories(agent.policy, env_id, folder)))"
        )
    if isinstance(in_region, str):
        in_region = as_behaviour(in_region, env_id=agent.metadata.get("env_id"))
    if not isinstance(in_region, Behaviour):
        in_region = _step_mask(
            "in_region", in_region, steps.shape[0], "region_mask(steps, region)), or the Behaviour itself"
        )
    if editable is not None:
        editable = _step_mask(
            "editable", editable, steps.shape[0], "a boolean tensor), or None for every step"
        )
    return in_region, editable


def _step_mask(name: str, mask: Any, n: int, how: str) -> torch.Tensor:
    """``mask`` as a boolean tensor of one mark per stored step (0/1 integers are read as marks), else a UserError."""
    if not isinstance(mask, torch.Tensor):
        raise UserError(
            f"{name} must be a boolean tensor of one mark per stored step, got {type(mask).__name__}; give one "
            f"per step ({how}"
        )
    integer = not mask.dtype.is_floating_point and not mask.dtype.is_complex and mask.dtype != torch.bool
    if mask.dtype != torch.bool and not (integer and bool(((mask == 0) | (mask == 1)).all())):
        raise UserError(
            f"{name} must be a boolean tensor (or 0/1 integers), got a {str(mask.dtype).removeprefix('torch.')} "
            f"tensor; give one mark per step ({how}"
        )
    if mask.ndim != 1:
        raise UserError(
            f"{name} has shape {tuple(mask.shape)} for {n} stored steps; give one mark per step, a tensor "
            f"of shape ({n},) ({how}"
        )
    if mask.shape[0] != n:
        raise UserError(f"{name} holds {mask.shape[0]} marks for {n} stored steps; give one per step ({how}")
    return mask.bool()


def _read(
    steps: TensorDictBase,
    in_region: torch.Tensor | Behaviour,
    editable: torch.Tensor | None,
    config: AvoidanceConfig,
) -> tuple[TensorDictBase, torch.Tensor | Behaviour, torch.Tensor | None, dict]:
    """Step 0: the steps :func:`read_at_most` reads, their marks, and the record of what was read."""
    steps, read, read_record = read_at_most(steps, config.max_steps, config.seed)
    if read is not None:
        if isinstance(in_region, torch.Tensor):
            in_region = in_region[read]
        if editable is not None:
            editable = editable[read]
    return steps, in_region, editable, read_record


def _marked(
    in_region: torch.Tensor | Behaviour, steps: TensorDictBase
) -> tuple[torch.Tensor, Behaviour | None, list[torch.Tensor] | None]:
    """The step mask, the behaviour that marks it (None: a mask given) and its running state before and after."""
    if not isinstance(in_region, Behaviour):
        return in_region, None, None
    marks, *state = in_region.mark_with_state(steps)
    return marks, in_region, state


def _split(steps: int, rounds: int) -> list[int]:
    """The distillation steps of each round: ``steps`` split evenly, the first rounds one more."""
    return [steps // rounds + (r < steps % rounds) for r in range(rounds)]


@dataclass
class _Stored:
    """The stored steps as the critics read them, and the signals they learn (step 2)."""

    observation: torch.Tensor
    action: torch.Tensor
    episode: torch.Tensor
    next_observation: torch.Tensor
    n_actions: int
    critic_input: torch.Tensor
    next_critic_input: torch.Tensor
    learned_to_go: torch.Tensor
    """``[N, signals]``: the region cost's and the scaled reward's discounted sums to come, less what is known"""
    learned_signals: torch.Tensor
    known: torch.Tensor | None
    """``[N, signals, n_actions]``: each action's known cost now (a behaviour that reads the action), or None"""
    next_known: torch.Tensor | None
    first: torch.Tensor
    """the stored episodes' first steps"""
    terminated: torch.Tensor

    @classmethod
    def of(
        cls,
        agent: Agent,
        steps: TensorDictBase,
        in_region: torch.Tensor,
        behaviour: Behaviour | None,
        state: list[torch.Tensor] | None,
        config: AvoidanceConfig,
    ) -> _Stored:
        """The critics' inputs and the cost-to-go of each stored step (the data's box costs with ``support_quantile``)."""
        if agent.continuous and behaviour is not None and behaviour.reads_action:
            raise UserError(
                f"avoid edits a Box-action agent away from a region or a behaviour of the observation; "
                f"{behaviour.expr!r} reads the action: use method=finetune for it, or write it over the observation"
            )
        observation = steps["observation"].clone()
        episode = steps["episode"]
        reward = steps["next", "reward"].reshape(-1).float()
        # The reward is valued in units of its mean size, so that one learning rate fits every env.
        reward_scale = float(reward.abs().mean().clamp_min(1e-8))
        next_observation = steps["next", "observation"].clone()
        n_actions = 1 if agent.continuous else agent.n_actions
        critic_input, next_critic_input = _critic_inputs(
            agent, observation, next_observation, behaviour, state
        )
        # A gridworld's data support is its features': the one-hot view has many cells rare in any
        # store, and a box over them marked 29% of DoorKey's steps as costly whatever the behaviour.
        support_from = agent.metadata.get("policy_inputs") or 0
        cost = costly_steps(observation[:, support_from:], in_region, config.support_quantile).float()
        signals = torch.stack([cost, reward / reward_scale], -1)
        to_go = torch.stack(
            [
                discounted_cost_to_go(episode, steps["step"], signal, config.cost_gamma)
                for signal in signals.unbind(-1)
            ],
            -1,
        )
        known = next_known = None
        learned_to_go, learned_signals = to_go, signals
        if behaviour is not None and behaviour.reads_action:
            # Each action's cost now is known exactly; the critics learn only the cost still to come.
            now, later = _action_costs(
                behaviour, observation, next_observation, *state, n_actions, config, support_from
            )
            known = torch.stack([now, torch.zeros_like(now)], -2) * (1.0 - config.cost_gamma)
            next_known = torch.stack([later, torch.zeros_like(later)], -2) * (1.0 - config.cost_gamma)
            learned_to_go = to_go - torch.stack(
                [(1.0 - config.cost_gamma) * cost, torch.zeros_like(cost)], -1
            )
            learned_signals = torch.stack([torch.zeros_like(cost), signals[:, _REWARD]], -1)
        return cls(
            observation,
            steps["action"].clone(),
            episode,
            next_observation,
            n_actions,
            critic_input,
            next_critic_input,
            learned_to_go,
            learned_signals,
            known,
            next_known,
            steps["step"] == 0,
            steps["next", "terminated"].reshape(-1).clone(),
        )


def _critic_inputs(
    agent: Agent,
    observation: torch.Tensor,
    next_observation: torch.Tensor,
    behaviour: Behaviour | None,
    state: list[torch.Tensor] | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The critics' inputs at each stored step and the next: what the policy reads, a behaviour's state beside."""
    critic_input, next_critic_input = observation, next_observation
    scaler = agent.observation_scaler
    if agent.continuous and scaler is not None:
        # The critics read what the policy reads: MuJoCo's raw velocities span orders of magnitude.
        critic_input, next_critic_input = scaler(observation), scaler(next_observation)
    policy_inputs = agent.metadata.get("policy_inputs")
    if policy_inputs is not None:
        critic_input, next_critic_input = _features_scaled(critic_input, next_critic_input, policy_inputs)
    if behaviour is not None and not behaviour.stateless:
        critic_input, next_critic_input = _with_state(critic_input, next_critic_input, *state)
    return critic_input, next_critic_input


@dataclass
class _Edit:
    """The edit from round to round (steps 3-8): the critics and their inputs, the policy kept, the curve."""

    agent: Agent
    data: _Stored
    config: AvoidanceConfig
    result: AvoidanceResult
    editable: torch.Tensor | None
    on_step: Callable[[int, Agent, dict], None] | None
    every: int
    pools: list[torch.Tensor]
    candidates: _Candidates | None
    taken_input: torch.Tensor
    taken_action: torch.Tensor
    now_input: torch.Tensor
    next_input: torch.Tensor
    critics: Any
    generator: torch.Generator
    start_policy: torch.Tensor
    kept_state: dict
    start_state: dict
    recorded: int = 0
    """the last distillation step the curve recorded"""
    learned_actions: bool = True
    evaluated: Any = None
    """the critics of the last policy valued by fitted Q evaluation"""
    value_at_start: torch.Tensor | None = None
    """the last kept policy's value at the stored episodes' starts, by fitted Q evaluation"""

    @classmethod
    def fitted(
        cls, agent: Agent, data: _Stored, config: AvoidanceConfig, result: AvoidanceResult, **settings
    ) -> _Edit:
        """Step 3: the critics' inputs (a Box action's candidates beside each state), fitted on bootstrap resamples."""
        observation = data.observation
        pools = bootstrap_pools(data.episode, config.critics, seed=config.seed)
        candidates = None
        if agent.continuous:
            candidates = _Candidates.draw(
                agent, observation, data.next_observation, config.action_samples, config.seed
            )
            taken_input = torch.cat([data.critic_input, candidates.scaled(data.action)], -1).unsqueeze(1)
            now_input = candidates.inputs(data.critic_input, "now")
            next_input = candidates.inputs(data.next_critic_input, "next")
            taken_action = torch.zeros(observation.shape[0], dtype=torch.long)
        else:
            taken_input, now_input, next_input, taken_action = (
                data.critic_input,
                data.critic_input,
                data.next_critic_input,
                data.action,
            )
        log.info("avoid: fitting %d critics on %d stored steps", config.critics, observation.shape[0])
        critics, mse = fit_critics(
            taken_input,
            taken_action,
            data.learned_to_go,
            data.n_actions,
            pools,
            steps=config.critic_steps,
            lr=config.critic_lr,
            hidden=config.critic_hidden,
            seed=config.seed,
            candidates=candidates is not None,
        )
        result.critic_mse = float(mse.mean())
        result.critic_gradient_steps = config.critic_steps
        generator = torch.Generator().manual_seed(config.seed)
        if settings["on_step"] is not None:
            settings["on_step"](0, agent, {})
        start_policy = policy_parameters(agent, observation)
        kept_state = {k: v.clone() for k, v in agent.module.state_dict().items()}
        return cls(
            agent,
            data,
            config,
            result,
            **settings,
            pools=pools,
            candidates=candidates,
            taken_input=taken_input,
            taken_action=taken_action,
            now_input=now_input,
            next_input=next_input,
            critics=critics,
            generator=generator,
            start_policy=start_policy,
            kept_state=kept_state,
            start_state=kept_state,
        )

    def log_probs(
        self, at: torch.Tensor, which: str = "now", rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The policy's log-probabilities at the states ``at``: of each action, or of a Box action's candidates."""
        if self.candidates is None:
            return policy_parameters(self.agent, at)
        return self.candidates.log_probs(self.agent, at, which, rows)

    def evaluate(self, current: Any, index: int) -> Any:
        """The policy's critics by fitted Q evaluation on the stored transitions, starting from ``current``."""
        config, data = self.config, self.data
        self.result.critic_gradient_steps += config.evaluation_steps
        return evaluate_policy(
            current,
            self.taken_input,
            self.taken_action,
            self.next_input,
            data.learned_signals,
            data.terminated,
            self.log_probs(data.next_observation, "next").exp(),
            self.pools,
            gamma=config.cost_gamma,
            steps=config.evaluation_steps,
            lr=config.evaluation_lr,
            target_every=config.evaluation_target_every,
            seed=config.seed + index,
            next_known=data.next_known,
        )

    def start_value(self, log_prob: torch.Tensor) -> torch.Tensor:
        """The value, by the fitted-Q-evaluated critics, of the policy ``log_prob`` at the stored episodes' starts."""
        first = self.data.first
        start_known = self.data.known[first] if self.data.known is not None else None
        return policy_value(self.evaluated, self.now_input[first], log_prob.exp(), start_known)

    def test_action_skill(self, q: torch.Tensor, log_prob: torch.Tensor) -> bool:
        """Step 3's test: False (the round recorded) if the data shows no action leading in and no cost is known."""
        data, config = self.data, self.config
        skill, skill_se = action_skill(
            q[:, :, _COST],
            data.action,
            data.learned_to_go[:, _COST],
            log_prob.exp(),
            data.episode,
            self.pools,
            scored=self.editable,
            taken=None if self.candidates is None else self.critics.predict(self.taken_input)[:, :, _COST, 0],
        )
        self.learned_actions = not config.min_evidence or skill > config.min_evidence * skill_se
        self.result.action_skill = {"mean": skill, "se": skill_se, "used": self.learned_actions}
        if not self.learned_actions and data.known is None:
            self.result.rounds.append(
                {"round": 1, "action_skill": skill, "action_skill_se": skill_se, "kept": False}
            )
            return False
        return True

    def values(self, q: torch.Tensor, log_prob: torch.Tensor, round_index: int) -> torch.Tensor:
        """The round's ``q``: action dependence dropped where not shown, known costs added (first: the start's FQE)."""
        if not self.learned_actions:
            # The behaviour's known cost of each action is evidence; the critics' action dependence is not.
            cost_q = q[:, :, _COST]
            q[:, :, _COST] = (cost_q * log_prob.exp()).sum(-1, keepdim=True).expand_as(cost_q)
        if self.data.known is not None:
            q = q + self.data.known
        if round_index == 0 and self.config.evaluation_steps:
            # The start policy's values by fitted Q evaluation too, so that each round's
            # estimate is compared with one made the same way (Monte Carlo stops at truncation).
            self.evaluated = self.evaluate(self.critics, 0)
            self.value_at_start = self.start_value(log_prob[self.data.first])
        return q

    def tilted(
        self, q: torch.Tensor, log_prob: torch.Tensor, round_index: int
    ) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """Step 4: the round's record, the target (tilted away from costly actions) and each member's value."""
        config = self.config
        mean_advantage, advantage = supported_advantage(q[:, :, _COST], log_prob, config.confidence)
        n = self.data.observation.shape[0]
        mask = self.editable if self.editable is not None else torch.ones(n, dtype=torch.bool)
        # τ is where the mean advantage would spend the budget; the shrunk one spends at most that.
        _, temperature = edit_target(log_prob[mask], mean_advantage[mask], config.kl_budget)
        target = log_prob.clone()
        target[mask] = tilt(log_prob[mask], advantage[mask], temperature)
        kl_target = float(parameters_kl(target[mask], log_prob[mask]).mean())
        value = (q * log_prob.exp().unsqueeze(-2)).sum(-1).mean(1)
        record = {
            "round": round_index + 1,
            "occupancy": float(value[:, _COST].mean()),
            "occupancy_se": _sd(value[:, _COST]),
            "kl_target": kl_target,
            "evidence": kl_target / config.kl_budget,
        }
        self.result.rounds.append(record)
        self.result.temperature = temperature
        return record, target, value

    def distil_round(self, target: torch.Tensor, round_steps: int, bar: Any) -> None:
        """Step 5: ``round_steps`` Adam steps of cross-entropy to ``target`` on batches of stored states."""
        config, data, agent = self.config, self.data, self.agent
        n = data.observation.shape[0]

        def minibatches() -> Iterator[TensorDict]:
            for _ in range(round_steps):
                index = torch.randint(n, (config.batch_size,), generator=self.generator)
                entries = {"observation": data.observation[index], "target_log_prob": target[index]}
                if self.candidates is not None:
                    entries.update(
                        target_action=self.candidates.now[index],
                        sample_log_prob=self.candidates.now_log_prob[index],
                    )
                yield TensorDict(entries, [config.batch_size])

        def after_step(step: int, out: TensorDict) -> None:
            bar.update(1)
            if self.on_step is not None and step % self.every == 0:
                self.on_step(step, agent, {k: float(v.detach()) for k, v in out.items()})
                self.recorded = step

        distil(
            agent.module,
            RegionAvoidanceLoss(agent.policy, beta=config.beta),
            torch.optim.Adam(agent.module.parameters(), lr=config.lr),
            minibatches(),
            restore=self.kept_state,
            what="the avoidance loss",
            first_step=self.result.gradient_steps + 1,
            after_step=after_step,
        )
        self.result.gradient_steps += round_steps

    def check_round(
        self, record: dict, q: torch.Tensor, log_prob: torch.Tensor, value: torch.Tensor, round_index: int
    ) -> bool:
        """Steps 6-7: keep the round (True) only if the data shows the occupancy falls and the return holds."""
        config = self.config
        effect = _effect(q, log_prob, self.log_probs(self.data.observation))
        # The new policy's values on the stored transitions: this round's check, and the next round's critics.
        after = self.fqe_effect(record, round_index) if config.evaluation_steps else None
        occupancy, relative_return = (
            effect[:, _COST],
            effect[:, _REWARD] / value[:, _REWARD].abs().clamp_min(1e-8),
        )
        record.update(
            occupancy_change=float(occupancy.mean()),
            occupancy_change_se=_sd(occupancy),
            return_change=float(relative_return.mean()),
            return_change_se=_sd(relative_return),
        )
        lowers_occupancy = record["occupancy_change"] + config.confidence * record["occupancy_change_se"] < 0
        keeps_return = _return_bound(record, "return_change", config) > -config.return_tolerance
        if config.evaluation_steps:
            lowers_occupancy &= (
                record["fqe_occupancy_change"] - config.confidence * record["fqe_occupancy_change_se"] < 0
            )
            keeps_return &= _return_bound(record, "fqe_return_change", config) > -config.return_tolerance
        record["kept"] = bool(lowers_occupancy and keeps_return)
        if not record["kept"]:
            self.agent.module.load_state_dict(self.kept_state)
            return False
        self.result.rounds_kept += 1
        self.kept_state = {k: v.clone() for k, v in self.agent.module.state_dict().items()}
        if config.evaluation_steps:
            self.critics, self.value_at_start = self.evaluated, after
        return True

    def fqe_effect(self, record: dict, round_index: int) -> torch.Tensor:
        """Step 7: the new policy's critics by FQE, its start value's change recorded; returns that value."""
        self.evaluated = self.evaluate(self.evaluated, round_index + 1)
        first = self.data.first
        after = self.start_value(self.log_probs(self.data.observation[first], rows=first))
        before = self.value_at_start
        record.update(
            start_occupancy=[float(before[:, _COST].mean()), float(after[:, _COST].mean())],
            start_return=[float(before[:, _REWARD].mean()), float(after[:, _REWARD].mean())],
        )
        fqe_return = (after[:, _REWARD] - before[:, _REWARD]) / before[:, _REWARD].abs().clamp_min(1e-8)
        fqe_occupancy = after[:, _COST] - before[:, _COST]
        record.update(
            fqe_return_change=float(fqe_return.mean()),
            fqe_return_change_se=_sd(fqe_return),
            fqe_occupancy_change=float(fqe_occupancy.mean()),
            fqe_occupancy_change_se=_sd(fqe_occupancy),
        )
        return after

    def conclude(self, env_check: Callable[[TensorDictModuleBase], dict] | None) -> None:
        """Step 8: check a kept edit on fresh episodes; warn of a declined or shortened one; the last curve point."""
        agent, result, config = self.agent, self.result, self.config
        if result.rounds_kept and env_check is not None:
            log.info("avoid: checking the edit on fresh episodes")
            result.env_check = env_check(agent.policy)
        if result.env_check is not None and not result.env_check["passed"]:
            agent.module.load_state_dict(self.start_state)
            result.rounds_kept = 0
            for record in result.rounds:
                if record.get("kept"):
                    record["undone_by_env_check"] = True
            result.declined = _decline(
                f"the stored data kept the edit, but {result.env_check['reason']}; the agent is unchanged",
                stacklevel=4,
            )
        elif result.rounds_kept == 0:
            result.declined = _decline(
                "the stored data does not support an edit that lowers the region occupancy while keeping the "
                f"return ({_why(result.rounds[-1], config)}); the agent is unchanged",
                stacklevel=4,
            )
        elif result.rounds_kept < config.rounds:
            warnings.warn(
                f"avoid kept {result.rounds_kept} of {config.rounds} rounds: round {result.rounds_kept + 1} "
                f"was not supported by the stored data ({_why(result.rounds[-1], config)})",
                AvoidanceWarning,
                stacklevel=3,
            )
        result.kl_to_start = float(policy_kl(agent, self.data.observation, self.start_policy).mean())
        if self.on_step is not None and (
            self.recorded != result.gradient_steps or result.rounds_kept < len(result.rounds)
        ):
            # The agent handed back: after the last step, or the last kept round when a later one was undone.
            self.on_step(result.gradient_steps, agent, {})


# Apart from the bootstrap's and the batches' streams, which start from the seed itself.
_SAMPLE_SEED = 7_919


def sample_episodes(episode: torch.Tensor, max_steps: int, seed: int) -> torch.Tensor | None:
    """The indices of the steps of whole episodes drawn at random until ``max_steps`` would be
    exceeded (at least one episode), in stored order; None when the store has no more steps than that.

    ``episode`` (each step's episode id) is read in chunks: a memory-mapped store is not copied.
    """
    if episode.shape[0] <= max_steps:
        return None
    ids, lengths, _ = per_episode_sums(episode)
    order = torch.randperm(ids.numel(), generator=torch.Generator().manual_seed(seed))
    fits = lengths[order].cumsum(0) <= max_steps
    fits[0] = True
    chosen = ids[order[fits]]
    return torch.cat(
        [
            start + torch.nonzero(torch.isin(chunk, chosen)).squeeze(-1)
            for start, chunk in zip(
                range(0, episode.shape[0], READ_CHUNK), episode.split(READ_CHUNK), strict=True
            )
        ]
    )


def read_at_most(
    steps: TensorDictBase, max_steps: int, seed: int
) -> tuple[TensorDictBase, torch.Tensor | None, dict]:
    """``steps`` itself, or the whole episodes :func:`sample_episodes` draws from it, renumbered 0, 1, ...;
    the indices read (None: all), and the record of what was read (``episodes``, ``episodes_stored``,
    ``steps``, ``steps_stored``)."""
    stored = int(per_episode_sums(steps["episode"])[0].numel())
    record = {"episodes_stored": stored, "steps_stored": int(steps.shape[0])}
    read = sample_episodes(steps["episode"], max_steps, seed + _SAMPLE_SEED)
    if read is None:
        return steps, None, {"episodes": stored, "steps": int(steps.shape[0]), **record}
    sample = steps[read]
    sample["episode"] = torch.unique(sample["episode"], return_inverse=True)[1]
    episodes = int(sample["episode"].max()) + 1
    return sample, read, {"episodes": episodes, "steps": int(read.numel()), **record}


def _features_scaled(
    observation: torch.Tensor, next_observation: torch.Tensor, policy_inputs: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """The observation with the entries after the agent's ``policy_inputs`` (a gridworld's features:
    a cell's coordinates, a count of visits) scaled to at most 1 in size, as the behaviour's state is."""
    scale = torch.cat([observation, next_observation])[:, policy_inputs:].abs().amax(0).clamp_min(1.0)
    return tuple(
        torch.cat([x[:, :policy_inputs], x[:, policy_inputs:] / scale], -1)
        for x in (observation, next_observation)
    )


def _with_state(
    observation: torch.Tensor, next_observation: torch.Tensor, before: torch.Tensor, after: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The cost critics' inputs at each stored step and at the step it leads to: the observation and
    the behaviour's running state, each state component scaled to at most 1 in size (a count can
    reach the episode's length). An infinite component (the steps since an event that has not
    happened, the max of nothing yet) reads as one past the largest finite one of its sign."""
    both = torch.cat([before, after])
    finite = torch.where(both.isfinite(), both, torch.zeros_like(both))
    beyond = finite.abs().amax(0) + 1.0
    before, after = (torch.where(state.isfinite(), state, state.sign() * beyond) for state in (before, after))
    scale = beyond.clamp_min(1.0)
    return (
        torch.cat([observation, (before / scale).to(observation.dtype)], -1),
        torch.cat([next_observation, (after / scale).to(observation.dtype)], -1),
    )


def _action_costs(
    behaviour: Behaviour,
    observation: torch.Tensor,
    next_observation: torch.Tensor,
    before: torch.Tensor,
    after: torch.Tensor,
    n_actions: int,
    config: AvoidanceConfig,
    support_from: int = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The cost of each action at each stored state and at the state it leads to, ``[N, n_actions]``;
    the data's support is that of the observation entries from ``support_from`` on."""
    stored = observation[:, support_from:]
    outside_now = outside_support(stored, stored, config.support_quantile)
    outside_next = outside_support(stored, next_observation[:, support_from:], config.support_quantile)
    now, later = [], []
    for choice in range(n_actions):
        action = torch.full((observation.shape[0],), choice, dtype=torch.long)
        now.append(behaviour.step(observation, action, before)[0] | outside_now)
        later.append(behaviour.step(next_observation, action, after)[0] | outside_next)
    return torch.stack(now, -1).float(), torch.stack(later, -1).float()


def _sd(values: torch.Tensor) -> float:
    return float(values.std()) if values.numel() > 1 else 0.0


def _return_bound(record: dict, key: str, config: AvoidanceConfig) -> float:
    """The estimated relative return change less ``confidence`` of its ensemble spreads."""
    return record[key] - config.confidence * record[key + "_se"]


def _why(record: dict, config: AvoidanceConfig) -> str:
    if "action_skill" in record:
        return (
            "the stored episodes do not show which action leads into the region: on episodes held out "
            "of their fit, the critics predict it no better from the action than from the state alone "
            "(one stored action per state; metrics.json's action_skill has the figures)"
        )
    if "occupancy_change" not in record:
        return f"the critics agree on only {record['evidence']:.1%} of the KL budget"
    for key, estimate in (("fqe_return_change", "fitted-Q-evaluated"), ("return_change", "first-order")):
        if key in record and _return_bound(record, key, config) <= -config.return_tolerance:
            return (
                f"{estimate} return change {record[key]:+.1%} ± {record[key + '_se']:.1%} may exceed "
                f"the tolerance {config.return_tolerance:.0%} at {config.confidence:g} standard deviations"
            )
    first_order = record["occupancy_change"] + config.confidence * record["occupancy_change_se"]
    key, estimate = ("occupancy_change", "first-order")
    if first_order < 0 and "fqe_occupancy_change" in record:
        key, estimate = ("fqe_occupancy_change", "fitted-Q-evaluated")
    return f"{estimate} occupancy change {record[key]:+.4f} ± {record[key + '_se']:.4f} is not a fall beyond its noise"


def editable_states(steps: TensorDictBase, neighbourhood: Behaviour, n_actions: int) -> torch.Tensor:
    """The stored steps where the policy may change: those the neighbourhood marks, or, for one that
    reads the action, those at which some action, after the episode's own history, would show it
    (an edit changes the action)."""
    if not neighbourhood.reads_action:
        return region_mask(steps, neighbourhood)
    observation = steps["observation"]
    _, state_before, _ = neighbourhood.mark_with_state(steps)
    editable = torch.zeros(observation.shape[0], dtype=torch.bool)
    for choice in range(n_actions):
        action = torch.full((observation.shape[0],), choice, dtype=torch.long)
        editable |= neighbourhood.step(observation, action, state_before)[0]
    return editable


def neighbourhood_mask(
    ctx: MethodContext, steps: TensorDictBase, in_region: torch.Tensor
) -> torch.Tensor | None:
    """The stored steps where ``region.neighbourhood`` lets the policy change (None: everywhere), or one line why not."""
    if ctx.neighbourhood is None:
        return None
    if ctx.agent.continuous and ctx.neighbourhood.reads_action:
        raise UserError(
            f"region.neighbourhood {ctx.neighbourhood.expr!r} reads the action, which cannot be listed "
            "for a Box action; write the neighbourhood over the observation, or set it to null"
        )
    n_actions = 0 if ctx.agent.continuous else ctx.agent.n_actions
    editable = editable_states(steps, ctx.neighbourhood, n_actions)
    outside = int((in_region & ~editable).sum())
    if outside:
        raise UserError(
            f"region.neighbourhood {ctx.neighbourhood.expr!r} does not contain the region "
            f"{ctx.region.expr!r} ({outside} of {int(in_region.sum())} stored in-region steps lie "
            "outside it); set region.neighbourhood to a neighbourhood of the region, or null to edit everywhere"
        )
    return editable


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``avoid``: distil into the cost-edited target, from stored data."""
    steps, data_record = ctx.stored_data()
    # Everything below reads the sample alone: marking a behaviour over time reads whole episodes at once.
    steps, sampled, read = read_at_most(steps, ctx.config.max_steps, ctx.config.seed)
    in_region = region_mask(steps, ctx.region)
    if not bool(in_region.any()):
        where = (
            f" in the {read['episodes']:,} of {read['episodes_stored']:,} stored episodes read (method.max_steps: "
            "raise it to read more)"
            if sampled is not None
            else ""
        )
        raise UserError(
            f"the stored trajectories never enter the region{where}: there is nothing to avoid; "
            "check region.expr, or use an agent that visits the region"
        )
    editable = neighbourhood_mask(ctx, steps, in_region)
    unlearned = ctx.agent.clone()
    curve, record = ctx.curve_recorder(CURVE_LOSSES)

    with warnings.catch_warnings():
        # The run reports a declined or shortened edit in metrics.json and its summary, in one line each.
        warnings.simplefilter("ignore", AvoidanceWarning)
        result = avoid(
            unlearned,
            steps,
            in_region if ctx.region.observation_only else ctx.region,
            ctx.config,
            on_step=record,
            every=ctx.run.eval.every,
            progress=ctx.run.progress,
            editable=editable,
            env_check=counted_check(ctx, steps, in_region, AVOID_CHECK),
        )
    result.read = read
    extra = {
        "critic_gradient_steps": result.critic_gradient_steps,
        "avoidance": {
            **result.summary(),
            "neighbourhood": ctx.neighbourhood.expr if ctx.neighbourhood is not None else None,
        },
        "declined": result.declined,
        "data": data_record,
    }
    return MethodOutcome(unlearned, result.gradient_steps, result.env_steps, curve, extra)


def counted_check(
    ctx: MethodContext, steps: TensorDictBase, marks: torch.Tensor, seeds: EpisodeSeeds
) -> EnvCheck | None:
    """The env check of a method whose config has ``env_steps`` (None when 0), ``confidence``,
    ``return_tolerance``, ``seed`` and ``env_check_deterministic``; its episodes from ``seeds``."""
    config = ctx.config
    if not config.env_steps:
        return None
    return EnvCheck(
        ctx.run.env.id,
        ctx.region,
        stored_statistics(steps, marks),
        config.env_steps,
        confidence=config.confidence,
        tolerance=config.return_tolerance,
        seed=seeds(config.seed),
        deterministic_start=ctx.agent.clone().policy if config.env_check_deterministic else None,
    )


def next_step(metrics: dict, harmed: bool) -> NextStep | None:
    """Where a declined run turns: fresh episodes where one stored action per state showed nothing, the
    set-point search where the agent lives in the region, the planner in a fixed room."""
    if not metrics.get("declined"):
        return None
    avoidance = metrics.get("avoidance") or {}
    if avoidance.get("action_skill", {}).get("used") is False:
        return NextStep(
            "fresh episodes of candidate policies show what one stored action per state cannot", {"method": "ours"}
        )
    if avoidance.get("region_share", 0.0) > metrics["method_config"]["max_region_share"]:
        if metrics["env"] in ROOMS:  # input_edit cannot edit what a gridworld agent does not read
            return NextStep(
                "the agent lives in the region; method=ppo_lagrangian or method=finetune learn from "
                "counted env steps (docs/gridworlds.md)"
            )
        return NextStep(
            "the agent lives in the region; input_edit shifts the set-point it holds",
            {"method": "input_edit", "method.env_steps": 50000},
        )
    if metrics["env"] == "MiniGridFlat-FourRooms-v0":
        return NextStep(
            "method=plan (what env=fourrooms runs by default) plans on the stored states' graph (docs/gridworlds.md)"
        )
    return None
