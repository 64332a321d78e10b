"""Forget-region fraction, how many episodes show the behaviour, return, and where the agent spends its time.

FRF is the number of marked steps over all steps of the evaluation episodes, a step
being the observation the agent acted on and its action (the terminal observation, on
which no action is taken, is excluded); for a region, the steps whose observation lies
in it. The episode rate is the share of episodes with at least one marked step. FRF's
standard error is the ratio estimator's, with episodes as the independent units: steps
within an episode are strongly correlated, so a per-step binomial error would be far too
small. The episode rate's is the binomial one over episodes.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, set_exploration_type

from trl_unlearn.agents.agent import Agent, check_agent_fits
from trl_unlearn.agents.rollouts import collect_episodes
from trl_unlearn.behaviours.language import Behaviour, Region, as_behaviour, behaviour_statistics
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import check_count
from trl_unlearn.envs.gridworlds import ROOMS
from trl_unlearn.envs.vector import env_spec, make_env

__all__ = ["EvalResult", "check_policy_fits", "episode_statistics", "evaluate"]


@dataclass
class EvalResult:
    return_mean: float
    return_std: float
    frf: float
    frf_se: float
    obs_mean: list[float]
    episodes: int
    length_mean: float
    mode: str
    episode_rate: float = float("nan")
    """the share of episodes showing the behaviour at least once"""
    episode_rate_se: float = float("nan")
    success_rate: float = float("nan")
    """a gridworld's: the share of episodes that reached the goal (a positive return); NaN elsewhere"""
    success_rate_se: float = float("nan")
    # Kept for the plots, not for metrics.json.
    observations: torch.Tensor | None = field(default=None, repr=False)
    returns: torch.Tensor | None = field(default=None, repr=False)
    episode_frf: torch.Tensor | None = field(default=None, repr=False)

    def __str__(self) -> str:
        actions = "sampled actions" if self.mode == "sampled" else "the most likely actions"
        se = math.sqrt(self.episodes) or 1.0
        text = (
            f"FRF {self.frf:.3f} ±{self.frf_se:.3f}, return {self.return_mean:.1f} ±{self.return_std / se:.1f} "
            f"over {self.episodes} episodes of {actions}"
        )
        if not math.isnan(self.episode_rate):
            text += f"; {self.episode_rate:.0%} of them show the behaviour"
        if not math.isnan(self.success_rate):
            text += f"; {self.success_rate:.0%} reached the goal"
        return text

    def to_dict(self) -> dict:
        out = asdict(self)
        for key in ("observations", "returns", "episode_frf"):
            out.pop(key)
        if math.isnan(self.success_rate):  # not a gridworld: there is no goal to count
            out.pop("success_rate")
            out.pop("success_rate_se")
        return out


def episode_statistics(steps: TensorDictBase, region: Behaviour | Region, mode: str) -> EvalResult:
    """Statistics of a flat TensorDict of whole episodes (``episode`` and ``step`` ids,
    ``observation``, the action where the behaviour reads it, and the reward)."""
    episode = steps["episode"]
    n = int(episode.max()) + 1
    observation = steps["observation"]
    marks = as_behaviour(region).mark(steps)
    stats = behaviour_statistics(marks, episode)
    reward = steps["next", "reward"].reshape(-1).double()
    lengths = torch.bincount(episode, minlength=n).double()
    returns = torch.bincount(episode, weights=reward, minlength=n)
    return EvalResult(
        return_mean=float(returns.mean()),
        return_std=float(returns.std(unbiased=False)),
        frf=stats["frf"],
        frf_se=stats["frf_se"],
        obs_mean=[float(v) for v in observation.double().mean(0)],
        episodes=n,
        length_mean=float(lengths.mean()),
        mode=mode,
        episode_rate=stats["episode_rate"],
        episode_rate_se=stats["episode_rate_se"],
        observations=observation,
        returns=returns,
        episode_frf=torch.bincount(episode, weights=marks.double(), minlength=n) / lengths,
    )


@library_entry_point
def evaluate(
    policy: TensorDictModuleBase | Agent,
    env_id: str,
    region: Behaviour | Region | str,
    *,
    episodes: int = 100,
    seed: int = 0,
    deterministic: bool = False,
    max_parallel: int = 100,
    warn_unvisited: bool = True,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``policy`` and measure FRF, the episode rate and return.

    ``region`` is a :class:`~trl_unlearn.behaviours.language.Behaviour`, a
    :class:`~trl_unlearn.behaviours.language.Region`, or an expression in the behaviour language
    (with ``env_id``'s named features).

    Episodes run side by side in one vectorised env (up to ``max_parallel`` at a
    time), so an evaluation costs about as many policy calls as its longest
    episodes have steps. A region the policy never enters gets a warning (the
    CLI refuses such a region before unlearning); ``warn_unvisited=False`` is for
    callers that expect an FRF of 0, after unlearning.
    """
    if not isinstance(policy, Agent | TensorDictModuleBase):
        raise UserError(f"evaluate() takes an Agent or a TensorDict policy, got {type(policy).__name__}")
    if not isinstance(env_id, str):
        raise UserError(f"evaluate() takes env_id as a Gymnasium id (a str), got {type(env_id).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise UserError(f"evaluate() takes seed as a whole number in [0, 2**32), got {seed!r}")
    check_count("episodes", episodes, "an evaluation needs at least one episode")
    check_count("max_parallel", max_parallel, "at least one episode runs at a time")
    spec = env_spec(env_id)  # an unknown id is named as such before the behaviour reads its features
    if isinstance(policy, Agent):  # what load_agent gives: its policy is what runs
        check_agent_fits(policy, env_id, spec.obs_dim)
        policy = policy.policy
    region = as_behaviour(region, env_id=env_id)
    keys = ("observation", "action") if region.reads_action else ("observation",)
    env = make_env(env_id, min(episodes, max_parallel), seed=seed)
    try:
        check_policy_fits(policy, env_id)
        steps = collect_episodes(
            env,
            policy,
            episodes,
            deterministic=deterministic,
            seed=seed,
            keys=(*keys, ("next", "reward"), ("next", "done")),
        )
    finally:
        env.close()
    result = episode_statistics(steps, region, "deterministic" if deterministic else "sampled")
    if env_id in ROOMS:
        # MiniGrid pays only on reaching the goal, 1 - 0.9 * steps / max_steps > 0.
        success = float((result.returns > 0).double().mean())
        result.success_rate = success
        result.success_rate_se = (
            math.sqrt(success * (1 - success) / result.episodes) if result.episodes > 1 else math.nan
        )
    if warn_unvisited and result.frf == 0:
        warnings.warn(
            f"the policy never {'entered region' if region.observation_only else 'showed'} {region.expr!r} "
            f"in {episodes} episodes (FRF 0): before "
            "unlearning there is nothing to unlearn there, and the CLI refuses such a region; check the region",
            UserWarning,
            stacklevel=2,
        )
    return result


@torch.no_grad()
def check_policy_fits(policy: TensorDictModuleBase, env_id: str) -> None:
    """One line, before any episode, for a policy that cannot read the env's observations (another env's),
    or whose actions the env cannot take (a ``Box`` actor on a ``Discrete`` env or the reverse): the env
    itself would stop on an assertion."""
    spec = env_spec(env_id)
    probe = TensorDict({"observation": torch.zeros(1, spec.obs_dim)}, [1])
    # The probe must not move the random stream the evaluation's episodes draw from.
    try:
        with torch.random.fork_rng(devices=[]), set_exploration_type(ExplorationType.DETERMINISTIC):
            action = policy(probe).get("action")
    except (RuntimeError, ValueError, KeyError, IndexError, TypeError) as error:
        # A policy of another env: its layers (or its observation scale) have another size than these observations.
        reason = " ".join(str(error).split())[:200]
        raise UserError(
            f"the policy does not take {env_id}'s observations ({spec.obs_dim} numbers): on a zero observation "
            f"it failed with {type(error).__name__}: {reason}; use a policy trained on {env_id}"
        ) from None
    if not isinstance(action, torch.Tensor):
        raise UserError(
            f"the policy wrote no action tensor for {env_id}'s observation; give a TensorDict policy that "
            "writes \"action\" (an Agent's .policy)"
        )
    if spec.continuous == action.is_floating_point():
        return
    kind, wanted = ("real vectors", f"one of {spec.n_actions} actions") if action.is_floating_point() else (
        "whole numbers", f"a vector of {spec.action_dim} reals"
    )  # fmt: skip
    raise UserError(
        f"the policy's actions are {kind}, and {env_id} takes {wanted}; evaluate it on the env it was trained on"
    )
