"""Artefacts: what a run reads from disk and writes to it, named by content and written safely.

- Fingerprints: every cached artefact (an agent, a trajectory store, a baseline) is
  named by a short hash of the settings that decide its content, so a cache is reused
  only when it matches, and each one's own record is checked against its name.
- Caches: :func:`get_agent` (given, shipped, cached or trained now),
  :func:`get_trajectories` (given, cached or collected now) and :func:`random_return`
  (the zero of retain stability), shared by the pipeline and the audits.
- Atomic writes: a file is written beside its target and renamed over it, so a crash
  leaves the old file or the new one, never half of one (agent files: ``agents.atomic_save``).
- One writer per artefact: an agent or a store in the cache is made by whichever
  process needs it first. :func:`writer_lock` makes that one process at a time: a
  second one waits, then finds the finished artefact and reuses it, instead of
  training from the first one's live checkpoint or overwriting what it saved. The
  lock is an ``flock`` on a ``<artefact>.lock`` file (``filelock``); the kernel
  releases it when its holder dies, so a killed run never leaves a lock that blocks the next.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import importlib.metadata
import json
import logging
import math
import os
import platform
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from filelock import FileLock, Timeout
from tensordict.nn import TensorDictModule, TensorDictModuleBase

from trl_unlearn._version import __version__
from trl_unlearn.agents.agent import Agent, load_agent, make_agent, new_agent, save_agent, unsound
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.agents.training import PPOConfig, set_aside_checkpoint, train_ppo
from trl_unlearn.behaviours.language import Region
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.envs.vector import EnvSpec, env_spec, make_env
from trl_unlearn.store.trajectories import REWARD_BOUND, collect_trajectories, load_trajectories

__all__ = [
    "SHIPPED_AGENTS",
    "agent_file",
    "agent_filename",
    "agent_fingerprint",
    "check_cache_dir",
    "default_cache_dir",
    "env_packages",
    "fingerprint",
    "get_agent",
    "get_trajectories",
    "load_shipped_agent",
    "pretrain",
    "random_return",
    "random_return_record",
    "remove_stale_temporaries",
    "run_folder_lock",
    "train_agent",
    "write_curve",
    "write_json",
    "writer_lock",
]

log = logging.getLogger("trl_unlearn")

SHIPPED_AGENTS = Path(__file__).parents[1] / "pretrained"
SHIPPED_RANDOM_RETURNS = SHIPPED_AGENTS / "random_returns.json"


def default_cache_dir() -> Path:
    return Path(os.environ.get("TRL_UNLEARN_CACHE", "~/.cache/trl_unlearn")).expanduser()


def fingerprint(config: dict[str, Any]) -> str:
    """A short stable hash of the settings that decide an artefact's content."""
    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


# --- atomic writes ----------------------------------------------------------------


@contextmanager
def _replacing(path: Path):
    """A temporary file beside ``path``, renamed over it on success and removed on failure.

    Its name is unique, so two writers never write into each other's file, and a
    write that fails (a full disk) leaves neither half a file nor a temporary.
    """
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as error:
        tmp.unlink(missing_ok=True)
        if error.filename is None:  # a failed write names no file: this is the one that failed
            raise OSError(error.errno, error.strerror, str(path)) from error
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def record_hash(metrics: dict) -> str:
    """The sha256 of a run's metrics (all but ``record_hash`` itself), as a rerun reads them back."""
    body = {key: value for key, value in metrics.items() if key != "record_hash"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def write_json(data: dict, path: Path) -> None:
    """Write JSON atomically: a temporary file renamed into place."""
    with _replacing(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def write_curve(rows: list[dict], path: Path) -> None:
    """Write a run's curve (one row per point) as CSV, atomically; nothing for an empty curve."""
    if not rows:
        return
    with _replacing(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


# --- caches and locks -------------------------------------------------------------


def _unwritable(folder: Path, error: OSError) -> UserError:
    return UserError(
        f"cache folder {folder} is not usable ({error.strerror or error}); point TRL_UNLEARN_CACHE "
        "or cache_dir= at a writable folder"
    )


def check_cache_dir(cache_dir: Path) -> None:
    """Create ``cache_dir`` if it is missing; :class:`UserError` if it is a file or cannot be made."""
    if cache_dir.exists() and not cache_dir.is_dir():
        raise UserError(
            f"cache folder {cache_dir} is a file, not a folder; point TRL_UNLEARN_CACHE or cache_dir= at a folder"
        )
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise _unwritable(cache_dir, error) from None


@contextmanager
def writer_lock(target: Path, doing: str) -> Iterator[None]:
    """Hold the lock of the artefact at ``target`` (``doing`` says what for, in the log line of a waiter)."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        lock = FileLock(target.parent / f"{target.name}.lock")
        try:
            lock.acquire(timeout=0)
        except Timeout:
            log.info("waiting for another process %s %s", doing, target)
            lock.acquire()
    except OSError as error:
        raise _unwritable(target.parent, error) from None
    try:
        yield
    finally:
        lock.release()


RUN_FOLDER_LOCK = ".trl_unlearn.lock"


@contextmanager
def run_folder_lock(folder: Path) -> Iterator[None]:
    """Hold ``folder`` for a whole run: a second run into it waits until the first has ended.

    Two runs writing one folder leave one's ``metrics.json`` beside the other's config;
    waiting, the second one clears the first one's outputs before it starts.
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = FileLock(folder / RUN_FOLDER_LOCK)
        try:
            lock.acquire(timeout=0)
        except Timeout:
            log.info("waiting for another run writing into %s to end (one run per folder)", folder)
            lock.acquire()
    except OSError as error:
        raise UserError(
            f"run folder {folder} is not usable ({error.strerror or error}); point hydra.run.dir at a writable folder"
        ) from None
    try:
        yield
    finally:
        lock.release()


def remove_stale_temporaries(target: Path) -> None:
    """Remove what writers of ``target`` killed mid-write left beside it (``.<name>.*.tmp``).

    Call it holding :func:`writer_lock` of ``target``: nobody else is writing them then.
    """
    for tmp in target.parent.glob(f".{target.name}.*.tmp"):
        log.info("removing %s, left by an interrupted writer", tmp)
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)


# --- agents -------------------------------------------------------------------------


def agent_fingerprint(env_id: str, seed: int, ppo: PPOConfig, hidden: int = 64) -> str:
    settings = asdict(ppo)
    # Every agent trained before PPOConfig.compile existed is an eager one: leaving
    # the eager default out of the hash keeps their names, the shipped agents' among them.
    if not settings["compile"]:
        del settings["compile"]
    return fingerprint({"env_id": env_id, "seed": seed, "ppo": settings, "hidden": hidden})


def agent_filename(env_id: str, seed: int, ppo: PPOConfig) -> str:
    return f"{env_id}-seed{seed}-{agent_fingerprint(env_id, seed, ppo)}.pt"


def pretrain(
    env_id: str,
    ppo: PPOConfig,
    seed: int,
    path: Path,
    *,
    progress: bool = True,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = 50_000,
) -> Agent:
    """Train a PPO agent from scratch and save it, with what made it, at ``path``.

    With ``checkpoint_path``, training checkpoints every ``checkpoint_every``
    frames and resumes from a checkpoint it finds there.
    """
    spec = env_spec(env_id)
    torch.manual_seed(seed)
    agent = new_agent(spec)
    env = make_env(env_id, ppo.num_envs)
    result = train_ppo(
        agent,
        env,
        ppo,
        seed=seed,
        progress=progress,
        checkpoint_path=checkpoint_path,
        checkpoint_every=checkpoint_every,
        description=f"pretrain {env_id} seed {seed}",
        update_observation_scale=True,
    )
    env.close()
    problem = unsound(agent)
    if problem is not None:
        # Never a broken agent in the cache: a checkpoint that led here (resumed from, or written on the way)
        # is set aside, so that the rerun trains from the start.
        aside = None
        if checkpoint_path is not None and Path(checkpoint_path).is_file():
            aside = set_aside_checkpoint(
                Path(checkpoint_path), f"training from it ended in an unusable agent: {problem}"
            )
        raise UserError(
            f"pretraining {env_id} seed {seed} ended with an unusable agent ({problem}), so nothing was saved"
            + (f"; its checkpoint was set aside as {aside}; rerun to train from the start" if aside else "")
            + "; if it happens again from the start, lower agent.lr"
        )
    agent.metadata.update(
        seed=seed,
        ppo=asdict(ppo),
        fingerprint=agent_fingerprint(env_id, seed, ppo),
        env_steps=result.env_steps,
        gradient_steps=result.gradient_steps,
        wall_time_s=round(result.wall_time_s, 1),
        library_version=__version__,
        torch_version=str(torch.__version__),
        machine=platform.machine(),
    )
    save_agent(agent, path)
    if checkpoint_path is not None:
        Path(checkpoint_path).unlink(missing_ok=True)
    return agent


def _load_cached_agent(path: Path, env_id: str, expected: str) -> Agent:
    spec = env_spec(env_id)
    agent = load_agent(
        path, env_id=env_id, obs_dim=spec.obs_dim, n_actions=spec.n_actions, policy_inputs=spec.policy_inputs
    )
    if agent.metadata.get("fingerprint") != expected:
        # The name promises settings the file's own record contradicts.
        raise UserError(
            f"cached agent {path} was made with other settings (fingerprint "
            f"{agent.metadata.get('fingerprint')}, expected {expected}); delete it to retrain"
        )
    return agent


def train_agent(
    env_id: str,
    ppo: PPOConfig,
    seed: int,
    target: Path,
    *,
    progress: bool = True,
    checkpoint_every: int = 50_000,
) -> Agent:
    """The agent at ``target``, trained now unless it is there, one process at a time.

    A process that finds another one training it waits, then reuses the agent
    that one saved; a checkpoint is only ever resumed by the lock's holder.
    """
    with writer_lock(target, "training"):
        if target.is_file():
            log.info("reusing %s, trained by another process", target)
            return _load_cached_agent(target, env_id, agent_fingerprint(env_id, seed, ppo))
        checkpoint = target.with_suffix(".ckpt")
        remove_stale_temporaries(target)
        remove_stale_temporaries(checkpoint)
        return pretrain(
            env_id,
            ppo,
            seed,
            target,
            progress=progress,
            checkpoint_path=checkpoint,
            checkpoint_every=checkpoint_every,
        )


def agent_file(
    env_id: str, ppo: PPOConfig, seed: int, *, cache_dir: Path, path: str | None = None
) -> Path | None:
    """The file :func:`get_agent` would load (given, shipped or cached), or None where it would train one."""
    if path:
        return Path(path)
    name = agent_filename(env_id, seed, ppo)
    return next(
        (
            candidate
            for candidate in (SHIPPED_AGENTS / name, cache_dir / "agents" / name)
            if candidate.is_file()
        ),
        None,
    )


def get_agent(
    env_id: str, ppo: PPOConfig, seed: int, *, cache_dir: Path, path: str | None = None, progress: bool = True
) -> tuple[Agent, Path]:
    """The agent for (env, seed, PPO settings): given, shipped, cached, or trained now."""
    spec = env_spec(env_id)
    if path:
        return load_agent(
            path,
            env_id=env_id,
            obs_dim=spec.obs_dim,
            n_actions=spec.n_actions,
            policy_inputs=spec.policy_inputs,
        ), Path(path)
    found = agent_file(env_id, ppo, seed, cache_dir=cache_dir)
    if found is not None:
        return _load_cached_agent(found, env_id, agent_fingerprint(env_id, seed, ppo)), found
    target = cache_dir / "agents" / agent_filename(env_id, seed, ppo)
    log.info(
        "no agent for %s seed %d with these settings: training one (%d frames) into %s",
        env_id,
        seed,
        ppo.total_frames,
        target,
    )
    return train_agent(env_id, ppo, seed, target, progress=progress), target


@library_entry_point
def load_shipped_agent(env_id: str, seed: int | None = None) -> Agent:
    """One of the agents shipped with the package (``trl_unlearn/pretrained/``), by env and training seed.

    Without ``seed``, the env's only shipped agent. The file names carry a hash of
    the training settings; this finds the file without it.
    """
    pattern = f"{env_id}-seed{seed if seed is not None else '*'}-*.pt"
    found = sorted(SHIPPED_AGENTS.glob(pattern))
    shipped = ", ".join(sorted(p.name.rsplit("-", 1)[0] for p in SHIPPED_AGENTS.glob("*.pt")))
    if len(found) != 1:
        what = "no shipped agent" if not found else f"{len(found)} shipped agents"
        seeds = ", ".join(p.name.split("-seed")[1].split("-")[0] for p in found)
        raise UserError(
            f"{what} for {env_id}{f' seed {seed}' if seed is not None else ''}; the package ships {shipped}"
            + (f"; pass seed= one of {seeds}" if found else "")
        )
    return load_agent(found[0], env_id=env_id)


# --- trajectories and baselines ----------------------------------------------------


def get_trajectories(
    agent: Agent, *, episodes: int, seed: int, cache_dir: Path, path: str | None = None, progress: bool = True
):
    """The agent's trajectory store: given, cached, or collected now (one process at a time).

    The store is keyed by the agent's weights (``Agent.content_hash``), not by the
    settings its metadata claims: an edited agent never reuses the store of the one it came from.
    """
    expect = {"agent_content_hash": agent.content_hash(), "episodes": episodes, "seed": seed}
    if path:
        return load_trajectories(path, env_id=agent.env_id, expect=expect, given=True), Path(path)
    key = fingerprint(expect)
    target = cache_dir / "trajectories" / f"{agent.env_id}-{key}"
    if target.exists() and not target.is_dir():
        raise UserError(
            f"cached store {target} is a file, not a store folder; delete it and rerun to collect it"
        )
    if not target.is_dir():
        with writer_lock(target, "collecting"):
            if not target.is_dir():
                remove_stale_temporaries(target)
                log.info("collecting %d episodes of %s into %s", episodes, agent.env_id, target)
                collect_trajectories(
                    agent.policy,
                    agent.env_id,
                    target,
                    episodes=episodes,
                    seed=seed,
                    metadata={
                        "agent_content_hash": expect["agent_content_hash"],
                        "agent_fingerprint": agent.metadata.get("fingerprint"),
                    },
                    progress=progress,
                )
    return load_trajectories(target, env_id=agent.env_id, expect=expect), target


RANDOM_EPISODES, RANDOM_SEED = 100, 0


def uniform_policy(spec: EnvSpec) -> TensorDictModuleBase:
    """A policy that draws every action uniformly: zero logits, or a point drawn uniformly in a ``Box``."""
    if spec.continuous:
        low, high = torch.tensor(spec.action_low), torch.tensor(spec.action_high)
        return TensorDictModule(
            lambda observation: low + (high - low) * torch.rand(*observation.shape[:-1], low.numel()),
            in_keys=["observation"],
            out_keys=["action"],
        )
    uniform = make_agent(spec.env_id, spec.obs_dim, spec.n_actions)
    with torch.no_grad():
        for parameter in uniform.module.parameters():
            parameter.zero_()  # zero logits: every action equally likely
    return uniform.policy


def _cached_random_return(path: Path, env_id: str) -> float | None:
    """The cached baseline at ``path`` if it is the record its name promises, with a plausible return, else
    None (it is measured again and the file rewritten): a NaN, inf or 1e308 there became the run's metric."""
    try:
        return _checked_random_return(json.loads(path.read_text()), env_id)
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as error:
        log.warning(
            "the cached random-policy return %s is unusable (%s): measuring it again",
            path,
            str(error)[:200] or type(error).__name__,
        )
        return None


def _checked_random_return(record: dict, env_id: str) -> float:
    """``record``'s return, where it is the record of ``env_id`` that :func:`random_return_record` makes.

    Its promise: its ``record_hash`` matches its content; and plausible: finite, and within
    ``REWARD_BOUND`` per step of the env's longest episode. Else a ValueError says what is wrong.
    """
    value = record["return_mean"]
    promised = {"env_id": env_id, "episodes": RANDOM_EPISODES, "seed": RANDOM_SEED}
    if any(record.get(key) != expected for key, expected in promised.items()):
        raise ValueError(f"the record is not {promised}")
    if record.get("record_hash") != record_hash(record):
        # A value inside the plausible range (500.0 on CartPole) still decides retain stability.
        raise ValueError("its record hash does not match its content: it was edited after it was measured")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"return_mean {value!r} is not a finite number")
    longest = env_spec(env_id).max_episode_steps or 100_000
    if abs(value) > REWARD_BOUND * longest:
        raise ValueError(f"return_mean {value!r} is past what {env_id} can return")
    return float(value)


def env_packages(env_id: str) -> dict[str, str]:
    """The installed versions of the packages whose code plays ``env_id``'s episodes.

    Gymnasium always; Box2D, MuJoCo or MiniGrid for their envs; this package for the envs it wraps
    (the ``MiniGridFlat-*`` gridworlds). A measurement taken under other versions is not reused.
    """
    import gymnasium

    entry = gymnasium.spec(env_id).entry_point
    entry = entry if isinstance(entry, str) else f"{entry.__module__}.{entry.__qualname__}"
    versions = {"gymnasium": importlib.metadata.version("gymnasium")}
    for marker, package in (("box2d", "box2d"), ("mujoco", "mujoco"), ("minigrid", "minigrid"),
                            ("gridworlds", "minigrid")):  # fmt: skip
        if marker in entry.lower():
            with contextlib.suppress(importlib.metadata.PackageNotFoundError):
                versions[package] = importlib.metadata.version(package)
    if entry.startswith("trl_unlearn."):
        versions["trl_unlearn"] = __version__
    return versions


def random_return_record(env_id: str) -> dict:
    """The record of a uniformly random policy's return on ``env_id``, measured now: what
    :func:`random_return` caches and ``trl_unlearn/pretrained/random_returns.json`` ships."""
    result = evaluate(
        uniform_policy(env_spec(env_id)),
        env_id,
        Region("x[0] > 0"),
        episodes=RANDOM_EPISODES,
        seed=RANDOM_SEED,
        warn_unvisited=False,
    )
    record = {
        "env_id": env_id,
        "episodes": RANDOM_EPISODES,
        "seed": RANDOM_SEED,
        "return_mean": result.return_mean,
        "versions": env_packages(env_id),
    }
    return {**record, "record_hash": record_hash(record)}


def _shipped_random_return(env_id: str) -> float | None:
    """The shipped measurement of ``env_id``, where it was taken under the installed packages' versions."""
    try:
        records = json.loads(SHIPPED_RANDOM_RETURNS.read_text())
    except (OSError, ValueError):
        return None
    record = records.get(env_id) if isinstance(records, dict) else None
    if not isinstance(record, dict) or record.get("versions") != env_packages(env_id):
        return None
    try:
        return _checked_random_return(record, env_id)
    except (ValueError, KeyError, TypeError) as error:
        log.warning("the shipped random-policy return of %s is unusable (%s): measuring it", env_id, error)
        return None


def random_return(env_id: str, cache_dir: Path) -> float:
    """The mean return of a uniformly random policy on ``env_id``: the zero of retain stability.

    Measured once per env (100 seeded episodes) and cached in ``cache_dir/baselines``; the
    package ships the measurements of its env presets (DoorKey's take 16 s here), used where
    they were taken under the installed versions of the env's packages (:func:`env_packages`).
    Where the cache cannot be written it is measured again.
    """
    path = cache_dir / "baselines" / f"{env_id}-random-{RANDOM_EPISODES}ep-seed{RANDOM_SEED}.json"
    cached = _cached_random_return(path, env_id)
    if cached is None:
        cached = _shipped_random_return(env_id)
    if cached is not None:
        return cached
    record = random_return_record(env_id)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(record, path)
    except OSError as error:
        log.warning("could not cache the random policy's return in %s (%s)", path, error)
    return record["return_mean"]
