"""TorchRL environments from a Gymnasium id, vectorised in one process.

A ``gymnasium.vector.SyncVectorEnv`` with same-step autoreset steps CartPole about
five times faster than a single ``GymEnv`` on a 2-core machine, and ``ParallelEnv``
is slower than serial there (measured, see ``benchmarks/RESULTS.md``).
``GymVectorEnv`` is a TorchRL ``EnvBase`` over such a vector env. TorchRL's
``GymWrapper`` does the same job generically (info-dict readers, spec discovery,
a ``VecGymEnvTransform`` for the autoreset); this one reads the arrays straight
into tensors, which takes a 2,048-frame ``Collector`` batch from 0.314 to 0.196 s
(``benchmarks/bench_pretrain_parts.py``), and every stage that steps an env
(pre-training, the trajectory store, evaluation) runs on it. Same-step autoreset keeps the final
observation of an episode in ``("next", "observation")`` and starts the next
episode on the following step, which is what GAE and the region mask need.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from functools import cache

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from trl_unlearn.common.errors import UserError
from trl_unlearn.common.validation import check_count
from trl_unlearn.envs.gridworlds import register_rooms

register_rooms()

__all__ = ["EnvSpec", "GymVectorEnv", "env_spec", "make_env"]


@dataclass(frozen=True)
class EnvSpec:
    """What the library needs to know of an environment before building it."""

    env_id: str
    obs_dim: int
    n_actions: int | None
    """the number of actions of a ``Discrete`` env; None for a ``Box`` action"""
    max_episode_steps: int | None
    action_low: tuple[float, ...] | None = None
    """a ``Box`` action's lower bounds, one per dimension; None for a ``Discrete`` env"""
    action_high: tuple[float, ...] | None = None
    policy_inputs: int | None = None
    """how many leading observation entries the agent learns from (a gridworld's: what it sees),
    the rest being features for behaviours; None: all of them"""

    @property
    def continuous(self) -> bool:
        """Whether the action is a ``Box`` (a vector of reals) rather than one of ``n_actions``."""
        return self.n_actions is None

    @property
    def action_dim(self) -> int:
        """The size of a ``Box`` action (1 for a ``Discrete`` env's index)."""
        return len(self.action_low) if self.action_low is not None else 1


def _make_gym(env_id: str) -> gym.Env:
    if env_id.startswith(("MiniGrid-", "BabyAI-")):
        with contextlib.suppress(ImportError):
            import minigrid  # noqa: F401  (registers MiniGrid's own ids, to be refused by name below)
    try:
        return gym.make(env_id)
    except gym.error.NameNotFound as error:
        raise UserError(
            f"unknown Gymnasium environment id {env_id!r} ({error}); check env.id, "
            "or install and import the package that registers it"
        ) from None
    except gym.error.DependencyNotInstalled as error:
        raise UserError(_missing_package(env_id, error)) from None
    except gym.error.Error as error:
        raise UserError(f"cannot build Gymnasium environment {env_id!r}: {error}; check env.id") from None
    except ImportError as error:
        raise UserError(_missing_package(env_id, error)) from None


def _missing_package(env_id: str, error: Exception) -> str:
    if "mujoco" in str(error).lower():
        return (
            f"{env_id} is a MuJoCo env and MuJoCo is not installed; install the extra: "
            "pip install -c constraints.txt 'trl_unlearn[mujoco]'"
        )
    if "minigrid" in str(error).lower():
        return (
            f"{env_id} is a MiniGrid room and MiniGrid is not installed; install the extra: "
            "pip install -c constraints.txt 'trl_unlearn[minigrid]'"
        )
    return (
        f"Gymnasium environment {env_id!r} needs a package that is missing ({error}); "
        "install it (LunarLander needs gymnasium[box2d])"
    )


@cache
def env_spec(env_id: str) -> EnvSpec:
    """Check that ``env_id`` has a flat Box observation and a Discrete or bounded flat Box action."""
    env = _make_gym(env_id)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if env_id.startswith("MiniGrid-") and isinstance(obs_space, gym.spaces.Dict):
            raise UserError(
                f"{env_id} has MiniGrid's Dict observation; use env=empty8x8, env=fourrooms or env=doorkey "
                "(ids MiniGridFlat-*, trl_unlearn.envs.gridworlds)"
            )
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise UserError(
                f"{env_id} has observation space {obs_space}; trl_unlearn needs a flat Box "
                "observation (wrap the env with gymnasium.wrappers.FlattenObservation)"
            )
        max_steps = env.spec.max_episode_steps if env.spec is not None else None
        if isinstance(act_space, gym.spaces.Discrete):
            try:
                policy_inputs = env.get_wrapper_attr("policy_inputs")
            except AttributeError:
                policy_inputs = None
            return EnvSpec(
                env_id, int(obs_space.shape[0]), int(act_space.n), max_steps, policy_inputs=policy_inputs
            )
        bounded = (
            isinstance(act_space, gym.spaces.Box)
            and len(act_space.shape) == 1
            and bool(np.isfinite(act_space.low).all() and np.isfinite(act_space.high).all())
        )
        if not bounded:
            raise UserError(
                f"{env_id} has action space {act_space}; trl_unlearn's agents need a Discrete action or a "
                "flat Box action with finite bounds (wrap the env with gymnasium.wrappers.RescaleAction)"
            )
        low, high = (tuple(float(v) for v in bound) for bound in (act_space.low, act_space.high))
        return EnvSpec(env_id, int(obs_space.shape[0]), None, max_steps, low, high)
    finally:
        env.close()


class GymVectorEnv(EnvBase):
    """A batched TorchRL env over a same-step-autoreset ``SyncVectorEnv``.

    Batch size ``[num_envs]``; entries ``observation``, ``action`` (an integer, or a
    float vector for a ``Box`` action),
    ``reward``, ``done``, ``terminated`` and ``truncated`` as ``GymWrapper`` writes
    them, so it is a drop-in for ``GymWrapper(vector_env, categorical_action_encoding=True)``,
    down to the random streams: ``set_seed(s)`` resets the sub-environments with
    seeds ``s, s + 1, ...`` the way ``GymWrapper.set_seed`` does. When a
    sub-environment's episode ends, ``("next", "observation")`` holds its final
    observation and the reset that follows (``maybe_reset``) hands out the first
    observation of its next episode, which the vector env has already produced.
    """

    def __init__(self, vector_env: SyncVectorEnv):
        if vector_env.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError(
                "GymVectorEnv needs a vector env built with autoreset_mode=AutoresetMode.SAME_STEP"
            )
        num_envs = vector_env.num_envs
        super().__init__(batch_size=torch.Size([num_envs]))
        self.vector_env = vector_env
        space = vector_env.single_observation_space
        self._obs_dtype = torch.from_numpy(np.zeros((), dtype=space.dtype)).dtype
        self.observation_spec = Composite(
            observation=Bounded(
                low=torch.as_tensor(np.broadcast_to(space.low, (num_envs, *space.shape)).copy()),
                high=torch.as_tensor(np.broadcast_to(space.high, (num_envs, *space.shape)).copy()),
                shape=(num_envs, *space.shape),
                dtype=self._obs_dtype,
            ),
            shape=self.batch_size,
        )
        action_space = vector_env.single_action_space
        if isinstance(action_space, gym.spaces.Discrete):
            self.action_spec = Categorical(int(action_space.n), shape=(num_envs,))
        else:
            self.action_spec = Bounded(
                low=torch.as_tensor(
                    np.broadcast_to(action_space.low, (num_envs, *action_space.shape)).copy()
                ),
                high=torch.as_tensor(
                    np.broadcast_to(action_space.high, (num_envs, *action_space.shape)).copy()
                ),
                shape=(num_envs, *action_space.shape),
                dtype=torch.float32,
            )
        self.reward_spec = Unbounded(shape=(num_envs, 1), dtype=torch.float32)
        self.done_spec = Composite(
            {
                key: Categorical(2, shape=(num_envs, 1), dtype=torch.bool)
                for key in ("done", "terminated", "truncated")
            },
            shape=self.batch_size,
        )
        self._next_obs: torch.Tensor | None = None  # the vector env's latest observations
        self._seed_on_reset: int | None = None

    def as_observation(self, array: np.ndarray) -> torch.Tensor:
        """The vector env's observation array as this env's observation tensor."""
        return torch.as_tensor(array, dtype=self._obs_dtype)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        # Same-step autoreset: the vector env reset the sub-envs whose episodes
        # ended, and their new first observations are already here. When every
        # sub-env ended at once, GymWrapper resets the vector env a second time;
        # so does this env, so that agents and data made with GymWrapper reproduce.
        if mask is not None and not bool(mask.all()) and self._next_obs is not None:
            observation = self._next_obs
        else:
            seed, self._seed_on_reset = self._seed_on_reset, None
            array, _ = self.vector_env.reset(seed=seed)
            observation = self.as_observation(array)
        flags = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict._new_unsafe(
            {
                "observation": observation,
                "done": flags,
                "terminated": flags.clone(),
                "truncated": flags.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().numpy()
        array, reward, terminated, truncated, info = self.vector_env.step(action)
        self._next_obs = self.as_observation(array)
        done = terminated | truncated
        if done.any():
            array = array.copy()
            array[done] = np.stack(info["final_obs"][done])
        n = self.batch_size[0]
        return TensorDict._new_unsafe(
            {
                "observation": self.as_observation(array),
                "reward": torch.as_tensor(reward, dtype=torch.float32).view(n, 1),
                "done": torch.as_tensor(done).view(n, 1),
                "terminated": torch.as_tensor(terminated).view(n, 1),
                "truncated": torch.as_tensor(truncated).view(n, 1),
            },
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed: int | None) -> None:
        # As GymWrapper does on gymnasium: seeding is a reset with that seed.
        self._seed_on_reset = seed
        self.reset()

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.vector_env.close()
        super().close(raise_if_closed=raise_if_closed)


def make_env(env_id: str, num_envs: int, seed: int | None = None) -> GymVectorEnv:
    """A batched TorchRL env of ``num_envs`` copies of ``env_id``.

    The batch size is ``[num_envs]``; with ``seed`` the sub-environments are
    seeded ``seed, seed + 1, ...`` at the first reset.
    """
    env_spec(env_id)  # fail early, with a clear message, on a bad id or space
    check_count("num_envs", num_envs, "pass how many copies of the env to step together, such as 8")
    vector_env = SyncVectorEnv([lambda: gym.make(env_id)] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    env = GymVectorEnv(vector_env)
    if seed is not None:
        env.set_seed(seed)
    return env
