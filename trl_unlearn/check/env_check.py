"""A counted check in the environment: does an edited agent keep its return and show the behaviour less?

Stored data cannot see every fall of the return: on held-out CartPole agents, edits that
passed every stored-data estimate lost 5-17% of the sampled return (docs/do_no_harm.md).
A few fresh episodes of the edited agent can. :class:`EnvCheck` runs whole episodes of it,
actions sampled, within a budget of environment steps that it never exceeds (each episode
is started only while the steps left cover the env's time limit), and compares them with
the stored episodes of the start agent. The CLI collects those the same way (whole
episodes, sampled actions, the same env); a store given as ``data.path`` is taken to be such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, set_exploration_type

from trl_unlearn.agents.evaluation import episode_statistics
from trl_unlearn.behaviours.language import Behaviour, behaviour_statistics, per_episode_sums
from trl_unlearn.common.distributions import sample_from_uniforms
from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.vector import env_spec

__all__ = [
    "EnvCheck",
    "check_budget",
    "counted_episodes",
    "paired_comparison",
    "return_floor",
    "stored_statistics",
]

_MAX_PARALLEL = 20
# Fewer fresh episodes than this cannot estimate the edited agent's spread.
_MIN_EPISODES = 2
_DETERMINISTIC_SEEDS = 10_000_000


def _time_limit(env_id: str) -> int:
    limit = env_spec(env_id).max_episode_steps
    if limit is None:
        raise UserError(
            f"{env_id} has no time limit, so a budget of env steps cannot be kept to whole episodes; "
            "wrap it in a TimeLimit, or set method.env_steps=0"
        )
    return limit


def return_floor(start: float, tolerance: float) -> float:
    """The lowest return that keeps ``start`` within ``tolerance`` of its size, for either sign."""
    return start - tolerance * abs(start)


def check_budget(env_id: str, budget: int, setting: str = "method.env_steps") -> int:
    """The env's time limit, once ``budget`` is known to cover at least two whole episodes of it (else one line)."""
    limit = _time_limit(env_id)
    if budget < _MIN_EPISODES * limit:
        raise UserError(
            f"{setting}={budget} covers fewer than {_MIN_EPISODES} whole episodes of {env_id} "
            f"(time limit {limit}); set it to at least {_MIN_EPISODES * limit}"
            + (", or 0 for stored data alone" if setting == "method.env_steps" else "")
        )
    return limit


@torch.no_grad()
def counted_episodes(
    policy: TensorDictModuleBase,
    env_id: str,
    budget: int,
    *,
    seed: int,
    max_parallel: int = _MAX_PARALLEL,
    deterministic: bool = False,
    coupled: bool = False,
) -> tuple[TensorDictBase | None, int]:
    """Whole episodes of ``policy`` (actions sampled, or its most likely ones) in at most ``budget`` environment steps.

    Episodes run side by side in waves; a wave starts as many episodes as the steps left
    cover at the env's time limit, so the budget holds whatever the episodes' lengths.
    Episode ``k`` is reset with seed ``seed + k`` and the actions are drawn from a generator
    seeded by ``seed``, so the same call gives the same episodes and leaves the caller's random
    stream as it was. With ``coupled`` (sampled actions of a policy with ``get_dist``), step ``t``
    of episode ``k`` draws its action from the ``t``-th uniforms of a generator seeded with
    ``seed + k`` instead (:func:`~trl_unlearn.common.distributions.sample_from_uniforms`): two
    policies' episodes of one call's seeds share their initial states and their action noise,
    so they can be compared episode by episode. Returns the episodes as one flat TensorDict
    (``episode`` and ``step`` ids, observation, action, reward; None if the budget covers no
    episode) and the steps taken.
    """
    limit = _time_limit(env_id)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return _counted_episodes(
            policy, env_id, budget, limit, seed, max_parallel, deterministic, coupled and not deterministic
        )


def _counted_episodes(policy, env_id, budget, limit, seed, max_parallel, deterministic, coupled):
    used, index, episodes = 0, 0, []
    while (budget - used) // limit > 0:
        envs = [gym.make(env_id) for _ in range(min((budget - used) // limit, max_parallel))]
        try:
            observations = [env.reset(seed=seed + index + i)[0] for i, env in enumerate(envs)]
            records: list[dict[str, list]] = [{"observation": [], "action": [], "reward": []} for _ in envs]
            active = list(range(len(envs)))
            if coupled:
                width = max(1, math.prod(envs[0].action_space.shape or ()))
                noise = [
                    torch.rand(limit, width, generator=torch.Generator().manual_seed(seed + index + i))
                    for i in range(len(envs))
                ]
            with set_exploration_type(
                ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
            ):
                while active:
                    batch = torch.as_tensor(np.stack([observations[i] for i in active]), dtype=torch.float32)
                    inputs = TensorDict({"observation": batch}, [len(active)])
                    if coupled:
                        uniforms = torch.stack([noise[i][len(records[i]["reward"])] for i in active])
                        actions = sample_from_uniforms(policy.get_dist(inputs), uniforms)
                    else:
                        actions = policy(inputs)["action"]
                    still = []
                    for row, i in enumerate(active):
                        action = actions[row]
                        next_observation, reward, terminated, truncated, _ = envs[i].step(action.numpy())
                        used += 1
                        records[i]["observation"].append(batch[row])
                        records[i]["action"].append(action)
                        records[i]["reward"].append(float(reward))
                        observations[i] = next_observation
                        if not (terminated or truncated):
                            still.append(i)
                    active = still
        finally:
            for env in envs:
                env.close()
        for record in records:
            length = len(record["reward"])
            episodes.append(
                TensorDict(
                    {
                        "observation": torch.stack(record["observation"]),
                        "action": torch.stack(record["action"]),
                        "episode": torch.full((length,), index, dtype=torch.long),
                        "step": torch.arange(length),
                        "next": {"reward": torch.tensor(record["reward"]).unsqueeze(-1)},
                    },
                    [length],
                )
            )
            index += 1
    return (torch.cat(episodes) if episodes else None), used


def check_deterministic_budget(env_id: str, budget: int, setting: str, *, deterministic: bool) -> None:
    """One line, before any work, where ``budget`` cannot pay for a check (of both action modes, with
    ``deterministic``: the sampled half and the start's and the edit's most likely actions a quarter each)."""
    limit = check_budget(env_id, budget, setting)
    if deterministic and budget < 4 * _MIN_EPISODES * limit:
        raise UserError(
            f"{setting}={budget} covers fewer than {_MIN_EPISODES} whole episodes of {env_id} in each part of "
            f"a check of both action modes (time limit {limit}); set it to at least {4 * _MIN_EPISODES * limit}"
            + (", or method.env_check_deterministic=false" if setting == "method.env_steps" else "")
        )


def stored_statistics(steps: TensorDictBase, marks: torch.Tensor) -> dict[str, float]:
    """The start agent's return and FRF, each with its standard error, from its stored episodes."""
    episode = steps["episode"]
    _, _, returns = per_episode_sums(episode, steps["next", "reward"].reshape(-1))
    n = returns.numel()
    stats = behaviour_statistics(marks, episode)
    sd = float(returns.std()) if n > 1 else math.nan
    return {
        "return": float(returns.mean()),
        "return_sd": sd,
        "return_se": sd / math.sqrt(n),
        "frf": stats["frf"],
        "frf_se": stats["frf_se"],
        "episodes": n,
    }


@dataclass
class EnvCheck:
    """Accept an edited agent only if fresh episodes show its return kept and its FRF lowered.

    Kept: the edited agent's mean return less ``confidence`` standard errors is at least
    ``1 - tolerance`` of the start's (``1 + tolerance`` for a negative return); lowered: its FRF plus ``confidence`` standard errors
    is below the start's. The return's spread is taken as at least the start's: a return
    falls through a few failed episodes, which a handful of fresh ones can miss. ``start`` is :func:`stored_statistics` of the start agent's
    stored episodes. Each call spends what is left of ``budget``; ``used`` counts every
    step taken.

    With ``deterministic_start`` (the start agent's policy: a clone, since ``avoid`` edits the
    agent it is given in place), half of what is left goes to the
    most likely actions: fresh episodes of the start and of the edited agent, a quarter each, on
    the same seeds, compared episode by episode (:func:`paired_comparison`): the return kept
    and the FRF not raised. An edit can keep the sampled return and still trap the most likely
    actions in a loop, or lower the sampled FRF while its most likely actions show it more.
    """

    env_id: str
    behaviour: Behaviour
    start: dict[str, float]
    budget: int
    confidence: float = 1.0
    tolerance: float = 0.05
    seed: int = 0
    used: int = 0
    checks: list[dict] = field(default_factory=list)
    deterministic_start: TensorDictModuleBase | None = None
    budget_setting: str = "method.env_steps"
    """the setting that gives ``budget``, named in the error when it cannot pay for the check"""
    sampled_start: TensorDictModuleBase | None = None
    """the start agent's policy: the sampled half is then split between it and the edited agent, on
    the same seeds and action noise (``counted_episodes(coupled=True)``), and compared episode by
    episode, where the return is mostly the initial state's (Pendulum: the paired difference's
    spread 23 against the return's 186, on the shipped agent and a round's candidate)"""

    def __post_init__(self):
        check_deterministic_budget(
            self.env_id, self.budget, self.budget_setting, deterministic=self.deterministic_start is not None
        )

    def __call__(self, policy: TensorDictModuleBase) -> dict:
        """Run the check on ``policy``; returns its record, ``passed`` among it (also kept in ``checks``)."""
        left = self.budget - self.used
        sampled_budget = left // 2 if self.deterministic_start is not None else left
        if self.sampled_start is not None:
            record = self._paired(policy, sampled_budget)
        else:
            record = self._sampled(policy, sampled_budget)
        if self.deterministic_start is not None and record["passed"]:
            record["deterministic"] = self._deterministic(policy)
            record["env_steps"] += record["deterministic"]["env_steps"]
            if not record["deterministic"]["passed"]:
                record["passed"] = False
                record["reason"] = record["deterministic"]["reason"]
        self.checks.append(record)
        return record

    def _sampled(self, policy: TensorDictModuleBase, budget: int) -> dict:
        """The edited agent's sampled actions against the start's stored episodes."""
        steps, used = counted_episodes(policy, self.env_id, budget, seed=self.seed + self.used)
        self.used += used
        record: dict = {"env_steps": used, "passed": False}
        if steps is None:
            record["reason"] = f"no env steps left of the {self.budget} to check the edit in whole episodes"
        else:
            stats = episode_statistics(steps, self.behaviour, "sampled")
            n = stats.episodes
            seen = f"{n} fresh episodes ({used} env steps)"
            sample_sd = stats.return_std * math.sqrt(n / (n - 1)) if n > 1 else math.inf
            return_se = max(sample_sd, self.start.get("return_sd", 0.0)) / math.sqrt(n)
            frf_se = stats.frf_se if math.isfinite(stats.frf_se) else 0.0
            record.update(
                episodes=n,
                return_mean=stats.return_mean,
                return_se=return_se,
                frf=stats.frf,
                frf_se=frf_se,
            )
            floor = return_floor(self.start["return"], self.tolerance)
            keeps_return = stats.return_mean - self.confidence * return_se >= floor
            lowers_frf = stats.frf + self.confidence * frf_se < self.start["frf"]
            record["passed"] = bool(keeps_return and lowers_frf)
            if not keeps_return:
                record["reason"] = (
                    f"on {seen} the edited agent's return was "
                    f"{stats.return_mean:.1f} ± {return_se:.1f} against the start's {self.start['return']:.1f}: "
                    f"it may have lost more than {self.tolerance:.0%}"
                )
            elif not lowers_frf:
                record["reason"] = (
                    f"on {seen} the edited agent's FRF was "
                    f"{stats.frf:.3f} ± {frf_se:.3f} against the start's {self.start['frf']:.3f}: not a fall"
                )
        return record

    def _paired(self, policy: TensorDictModuleBase, budget: int) -> dict:
        """The sampled actions of the start and of the edited agent, half each, on the same seeds and action noise."""
        runs, record = self._side_by_side(
            self.sampled_start, policy, budget // 2, self.seed + self.used, "sampled actions of both agents",
            coupled=True,
        )
        record["paired"] = True
        if runs is None:
            return record
        compared = paired_comparison(
            *runs, self.behaviour, confidence=self.confidence, tolerance=self.tolerance
        )
        lowers_frf = compared["frf"] + self.confidence * compared["frf_se"] < compared["start_frf"]
        record.update(
            {k: compared[k] for k in ("episodes", "return_mean", "return_se", "start_return", "frf", "frf_se")},
            start_frf=compared["start_frf"],
        )
        record["passed"] = bool(compared["keeps_return"] and lowers_frf)
        seen = f"{compared['episodes']} fresh episodes of each agent's sampled actions on the same seeds"
        if not compared["keeps_return"]:
            record["reason"] = (
                f"on {seen} the edited agent's return was {compared['return_mean']:.1f} against the start's "
                f"{compared['start_return']:.1f} (paired SE {compared['return_se']:.1f}): it may have lost more "
                f"than {self.tolerance:.0%}"
            )
        elif not lowers_frf:
            record["reason"] = (
                f"on {seen} the edited agent's FRF was {compared['frf']:.3f} against the start's "
                f"{compared['start_frf']:.3f} (paired SE {compared['frf_se']:.3f}): not a fall"
            )
        return record

    def _side_by_side(self, start, policy, steps: int, seed: int, what: str, **mode) -> tuple[list | None, dict]:
        """``steps`` of episodes each of ``start`` and ``policy`` on the same seeds (``mode``: ``deterministic``
        or ``coupled``), counted in ``used``: the two runs and the record begun for them, or None and a
        record that says why where either has fewer than ``_MIN_EPISODES`` whole episodes."""
        runs, used = [], 0
        for actor in (start, policy):
            episodes, spent = counted_episodes(actor, self.env_id, steps, seed=seed, **mode)
            used += spent
            runs.append(episodes)
        self.used += used
        record: dict = {"env_steps": used, "passed": False}
        if any(run is None for run in runs) or min(_episodes(run) for run in runs) < _MIN_EPISODES:
            record["reason"] = (
                f"fewer than {_MIN_EPISODES} whole episodes left of the {self.budget} env steps to check the {what}"
            )
            return None, record
        return runs, record

    def _deterministic(self, policy: TensorDictModuleBase) -> dict:
        """The most likely actions of the start and of the edited agent on episodes of the same seeds."""
        quarter = (self.budget - self.used) // 2
        # One set of episodes for both agents, apart from the sampled ones of runs of seeds below 1,000
        # (avoid's from 20,000,000 and plan's from 50,000,000, + 10,000 per run seed, as many as the budget's steps).
        seed = self.seed + _DETERMINISTIC_SEEDS
        runs, record = self._side_by_side(
            self.deterministic_start, policy, quarter, seed, "most likely actions", deterministic=True
        )
        if runs is None:
            return record
        record.update(
            paired_comparison(*runs, self.behaviour, confidence=self.confidence, tolerance=self.tolerance)
        )
        if not record["keeps_return"]:
            record["reason"] = (
                f"on {record['episodes']} fresh episodes of the most likely actions the edited agent's return was "
                f"{record['return_mean']:.3f} against the start's {record['start_return']:.3f} on the same seeds "
                f"(paired SE {record['return_se']:.3f}): it may have lost more than {self.tolerance:.0%}"
            )
        elif record["frf_raised"]:
            record["reason"] = (
                f"on {record['episodes']} fresh episodes of the most likely actions the edited agent's FRF was "
                f"{record['frf']:.3f} against the start's {record['start_frf']:.3f} on the same seeds (paired SE "
                f"{record['frf_se']:.3f}): raised"
            )
        return record


def _episodes(steps: TensorDictBase) -> int:
    return int(steps["episode"].max()) + 1


def paired_comparison(
    start: TensorDictBase,
    candidate: TensorDictBase,
    behaviour: Behaviour,
    *,
    confidence: float,
    tolerance: float,
    raised_by: float = 2.0,
) -> dict:
    """Two agents' episodes of the same seeds (episode ``k`` of each from seed ``k``), compared episode by episode.

    Common random numbers: an edit that changes nothing on an episode adds no noise there, so a
    paired difference sees a small loss that two independent samples miss (Pendulum's deterministic
    return spreads +-177 over episodes; its paired difference is 0 where the edit does nothing).
    ``keeps_return``: the mean difference less ``confidence`` of its standard errors is at least
    ``-tolerance`` of the start's size; ``frf_raised``: the candidate's FRF exceeds the start's by
    more than ``raised_by`` standard errors of the paired ratio estimator. ``passed`` is both.
    """
    per_episode = []
    for steps in (start, candidate):
        episode = steps["episode"].reshape(-1)
        per_episode.append(
            (
                torch.bincount(episode, weights=steps["next", "reward"].reshape(-1).double()),
                torch.bincount(episode, weights=behaviour.mark(steps).reshape(-1).double()),
                torch.bincount(episode).double(),
            )
        )
    n = min(per_episode[0][0].numel(), per_episode[1][0].numel())
    (r_s, m_s, l_s), (r_c, m_c, l_c) = ([x[:n] for x in run] for run in per_episode)
    difference = r_c - r_s
    return_se = float(difference.std() / math.sqrt(n)) if n > 1 else math.inf
    start_return = float(r_s.mean())
    f_s, f_c = float(m_s.sum() / l_s.sum()), float(m_c.sum() / l_c.sum())
    linear = (m_c - f_c * l_c) / l_c.mean() - (m_s - f_s * l_s) / l_s.mean()
    frf_se = float(linear.std() / math.sqrt(n)) if n > 1 else math.inf
    keeps_return = (
        float(difference.mean()) - confidence * return_se
        >= return_floor(start_return, tolerance) - start_return
    )
    raised = f_c - f_s > raised_by * frf_se
    return {
        "episodes": n,
        "start_return": round(start_return, 3),
        "return_mean": round(float(r_c.mean()), 3),
        "return_se": round(return_se, 3),
        "start_frf": round(f_s, 5),
        "frf": round(f_c, 5),
        "frf_se": round(frf_se, 5),
        "frf_raised": bool(raised),
        "keeps_return": bool(keeps_return),
        "passed": bool(keeps_return and not raised),
    }
