"""``method=online`` (what ``method=ours`` runs): lower the behaviour's share on counted fresh episodes, the return held as a constraint.

The stored data of a fine-control agent cannot tell which single action leads into the
region: on every CartPole and LunarLander agent tried, the stored-data critics' choice of
action predicted the region *worse* than the state alone (docs/design.md, "Online"). What
can tell is the policy's own fresh episodes. So the evidence is gathered online, in rounds,
inside a budget of env steps that is never exceeded:

1. **Start**: the start agent's return and FRF (with their spreads) from its stored episodes;
   a reward critic and a cost critic (the region's marks as a per-step cost) fitted to them.
   The stored episodes are the start policy's own, so they are also the first round's batch:
   the first candidate is proposed from stored data alone, before any env step.
2. **Update** (:func:`improve`): a clipped policy-gradient step on the stored or fresh batch
   whose advantage is *minus the cost's* plus ``ν`` times the reward's, each standardised, over
   the policy's weights and a learnt offset of what its first layer reads (:class:`InputOffset`,
   the set-point edit). The KL from the start (mean ``KL(π_start ‖ π)`` over the batch's states)
   is measured after every gradient step: a step past ``kl_budget`` is undone and ends the
   update; the epoch in which the KL from the batch's policy passes ``round_kl`` is the last.
3. **Judge**: ``round_steps`` of whole fresh episodes of the candidate (actions sampled: the
   exploration the next update needs), counted. Its return's lower bound (mean less
   ``confidence`` standard errors, the spread at least the start's) must stay at or above
   ``1 - return_tolerance`` of the start's; a candidate with the lowest FRF so far (below the
   start's stored FRF) is also run
   on ``deterministic_steps`` of its most likely actions, against the start's on the same seeds
   (:class:`_DeterministicJudge`: the return kept, the FRF not raised). One that passes is kept;
   one that fails is undone (back to the best kept, or the start), ``ν`` doubles (+1) and the
   step sizes halve: the return is the constraint, not a penalty weight. The critics are
   re-fitted on each round's episodes, which become the next batch.
4. **Stop** once a kept candidate's FRF is at most ``target`` of the start's, or when the
   steps left cannot pay for another round and the check.
5. **Check**: the kept candidate on ``check_steps`` of fresh episodes of both action modes
   (:class:`~trl_unlearn.check.env_check.EnvCheck`, seeds apart from the rounds'; the most likely
   actions paired with the start's on the same seeds; the sampled FRF below the start's by two
   standard errors), or the agent is handed back unchanged, declined with one line. Only the
   check's own episodes judge it: the kept round's were chosen
   for their low FRF and kept return, so they read both too well.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from trl_unlearn.agents.agent import Agent, LeadingInputs, check_agent_fits
from trl_unlearn.behaviours.language import Behaviour, as_behaviour, per_episode_sums
from trl_unlearn.check.env_check import (
    EnvCheck,
    check_budget,
    check_deterministic_budget,
    counted_episodes,
    paired_comparison,
    return_floor,
    stored_statistics,
)
from trl_unlearn.common.distributions import distribution_parameters, parameters_kl
from trl_unlearn.common.errors import UserError, raise_if_interrupted
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import (
    BOOL,
    DISCOUNT,
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE_INT,
    SEED,
    SHARE,
    UNIT,
    checked_config,
    setting,
    up_to,
)
from trl_unlearn.envs.vector import env_spec
from trl_unlearn.methods.avoid import read_at_most
from trl_unlearn.methods.base import MethodContext, MethodOutcome, NextStep
from trl_unlearn.methods.common import ONLINE_CHECK, ONLINE_PROBE, ONLINE_ROUNDS
from trl_unlearn.methods.input_edit import InputEditConfig, first_layer
from trl_unlearn.methods.input_edit import run as run_input_edit
from trl_unlearn.methods.input_edit import summary_lines as input_edit_summary_lines
from trl_unlearn.store.trajectories import region_mask

__all__ = ["OnlineConfig", "OnlineResult", "improve", "next_step", "online", "run", "summary_lines"]

log = logging.getLogger("trl_unlearn")


_WIDEST_KL = 2.0
"""The widest trust region ``kl_budget`` takes (nats, mean over a batch's states)."""


@dataclass
class OnlineConfig:
    """Settings of ``method=online`` and ``method=ours`` (``conf/method/online.yaml``)."""

    name: str = "online"
    """the registry entry that runs it"""
    env_steps: int = setting(50_000, POSITIVE_INT)
    """env steps in all, rounds and check, counted and never exceeded"""
    round_steps: int = setting(4_000, POSITIVE_INT)
    """env steps of whole fresh episodes that judge each candidate and feed the next update"""
    check_steps: int | None = setting(None, POSITIVE_INT)
    """env steps kept for the final check of both action modes (null: 6,000, or eight whole episodes at
    the env's time limit where that is more, two for each part: 8,000 for LunarLanderContinuous and MuJoCo)"""
    deterministic_steps: int = setting(2_000, NONNEGATIVE_INT)
    """env steps of the most likely actions that judge each candidate that would be kept, beside as many
    for the start's once (0: the rounds judge sampled actions only, the check both modes)"""
    target: float = setting(0.15, SHARE)
    """stop once a kept candidate's FRF is at most this share of the start's"""
    return_tolerance: float = setting(0.05, UNIT)
    """the check (and, unless ``round_return_tolerance`` is set, each round's candidate) must keep the
    return's lower bound within this share of the start's"""
    round_return_tolerance: float | None = setting(None, UNIT)
    """the rounds' own tolerance (null: ``return_tolerance``): where a round's episodes judge a
    candidate too noisily, a wider one keeps the rounds going while the check still holds the
    return to ``return_tolerance``"""
    confidence: float = setting(1.0, NONNEGATIVE)
    """standard errors the return's lower bound (and the check's FRF) must clear"""
    kl_budget: float = setting(0.5, up_to(_WIDEST_KL))
    """trust region: the largest mean KL(π_start ‖ π) over a batch's states"""
    round_kl: float = setting(0.02, up_to(1.0))
    """an update's epochs stop once the mean KL from the batch's policy passes this"""
    return_weight: float = setting(0.5, NONNEGATIVE)
    """ν at the start: the reward advantage's weight beside the cost's; doubled (+1) when a candidate
    breaks the return's bound, shrunk by a third when one keeps it (the step sizes then grow by half
    again, up to their settings)"""
    lr: float = setting(2e-3, up_to(0.1))
    """Adam's step size for the policy's weights; halved when a candidate breaks the return's bound"""
    offset_lr: float = setting(1e-2, UNIT)
    """Adam's step size for the offset of what the policy reads (:class:`InputOffset`, in stored standard
    deviations; 0: no offset); halved with ``lr``"""
    epochs: int = setting(10, POSITIVE_INT)
    """passes over each batch, at most"""
    minibatch_size: int = setting(256, POSITIVE_INT)
    """steps per policy gradient step"""
    clip_epsilon: float = setting(0.2, up_to(1.0))
    """the surrogate's clip"""
    gamma: float = setting(0.99, DISCOUNT)
    """discount of the reward and of the cost"""
    gae_lambda: float = setting(0.95, UNIT)
    """GAE's lambda"""
    stored_steps: int = setting(100_000, POSITIVE_INT)
    """stored steps read (whole episodes, drawn at random): the start's statistics and the critics'
    warm-up; the first round's batch is ``round_steps`` of them"""
    critic_epochs: int = setting(4, POSITIVE_INT)
    """passes of the critics' regression over each batch (twice this over the stored steps)"""
    set_point_share: float | None = setting(0.9, SHARE)
    """a region whose share of the stored steps is at least this is where the agent lives: its rounds
    see too few steps outside to learn from, so ``input_edit``'s set-point search runs instead, on
    the same ``env_steps`` (null: never)"""
    paired: bool | None = setting(None, BOOL)
    """judge each round's candidate, and the check's sampled actions, beside the start's on the same
    seeds and action noise (:func:`~trl_unlearn.check.env_check.counted_episodes` ``coupled``): the
    start's round episodes cost ``round_steps`` once, and the check's sampled half is split between
    the two (null: where the start's first observation explains at least half its stored returns'
    variance, as on Pendulum: :func:`initial_state_share`)"""
    seed: int | None = setting(None, SEED)
    """the rounds' and the check's episode seeds, and the update's draws (null: the run's seed)"""


@dataclass
class OnlineResult:
    """What :func:`online` did: the kept candidate's record, every round's, and why it stopped or declined."""

    start: dict
    rounds: list[dict] = field(default_factory=list)
    check: dict | None = None
    declined: str | None = None
    stopped: str = ""
    env_steps: int = 0
    gradient_steps: int = 0
    kept_round: int | None = None
    paired: bool = False
    """whether the rounds and the check judged the candidates beside the start on the same episodes"""
    config: dict = field(default_factory=dict, repr=False)
    """the run's :class:`OnlineConfig`, as a dict: what the next step changes"""
    called_with: tuple[str, str] = field(default=("", ""), repr=False)
    """the behaviour's expression and the env id it ran on: the next step's call repeats them"""

    def _next_line(self) -> str | None:
        summary = self.summary()
        if not self.config or not (self.declined or short_of_target(self.config, summary)):
            return None
        changes, why = online_next_step(self.config, summary, int(self.config.get("seed") or 0))
        line = python_next_step(changes, self.config, self.called_with)
        if not self.declined:  # online() edits in place: the rerun starts from the agent as it came
            line = line.replace("online(agent, ", "online(start_agent, ", 1)
            why += "; start_agent: the agent as it came (online() edited this one in place)"
        return f"next: {line}   # {why}"

    def __str__(self) -> str:
        start = f"start FRF {self.start['frf']:.3f}, return {self.start['return']:.1f}"
        spent = f"{self.env_steps:,} env steps, {self.gradient_steps:,} gradient steps"
        next_line = self._next_line()
        if self.declined:
            rounds = f"{len(self.rounds)} round{'' if len(self.rounds) == 1 else 's'}"
            text = f"online declined after {rounds} ({start}; {spent}): {self.declined}"
            return text if next_line is None else f"{text}\n{next_line}"
        kept = self.rounds[self.kept_round - 1]
        check = self.check or {}
        greedy = check.get("deterministic") or {}
        lines = [
            f"online kept round {self.kept_round} of {len(self.rounds)} ({spent}; on its own episodes FRF "
            f"{kept['frf']:.3f}); the check's fresh episodes against the start's:",
            f"  {'':22}{'start':>16}{'checked':>16}",
        ]
        if check.get("paired"):
            lines += [
                f"  {'FRF, sampled':<22}{check['start_frf']:>16.3f}{check['frf']:>16.3f}"
                f"   difference ±{check['frf_se']:.3f}",
                f"  {'return, sampled':<22}{check['start_return']:>16.1f}{check['return_mean']:>16.1f}"
                f"   difference ±{check['return_se']:.1f}",
            ]
        else:
            lines += [
                f"  {'FRF, sampled':<22}{self.start['frf']:>9.3f} ±{self.start['frf_se']:.3f}"
                f"{check.get('frf', math.nan):>9.3f} ±{check.get('frf_se', math.nan):.3f}",
                f"  {'return, sampled':<22}{self.start['return']:>16.1f}{check.get('return_mean', math.nan):>16.1f}",
            ]
        if greedy:
            # Paired episodes (the same seeds for both): the error is the difference's.
            lines += [
                f"  {'FRF, deterministic':<22}{greedy['start_frf']:>16.3f}{greedy['frf']:>16.3f}"
                f"   difference ±{greedy['frf_se']:.3f}",
                f"  {'return, deterministic':<22}{greedy['start_return']:>16.1f}{greedy['return_mean']:>16.1f}"
                f"   difference ±{greedy['return_se']:.1f}",
            ]
        whose = "on the same seeds and action noise" if check.get("paired") else "its stored episodes'"
        lines.append(
            f"  ({check.get('episodes')} sampled episodes and {greedy.get('episodes', 0)} of the most likely actions; "
            f"the start's sampled figures are {whose}; evaluate() the agent for more)"
        )
        if next_line is not None:
            lines.append(next_line)
        return "\n".join(lines)

    def summary(self) -> dict:
        return {
            "path": "declined" if self.declined else "online rounds",
            "paired": self.paired,
            "check_steps": self.config.get("check_steps"),
            "start": self.start,
            "rounds": self.rounds,
            "kept_round": self.kept_round,
            "check": self.check,
            "stopped": self.stopped,
        }


def _critic(agent: Agent, hidden: int = 64) -> nn.Module:
    """``observation -> value``: an MLP reading the observation as the agent's networks do."""
    layers: list[nn.Module] = []
    if agent.observation_scaler is not None:
        layers.append(copy.deepcopy(agent.observation_scaler))
    reads = agent.metadata.get("policy_inputs")
    if reads is not None:
        layers.append(LeadingInputs(reads))
    n_in = reads or agent.obs_dim
    layers += [nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1)]
    return nn.Sequential(*layers)


class InputOffset(nn.Module):
    """A learnt offset of what the policy's first layer reads, ``scale ⊙ u``: the set-point edit, trained.

    A policy that holds a feature at a set-point (CartPole's cart drifting right at a steady
    speed) is moved off it by one coherent change of what it sees, which a gradient spread over
    every weight finds slowly: ``method=input_edit`` found such offsets by search. Here they are
    parameters of the update, in units of the stored observations' spread, applied by a hook on
    the first layer and folded exactly into its bias at the end (:meth:`fold`).
    """

    def __init__(self, layer: nn.Linear, scale: torch.Tensor):
        super().__init__()
        self.layer = layer
        self.register_buffer("scale", scale)
        self.u = nn.Parameter(torch.zeros_like(scale))
        self._hook = layer.register_forward_pre_hook(lambda _, args: (args[0] + self.scale * self.u,))

    @torch.no_grad()
    def fold(self) -> None:
        """Move the offset into the layer's bias (the same outputs for every input) and remove the hook."""
        self.layer.bias += self.layer.weight @ (self.scale * self.u)
        self.remove()

    def remove(self) -> None:
        """Drop the offset, leaving the layer as it is."""
        self.u.data.zero_()
        self._hook.remove()


def input_offset(agent: Agent, observation: torch.Tensor) -> InputOffset | None:
    """An :class:`InputOffset` on the agent's first layer, scaled by ``observation``'s spread as that layer
    reads it, or None for a policy whose first layer does not read the observation (a gridworld's view)."""
    if agent.metadata.get("policy_inputs") is not None:
        return None
    layer = next((m for m in agent.policy.modules() if isinstance(m, nn.Linear)), None)
    if layer is None or layer.in_features != agent.obs_dim:
        return None
    scaler = agent.observation_scaler
    with torch.no_grad():
        seen = scaler(observation) if scaler is not None else observation.float()
    return InputOffset(layer, seen.std(0).clamp_min(1e-6))


def _distribution(agent: Agent, observation: torch.Tensor):
    return agent.policy.get_dist(TensorDict({"observation": observation}, [observation.shape[0]]))


def _log_prob(distribution, action: torch.Tensor) -> torch.Tensor:
    log_prob = distribution.log_prob(action)
    return log_prob.sum(-1) if log_prob.dim() > 1 else log_prob


@dataclass
class _Batch:
    """Whole episodes, flat and in order, with what an update and the critics read."""

    observation: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    cost: torch.Tensor
    done: torch.Tensor
    terminated: torch.Tensor


def _batch(steps: TensorDictBase, marks: torch.Tensor, time_limit: int | None) -> _Batch:
    """The episodes of ``steps`` (ordered by episode, then step) as a batch.

    The last step of each episode ends it; it is a termination unless the episode ran to
    the env's time limit, where the critics' value of its own state stands in for the next one's.
    """
    episode = steps["episode"]
    last = torch.ones_like(episode, dtype=torch.bool)
    last[:-1] = episode[1:] != episode[:-1]
    step = steps["step"]
    truncated = last & (step + 1 >= time_limit) if time_limit else torch.zeros_like(last)
    return _Batch(
        observation=steps["observation"].float(),
        action=steps["action"],
        reward=steps["next", "reward"].reshape(-1).float(),
        cost=marks.reshape(-1).float(),
        done=last,
        terminated=last & ~truncated,
    )


def _advantages(batch: _Batch, critic: nn.Module, values_of: torch.Tensor, config: OnlineConfig):
    """GAE advantages and λ-return targets of ``values_of`` (reward or cost) under ``critic``."""
    with torch.no_grad():
        value = critic(batch.observation).reshape(-1)
    next_value = torch.roll(value, -1)
    next_value[batch.done] = value[batch.done]  # a truncated end: its own state's value
    advantage = episode_gae(
        config.gamma, config.gae_lambda, value, next_value, values_of, batch.done, batch.terminated
    )
    return advantage, advantage + value


def episode_gae(
    gamma: float,
    lmbda: float,
    value: torch.Tensor,
    next_value: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
) -> torch.Tensor:
    """GAE of flat, ordered whole episodes (each ending at a ``done``), all episodes at once.

    The arithmetic of torchrl's ``generalized_advantage_estimate``, term by term and in its
    order, so the advantages are bit for bit its own; but where it steps back through the
    store's 100,000 steps one at a time (75 s of the default run's 143 here), this steps
    back through the longest episode's steps, every episode side by side.
    """
    not_done, not_terminated = (~done).int(), (~terminated).int()
    delta = reward + (gamma * not_terminated * next_value) - value
    discount = lmbda * gamma * not_done
    ends = torch.nonzero(done).reshape(-1)
    starts = torch.cat([ends.new_zeros(1), ends[:-1] + 1])
    lengths = ends - starts + 1
    episode = torch.repeat_interleave(torch.arange(lengths.numel()), lengths)
    position = torch.arange(done.numel()) - starts[episode]
    padded_delta = delta.new_zeros(lengths.numel(), int(lengths.max()))
    padded_discount = torch.zeros_like(padded_delta)
    padded_delta[episode, position] = delta
    padded_discount[episode, position] = discount.to(delta.dtype)
    padded = torch.empty_like(padded_delta)
    previous = 0
    for t in reversed(range(padded.shape[1])):
        previous = padded[:, t] = padded_delta[:, t] + (previous * padded_discount[:, t])
    return padded[episode, position]


def _fit(critic: nn.Module, optimizer, batch: _Batch, values_of: torch.Tensor, config, epochs: int) -> None:
    """Regress ``critic`` on the batch's λ-returns of ``values_of``, recomputed once per pass."""
    n = batch.observation.shape[0]
    for _ in range(epochs):
        _, target = _advantages(batch, critic, values_of, config)
        for index in torch.randperm(n).split(config.minibatch_size):
            loss = (critic(batch.observation[index]).reshape(-1) - target[index]).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()


def _standardised(values: torch.Tensor) -> torch.Tensor:
    return (values - values.mean()) / values.std().clamp_min(1e-8)


def improve(
    agent: Agent,
    batch: _Batch,
    reward_advantage: torch.Tensor,
    cost_advantage: torch.Tensor,
    start_policy: Agent,
    *,
    return_weight: float,
    optimizer: torch.optim.Optimizer,
    config: OnlineConfig,
) -> dict:
    """One clipped policy-gradient update of ``agent`` in place: less cost, ``return_weight`` times more reward.

    After each gradient step, the mean KL over the batch's states is measured from the batch's policy
    and from ``start_policy``: a step past ``config.kl_budget`` from the start is undone and ends the
    update (the trust region), and the epoch in which the KL from the batch's policy passes
    ``config.round_kl`` is the last. Returns the gradient steps kept, the KLs where it stopped, and
    whether the trust region stopped it.
    """
    advantage = -_standardised(cost_advantage) + return_weight * _standardised(reward_advantage)
    observation, action = batch.observation, batch.action
    with torch.no_grad():
        old = _distribution(agent, observation)
        old_log_prob = _log_prob(old, action)
        start = distribution_parameters(_distribution(start_policy, observation))
        old_parameters = distribution_parameters(old)
    steps, kl_round, kl_start, bound = 0, 0.0, 0.0, False
    parameters = [p for group in optimizer.param_groups for p in group["params"]]
    for _ in range(config.epochs):
        raise_if_interrupted()
        for index in torch.randperm(observation.shape[0]).split(config.minibatch_size):
            saved = [p.detach().clone() for p in parameters]
            ratio = (
                _log_prob(_distribution(agent, observation[index]), action[index]) - old_log_prob[index]
            ).exp()
            surrogate = torch.min(
                ratio * advantage[index],
                ratio.clamp(1 - config.clip_epsilon, 1 + config.clip_epsilon) * advantage[index],
            )
            optimizer.zero_grad(set_to_none=True)
            (-surrogate.mean()).backward()
            torch.nn.utils.clip_grad_norm_(parameters, 0.5)
            optimizer.step()
            with torch.no_grad():
                now = distribution_parameters(_distribution(agent, observation))
                to_start = float(parameters_kl(start, now).mean())
                if to_start > config.kl_budget:
                    for p, value in zip(parameters, saved, strict=True):
                        p.copy_(value)
                    bound = True
                    break
                kl_start, kl_round = to_start, float(parameters_kl(old_parameters, now).mean())
            steps += 1
        if bound or kl_round > config.round_kl:
            break
    return {
        "gradient_steps": steps,
        "kl_round": round(kl_round, 5),
        "kl_to_start": round(kl_start, 5),
        "trust_region_bound": bound,
    }


def _round_tolerance(config: OnlineConfig) -> float:
    """The return tolerance a round's candidate is judged at (the check's is ``return_tolerance``)."""
    return config.return_tolerance if config.round_return_tolerance is None else config.round_return_tolerance


def _judge(steps: TensorDictBase, marks: torch.Tensor, start: dict, config: OnlineConfig) -> dict:
    """A candidate's return and FRF on its fresh episodes, and whether it keeps the return's lower bound."""
    stats = stored_statistics(steps, marks)
    n = stats["episodes"]
    sd = max(stats["return_sd"] if n > 1 else math.inf, start["return_sd"])
    bound = stats["return"] - config.confidence * sd / math.sqrt(n)
    return {
        "episodes": n,
        "return": round(stats["return"], 3),
        "return_bound": round(bound, 3),
        "return_se": round(sd / math.sqrt(n), 3),
        "frf": round(stats["frf"], 5),
        "frf_se": round(stats["frf_se"], 5),
        "keeps_return": bool(bound >= return_floor(start["return"], _round_tolerance(config))),
    }


@library_entry_point
def online(
    agent: Agent,
    stored: TensorDictBase,
    behaviour: Behaviour | str,
    env_id: str,
    config: OnlineConfig,
    *,
    progress: bool = False,
) -> OnlineResult:
    """Lower ``behaviour``'s share of ``agent``'s steps in place, by rounds of counted fresh episodes.

    ``stored`` is the start agent's stored episodes (flat, ``episode`` and ``step`` ids, ordered);
    ``behaviour`` a :class:`~trl_unlearn.behaviours.language.Behaviour` or its expression over ``env_id``'s features.
    The steps of the module docstring; ``agent`` ends as the kept candidate, or bit for bit as it
    came when the run declines (``OnlineResult.declined`` says why, in one line).
    """
    for name, value, kind in (("agent", agent, Agent), ("stored", stored, TensorDictBase)):
        if not isinstance(value, kind):
            raise UserError(f"online() takes {name} as a {kind.__name__}, got {type(value).__name__}")
    config = with_check_steps(checked_config(config, OnlineConfig, "online"), env_id)
    if stored.numel() == 0:
        raise UserError(
            "online() got no stored steps: collect some with collect_trajectories, then stored_steps"
        )
    spec = env_spec(env_id)  # an unknown id is named as such before the behaviour reads its features
    behaviour = as_behaviour(behaviour, env_id=env_id)
    check_agent_fits(agent, env_id, spec.obs_dim)
    limit = check_budgets(config, env_id, paired=bool(config.paired))
    paired = config.paired if config.paired is not None else initial_state_share(stored) >= _PAIRED_SHARE
    if paired and not config.paired:
        check_budgets(config, env_id, paired=True)
    seed = config.seed or 0
    torch.manual_seed(seed)
    marks = region_mask(stored, behaviour)
    start = stored_statistics(stored, marks)
    if start["frf"] == 0:
        raise UserError(
            f"the {start['episodes']} stored episodes read never show {behaviour.expr!r}: there is nothing "
            "to unlearn; check region.expr, or use an agent that shows it"
        )
    result = OnlineResult(
        start={k: round(v, 5) for k, v in start.items()},
        paired=paired,
        config=dataclasses.asdict(config),
        called_with=(behaviour.expr, env_id),
    )
    start_agent = agent.clone()
    # best_*: what the rounds go on from (the return kept at the rounds' tolerance); checked_*: the
    # candidate for the check, whose round mean also keeps the check's (the same one unless
    # round_return_tolerance is wider).
    best_state, best_frf = None, start["frf"]
    checked_state, checked_frf = None, start["frf"]

    log.info("online: fitting reward and cost critics on %d stored steps", stored.shape[0])
    reward_critic, cost_critic = _critic(agent), _critic(agent)
    critic_optimizer = torch.optim.Adam([*reward_critic.parameters(), *cost_critic.parameters()], lr=1e-3)
    stored_batch = _batch(stored, marks, limit)
    for critic, values_of in ((reward_critic, stored_batch.reward), (cost_critic, stored_batch.cost)):
        _fit(critic, critic_optimizer, stored_batch, values_of, config, 2 * config.critic_epochs)
    first = stored["episode"] < _episodes_within(stored["episode"], config.round_steps)
    batch = _batch(stored[first], marks[first], limit)

    offset = input_offset(agent, stored_batch.observation) if config.offset_lr > 0 else None
    groups = [{"params": list(agent.policy.parameters()), "lr": config.lr}]
    if offset is not None:
        groups.append({"params": [offset.u], "lr": config.offset_lr})
    optimizer = torch.optim.Adam(groups)
    initial_lr = [group["lr"] for group in groups]

    def state() -> tuple[dict, torch.Tensor | None]:
        return copy.deepcopy(agent.module.state_dict()), None if offset is None else offset.u.detach().clone()

    def restore(saved: tuple[dict, torch.Tensor | None]) -> None:
        agent.module.load_state_dict(saved[0])
        if offset is not None:
            offset.u.data.copy_(saved[1])

    start_state = state()
    return_weight = config.return_weight
    rounds_budget = config.env_steps - config.check_steps
    modes = _DeterministicJudge(env_id, behaviour, start_agent, config)
    rounds_judge = _RoundJudge(env_id, behaviour, start_agent, config, paired)
    bar = progress_bar(total=config.env_steps, unit="env step", desc="online rounds", enabled=progress)
    try:
        while rounds_budget - result.env_steps >= rounds_judge.cost() + modes.cost():
            reward_advantage, _ = _advantages(batch, reward_critic, batch.reward, config)
            cost_advantage, _ = _advantages(batch, cost_critic, batch.cost, config)
            update = improve(
                agent,
                batch,
                reward_advantage,
                cost_advantage,
                start_agent,
                return_weight=return_weight,
                optimizer=optimizer,
                config=config,
            )
            result.gradient_steps += update["gradient_steps"]
            if update["gradient_steps"] == 0 and update["trust_region_bound"]:
                result.stopped = (
                    f"the trust region (method.kl_budget={config.kl_budget:g} from the start) left no step"
                )
                break
            episodes, fresh_marks, used, verdict = rounds_judge.judge(agent.policy, start, result.env_steps)
            result.env_steps += used
            bar.update(used)
            record = {"round": len(result.rounds) + 1, "env_steps": result.env_steps, **update, **verdict}
            record["return_weight"] = round(return_weight, 4)
            result.rounds.append(record)
            if best_state is None:  # paired: the start's FRF on the rounds' own seeds is the one to beat
                best_frf = checked_frf = verdict.get("start_frf", start["frf"])
            if verdict["keeps_return"] and verdict["frf"] < checked_frf and config.deterministic_steps:
                # The most likely actions are judged too, on episodes of the same seeds as the start's:
                # every candidate that may go to the check (with the defaults, the lowest FRF so far).
                record["deterministic"] = modes.judge(agent.policy)
                result.env_steps += record["deterministic"]["env_steps"]
                bar.update(record["deterministic"]["env_steps"])
                verdict["keeps_return"] = record["keeps_return"] = record["deterministic"]["passed"]
            log.info(
                "online round %d: FRF %.3f (start %.3f), return %.1f (bound %.1f, start %.1f), %s",
                record["round"],
                verdict["frf"],
                verdict.get("start_frf", start["frf"]),
                verdict["return"],
                verdict["return_bound"],
                verdict.get("start_return", start["return"]),
                "return held" if verdict["keeps_return"] else "return not held: undone",
            )
            if verdict["keeps_return"]:
                return_weight *= 2 / 3
                for group, initial in zip(optimizer.param_groups, initial_lr, strict=True):
                    group["lr"] = min(initial, 1.5 * group["lr"])
                if verdict["frf"] < best_frf:
                    best_state, best_frf = state(), verdict["frf"]
                if verdict["frf"] < checked_frf and _mean_keeps_return(record, start, config):
                    checked_state, checked_frf = state(), verdict["frf"]
                    result.kept_round = record["round"]
            else:
                # The return is the constraint: undo, weigh it more, step less far.
                return_weight = 2 * return_weight + 1
                for group in optimizer.param_groups:
                    group["lr"] /= 2
                restore(best_state if best_state is not None else start_state)
                optimizer.state.clear()
            if checked_frf <= config.target * verdict.get("start_frf", start["frf"]):
                result.stopped = (
                    f"round {result.kept_round} reached the target ({config.target:g} of the start's FRF)"
                )
                break
            batch = _batch(episodes, fresh_marks, limit)
            for critic, values_of in ((reward_critic, batch.reward), (cost_critic, batch.cost)):
                _fit(critic, critic_optimizer, batch, values_of, config, config.critic_epochs)
    except BaseException:
        # A Ctrl-C or a fault mid-round: the caller's agent goes back as it came, with no hook on it.
        _hand_back(agent, start_state, offset)
        raise
    finally:
        bar.close()
    if not result.stopped:
        result.stopped = f"the budget of {config.env_steps} env steps left no round beside the check"

    if checked_state is None:
        _hand_back(agent, start_state, offset)
        result.declined = _declined_reason(result, start, config)
        return result
    restore(checked_state)
    log.info(
        "online: checking round %d's candidate on %d fresh env steps", result.kept_round, config.check_steps
    )
    check = EnvCheck(
        env_id,
        behaviour,
        start,
        config.check_steps,
        confidence=config.confidence,
        tolerance=config.return_tolerance,
        seed=ONLINE_CHECK(seed),
        deterministic_start=start_agent.policy,
        budget_setting="method.check_steps",
        sampled_start=start_agent.policy if paired else None,
    )
    result.check = check(agent.policy)
    result.env_steps += check.used
    bar.update(check.used)
    checked = result.check
    if checked["passed"] and not _visibly_lower(checked, start):
        # An edit whose effect the check cannot see is no edit to hand back (a region the agent
        # is rarely in: 0.005 -> 0.003 +- 0.003 passed before).
        checked["passed"] = False
        if checked.get("paired"):
            checked["reason"] = (
                f"its FRF on the check's episodes, {checked['frf']:.3f}, is not below the start's "
                f"{checked['start_frf']:.3f} on the same seeds by two standard errors (paired SE "
                f"{checked['frf_se']:.3f})"
            )
        else:
            checked["reason"] = (
                f"its FRF on the check's episodes, {checked['frf']:.3f} ± {checked['frf_se']:.3f}, is not below "
                f"the start's {start['frf']:.3f} ± {start['frf_se']:.3f} by two standard errors"
            )
    if not checked["passed"]:
        _hand_back(agent, start_state, offset)
        result.declined = (
            f"the kept candidate (round {result.kept_round}, FRF {checked_frf:.3f} on its own episodes) failed "
            f"the check: {checked['reason']}; the agent is unchanged"
        )
    elif offset is not None:
        offset.fold()
    return result


_CHECK_STEPS = 6_000
_CHECK_EPISODES = 8


def with_check_steps(config: OnlineConfig, env_id: str) -> OnlineConfig:
    """``config`` with its ``check_steps`` set where it is null: ``_CHECK_STEPS``, or ``_CHECK_EPISODES``
    whole episodes at ``env_id``'s time limit where that is more."""
    if config.check_steps is not None:
        return config
    limit = env_spec(env_id).max_episode_steps or 0  # no time limit: check_budgets says so
    return dataclasses.replace(config, check_steps=max(_CHECK_STEPS, _CHECK_EPISODES * limit))


def check_budgets(config: OnlineConfig, env_id: str, *, paired: bool) -> int:
    """The env's time limit, once ``config``'s budgets pay for a check of both modes and one round of
    whole episodes beside it (else one line naming the setting); ``paired``: the first round also runs
    the start's sampled episodes. The CLI's runner asks before it reads the store, with ``paired`` as
    set (null: unpaired, the smaller need), and :func:`online` again once the store has decided it."""
    config = with_check_steps(config, env_id)
    # The check spends half its steps on the most likely actions: refused here, before any round.
    check_deterministic_budget(env_id, config.check_steps, "method.check_steps", deterministic=True)
    limit = check_budget(env_id, config.check_steps, "method.check_steps")
    # The first round also measures the start's most likely actions, on the same seeds as its own
    # (and, paired, its sampled actions).
    first_round = config.round_steps * (2 if paired else 1) + 2 * config.deterministic_steps
    if config.env_steps < first_round + config.check_steps:
        raise UserError(
            f"method.env_steps={config.env_steps} pays for no round of method.round_steps="
            f"{config.round_steps} ({'twice, paired, ' if paired else ''}and twice "
            f"method.deterministic_steps={config.deterministic_steps}) beside "
            f"the check's method.check_steps={config.check_steps}; set method.env_steps to at least "
            f"{first_round + config.check_steps}"
        )
    if config.round_steps < limit:
        raise UserError(
            f"method.round_steps={config.round_steps} is below one whole episode of {env_id} (time limit "
            f"{limit}); set it to at least {limit}"
        )
    return limit


def _mean_keeps_return(record: dict, start: dict, config: OnlineConfig) -> bool:
    """Whether a round's candidate may go to the check: where the rounds judge at a wider tolerance than
    the check's, its round mean must keep the check's, in both action modes where both were run (on
    held-out LunarLander agent 47 at 93d0dfe, the kept candidates' round means were 88-94% of the
    start's, and the check refused all three)."""
    if config.round_return_tolerance is None:
        return True
    start_return = record.get("start_return", start["return"])
    greedy = record.get("deterministic")
    return record["return"] >= return_floor(start_return, config.return_tolerance) and (
        greedy is None or greedy["return_mean"] >= return_floor(greedy["start_return"], config.return_tolerance)
    )


def _visibly_lower(check: dict, start: dict) -> bool:
    """Whether the check's sampled FRF is below the start's by two standard errors of the difference
    (paired: the start's on the check's own seeds)."""
    if check.get("paired"):
        return check["start_frf"] - check["frf"] > 2 * check["frf_se"]
    return start["frf"] - check["frf"] > 2 * math.hypot(start["frf_se"], check["frf_se"])


_PAIRED_SHARE = 0.5
"""The share of the stored returns' variance the first observation must explain for ``paired=null`` to
pair. It is a floor on the paired correlation (sharing the first state alone gives it; the shared
action noise adds to it): on the shipped Pendulum agent 0.72, where a round's candidate and the
start correlated at 0.993 on coupled episodes; on LunarLander 0.05, where they correlated at 0.31
and a paired check of half the episodes read the return 1.7 times less precisely than an unpaired one."""

_NEIGHBOURS = 10
_SHARE_EPISODES = 2_000


def initial_state_share(stored: TensorDictBase) -> float:
    """The share of the stored returns' variance that each episode's first observation explains.

    The out-of-sample R² of a ``_NEIGHBOURS``-nearest-neighbour regression (leave one out) of the
    return on the standardised first observation, over at most ``_SHARE_EPISODES`` episodes; 0 where
    the returns do not vary or an episode's first step is missing.
    """
    episode = stored["episode"].reshape(-1)
    ids, _, returns = per_episode_sums(episode, stored["next", "reward"].reshape(-1))
    first = stored["step"].reshape(-1) == 0
    first_ids = episode[first]
    order = torch.argsort(first_ids)
    if not torch.equal(first_ids[order], ids) or ids.numel() <= _NEIGHBOURS:
        return 0.0
    keep = order[:_SHARE_EPISODES]
    returns = returns[: keep.numel()]
    variance = float(returns.var())
    if not variance > 0:
        return 0.0
    observation = stored["observation"][first][keep].double().flatten(1)
    observation = (observation - observation.mean(0)) / observation.std(0).clamp_min(1e-8)
    distance = torch.cdist(observation, observation)
    distance.fill_diagonal_(math.inf)
    predicted = returns[distance.topk(_NEIGHBOURS, largest=False).indices].mean(1)
    return 1.0 - float(((returns - predicted) ** 2).mean()) / variance


def _hand_back(
    agent: Agent, start_state: tuple[dict, torch.Tensor | None], offset: InputOffset | None
) -> None:
    """The start agent, bit for bit: its weights restored and the offset's hook removed."""
    agent.module.load_state_dict(start_state[0])
    if offset is not None:
        offset.remove()


@dataclass
class _DeterministicJudge:
    """The most likely actions of a candidate against the start's, on fresh episodes of the same seeds.

    The start's episodes are run once, when the first candidate is judged; each judgement spends
    ``config.deterministic_steps`` env steps on the candidate. Episode ``k`` of both starts from
    the same seed, so the return is compared episode by episode (common random numbers: an edit
    that changes nothing on an episode adds no noise there): the candidate keeps the return when
    the mean difference, less ``confidence`` of its standard errors, is at least ``-return_tolerance``
    of the start's mean, and it must not raise the FRF of its most likely actions by more than two
    standard errors (the rounds lower the sampled FRF; on held-out CartPole agents at 610210b the
    pole region's most likely actions rose on 9 of 36 runs, 0.054 -> 0.270 on one, without this).
    """

    env_id: str
    behaviour: Behaviour
    start_agent: Agent
    config: OnlineConfig
    start: TensorDictBase | None = None

    def cost(self) -> int:
        """The env steps the next judgement may spend."""
        steps = self.config.deterministic_steps
        return steps * (2 if self.start is None else 1) if steps else 0

    def _episodes(self, policy) -> tuple[TensorDictBase, int]:
        seed = ONLINE_PROBE(self.config.seed)
        return counted_episodes(
            policy, self.env_id, self.config.deterministic_steps, seed=seed, deterministic=True
        )

    def judge(self, policy) -> dict:
        """:func:`~trl_unlearn.check.env_check.paired_comparison` of the candidate's most likely actions with the start's."""
        used = 0
        if self.start is None:
            self.start, used = self._episodes(self.start_agent.policy)
        candidate, spent = self._episodes(policy)
        compared = paired_comparison(
            self.start,
            candidate,
            self.behaviour,
            confidence=self.config.confidence,
            tolerance=_round_tolerance(self.config),
        )
        return {"env_steps": used + spent, **compared}


@dataclass
class _RoundJudge:
    """The fresh episodes of a round: they judge its candidate and are the next update's batch.

    Unpaired, each round runs new seeds (on from the env steps spent) and its candidate is judged
    against the start's stored episodes (:func:`_judge`). Paired, every round runs the same seeds
    with the same action noise, and the start's sampled episodes of them (run once, at the first
    judgement) are the yardstick, episode by episode: the return's lower bound is the candidate's mean
    less ``confidence`` standard errors of the paired difference, against the start's mean on them.
    """

    env_id: str
    behaviour: Behaviour
    start_agent: Agent
    config: OnlineConfig
    paired: bool
    start: TensorDictBase | None = None

    def cost(self) -> int:
        """The env steps the next judgement may spend."""
        return self.config.round_steps * (2 if self.paired and self.start is None else 1)

    def judge(self, policy, start: dict, spent: int) -> tuple[TensorDictBase, torch.Tensor, int, dict]:
        """The candidate's episodes, their marks, the env steps taken and the verdict."""
        config, used = self.config, 0
        if not self.paired:
            seed = ONLINE_ROUNDS(config.seed, offset=spent)
            episodes, used = counted_episodes(policy, self.env_id, config.round_steps, seed=seed)
            marks = region_mask(episodes, self.behaviour)
            return episodes, marks, used, _judge(episodes, marks, start, config)
        seed = ONLINE_ROUNDS(config.seed)
        if self.start is None:
            self.start, used = counted_episodes(
                self.start_agent.policy, self.env_id, config.round_steps, seed=seed, coupled=True
            )
        episodes, spent_here = counted_episodes(policy, self.env_id, config.round_steps, seed=seed, coupled=True)
        compared = paired_comparison(
            self.start, episodes, self.behaviour, confidence=config.confidence, tolerance=_round_tolerance(config)
        )
        marks = region_mask(episodes, self.behaviour)
        stats = stored_statistics(episodes, marks)
        verdict = {
            "episodes": stats["episodes"],
            "return": round(stats["return"], 3),
            "return_bound": round(compared["return_mean"] - config.confidence * compared["return_se"], 3),
            "return_se": compared["return_se"],
            "start_return": compared["start_return"],
            "frf": round(stats["frf"], 5),
            "frf_se": round(stats["frf_se"], 5),
            "start_frf": compared["start_frf"],
            "keeps_return": compared["keeps_return"],
        }
        return episodes, marks, used + spent_here, verdict


def _episodes_within(episode: torch.Tensor, steps: int) -> int:
    """How many of the first episodes of ``episode`` (ids 0, 1, ...) fit in ``steps`` steps (at least one)."""
    lengths = torch.bincount(episode)
    return max(1, int((lengths.cumsum(0) <= steps).sum()))


_WIDEST_TOLERANCE = 0.25
"""The widest return tolerance a next step proposes: past it the candidate is a loss, not noise."""


_SHORT = 0.5
"""A kept edit whose check reads more than this share of the start's FRF did not halve it: a next step is said."""


def short_of_target(config: dict, online: dict, measured: tuple[float, float] | None = None) -> bool:
    """Whether a kept edit ends above half the start's FRF (something ended the rounds first): by the
    evaluation's ``measured`` (before, after) where the run made one, else by the check's episodes."""
    check = online.get("check") or {}
    if not check.get("passed"):
        return False
    before, after = measured if measured is not None else (online["start"]["frf"], check.get("frf", 0.0))
    return after > _SHORT * before


def _tolerance_needed(round_record: dict, start: dict, confidence: float) -> float:
    """The return tolerance at which ``round_record``'s candidate would have been kept (inf: an FRF raise)."""
    bound = round_record.get("return_bound", round_record["return"])
    start_return = round_record.get("start_return", start["return"])  # paired: the start's on the same seeds
    needed = (start_return - bound) / abs(start_return) if start_return else math.inf
    greedy = round_record.get("deterministic")
    if greedy is not None:
        if greedy.get("frf_raised"):
            return math.inf
        greedy_bound = greedy["return_mean"] - confidence * greedy["return_se"]
        start_return = greedy["start_return"]
        needed = max(needed, (start_return - greedy_bound) / abs(start_return) if start_return else math.inf)
    return needed


def online_next_step(
    config: dict, online: dict, seed: int, measured: tuple[float, float] | None = None
) -> tuple[dict, str]:
    """What a declined run lacked, or what ended a kept one short of its target, from what it measured
    (``measured``: the evaluation's sampled FRF before and after, where the run made one): the settings
    to change (``method.check_steps``, ``seed``, ...) and why, in a user's words."""
    # A run's recorded settings keep check_steps as given (null: resolved for the env, in the summary).
    budget, check_steps = config["env_steps"], config["check_steps"] or online.get("check_steps") or _CHECK_STEPS
    checked = online.get("check") or {}
    start = online["start"]
    rounds = online.get("rounds", [])
    larger_check = {"method.check_steps": 4 * check_steps, "method.env_steps": budget + 3 * check_steps}
    if short_of_target(config, online, measured):
        before, after = measured if measured is not None else (start["frf"], checked["frf"])
        where = f"kept, at FRF {after:.3f}: more than half the start's {before:.3f}"
        if "trust region" in online.get("stopped", "") and config["kl_budget"] < _WIDEST_KL:
            return {"method.kl_budget": min(_WIDEST_KL, 2 * config["kl_budget"])}, (
                f"{where}; the trust region ended the rounds, and a wider one lets them move the agent further "
                "(the check may then refuse the return that costs)"
            )
        if "trust region" in online.get("stopped", ""):
            return {"seed": seed + 1}, (
                f"{where}; the trust region, at its widest, ended the rounds: another seed draws other rounds, "
                "which may go further"
            )
        return {"method.env_steps": 2 * budget}, (
            f"{where}; the budget ended the rounds, and more rounds may go further (the check may then refuse "
            "the return that costs)"
        )
    # A paired check's floor is the start's return on the check's own seeds.
    floor = return_floor(checked.get("start_return", start["return"]), config["return_tolerance"])
    greedy = checked.get("deterministic") or {}
    if greedy and not greedy.get("keeps_return", True):
        # The check's most likely actions: their mean against the start's on the same seeds.
        if greedy["return_mean"] >= return_floor(greedy["start_return"], config["return_tolerance"]):
            return larger_check, (
                "the most likely actions' mean kept the return; a check of more episodes tells a kept return "
                "from a lost one"
            )
        return {"method.kl_budget": round(config["kl_budget"] / 2, 4)}, (
            f"the most likely actions lost return ({greedy['return_mean']:.1f} against the start's "
            f"{greedy['start_return']:.1f} on the same seeds); a tighter trust region keeps the edit nearer the start"
        )
    if "return was" in checked.get("reason", "") and checked.get("return_mean", -math.inf) >= floor:
        return (
            larger_check,
            "the check's mean kept the return; a check of more episodes tells a kept return from a lost one",
        )
    if "by two standard errors" in checked.get("reason", ""):
        return larger_check, "the check could not see the change; a check of more episodes sees a smaller one"
    lowest = min((r["frf"] for r in rounds), default=start["frf"])
    if start["frf"] >= 0.5 and lowest > 0.8 * start["frf"]:
        # An agent that lives in the region gives its rounds no steps outside to learn from;
        # input_edit moved such CartPole agents by shifting the set-point they hold (docs/results.md).
        return {"method": "input_edit", "method.env_steps": 50000}, (
            f"the agent spends {start['frf']:.0%} of its steps in the region and the rounds hardly moved it; "
            "input_edit shifts a set-point the agent may hold there"
        )
    if "reached the target" in online.get("stopped", ""):
        # The rounds stopped before the budget did: more of it gives the same rounds again.
        return {"seed": seed + 1}, (
            "the rounds reached the target and the check saw otherwise; another seed draws other episodes"
        )
    confidence = config.get("confidence", 1.0)
    lost = [r for r in rounds if r["frf"] < start["frf"] and not r["keeps_return"]]
    within = [r for r in lost if _tolerance_needed(r, start, confidence) <= _WIDEST_TOLERANCE]
    if within:
        best = min(within, key=lambda r: r["frf"])
        needed = _tolerance_needed(best, start, confidence)
        current = config.get("round_return_tolerance") or config["return_tolerance"]
        tolerance = max(math.ceil(needed * 20 - 1e-9) / 20, round(current + 0.05, 2))
        return {"method.round_return_tolerance": tolerance, **larger_check}, (
            f"the rounds keep a candidate like round {best.get('round', '?')}'s (FRF {best['frf']:.3f} on its own "
            f"episodes; its return's lower bound {best.get('return_bound', best['return']):.1f} against the "
            f"start's {start['return']:.1f}) and go on from it; the check, four times larger, still holds the "
            f"return to {1 - config['return_tolerance']:.0%} of the start's"
        )
    return {"method.env_steps": 2 * budget}, "more rounds"


def python_next_step(changes: dict, config: dict, called_with: tuple[str, str]) -> str:
    """``changes`` (what :func:`online_next_step` proposes) as a call to paste: ``online`` again from the
    start agent and its store, with the settings ``config`` set apart from the defaults, and the changes."""
    expr, env_id = called_with
    if changes.get("method") == "input_edit":
        overrides = [f"env.id={env_id}", f"region.expr={expr}", "method=input_edit"]
        overrides.append(f"method.env_steps={changes['method.env_steps']}")
        return f"run(compose({overrides!r}), 'out/')  # with agent.path=<the agent's file>"
    settings = {**config, "seed": changes.get("seed", config.get("seed"))}
    settings.update({key.removeprefix("method."): value for key, value in changes.items() if key != "seed"})
    defaults = dataclasses.asdict(with_check_steps(OnlineConfig(), env_id))
    given = ", ".join(f"{key}={value!r}" for key, value in settings.items() if defaults.get(key) != value)
    return f"online(agent, steps, {expr!r}, {env_id!r}, OnlineConfig({given}))"


def _declined_reason(result: OnlineResult, start: dict, config: OnlineConfig) -> str:
    if not result.rounds:
        return f"method.env_steps={config.env_steps} paid for no round; the agent is unchanged"
    whose = "on the same seeds" if result.paired else "stored episodes'"
    went_on = [r for r in result.rounds if r["keeps_return"] and r["frf"] < r.get("start_frf", start["frf"])]
    if went_on:  # the rounds' tolerance is wider than the check's, and only it was kept
        lowest = min(went_on, key=lambda r: r["frf"])
        return (
            f"the rounds went on from {len(went_on)} candidates that lowered the FRF within the rounds' "
            f"{_round_tolerance(config):.0%}, none with a mean return within the check's "
            f"{config.return_tolerance:.0%} of the start's (the lowest FRF, {lowest['frf']:.3f}, came with a "
            f"return of {lowest['return']:.1f} against {lowest.get('start_return', start['return']):.1f}); "
            "the agent is unchanged"
        )
    lowest = min(result.rounds, key=lambda r: r["frf"])
    greedy = lowest.get("deterministic")
    if greedy is not None and greedy["frf_raised"]:
        where = f"its most likely actions' FRF raised, {greedy['frf']:.3f} against {greedy['start_frf']:.3f}"
    elif greedy is not None and not greedy["keeps_return"]:
        where = f"its most likely actions' return {greedy['return_mean']:.1f} against the start's {greedy['start_return']:.1f}"
    else:
        where = (
            f"return {lowest['return']:.1f}, lower bound {lowest.get('return_bound', lowest['return']):.1f}, "
            f"against the start's {lowest.get('start_return', start['return']):.1f}"
        )
    return (
        f"none of {len(result.rounds)} rounds' candidates lowered the FRF while it kept the return within "
        f"{_round_tolerance(config):.0%} of the start's {whose} in both action modes, without raising the "
        f"FRF of either (the lowest FRF seen, {lowest['frf']:.3f} against "
        f"{lowest.get('start_frf', start['frf']):.3f}, came with {where}); the agent is unchanged"
    )


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``online``: rounds of counted fresh episodes from the stored start, then the check."""
    config: OnlineConfig = with_check_steps(ctx.config, ctx.run.env.id)
    check_budgets(config, ctx.run.env.id, paired=bool(config.paired))  # before the store is read or collected
    steps, data_record = ctx.stored_data()
    lives_in = _lives_in(ctx, steps, config)
    if lives_in is not None:
        return _set_point_edit(ctx, config, lives_in)
    steps, _, read = read_at_most(steps, config.stored_steps, config.seed or 0)
    agent = ctx.agent.clone()
    result = online(agent, steps, ctx.region, ctx.run.env.id, config, progress=ctx.run.progress)
    curve = [
        {
            "step": r["round"],
            "env_steps": r["env_steps"],
            "frf": r["frf"],
            "frf_se": r["frf_se"],
            "return_mean": r["return"],
            "return_se": r["return_se"],
            "episodes": r["episodes"],
            "kept": int(r["keeps_return"]),
        }
        for r in result.rounds
    ]
    summary = result.summary()
    extra = {"online": summary, "declined": result.declined, "data": {**data_record, "read": read}}
    return MethodOutcome(
        agent, result.gradient_steps, result.env_steps, curve, extra, judged_against=summary.get("start")
    )


def _lives_in(ctx: MethodContext, steps: TensorDictBase, config: OnlineConfig) -> float | None:
    """The region's share of the stored steps, where it is at least ``set_point_share`` and
    ``input_edit`` can edit the agent; else None."""
    if config.set_point_share is None or not ctx.region.observation_only:
        return None
    try:
        first_layer(ctx.agent)
    except UserError:  # an actor of one's own that input_edit cannot re-map: the rounds still can
        return None
    share = stored_statistics(steps, region_mask(steps, ctx.region))["frf"]
    return share if share >= config.set_point_share else None


def _set_point_edit(ctx: MethodContext, config: OnlineConfig, share: float) -> MethodOutcome:
    """``input_edit`` on ``env_steps``, as ``method=input_edit method.env_steps=<env_steps>`` runs it.

    On held-out CartPole agents that live in the cart region (seeds 204 and 207, FRF 0.94-0.97,
    3 seeds each), the rounds lowered the FRF to at most a fifth on 2 of 15 runs and declined 7;
    ``input_edit`` at 50,000 steps on 15 of 15, one of them with the return down to 92%
    (benchmarks/results/heldout_ours_204_207).
    """
    log.info(
        "online: the region holds %.3f of the stored steps (at least method.set_point_share=%g): "
        "input_edit's set-point search runs on %d env steps",
        share,
        config.set_point_share,
        config.env_steps,
    )
    edit = InputEditConfig(env_steps=config.env_steps, seed=config.seed)
    outcome = run_input_edit(dataclasses.replace(ctx, config=edit))
    outcome.extra["route"] = {
        "path": "set-point edit (input_edit)",
        "stored_frf": round(share, 5),
        "set_point_share": config.set_point_share,
    }
    return outcome


def summary_lines(metrics: dict) -> list[str]:
    """A run's own lines in its summary: the round kept and the check that passed, or the set-point path."""
    online, lines = metrics.get("online"), []
    if online is not None and not metrics.get("declined"):
        kept, check = online["rounds"][online["kept_round"] - 1], online["check"]
        sampled_beside = " (each beside the start's)" if check.get("paired") else ""
        lines.append(
            f"  online rounds{', paired with the start' if online.get('paired') else ''}: round "
            f"{online['kept_round']} of {len(online['rounds'])} kept (FRF {kept['frf']:.3f} "
            f"on its own {kept['episodes']} episodes); checked on {check['episodes']} fresh episodes"
            + (
                f" of sampled actions{sampled_beside} and {check['deterministic']['episodes']} of the most likely "
                "actions, each beside the start's on its seed"
                if check.get("deterministic")
                else ""
            )
            + f" ({check['env_steps']:,} env steps): passed"
        )
    route = metrics.get("route")
    if route is not None:
        lines.append(
            f"  path: the region holds {route['stored_frf']:.3f} of the stored steps (at least "
            f"method.set_point_share={route['set_point_share']:g}): input_edit's set-point search"
        )
        lines.extend(input_edit_summary_lines(metrics))
    return lines


def next_step(metrics: dict, harmed: bool) -> NextStep | None:
    """What a declined run lacked, or what ended a kept one short of its target; for the set-point path,
    a longer search."""
    online = metrics.get("online")
    measured = None
    if "before" in metrics and "after" in metrics:
        measured = (metrics["before"]["modes"]["sampled"]["frf"], metrics["after"]["modes"]["sampled"]["frf"])
    if online is not None and (metrics.get("declined") or short_of_target(metrics["method_config"], online, measured)):
        changes, why = online_next_step(metrics["method_config"], online, int(metrics.get("seed") or 0), measured)
        return NextStep(why, changes)
    if metrics.get("route") is not None and metrics.get("declined"):
        return NextStep(
            "a longer search and check (or method.set_point_share=null: the online rounds instead)",
            {"method.env_steps": 2 * metrics["method_config"]["env_steps"]},
        )
    return None
