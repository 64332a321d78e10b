"""TorchRL environments from a Gymnasium id, vectorised in one process.

``GymWrapper`` over a ``gymnasium.vector.SyncVectorEnv`` with same-step autoreset
steps CartPole about five times faster than a single ``GymEnv`` on a 2-core
machine, and ``ParallelEnv`` is slower than serial there (measured, see
``benchmarks/RESULTS.md``). Same-step autoreset keeps the final observation of an
episode in ``("next", "observation")`` and starts the next episode on the
following step, which is what GAE and the region mask need.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cache

import gymnasium as gym
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torchrl.envs import GymWrapper

from trl_unlearn.errors import UserError

__all__ = ["EnvSpec", "env_spec", "make_env"]

# TorchRL logs an INFO line on every wrapper build (info-dict spec discovery).
logging.getLogger("torchrl").setLevel(logging.WARNING)


@dataclass(frozen=True)
class EnvSpec:
    """What the library needs to know of an environment before building it."""

    env_id: str
    obs_dim: int
    n_actions: int
    max_episode_steps: int | None


def _make_gym(env_id: str) -> gym.Env:
    try:
        return gym.make(env_id)
    except gym.error.NameNotFound as error:
        raise UserError(
            f"unknown Gymnasium environment id {env_id!r} ({error}); check env.id, "
            "or install and import the package that registers it"
        ) from None
    except gym.error.Error as error:
        raise UserError(f"cannot build Gymnasium environment {env_id!r}: {error}; check env.id") from None
    except ImportError as error:
        raise UserError(
            f"Gymnasium environment {env_id!r} needs a package that is missing ({error}); "
            "install it (LunarLander needs gymnasium[box2d])"
        ) from None


@cache
def env_spec(env_id: str) -> EnvSpec:
    """Check that ``env_id`` has a flat Box observation and a Discrete action."""
    env = _make_gym(env_id)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise UserError(
                f"{env_id} has observation space {obs_space}; trl_unlearn needs a flat Box "
                "observation (wrap the env with gymnasium.wrappers.FlattenObservation)"
            )
        if not isinstance(act_space, gym.spaces.Discrete):
            raise UserError(
                f"{env_id} has action space {act_space}; trl_unlearn's agents need a Discrete "
                "action (bring your own actor through the Python API for other spaces)"
            )
        max_steps = env.spec.max_episode_steps if env.spec is not None else None
        return EnvSpec(env_id, int(obs_space.shape[0]), int(act_space.n), max_steps)
    finally:
        env.close()


def make_env(env_id: str, num_envs: int, seed: int | None = None) -> GymWrapper:
    """A batched TorchRL env of ``num_envs`` copies of ``env_id``, integer actions.

    The batch size is ``[num_envs]``; with ``seed`` the sub-environments are
    seeded ``seed, seed + 1, ...`` at the first reset.
    """
    env_spec(env_id)  # fail early, with a clear message, on a bad id or space
    vector_env = SyncVectorEnv([lambda: gym.make(env_id)] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    env = GymWrapper(vector_env, categorical_action_encoding=True)
    if seed is not None:
        env.set_seed(seed)
    return env
