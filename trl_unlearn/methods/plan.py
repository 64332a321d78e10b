"""``method=plan``: unlearn on the graph of the stored states, where named features say which state the agent is in.

In a room whose layout is fixed (MiniGrid's FourRooms and Empty here) the agent's cell and
direction name its state, and the env is deterministic: the stored episodes are then a map of
the env, as far as they went. This method plans on that map instead of fitting critics:

1. **Graph** (:class:`StateGraph`): each stored step's state is its ``state`` features. The data
   must show one view per state and one next state per (state, action); where it shows two
   (a layout drawn anew each episode, as DoorKey's), the features do not name the state and
   ``plan`` declines in one line. An action never stored at a state is left out: the data cannot
   say where it leads. The region must mark steps by their state alone.
2. **Plan**: a policy near the agent's that trades the env's reward against ``region_cost``
   per step in the region, by damped policy iteration with the agent's own policy as the prior:
   ``π*(a|v) ∝ π(a|v) exp(sharpness · Q*(v, a))`` per view ``v``, where ``Q*`` values ``π*``
   itself, averaged over the view's states (states that look alike to the agent get one
   plan); its most likely actions are planned apart (:func:`deterministic_plan`). Valuing the
   edit against the start agent's own future instead (one step of policy improvement, as
   ``avoid`` does) rewards putting the region off: turning on the spot looks cheaper than walking
   into it, and on FourRooms every such edit trapped the most likely actions
   (docs/gridworlds.md). Outside ``region.neighbourhood``, when one is given, and where the
   data shows no action common to a view's states, the target is the agent's own policy.
3. **Distil**: Adam steps of cross-entropy to ``π*`` at every stored state that acts
   (:class:`~trl_unlearn.methods.objectives.RegionAvoidanceLoss`).
4. **Check on the graph**: the distilled agent's sampled actions (over the actions stored at each
   state) and its most likely ones are run on the graph from the stored episodes' starts for the
   env's time limit (:func:`graph_rollout`), as the start agent's are; unless both keep the return
   within ``return_tolerance`` of the start's and neither raises the FRF, one lowering it, and its
   sampled episodes take an action the data never showed hardly more often than the start's, the
   agent is handed back unchanged. A most likely action the data never showed counts as lost.
5. **Env check** (``env_steps``): fresh episodes, counted, of the sampled and of the most likely
   actions, as ``avoid``'s (:class:`~trl_unlearn.check.env_check.EnvCheck`).

What was estimated and why an edit was declined are returned in :class:`PlanResult`.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from trl_unlearn.agents.agent import Agent, as_agent, policy_parameters
from trl_unlearn.behaviours.language import FEATURES
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import (
    BOOL,
    DISCOUNT,
    NAMES,
    NONNEGATIVE,
    NONNEGATIVE_INT,
    POSITIVE,
    SEED,
    below,
    checked_config,
    setting,
)
from trl_unlearn.envs.vector import env_spec
from trl_unlearn.methods.avoid import CURVE_LOSSES, counted_check, neighbourhood_mask
from trl_unlearn.methods.base import MethodContext, MethodOutcome
from trl_unlearn.methods.common import PLAN_CHECK, distil
from trl_unlearn.methods.objectives import RegionAvoidanceLoss
from trl_unlearn.store.trajectories import region_mask

__all__ = [
    "PlanConfig",
    "PlanResult",
    "PlanWarning",
    "StateGraph",
    "deterministic_plan",
    "graph_rollout",
    "plan",
    "run",
    "soft_plan",
    "with_most_likely",
]

log = logging.getLogger("trl_unlearn")

# Where the graph has no next state: the episode ended (the env terminated it), or the action was never stored.
ENDED, UNKNOWN = -1, -2
# A target probability of exactly zero would make its log -inf; this keeps the cross-entropy finite.
_FLOOR = 1e-6
# How much more often than the start agent's the edited agent's sampled episodes may leave the stored actions.
_OFF_DATA_SLACK = 0.05


@dataclass
class PlanConfig:
    """Settings of :func:`plan`; the schema of ``method=plan`` (``conf/method/plan.yaml``)."""

    name: str = "plan"
    """the registry entry that runs it (metrics.json's method)"""
    state: list = setting(["agent_x", "agent_y", "agent_dir"], NAMES)
    """the named features (env.features, or the env's own) that together say which state the agent is
    in: a room's cell and direction"""
    region_cost: float = setting(0.2, POSITIVE)
    """what one step in the region costs the plan, in the env's reward (a room's goal is worth at most 1)"""
    sharpness: float = setting(30.0, POSITIVE)
    """inverse temperature of the plan: near 0 keeps the agent's policy, higher moves it further towards
    the best trade of reward against the region"""
    gamma: float = setting(0.99, DISCOUNT)
    """discount of the plan's values"""
    margin: float = setting(0.2, below(1.0))
    """how much more likely than any other action the planned most likely action is made, in
    probability, so that the distilled agent's most likely actions are the planned ones"""
    steps: int = setting(1000, NONNEGATIVE_INT)
    """distillation steps (Adam, every stored state in each)"""
    lr: float = setting(1e-3, POSITIVE)
    """Adam's learning rate for the policy"""
    return_tolerance: float = setting(0.05, NONNEGATIVE)
    """the edit is undone if, on the graph or in the env check, its return falls by more than this share"""
    confidence: float = setting(1.0, NONNEGATIVE)
    """standard errors the env check's return and FRF must clear"""
    env_check_deterministic: bool = setting(True, BOOL)
    """the env check also runs the most likely actions of the start and the edited agent, half of
    what it has left, and keeps the edit only if that return is kept too"""
    env_steps: int = setting(20_000, NONNEGATIVE_INT)
    """env steps (counted, never exceeded) of fresh episodes of the edited agent: half sampled actions,
    half the most likely ones of the start and the edited agent on the same episodes (with
    env_check_deterministic); both must keep the return, the sampled ones lower the FRF, or the agent
    is handed back unchanged (0: stored data alone; otherwise at least eight episodes at the env's
    time limit, two without the deterministic half)"""
    seed: int | None = setting(None, SEED)
    """the env check's episodes (null: the run's seed; 0 outside a run)"""


@dataclass
class PlanResult:
    """What :func:`plan` did and what it estimates on the graph.

    ``estimates`` holds :func:`graph_rollout` of the start agent, the plan and the edited agent,
    each for sampled and most likely actions. ``declined`` is None or the one-line reason the
    agent was handed back unchanged.
    """

    agent: Agent
    gradient_steps: int = 0
    declined: str | None = None
    states: int = 0
    known_actions: int = 0
    kl_to_start: float = 0.0
    estimates: dict = field(default_factory=dict)
    iterations: dict = field(default_factory=dict)
    """the sampled plan's policy iterations run and its last change (:func:`soft_plan`'s ``info``)"""
    env_check: dict | None = None
    wall_time_s: float = 0.0

    @property
    def env_steps(self) -> int:
        return self.env_check["env_steps"] if self.env_check else 0

    def __str__(self) -> str:
        spent = f"{self.gradient_steps:,} gradient steps, {self.env_steps:,} env steps"
        if self.declined:
            return f"plan declined ({spent}): {self.declined}"
        return f"plan edited the agent on {self.states:,} stored states (KL to the start {self.kl_to_start:.4f}; {spent})"

    def summary(self) -> dict:
        """The JSON-friendly record of the run (``metrics.json``'s ``plan`` entry)."""
        return {
            "declined": self.declined,
            "states": self.states,
            "known_actions": self.known_actions,
            "kl_to_start": self.kl_to_start,
            "estimates": self.estimates,
            "iterations": self.iterations,
            "env_check": self.env_check,
        }


class PlanWarning(UserWarning):
    """:func:`plan` declined: the agent is unchanged."""


class NotAGraph(Exception):
    """The stored data contradicts the state features: they do not name the env's state."""


@dataclass
class StateGraph:
    """The stored episodes as a deterministic graph over the states the ``state`` features name.

    States are every state stored, acting or reached (``observation`` is each one's stored
    observation); ``next[s, a]`` is the state reached, :data:`ENDED` or :data:`UNKNOWN`;
    ``reward[s, a]`` the mean stored reward; ``cost[s]`` 1 in the region; ``start`` the share
    of stored episodes that began at each state.
    """

    observation: torch.Tensor
    next: torch.Tensor
    reward: torch.Tensor
    cost: torch.Tensor
    start: torch.Tensor
    step_state: torch.Tensor
    """the state of each stored step"""
    view: torch.Tensor
    """which of the distinct things the agent sees each state shows it (states alike to the agent share one)"""

    @property
    def known(self) -> torch.Tensor:
        return self.next != UNKNOWN

    @classmethod
    def from_steps(
        cls, steps: TensorDictBase, marks: torch.Tensor, state: list[int], policy_inputs: int, n_actions: int
    ) -> StateGraph:
        """Build the graph, or raise :class:`NotAGraph` naming what the data contradicts."""
        observation = steps["observation"][:]
        next_observation = steps["next", "observation"][:]
        action = steps["action"][:].long().reshape(-1)
        n = observation.shape[0]
        keys = torch.cat([observation[:, state], next_observation[:, state]])
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
        here, there = inverse[:n], inverse[n:]
        n_states = unique.shape[0]
        stored = torch.zeros(n_states, observation.shape[1], dtype=observation.dtype)
        stored[there] = next_observation
        stored[here] = observation
        seen = torch.cat([observation, next_observation])[:, :policy_inputs]
        if not torch.equal(stored[inverse][:, :policy_inputs], seen):
            raise NotAGraph(
                "the agent sees different things in one state, so the state features do not name the env's "
                "state (a layout drawn anew each episode?)"
            )
        ended = steps["next", "terminated"][:].reshape(-1).bool()
        reached = torch.where(ended, torch.full_like(there, ENDED), there)
        pair = here * n_actions + action
        next_state = torch.full((n_states * n_actions,), UNKNOWN, dtype=torch.long)
        next_state[pair] = reached
        if not torch.equal(next_state[pair], reached):
            raise NotAGraph(
                "one action in one state leads to different states, so the state features do not name the "
                "env's state, or the env is not deterministic"
            )
        cost = torch.zeros(n_states)
        cost[here] = marks.float()
        if not torch.equal(cost[here], marks.float()):
            raise NotAGraph(
                "the region marks some stored steps of a state and not others: it reads more than the state "
                "(the time, the visits, the action), and plan unlearns a region of states"
            )
        reward = torch.zeros(n_states * n_actions).index_add_(
            0, pair, steps["next", "reward"][:].reshape(-1).float()
        )
        count = torch.zeros(n_states * n_actions).index_add_(0, pair, torch.ones(n))
        _, view = torch.unique(stored[:, :policy_inputs], dim=0, return_inverse=True)
        first = steps["step"][:].reshape(-1) == 0
        if not bool(first.any()):
            raise NotAGraph("no stored step starts an episode (step 0), so the graph has no start")
        start = torch.zeros(n_states).index_add_(0, here[first], torch.ones(int(first.sum())))
        return cls(
            observation=stored,
            next=next_state.view(n_states, n_actions),
            reward=(reward / count.clamp_min(1)).view(n_states, n_actions),
            cost=cost,
            start=start / start.sum(),
            step_state=here,
            view=view,
        )


def _restricted(probabilities: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """``probabilities`` over the known actions only, renormalised (a state with none keeps zeros)."""
    kept = probabilities * known
    return kept / kept.sum(-1, keepdim=True).clamp_min(1e-30)


def _values(
    graph: StateGraph,
    policy: torch.Tensor,
    signal: torch.Tensor,
    gamma: float,
    values: torch.Tensor,
    tolerance: float,
    max_iterations: int = 100_000,
) -> torch.Tensor:
    """``Q(s, a) = signal(s, a) + γ Σ_a' π(a'|s') Q(s', a')`` by iteration from ``values`` (one per state)."""
    continues = graph.next >= 0
    target = graph.next.clamp_min(0)
    known = graph.known
    for _ in range(max_iterations):
        q = signal + gamma * values[target] * continues
        new = (policy * q * known).sum(-1)
        moved = float((new - values).abs().max())
        values = new
        if moved < tolerance:
            break
    return signal + gamma * values[target] * continues


def _visits(
    graph: StateGraph, policy: torch.Tensor, gamma: float, tolerance: float, max_iterations: int = 100_000
) -> torch.Tensor:
    """The discounted visits of each state from the stored starts under ``policy``."""
    continues = graph.next >= 0
    target = graph.next.clamp_min(0)
    visits = graph.start.clone()
    for _ in range(max_iterations):
        flow = visits[:, None] * policy * continues
        new = graph.start + gamma * torch.zeros_like(visits).index_add_(0, target[continues], flow[continues])
        moved = float((new - visits).abs().max())
        visits = new
        if moved < tolerance:
            break
    return visits


@dataclass
class _Views:
    """The prior per view: what the agent sees decides what it does, so a plan is one distribution per view."""

    index: torch.Tensor
    """each state's view"""
    known: torch.Tensor
    """[view, action]: the data shows the action from every state of the view that it shows acting"""
    prior: torch.Tensor
    """the agent's policy at each view over its known actions, renormalised: what the plan starts from"""
    agent: torch.Tensor
    """the agent's own policy at each view, every action: the target where the plan leaves a view"""
    log_prior: torch.Tensor
    fixed: torch.Tensor
    """views the plan leaves at the prior (and :func:`plan` teaches the agent's own policy): one of their
    stored steps lies outside ``editable``, or no action is known"""

    @classmethod
    def of(cls, graph: StateGraph, prior: torch.Tensor, editable: torch.Tensor | None) -> _Views:
        index = graph.view
        n_views, n_actions = int(index.max()) + 1, prior.shape[-1]
        # A state the data never saw act (an episode's last) says nothing of its view's actions.
        unknown = ~graph.known & graph.known.any(-1, keepdim=True)
        known = torch.zeros(n_views, n_actions).index_add_(0, index, unknown.float()) == 0
        first = torch.full((n_views,), index.numel(), dtype=torch.long).scatter_reduce(
            0, index, torch.arange(index.numel()), "amin"
        )
        agent = prior[first]
        prior = _restricted(agent, known)
        fixed = ~known.any(-1)
        if editable is not None:
            fixed |= torch.zeros(n_views).index_add_(0, index, (~editable).float()) > 0
        log_prior = prior.clamp_min(1e-30).log().masked_fill(~known, -math.inf)
        return cls(index, known, prior, agent, log_prior, fixed)

    def mean(self, per_state: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """``per_state`` ([state, action]) averaged over each view's states, weighted by ``weight``."""
        n_views = self.known.shape[0]
        total = torch.zeros(n_views, per_state.shape[-1]).index_add_(
            0, self.index, weight[:, None] * per_state
        )
        return total / torch.zeros(n_views).index_add_(0, self.index, weight)[:, None]


def soft_plan(
    graph: StateGraph,
    views: _Views,
    *,
    region_cost: float,
    sharpness: float,
    gamma: float,
    iterations: int = 200,
    tolerance: float = 1e-6,
    info: dict | None = None,
) -> torch.Tensor:
    """The sampled plan, one distribution per view: near the prior, trading reward against the region.

    States can look alike to the agent, and a plan per state would ask two things of it where it
    sees one. So this is damped soft policy iteration over views: value ``Q(s, a)`` of the reward
    less ``region_cost`` per region step under the current plan, average it over each view's
    states weighted by their discounted visits, and set ``π(a|v) ∝ π0(a|v) exp(sharpness · Q(v, a))``
    over the actions the data shows from every one of the view's states. ``info``, when given,
    gets the ``iterations`` run and the last improvement's largest ``change`` in probability (the
    plan moves half of it, damped).
    """
    signal = graph.reward - region_cost * graph.cost[:, None]
    policy, values = views.prior, torch.zeros(views.index.numel())
    iteration, moved = 0, 0.0
    while iteration < iterations:
        iteration += 1
        at_state = policy[views.index]
        q = _values(graph, at_state, signal, gamma, values, tolerance * 1e-2)
        values = (at_state * q * graph.known).sum(-1)
        q_view = views.mean(q, _visits(graph, at_state, gamma, tolerance * 1e-2) + 1e-6)
        improved = torch.softmax(views.log_prior + sharpness * q_view.masked_fill(~views.known, 0.0), -1)
        improved = torch.where(views.fixed[:, None], views.prior, improved.nan_to_num(0.0))
        moved = float((improved - policy).abs().max())
        policy = 0.5 * policy + 0.5 * improved
        if moved < tolerance:
            break
    if info is not None:
        info.update(iterations=iteration, change=moved)
    return policy


def deterministic_plan(
    graph: StateGraph,
    views: _Views,
    *,
    region_cost: float,
    sharpness: float,
    gamma: float,
    iterations: int = 500,
) -> torch.Tensor:
    """The most likely action per view: a deterministic plan, by policy improvement kept only where it gains.

    A sampled plan's most likely actions can loop where views look alike (a loop a sampled agent
    leaves by chance), so the most likely actions are planned apart: from the prior's, switch the
    views whose visit-weighted ``Q(v, a) + log π0(a|v) / sharpness`` says another action is better,
    all of them, or fewer (the best first) until the start's value truly rises; a switch that
    looks better where views are aliased can be worse, and this keeps every accepted step a gain.
    """
    signal = graph.reward - region_cost * graph.cost[:, None]
    n_actions = views.known.shape[-1]

    def value(choice: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor]:
        at_state = torch.nn.functional.one_hot(choice, n_actions).float()[views.index]
        q = _values(graph, at_state, signal, gamma, torch.zeros(views.index.numel()), 1e-9)
        return float((graph.start * (at_state * q * graph.known).sum(-1)).sum()), q, at_state

    choice = views.log_prior.argmax(-1)
    best, q, at_state = value(choice)
    for _ in range(iterations):
        weight = _visits(graph, at_state, gamma, 1e-9) + 1e-9
        score = (views.mean(q, weight) + views.log_prior / sharpness).masked_fill(~views.known, -math.inf)
        score[views.fixed] = -math.inf
        better = score.argmax(-1)
        current = score.gather(1, choice[:, None]).squeeze(1).nan_to_num(-math.inf)
        view_weight = torch.zeros(views.known.shape[0]).index_add_(0, views.index, weight)
        gain = ((score.max(-1).values - current) * view_weight).nan_to_num(0.0)
        candidates = gain.argsort(descending=True)
        candidates = candidates[gain[candidates] > 1e-9]
        sizes = {1} | {max(1, len(candidates) >> j) for j in range(8)}
        trials = [candidates[:k] for k in sorted(sizes, reverse=True)]
        trials += [candidates[k : k + 1] for k in range(1, min(len(candidates), 20))]
        for switched in trials if len(candidates) else []:
            trial = choice.clone()
            trial[switched] = better[switched]
            trial_value, trial_q, trial_state = value(trial)
            if trial_value > best + 1e-9:
                choice, best, q, at_state = trial, trial_value, trial_q, trial_state
                break
        else:
            break
    return choice


def with_most_likely(policy: torch.Tensor, choice: torch.Tensor, margin: float) -> torch.Tensor:
    """``policy`` mixed with the one-hot ``choice``, as little as makes ``choice`` more likely than any other action by ``margin``."""
    n_actions = policy.shape[-1]
    chosen = policy.gather(1, choice[:, None]).squeeze(1)
    other = policy.masked_fill(torch.nn.functional.one_hot(choice, n_actions).bool(), -1.0).max(-1).values
    weight = ((other - chosen + margin) / (1 - chosen + other)).clamp(0.0, 1.0)
    return (1 - weight[:, None]) * policy + weight[:, None] * torch.nn.functional.one_hot(choice, n_actions)


def graph_rollout(graph: StateGraph, policy: torch.Tensor, horizon: int) -> dict[str, float]:
    """Episodes of ``policy`` (state x action probabilities) run on the graph from the stored starts.

    Exact in the graph: the state distribution is carried ``horizon`` steps. ``frf`` is the share of
    steps in the region, ``return`` the expected stored reward per episode, ``ended`` the share of
    episodes that the env ended in time, ``lost`` the share that took an action the data never
    showed (the graph cannot follow them), ``length`` the expected steps per episode.
    """
    known = graph.known
    continues = graph.next >= 0
    target = graph.next.clamp_min(0)
    ends = graph.next == ENDED
    occupancy = graph.start.clone()
    steps = region = returns = ended = lost = 0.0
    for _ in range(horizon):
        mass = float(occupancy.sum())
        if mass < 1e-9:
            break
        steps += mass
        region += float((occupancy * graph.cost).sum())
        flow = occupancy[:, None] * policy
        returns += float((flow * graph.reward * known).sum())
        ended += float((flow * ends).sum())
        lost += float((flow * ~known).sum()) + float(occupancy[policy.sum(-1) == 0].sum())
        occupancy = torch.zeros_like(occupancy).index_add_(0, target[continues], flow[continues])
    return {
        "frf": region / max(steps, 1e-12),
        "return": returns,
        "ended": ended,
        "lost": lost,
        "length": steps,
    }


def _policy(agent: Agent, observation: torch.Tensor) -> torch.Tensor:
    """The agent's action probabilities at each of ``observation``'s states."""
    with torch.no_grad():
        return policy_parameters(agent, observation).exp()


def _most_likely(policy: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.one_hot(policy.argmax(-1), policy.shape[-1]).float()


def _estimates(graph: StateGraph, policy: torch.Tensor, horizon: int) -> dict[str, dict[str, float]]:
    """``policy``'s rollouts on the graph: sampled over the known actions, with ``off_data`` the share
    of episodes that the unknown ones would take off it; the most likely actions as they are."""
    sampled = graph_rollout(graph, _restricted(policy, graph.known), horizon)
    sampled["off_data"] = graph_rollout(graph, policy, horizon)["lost"]
    return {"sampled": sampled, "deterministic": graph_rollout(graph, _most_likely(policy), horizon)}


def _harm(before: dict, after: dict, tolerance: float) -> str | None:
    """How ``after`` does harm against ``before`` on the graph (a lost return, a raised FRF), or None."""
    floor = before["return"] - tolerance * abs(before["return"])
    if after["return"] < floor:
        return f"return {after['return']:.3f} against the start's {before['return']:.3f}"
    if after["frf"] > before["frf"] + 1e-9:
        return f"FRF {after['frf']:.3f} against the start's {before['frf']:.3f}"
    return None


@library_entry_point
def plan(
    agent: Agent | TensorDictModuleBase,
    steps: TensorDictBase,
    in_region: torch.Tensor,
    config: PlanConfig,
    *,
    state: list[int],
    horizon: int,
    policy_inputs: int | None = None,
    editable: torch.Tensor | None = None,
    env_check: Callable[[TensorDictModuleBase], dict] | None = None,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
) -> PlanResult:
    """Steer ``agent`` (in place) out of the region marked by ``in_region`` on the stored ``steps``' graph.

    ``state`` are the observation indices whose values name the env's state, ``horizon`` the
    env's time limit, ``policy_inputs`` how many leading entries the agent reads (all by default),
    ``editable`` a step mask of where the policy may change. The agent is handed back unchanged,
    with ``declined`` saying why and a :class:`PlanWarning`, when the data is no graph or the edit
    fails a check.
    """
    agent = as_agent(agent)
    config = checked_config(config, PlanConfig, "plan")
    if agent.continuous:
        raise UserError(
            "method=plan plans over a Discrete action; for a Box action use method=avoid or finetune"
        )
    start_time = time.perf_counter()
    result = PlanResult(agent)
    policy_inputs = policy_inputs or steps["observation"].shape[-1]
    curve = _Curve(agent, on_step)
    # 1. Graph.
    try:
        graph = StateGraph.from_steps(steps, in_region, state, policy_inputs, agent.n_actions)
    except NotAGraph as error:
        return _finish(
            result,
            curve,
            start_time,
            f"{error}; the agent is unchanged (method=ppo_lagrangian learns from counted env steps, "
            "method=avoid from the stored data)",
        )
    result.states, result.known_actions = int(graph.cost.shape[0]), int(graph.known.sum())
    # 2. Plan.
    start_policy = _policy(agent, graph.observation)
    start_estimates = _estimates(graph, start_policy, horizon)
    target = _planned_target(graph, start_policy, editable, config, result)
    result.estimates = {"start": start_estimates, "plan": _estimates(graph, target, horizon)}
    # 3. Distil.
    start_state = {k: v.clone() for k, v in agent.module.state_dict().items()}
    _distil_plan(agent, graph, target, config, result, curve, every, start_state)
    # 4. Check on the graph; 5. in the env.
    edited = result.estimates["edited"] = _estimates(graph, _policy(agent, graph.observation), horizon)
    declined = _harm_on_graph(start_estimates, edited, config)
    if declined is None and env_check is not None:
        result.env_check = env_check(agent.policy)
        if not result.env_check["passed"]:
            declined = f"the graph kept the edit, but {result.env_check['reason']}; the agent is unchanged"
    if declined:
        agent.module.load_state_dict(start_state)
    result.kl_to_start = _kl_to_start(agent, graph, start_policy)
    return _finish(result, curve, start_time, declined)


@dataclass
class _Curve:
    """The curve's points, through ``on_step``: at most one per step, unless asked ``again``."""

    agent: Agent
    on_step: Callable[[int, Agent, dict], None] | None
    recorded: int = -1

    def __call__(self, step: int, losses: dict, again: bool = False) -> None:
        if self.on_step is not None and (step != self.recorded or again):
            self.on_step(step, self.agent, losses)
            self.recorded = step


def _finish(result: PlanResult, curve: _Curve, start_time: float, declined: str | None) -> PlanResult:
    """``result`` handed back: a declined edit warned of, the curve's last point, the wall time."""
    if declined:
        result.declined = declined
        warnings.warn(f"plan declined: {declined}", PlanWarning, stacklevel=4)
    # A declined edit was undone after its last step was recorded: the curve ends on the agent handed back.
    curve(result.gradient_steps, {}, again=bool(declined) and result.gradient_steps > 0)
    result.wall_time_s = time.perf_counter() - start_time
    return result


def _planned_target(
    graph: StateGraph,
    start_policy: torch.Tensor,
    editable: torch.Tensor | None,
    config: PlanConfig,
    result: PlanResult,
) -> torch.Tensor:
    """Step 2: the target at each state, from the sampled and most likely plans (the agent's own where fixed)."""
    state_editable = None
    if editable is not None:
        # A view is left alone only for a stored step outside the neighbourhood.
        outside = torch.zeros(result.states).index_add_(0, graph.step_state, (~editable.bool()).float()) > 0
        state_editable = ~outside
    views = _Views.of(graph, start_policy, state_editable)
    settings = {"region_cost": config.region_cost, "sharpness": config.sharpness, "gamma": config.gamma}
    sampled = soft_plan(graph, views, **settings, info=result.iterations)
    most_likely = deterministic_plan(graph, views, **settings)
    target = with_most_likely(sampled, most_likely, config.margin)
    # Where the plan leaves a view, the agent is taught its own policy, every action of it.
    return torch.where(views.fixed[:, None], views.agent, target)[views.index]


def _distil_plan(
    agent: Agent,
    graph: StateGraph,
    target: torch.Tensor,
    config: PlanConfig,
    result: PlanResult,
    curve: _Curve,
    every: int,
    start_state: dict,
) -> None:
    """Step 3: ``config.steps`` Adam steps of cross-entropy to ``target`` at every stored state that acts."""
    target_log_prob = ((target + _FLOOR) / (1 + _FLOOR * target.shape[-1])).log()
    acting = graph.known.any(-1)
    batch = TensorDict(
        {"observation": graph.observation[acting], "target_log_prob": target_log_prob[acting]},
        [int(acting.sum())],
    )

    def after_step(step: int, out: TensorDict) -> None:
        result.gradient_steps = step
        if step % every == 0:
            curve(step, {k: float(v.detach()) for k, v in out.items()})

    distil(
        agent.module,
        RegionAvoidanceLoss(agent.policy),
        torch.optim.Adam(agent.module.parameters(), lr=config.lr),
        itertools.repeat(batch, config.steps),
        restore=start_state,
        what="the plan's distillation loss",
        after_step=after_step,
    )


def _harm_on_graph(start: dict, edited: dict, config: PlanConfig) -> str | None:
    """Step 4: why the edited agent's rollouts on the graph (``edited``) fail against the start's, or None."""
    reasons = [
        f"{mode}: {why}"
        for mode in ("sampled", "deterministic")
        if (why := _harm(start[mode], edited[mode], config.return_tolerance))
    ]
    # The graph follows no action it never saw: an edit may not lean on them more than the agent did.
    off_data = edited["sampled"]["off_data"], start["sampled"]["off_data"]
    if off_data[0] > off_data[1] + _OFF_DATA_SLACK:
        reasons.append(
            f"{off_data[0]:.0%} of its sampled episodes would take an action the data never showed "
            f"at a state, against the start's {off_data[1]:.0%}"
        )
    if not any(edited[mode]["frf"] < start[mode]["frf"] - 1e-9 for mode in edited):
        reasons.append(f"the FRF falls in neither action mode (sampled {edited['sampled']['frf']:.3f})")
    if not reasons:
        return None
    return (
        f"on the stored states' graph the edited agent would not unlearn the region ({'; '.join(reasons)}); "
        "the agent is unchanged"
    )


def _kl_to_start(agent: Agent, graph: StateGraph, start_policy: torch.Tensor) -> float:
    """The mean KL(start ‖ agent) over the stored steps' states."""
    with torch.no_grad():
        final = _policy(agent, graph.observation)[graph.step_state]
        start = start_policy[graph.step_state]
        return float((start * (start.clamp_min(1e-30).log() - final.clamp_min(1e-30).log())).sum(-1).mean())


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``plan``: plan on the stored states' graph, distil, check."""
    config = ctx.config
    env_id = ctx.run.env.id
    names = {**FEATURES.get(env_id, {}), **dict(ctx.run.env.features)}
    missing = [name for name in config.state if name not in names]
    if missing:
        raise UserError(
            f"method.state names {', '.join(missing)}, which {env_id} does not name "
            f"(its features: {', '.join(names) or 'none'}); plan is for rooms with a fixed layout, "
            "whose features say where the agent is (env=fourrooms, env=empty8x8)"
        )
    spec = env_spec(env_id)
    steps, data_record = ctx.stored_data()
    in_region = region_mask(steps, ctx.region)
    if not bool(in_region.any()):
        raise UserError(
            "the stored trajectories never enter the region: there is nothing to avoid; "
            "check region.expr, or use an agent that visits the region"
        )
    editable = neighbourhood_mask(ctx, steps, in_region)
    check = counted_check(ctx, steps, in_region, PLAN_CHECK)
    unlearned = ctx.agent.clone()
    curve, record = ctx.curve_recorder(CURVE_LOSSES)

    with warnings.catch_warnings():
        # The run reports a declined edit in metrics.json and its summary, in one line each.
        warnings.simplefilter("ignore", PlanWarning)
        result = plan(
            unlearned,
            steps,
            in_region,
            config,
            state=[names[name] for name in config.state],
            horizon=spec.max_episode_steps or 10_000,
            policy_inputs=spec.policy_inputs,
            editable=editable,
            env_check=check,
            on_step=record,
            every=ctx.run.eval.every,
        )
    extra = {
        "plan": {
            **result.summary(),
            "neighbourhood": ctx.neighbourhood.expr if ctx.neighbourhood is not None else None,
        },
        "declined": result.declined,
        "data": data_record,
    }
    return MethodOutcome(unlearned, result.gradient_steps, result.env_steps, curve, extra)
