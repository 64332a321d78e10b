"""``method=input_edit``: move the agent out of the region by re-mapping what it sees of the region's features, searched on a small counted budget of fresh episodes.

An agent that lives in the region has no stored example of doing its task elsewhere,
and no one action at one state takes it out: a CartPole agent that balances at
``x ≈ 0.5`` must be moved along the whole track. What moves it is a change of the
whole policy in one direction, and a policy that reads its position can be moved
that way: feed it ``x + δ`` instead of ``x`` and it balances ``δ``-ish further left.
This method searches that family of edits with the environment, counted:

1. Directions: for each observation dimension the behaviour reads (all of them for a
   behaviour that reads none), an *offset* (the policy sees ``x_i + t·sd_i``) and a
   *gain* about the stored mean (it sees ``m_i + g·(x_i - m_i)``), ``sd_i`` and
   ``m_i`` from the stored observations as the policy's first layer reads them (scaled,
   for a Box agent). Each edit is exact on that layer: the agent keeps its
   architecture and saves, loads and evaluates as before (a shared trunk's critic sees
   the edit too).
2. Search, with at most half the budget: along each direction, magnitudes double from
   ``first_step`` (:func:`line_search`); each candidate is scored on fresh whole
   episodes (sampled actions, ``candidate_steps`` env steps, again for one that seems to
   reach the target). A sign stops when a candidate's return falls below the floor (the
   start's less ``return_tolerance``) or its FRF falls below ``target_share`` of the
   start's, one doubling past the latter; it is then bisected back towards the last
   magnitude short of both, so that the edit is no larger than it needs to be. A sign
   that halved the FRF is the way out, and the other is not tried; the search ends at
   the first direction that reached the target.
3. Refinement: what the search left of its half goes to the few smallest edits that
   kept the return and halved the FRF, a slice each in turn (:func:`refine`).
4. Choice: the smallest edit whose pooled episodes kept the return and reached the
   target; failing that, the smallest within twice the lowest FRF found (:func:`choose`).
5. Check: the chosen edit on fresh episodes (:class:`~trl_unlearn.check.env_check.EnvCheck`,
   at least half the budget, and every step the search left) must show the return kept
   and the FRF lowered, or the agent is handed back unchanged, declined with one line.

Every env step, search and check, is counted in ``env_steps`` and never exceeds it.
The measured record on the agents that live in the region (and where it does not
help: LunarLander's tilt): ``docs/env_budget.md``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torch import nn

from trl_unlearn.agents.agent import Agent
from trl_unlearn.agents.evaluation import episode_statistics
from trl_unlearn.behaviours.language import Behaviour
from trl_unlearn.check.env_check import EnvCheck, counted_episodes, return_floor, stored_statistics
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.validation import (
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    SEED,
    SHARE,
    setting,
)
from trl_unlearn.envs.vector import env_spec
from trl_unlearn.methods.base import MethodContext, MethodOutcome, NextStep
from trl_unlearn.methods.common import INPUT_EDIT_CHECK, INPUT_EDIT_SEARCH
from trl_unlearn.store.trajectories import region_mask

__all__ = [
    "InputEdit",
    "InputEditConfig",
    "apply_edit",
    "check_episodes",
    "choose",
    "line_search",
    "refine",
    "run",
    "search",
]

log = logging.getLogger("trl_unlearn")

_MAX_CHECK_EPISODES = 1_000


@dataclass
class InputEditConfig:
    """Settings of ``method=input_edit`` (``conf/method/input_edit.yaml``)."""

    name: str = "input_edit"
    """the registry entry that runs it"""
    env_steps: int = setting(5_000, POSITIVE_INT)
    """env steps in all, search and check, counted and never exceeded"""
    check_steps: int | None = setting(None, POSITIVE_INT)
    """of env_steps, at least those the search leaves for the check of the chosen edit, which also gets what
    the search did not use; never fewer than half of env_steps (a check of two or three episodes passed edits
    that lost the return on half of the episodes after), nor than the whole episodes at the env's time limit
    that the stored returns' spread needs for the check to be able to pass (:func:`check_episodes`)"""
    candidate_steps: int | None = setting(None, POSITIVE_INT)
    """env steps of whole episodes that score one candidate edit (null: one episode at the env's time limit)"""
    first_step: float = setting(2.0, POSITIVE)
    """the first magnitude tried along each direction: offset in stored standard deviations, gain 1 + t/8"""
    max_step: float = setting(64.0, POSITIVE)
    """the largest magnitude tried"""
    bisections: int = setting(1, NONNEGATIVE_INT)
    """geometric halvings back from where a sign stopped (the return lost, or the target reached) towards
    its last magnitude short of both"""
    target_share: float = setting(0.03, SHARE)
    """a sign stops once a candidate's FRF is below this share of the start's"""
    return_tolerance: float = setting(0.05, NONNEGATIVE)
    """a candidate, and the check, must keep the return within this share of the start's"""
    confidence: float = setting(1.0, NONNEGATIVE)
    """standard errors the check's return and FRF must clear"""
    seed: int | None = setting(None, SEED)
    """the search's and the check's episode seeds (null: the run's seed)"""


@dataclass(frozen=True)
class InputEdit:
    """One edit of what the policy sees at observation dimension ``dim``: ``mean + gain·(x - mean) + offset``."""

    dim: int
    offset: float = 0.0
    gain: float = 1.0
    mean: float = 0.0

    def describe(self) -> str:
        if self.gain != 1.0:
            return f"x[{self.dim}] seen with gain {self.gain:.3g} about {self.mean:.3g}"
        return f"x[{self.dim}] seen offset by {self.offset:+.3g}"


def first_layer(agent: Agent) -> nn.Linear:
    """The linear layer through which the policy reads the observation (the scaled one, for a Box agent)."""
    obs_dim = agent.obs_dim
    if agent.metadata.get("policy_inputs") is not None:
        raise UserError(
            "input_edit shifts the observation entries a behaviour reads, and this agent does not read "
            "them (a gridworld's features: its cell, what it carries); use method=ours, method=finetune or "
            "method=ppo_lagrangian"
        )
    first = next((m for m in agent.policy.modules() if isinstance(m, nn.Linear)), None)
    if first is None or first.in_features != obs_dim:
        raise UserError(
            "input_edit edits the policy's first linear layer, which must read the observation "
            f"({obs_dim} inputs); this actor's does not: use method=finetune or method=ppo_lagrangian"
        )
    return first


def _layer_input(agent: Agent, observation: torch.Tensor) -> torch.Tensor:
    """The observation as the policy's first layer reads it."""
    scaler = agent.observation_scaler
    return scaler(observation) if scaler is not None else observation.float()


@torch.no_grad()
def apply_edit(agent: Agent, edit: InputEdit) -> Agent:
    """``agent`` (in place) seeing ``edit``'s re-mapped dimension: an exact change of its first layer."""
    layer = first_layer(agent)
    column = layer.weight[:, edit.dim].clone()
    layer.weight[:, edit.dim] = column * edit.gain
    layer.bias += column * ((1.0 - edit.gain) * edit.mean + edit.offset)
    return agent


@dataclass
class _Scored:
    """One candidate edit and what its fresh episodes showed, pooled over every slice it was given."""

    edit: InputEdit
    magnitude: float
    frf: float = math.nan
    return_mean: float = math.nan
    episodes: int = 0
    env_steps: int = 0
    keeps_return: bool = False
    parts: list[TensorDictBase] = field(default_factory=list, repr=False)

    def add(self, episodes: TensorDictBase, spent: int, behaviour: Behaviour, floor: float) -> None:
        episodes = episodes.clone()
        episodes["episode"] += self.episodes
        self.parts.append(episodes)
        stats = episode_statistics(torch.cat(self.parts), behaviour, "sampled")
        self.frf, self.return_mean, self.episodes = stats.frf, stats.return_mean, stats.episodes
        self.env_steps += spent
        self.keeps_return = bool(stats.return_mean >= floor)

    def record(self) -> dict:
        return {
            "edit": self.edit.describe(),
            "magnitude": self.magnitude,
            "frf": self.frf,
            "return": self.return_mean,
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "keeps_return": self.keeps_return,
        }


@dataclass
class _Scorer:
    """Fresh whole episodes of candidate edits, one slice of ``per_candidate`` env steps at a time, within ``budget``."""

    agent: Agent
    env_id: str
    behaviour: Behaviour
    floor: float
    per_candidate: int
    limit: int
    budget: int
    seed: int
    used: int = 0

    def give(self, candidate: _Scored) -> bool:
        """One more slice of episodes for ``candidate``; False, and nothing run, once the budget cannot pay for it."""
        steps = min(self.per_candidate, self.budget - self.used)
        if steps < self.limit:
            return False
        edited = apply_edit(self.agent.clone(), candidate.edit)
        episodes, spent = counted_episodes(edited.policy, self.env_id, steps, seed=self.seed + self.used)
        self.used += spent
        candidate.add(episodes, spent, self.behaviour, self.floor)
        return True


def line_search(
    score: Callable[[float], tuple[float, bool] | None],
    *,
    first: float,
    largest: float,
    target: float,
    bisections: int,
) -> list[tuple[float, float, bool]]:
    """Magnitudes ``t`` along one signed direction, each scored by ``score(t)``: (FRF, keeps the return), or None
    once the budget cannot pay for another candidate.

    Doubling from ``first`` while the return is kept and the FRF is above ``target``; where it
    reached the target, one doubling more; then, if doubling stopped at a magnitude that reached the
    target or lost the return, ``bisections`` geometric halvings between the largest magnitude that
    kept the return above the target and that one, so that the edit is no larger than it needs to
    be. Returns every (t, FRF, kept) scored, in order.
    """
    tried: list[tuple[float, float, bool]] = []
    below, above = 0.0, None
    t = first
    while t <= largest:
        scored = score(t)
        if scored is None:
            return tried
        frf, keeps = scored
        tried.append((t, frf, keeps))
        if not keeps or frf <= target:
            above = t
            break
        below = t
        t *= 2.0
    if above is not None and tried[-1][2] and above * 2.0 <= largest:
        # One magnitude past the first that reached the target, so that a refinement has a larger edit to turn to.
        scored = score(above * 2.0)
        if scored is None:
            return tried
        tried.append((above * 2.0, *scored))
    for _ in range(bisections if above is not None and below > 0 else 0):
        middle = math.sqrt(below * above)
        scored = score(middle)
        if scored is None:
            break
        frf, keeps = scored
        tried.append((middle, frf, keeps))
        if keeps and frf > target:
            below = middle
        else:
            above = middle
    return tried


def _directions(behaviour: Behaviour, obs_dim: int) -> list[int]:
    dims = [d for d in behaviour.dims_used if d < obs_dim]
    return dims or list(range(obs_dim))


def search(
    scorer: _Scorer, start: dict, stored_inputs: torch.Tensor, config: InputEditConfig
) -> list[_Scored]:
    """Every candidate tried along the directions, each scored on fresh episodes by ``scorer`` within its budget."""
    target = config.target_share * start["frf"]
    means, sds = stored_inputs.mean(0), stored_inputs.std(0).clamp_min(1e-6)
    scored: list[_Scored] = []

    def score_edit(edit: InputEdit, magnitude: float) -> tuple[float, bool] | None:
        candidate = _Scored(edit, magnitude)
        if not scorer.give(candidate):
            return None
        # One episode that happens not to cross into the region is weak evidence: a candidate
        # that seems to reach the target is scored again before it counts.
        if candidate.keeps_return and candidate.frf <= target:
            scorer.give(candidate)
        scored.append(candidate)
        return candidate.frf, candidate.keeps_return

    for dim in _directions(scorer.behaviour, scorer.agent.obs_dim):
        mean, sd = float(means[dim]), float(sds[dim])
        families: list[Callable[[float, int], InputEdit]] = [
            lambda t, sign, d=dim, s=sd: InputEdit(d, offset=sign * t * s),
            lambda t, sign, d=dim, m=mean: InputEdit(d, gain=(1.0 + t / 8.0) ** sign, mean=m),
        ]
        for family in families:
            for sign in (1, -1):
                tried = line_search(
                    lambda t, f=family, s=sign: score_edit(f(t, s), t),
                    first=config.first_step,
                    largest=config.max_step,
                    target=target,
                    bisections=config.bisections,
                )
                if any(c.keeps_return and c.frf <= target for c in scored):
                    return scored
                if any(keeps and frf < start["frf"] / 2 for _, frf, keeps in tried):
                    # This sign is the way out of the region; the other can only lead further in.
                    break
    return scored


def refine(scorer: _Scorer, scored: list[_Scored], start_frf: float, most: int = 4) -> None:
    """Spend what is left of ``scorer``'s budget on the ``most`` smallest edits that kept the return and halved the
    FRF, one slice each in turn, so that a larger budget buys a better-founded choice rather than a longer check."""
    promising = sorted(
        (c for c in scored if c.keeps_return and c.frf < start_frf / 2), key=lambda c: c.magnitude
    )[:most]
    while promising and all(scorer.give(candidate) for candidate in promising):
        pass


def choose(scored: list[_Scored], start_frf: float, target: float) -> _Scored | None:
    """The edit to check: the smallest that kept the return and reached ``target``; failing that, the smallest
    that kept the return with an FRF within twice the lowest such (an edit beyond it buys little and nears the
    magnitudes that lose the return); None if no candidate kept the return and lowered the FRF."""
    reached = [c for c in scored if c.keeps_return and c.frf <= target]
    if reached:
        return min(reached, key=lambda c: (c.magnitude, c.frf))
    kept = [c for c in scored if c.keeps_return and c.frf < start_frf]
    if not kept:
        return None
    best = min(c.frf for c in kept)
    return min((c for c in kept if c.frf <= 2.0 * best), key=lambda c: (c.magnitude, c.frf))


def check_episodes(start: dict, best_return: float, config: InputEditConfig) -> int:
    """Whole episodes the check needs to be able to pass an edit that returns ``best_return`` every time.

    The check takes the return's spread as at least the start's (``start["return_sd"]``), so an
    agent whose stored returns vary widely needs more fresh episodes to show that an edit kept it.
    """
    margin = best_return - return_floor(start["return"], config.return_tolerance)
    if margin <= 0:
        return _MAX_CHECK_EPISODES
    spread = config.confidence * start.get("return_sd", 0.0)
    return min(_MAX_CHECK_EPISODES, max(2, math.ceil((spread / margin) ** 2)))


def _best_return(steps: TensorDictBase) -> float:
    _, episode = torch.unique(steps["episode"], return_inverse=True)
    returns = torch.bincount(episode, weights=steps["next", "reward"].reshape(-1).double())
    return float(returns.max())


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``input_edit``: search the re-mapped inputs with counted episodes, check the best, or decline."""
    config: InputEditConfig = ctx.config
    env_id = ctx.run.env.id
    spec = env_spec(env_id)
    limit = spec.max_episode_steps
    if limit is None:
        raise UserError(
            f"{env_id} has no time limit, so input_edit cannot keep its budget to whole episodes; wrap it in a TimeLimit"
        )
    first_layer(ctx.agent)  # refuses an actor it cannot edit before any data is read
    steps, data_record = ctx.stored_data()
    marks = region_mask(steps, ctx.region)
    if not bool(marks.any()):
        raise UserError(
            "the stored trajectories never show the behaviour: there is nothing to unlearn; check region.expr"
        )
    if config.candidate_steps is not None and config.candidate_steps < limit:
        raise UserError(
            f"method.candidate_steps={config.candidate_steps} is below one whole episode of {env_id} (time limit "
            f"{limit}), so no candidate could be scored; set it to at least {limit}, or null"
        )
    if config.first_step > config.max_step:
        raise UserError(
            f"method.first_step={config.first_step} is above method.max_step={config.max_step}, so no magnitude "
            "would be tried; lower first_step or raise max_step"
        )
    agent = ctx.agent.clone()
    first_layer(agent)
    start = stored_statistics(steps, marks)
    if not math.isfinite(start["return_sd"]):
        raise UserError(
            f"input_edit's check needs the spread of the start's stored returns, and {start['episodes']} stored "
            "episode has none; set data.episodes to at least 2"
        )
    seed = config.seed if config.seed is not None else ctx.run.seed
    needed = check_episodes(start, _best_return(steps), config)
    check_steps = max(config.check_steps or 0, needed * limit, config.env_steps // 2)
    extra: dict = {
        "input_edit": {"candidates": [], "search_env_steps": 0, "check": None, "check_steps": check_steps},
        "data": data_record,
        "declined": None,
    }
    if config.env_steps < check_steps + limit:
        extra["declined"] = (
            f"method.env_steps={config.env_steps} cannot pay for one candidate ({limit} steps) and a check that "
            f"can pass ({needed} whole episodes of {env_id}, {check_steps} steps, for stored returns of spread "
            f"{start['return_sd']:.1f}); set it to at least {check_steps + limit}; the agent is unchanged"
        )
        return MethodOutcome(agent, 0, 0, [{"frames": 0, **ctx.curve_point(agent)}], extra)
    curve = [{"frames": 0, **ctx.curve_point(agent)}]
    scorer = _Scorer(
        agent,
        env_id,
        ctx.region,
        return_floor(start["return"], config.return_tolerance),
        config.candidate_steps or limit,
        limit,
        config.env_steps - check_steps,
        INPUT_EDIT_SEARCH(seed),
    )
    log.info("input_edit: searching re-mapped inputs on at most %d env steps", config.env_steps - check_steps)
    scored = search(scorer, start, _layer_input(agent, steps["observation"]), config)
    searched = scorer.used
    refine(scorer, scored, start["frf"])
    used = scorer.used
    chosen = choose(scored, start["frf"], config.target_share * start["frf"])
    extra["input_edit"].update(
        candidates=[c.record() for c in scored], search_env_steps=searched, refine_env_steps=used - searched
    )
    if chosen is None:
        extra["declined"] = (
            f"none of {len(scored)} re-mapped inputs tried in {used} env steps lowered the FRF "
            f"below {start['frf']:.3f} and kept the return; the agent is unchanged"
        )
    else:
        edited = apply_edit(agent.clone(), chosen.edit)
        check = EnvCheck(
            env_id,
            ctx.region,
            start,
            config.env_steps - used,
            confidence=config.confidence,
            tolerance=config.return_tolerance,
            seed=INPUT_EDIT_CHECK(seed),
        )
        log.info("input_edit: checking the chosen edit on %d fresh env steps", config.env_steps - used)
        record = check(edited.policy)
        used += record["env_steps"]
        extra["input_edit"].update(chosen=chosen.record(), check=record)
        if record["passed"]:
            agent = edited
        else:
            extra["declined"] = (
                f"the search chose {chosen.edit.describe()}, but {record['reason']}; the agent is unchanged"
            )
    curve.append({"frames": used, **ctx.curve_point(agent)})
    return MethodOutcome(agent, 0, used, curve, extra)


def summary_lines(metrics: dict) -> list[str]:
    """How far a passed check can see: an edit that fails a few of its episodes can pass it unseen."""
    check = (metrics.get("input_edit") or {}).get("check") or {}
    if not check.get("passed"):
        return []
    episodes = check["episodes"]
    return [
        f"  checked on {episodes} fresh episodes: passed; an edit that loses the return in up to about 3 in "
        f"{episodes} episodes can pass such a check unseen; a larger method.env_steps checks on more"
    ]


def next_step(metrics: dict, harmed: bool) -> NextStep | None:
    """A declined set-point search is the last edit the package tries on an agent that lives in its region."""
    if not metrics.get("declined") or "cannot pay for one candidate" in metrics["declined"]:
        return None  # the decline names the budget to set
    return NextStep(
        "no method here removes this behaviour from this agent yet without losing return; the env-budget "
        "methods (method=finetune, method=ppo_lagrangian) trade return for it (docs/results.md)"
    )
