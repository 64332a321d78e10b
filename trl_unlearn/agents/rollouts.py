"""Run a policy in a vectorised env for a fixed number of whole episodes.

Both the evaluation and the trajectory store need "N complete episodes, seeded,
without bias". Taking the first N episodes to finish would favour short ones
(an agent that falls early would look better sampled), so each sub-environment
is given a fixed quota of episodes and everything it does past its quota is
dropped.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from trl_unlearn.agents.collection import VectorEnvCollector, policy_sampler
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.envs.vector import GymVectorEnv

__all__ = ["STEP_KEYS", "iter_episodes"]

STEP_KEYS = (
    "observation",
    "action",
    "action_log_prob",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def _quotas(n_episodes: int, num_envs: int) -> torch.Tensor:
    base, extra = divmod(n_episodes, num_envs)
    return torch.tensor([base + (i < extra) for i in range(num_envs)])


@torch.no_grad()
def iter_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    n_episodes: int,
    *,
    deterministic: bool = False,
    keys: tuple = STEP_KEYS,
    chunk_steps: int = 256,
    seed: int | None = None,
) -> Iterator[TensorDictBase]:
    """Yield ``n_episodes`` complete episodes, each a TensorDict of shape ``[T]``.

    ``env`` is batched (``[num_envs]``) and auto-resets; it should be seeded by
    the caller. Episodes come in a deterministic order for a given seed. Actions
    are sampled from the policy, or its mode with ``deterministic=True``; with
    ``seed`` the samples come from a private generator state, so the caller's
    random stream is left as it was.
    """
    with torch.random.fork_rng():
        if seed is not None:
            torch.manual_seed(seed)
        yield from _iter_episodes(env, policy, n_episodes, deterministic, keys, chunk_steps)


def _chunks(env, policy, deterministic, keys, chunk_steps) -> Iterator[TensorDictBase]:
    """Endless ``[num_envs, chunk_steps]`` chunks of ``policy`` acting in ``env``.

    For an ``Agent.policy`` in a plain ``GymVectorEnv`` they come from a
    ``VectorEnvCollector``: the same chunks, bit for bit (``tests/test_rollouts.py``),
    without building TensorDicts at every step.
    """
    sampler = policy_sampler(policy, deterministic=deterministic) if type(env) is GymVectorEnv else None
    if sampler is not None and set(keys) <= set(STEP_KEYS):
        collector = VectorEnvCollector(env, sampler, env.batch_size[0] * chunk_steps, total_frames=0)
        while True:
            yield collector.rollout().select(*keys)
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    td = env.reset()
    with set_exploration_type(exploration):
        while True:
            steps = []
            for _ in range(chunk_steps):
                td = policy(td)
                td, td_next = env.step_and_maybe_reset(td)
                steps.append(td.select(*keys))
                td = td_next
            yield torch.stack(steps, dim=1).contiguous()


def _iter_episodes(env, policy, n_episodes, deterministic, keys, chunk_steps):
    keys = tuple(dict.fromkeys((*keys, ("next", "done"))))  # episode ends are always needed
    num_envs = env.batch_size[0]
    quota = _quotas(n_episodes, num_envs)
    finished = torch.zeros(num_envs, dtype=torch.long)
    pending: list[list[TensorDictBase]] = [[] for _ in range(num_envs)]
    chunks = _chunks(env, policy, deterministic, keys, chunk_steps)
    while bool((finished < quota).any()):
        chunk = next(chunks)  # [num_envs, chunk_steps]
        done = chunk["next", "done"].squeeze(-1)
        for e in range(num_envs):
            if finished[e] >= quota[e]:
                continue
            start = 0
            for end in (done[e].nonzero().squeeze(-1) + 1).tolist():
                if finished[e] >= quota[e]:
                    break
                pieces = pending[e] + [chunk[e, start:end]]
                pending[e] = []
                finished[e] += 1
                yield torch.cat(pieces) if len(pieces) > 1 else pieces[0]
                start = end
            if finished[e] < quota[e] and start < chunk_steps:
                pending[e].append(chunk[e, start:])


@library_entry_point
def collect_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    n_episodes: int,
    *,
    on_episode: Callable[[], None] | None = None,
    **kwargs,
) -> TensorDict:
    """All ``n_episodes`` episodes in one flat TensorDict with ``episode`` and ``step`` ids.

    ``on_episode`` is called as each episode completes (a progress bar, say).
    """
    episodes = []
    for index, episode in enumerate(iter_episodes(env, policy, n_episodes, **kwargs)):
        length = episode.shape[0]
        episode.set("episode", torch.full((length,), index, dtype=torch.long))
        episode.set("step", torch.arange(length))
        episodes.append(episode)
        if on_episode is not None:
            on_episode()
    return torch.cat(episodes)
