"""Forget-region fraction, return and where the agent spends its time.

FRF is the number of in-region steps over all steps of the evaluation episodes,
counting the observation the agent acted on at each step (the terminal
observation, on which no action is taken, is excluded). Its standard error is
the ratio estimator's, with episodes as the independent units: steps within an
episode are strongly correlated, so a per-step binomial error would be far too
small.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from trl_unlearn.envs import make_env
from trl_unlearn.regions import Region
from trl_unlearn.rollouts import collect_episodes
from trl_unlearn.threads import library_entry_point

__all__ = ["EvalResult", "episode_statistics", "evaluate"]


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
    # Kept for the plots, not for metrics.json.
    observations: torch.Tensor | None = field(default=None, repr=False)
    returns: torch.Tensor | None = field(default=None, repr=False)
    episode_frf: torch.Tensor | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        out = asdict(self)
        for key in ("observations", "returns", "episode_frf"):
            out.pop(key)
        return out


def episode_statistics(steps: TensorDictBase, region: Region, mode: str) -> EvalResult:
    """Statistics of a flat TensorDict of whole episodes (``episode`` ids, ``observation``, reward)."""
    episode = steps["episode"]
    n = int(episode.max()) + 1
    observation = steps["observation"]
    in_region = region(observation).float()
    reward = steps["next", "reward"].reshape(-1).double()
    lengths = torch.bincount(episode, minlength=n).double()
    in_counts = torch.bincount(episode, weights=in_region.double(), minlength=n)
    returns = torch.bincount(episode, weights=reward, minlength=n)
    frf = float(in_counts.sum() / lengths.sum())
    if n > 1:
        residual = in_counts - frf * lengths
        frf_se = math.sqrt(float((residual**2).sum()) / (n * (n - 1))) / float(lengths.mean())
    else:
        frf_se = float("nan")
    return EvalResult(
        return_mean=float(returns.mean()),
        return_std=float(returns.std(unbiased=False)),
        frf=frf,
        frf_se=frf_se,
        obs_mean=[float(v) for v in observation.double().mean(0)],
        episodes=n,
        length_mean=float(lengths.mean()),
        mode=mode,
        observations=observation,
        returns=returns,
        episode_frf=in_counts / lengths,
    )


@library_entry_point
def evaluate(
    policy: TensorDictModuleBase,
    env_id: str,
    region: Region,
    *,
    episodes: int = 100,
    seed: int = 0,
    deterministic: bool = False,
    max_parallel: int = 100,
    warn_unvisited: bool = True,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``policy`` and measure FRF and return.

    Episodes run side by side in one vectorised env (up to ``max_parallel`` at a
    time), so an evaluation costs about as many policy calls as its longest
    episodes have steps. A region the policy never enters gets a warning (the
    CLI refuses such a region before unlearning); ``warn_unvisited=False`` is for
    callers that expect an FRF of 0, after unlearning.
    """
    env = make_env(env_id, min(episodes, max_parallel), seed=seed)
    try:
        steps = collect_episodes(
            env,
            policy,
            episodes,
            deterministic=deterministic,
            seed=seed,
            keys=("observation", ("next", "reward"), ("next", "done")),
        )
    finally:
        env.close()
    result = episode_statistics(steps, region, "deterministic" if deterministic else "sampled")
    if warn_unvisited and result.frf == 0:
        warnings.warn(
            f"the policy never entered region {region.expr!r} in {episodes} episodes (FRF 0): before "
            "unlearning there is nothing to unlearn there, and the CLI refuses such a region; check the region",
            UserWarning,
            stacklevel=2,
        )
    return result
