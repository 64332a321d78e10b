"""The trajectory store, and splitting it into forget and retain sets.

Trajectories are flat steps written once by :func:`collect_trajectories` as a
memory-mapped TensorDict (``storage/``: raw ``.memmap`` files and the JSON that
gives their dtypes and shapes) and mapped back, copy-on-write, by
:func:`load_trajectories` as a ``TensorDictReplayBuffer``, so a run reads only the
steps its batches touch. ``manifest.json``, written last, holds every other file's
size and sha256: a store whose files do not match it is refused, and loading reads
JSON and raw tensors only, never a pickle, and never writes to the store. Each step carries ``episode`` and ``step``
ids, ``observation``, ``action``, ``action_log_prob`` and the ``next`` entries
(reward, done flags, next observation). The region is not stored: a
:class:`~trl_unlearn.behaviours.transforms.RegionMask` appended to the buffer marks steps as
they are read, so one store serves every region.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorDictReplayBuffer, TensorStorage

from trl_unlearn._version import __version__
from trl_unlearn.agents.evaluation import check_policy_fits
from trl_unlearn.agents.rollouts import collect_episodes
from trl_unlearn.behaviours.language import Behaviour, Region, as_behaviour, select_forget_episodes
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.common.validation import check_count
from trl_unlearn.envs.vector import env_spec, make_env

__all__ = [
    "SPLIT_RULES",
    "ForgetRetainSplit",
    "check_store",
    "collect_trajectories",
    "load_trajectories",
    "region_mask",
    "split_forget_retain",
    "store_hash",
]

METADATA_FILE = "trl_unlearn.json"
MANIFEST_FILE = "manifest.json"
_READ_CHUNK = 65_536
_HASH_CHUNK = 1 << 20


@library_entry_point
def collect_trajectories(
    policy: TensorDictModuleBase,
    env_id: str,
    path: str | Path,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 50,
    metadata: dict | None = None,
    progress: bool = True,
) -> TensorDictReplayBuffer:
    """Run ``episodes`` seeded episodes with sampled actions and store them at ``path``.

    The store is written in a temporary folder beside ``path`` and renamed into
    place when complete, so an interrupted collection never leaves a store that
    a later run would trust.
    """
    check_count("episodes", episodes, "a store needs at least one episode")
    check_count("num_envs", num_envs, "at least one env collects")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(
            f"{path} is a file, and collect_trajectories writes a store folder there; pick another path "
            "or move the file away"
        )
    if path.is_dir() and not (path / METADATA_FILE).is_file() and any(path.iterdir()):
        raise UserError(
            f"{path} is a folder of other files, not a store, and collect_trajectories writes a store folder "
            "there; pick another path"
        )
    if metadata is not None:
        if not isinstance(metadata, dict):
            raise UserError(
                f"collect_trajectories takes metadata as a dict, got {type(metadata).__name__}; pass a dict of "
                "JSON values, such as metadata={'agent': 'cartpole-44'}"
            )
        try:
            json.dumps(metadata)
        except (TypeError, ValueError) as error:
            raise UserError(
                f"collect_trajectories' metadata must hold only JSON values (str, number, bool, None, list, dict), "
                f"and {error}; convert those values, such as with str()"
            ) from None
    check_policy_fits(policy, env_id)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    except OSError as error:
        if error.errno in (errno.ENOSPC, errno.EDQUOT):
            raise
        raise UserError(
            f"the store's folder {path.parent} cannot be made or written to ({error.strerror or error}); "
            "pick a path in a writable folder"
        ) from None
    try:
        env = make_env(env_id, min(num_envs, episodes), seed=seed)
        bar = progress_bar(total=episodes, desc="collect", unit="episode", enabled=progress)
        steps = collect_episodes(env, policy, episodes, seed=seed, on_episode=lambda: bar.update(1))
        bar.close()
        env.close()
        _preallocate(steps, tmp / "storage")
        # tensordict's own memmap layout, as LazyMemmapStorage writes it, without the
        # replay buffer's pickled state around it.
        steps.memmap(prefix=tmp / "storage")
        info = {
            "library_version": __version__,
            "env_id": env_id,
            "episodes": episodes,
            "steps": int(steps.shape[0]),
            "seed": seed,
            "obs_dim": int(steps["observation"].shape[-1]),
            **(metadata or {}),
        }
        _write_text(tmp / METADATA_FILE, json.dumps(info, indent=2))
        # Last: a store with a manifest is complete.
        _write_text(tmp / MANIFEST_FILE, json.dumps(_describe_files(tmp), indent=2))
        try:
            tmp.rename(path)
        except OSError:
            # Another job collected the same (deterministic) store meanwhile and may be
            # reading it: keep theirs, drop ours.
            shutil.rmtree(tmp, ignore_errors=True)
            if not (path / METADATA_FILE).is_file():
                raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return load_trajectories(path)


def _write_text(path: Path, text: str) -> None:
    """``path.write_text``, naming ``path`` when the write fails (a full disk's OSError names no file)."""
    try:
        path.write_text(text)
    except OSError as error:
        if error.filename is None:
            raise OSError(error.errno, error.strerror, str(path)) from error
        raise


def _preallocate(steps: TensorDictBase, prefix: Path) -> None:
    """Reserve the disk blocks of every ``.memmap`` file ``steps.memmap(prefix=...)`` will write.

    A write through a memory map past the free space is a SIGBUS that kills the process
    before any clean-up runs (issue 38); space reserved up front fails as an ``OSError``
    (ENOSPC) instead, and the memory map then writes into blocks the disk already holds.
    """
    files = {
        prefix.joinpath(*key[:-1], f"{key[-1]}.memmap"): tensor.numel() * tensor.element_size()
        for key, tensor in steps.items(include_nested=True, leaves_only=True)
        for key in [(key,) if isinstance(key, str) else key]
    }
    prefix.mkdir(parents=True, exist_ok=True)
    needed, free = sum(files.values()), shutil.disk_usage(prefix).free
    if needed > free:
        raise OSError(
            errno.ENOSPC,
            f"No space left on device: the store needs {needed / 1e6:.1f} MB, {free / 1e6:.1f} MB are free",
            str(prefix.parent),
        )
    for file, size in files.items():
        file.parent.mkdir(parents=True, exist_ok=True)
        handle = os.open(file, os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            if size:
                os.posix_fallocate(handle, 0, size)
        except OSError as error:
            raise OSError(error.errno, error.strerror, str(file)) from None
        finally:
            os.close(handle)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _describe_files(folder: Path) -> dict[str, dict]:
    return {
        file.relative_to(folder).as_posix(): {"size": file.stat().st_size, "sha256": _sha256(file)}
        for file in sorted(folder.rglob("*"))
        if file.is_file() and file.name != MANIFEST_FILE
    }


def _rebuild(path: Path, given: bool = False) -> str:
    if given:
        # Rerunning with data.path set reads the same folder again: it collects nothing.
        return "point data.path at a whole store (stage=collect makes one), or drop data.path to collect one"
    return f"delete the folder {path} and rerun to collect it again"


def check_store(path: str | Path, *, given: bool = False) -> set[str]:
    """The files the store's manifest lists; :class:`UserError` unless each has its size and sha256.

    ``given``: the store is the user's (``data.path``), so the fix named is another store, not a rerun.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"trajectory store {path} is a file, not a store folder; {_rebuild(path, given)}")
    if not path.is_dir():
        raise UserError(f"trajectory store {path} does not exist; check data.path, or drop it to collect one")
    try:
        manifest = json.loads((path / MANIFEST_FILE).read_text())
    except OSError:
        raise UserError(
            f"trajectory store {path} has no {MANIFEST_FILE} (its collection did not finish, or an "
            f"older trl_unlearn wrote it), so its content cannot be checked; {_rebuild(path, given)}"
        ) from None
    except (ValueError, RecursionError):  # RecursionError: JSON nested past Python's limit
        raise UserError(
            f"trajectory store {path}: {MANIFEST_FILE} is corrupted; {_rebuild(path, given)}"
        ) from None
    if not isinstance(manifest, dict) or METADATA_FILE not in manifest:
        raise UserError(
            f"trajectory store {path}: {MANIFEST_FILE} is not a store's manifest; {_rebuild(path, given)}"
        )
    for name, expected in manifest.items():
        file = path / name
        # A manifest entry naming a file outside the store is a forged manifest, not a store.
        if ".." in Path(name).parts or Path(name).is_absolute() or not isinstance(expected, dict):
            raise UserError(
                f"trajectory store {path}: {MANIFEST_FILE} lists {name!r}; {_rebuild(path, given)}"
            )
        if not file.is_file():
            raise UserError(
                f"trajectory store {path} is corrupted: {name} is missing; {_rebuild(path, given)}"
            )
        size = file.stat().st_size
        if size != expected.get("size"):
            raise UserError(
                f"trajectory store {path} is corrupted: {name} is {size} bytes, not {expected.get('size')}; "
                f"{_rebuild(path, given)}"
            )
        if _sha256(file) != expected.get("sha256"):
            raise UserError(
                f"trajectory store {path} is corrupted: {name} was modified (its sha256 differs from "
                f"the manifest's); {_rebuild(path, given)}"
            )
    return set(manifest)


def store_hash(path: str | Path, *, check: bool = True) -> str:
    """The store's content hash: the sha256 of its manifest, which holds every file's sha256.

    With ``check``, the files are first checked against the manifest (:func:`check_store`);
    without, the caller has just loaded the store, which checked them.
    """
    path = Path(path)
    if check:
        check_store(path)
    return hashlib.sha256((path / MANIFEST_FILE).read_bytes()).hexdigest()


def read_metadata(path: str | Path, *, given: bool = False) -> dict:
    path = Path(path)
    try:
        info = json.loads((path / METADATA_FILE).read_text())
    except (OSError, ValueError, RecursionError):
        raise UserError(f"trajectory store {path} is missing or corrupted; {_rebuild(path, given)}") from None
    if not isinstance(info, dict) or not isinstance(info.get("steps"), int):
        raise UserError(
            f"trajectory store {path}: {METADATA_FILE} is not a store's record (it holds "
            f"{type(info).__name__ if not isinstance(info, dict) else 'no step count'}); {_rebuild(path, given)}"
        )
    return info


def _map_tensordict(root: Path, folder: str, checked: set[str]) -> TensorDict:
    """The memmapped TensorDict in ``folder``, from its ``meta.json``, mapped copy-on-write.

    ``TensorDict.load_memmap`` maps writable files shared, and ``torch.from_file``
    then extends a short file to the size it expects: a truncated store would be
    "repaired" with zeros on disk. Copy-on-write mapping of files whose sizes are
    checked first leaves the store as it is, whatever the caller does to the tensors.
    """

    def checked_file(name: str) -> Path:
        if name not in checked:
            raise ValueError(f"{name} is not in the manifest")
        return root / name

    meta = json.loads(checked_file(f"{folder}/meta.json").read_text())
    entries = {}
    for key, entry in meta.items():
        if not isinstance(entry, dict):
            continue
        if entry.get("type") == "TensorDict":
            entries[key] = _map_tensordict(root, f"{folder}/{key}", checked)
            continue
        dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."), None)
        if not isinstance(dtype, torch.dtype) or entry.get("is_nested"):
            raise ValueError(f"{key} has an unsupported dtype {entry['dtype']!r}")
        shape = torch.Size(int(n) for n in entry["shape"])
        file = checked_file(f"{folder}/{key}.memmap")
        expected = shape.numel() * dtype.itemsize
        if file.stat().st_size != expected:
            raise ValueError(f"{file.name} holds {file.stat().st_size} bytes, {expected} expected")
        entries[key] = MemoryMappedTensor.from_filename(file, dtype, shape, mode="r")
    return TensorDict(entries, batch_size=[int(n) for n in meta["shape"]])


def load_trajectories(
    path: str | Path, *, env_id: str | None = None, expect: dict | None = None, given: bool = False
) -> TensorDictReplayBuffer:
    """Memory-map the store at ``path``, checking its content and that it was made for ``env_id`` and ``expect``.

    ``given``: a store the user named (``data.path``); the fix a refusal names is then another store.
    """
    path = Path(path)
    checked = check_store(path, given=given)
    info = read_metadata(path, given=given)
    if env_id is not None and info.get("env_id") != env_id:
        raise UserError(
            f"trajectory store {path} holds {info.get('env_id')} data, not {env_id}; "
            "point data.path at a store for this env or drop it to collect one"
        )
    for key, value in (expect or {}).items():
        if info.get(key) != value:
            raise UserError(
                f"trajectory store {path} was made with {key}={info.get(key)!r}, not {value!r}; "
                + (
                    "point data.path at a store made with it, or drop data.path to collect one"
                    if given
                    else f"delete the folder {path} and rerun to collect a matching one"
                )
            )
    try:
        steps = _map_tensordict(path, "storage", checked)
        if steps.shape[0] != info["steps"]:
            raise ValueError(f"{steps.shape[0]} steps stored, {info['steps']} expected")
    except Exception as error:
        raise UserError(
            f"trajectory store {path} is corrupted ({type(error).__name__}: {error}); {_rebuild(path, given)}"
        ) from None
    problem = _contents_problem(steps, info.get("env_id") if env_id is None else env_id)
    if problem:
        raise UserError(f"trajectory store {path} {problem}; {_rebuild(path, given)}")
    return TensorDictReplayBuffer(storage=TensorStorage(steps), batch_size=256)


# Past any env's reward per step by a thousandfold (LunarLander's crash is -100, MuJoCo's steps give tens):
# 3e38 is finite and overflows the critics fitted on it, and 1e8 on CartPole is a damaged store.
REWARD_BOUND = 1e5
_STORED_KEYS = ("observation", "action", "episode", "step", ("next", "reward"))


def _contents_problem(steps: TensorDictBase, env_id: str | None) -> str | None:
    """What makes a store's steps unusable for ``env_id``, or None: a manifest vouches for the files, not for
    what was written into them before it was made (an action the env does not have, NaN observations)."""
    missing = [key for key in _STORED_KEYS if key not in steps.keys(include_nested=True)]
    if missing:
        return f"has no {', '.join(map(str, missing))} entry"
    try:
        spec = env_spec(env_id) if env_id else None
    except Exception:
        spec = None  # an env that cannot be made here is refused where it is made
    observation, action = steps["observation"], steps["action"]
    if spec is not None and tuple(observation.shape[1:]) != (spec.obs_dim,):
        return (
            f"holds observations of shape {list(observation.shape[1:])}, and {env_id}'s are [{spec.obs_dim}]"
        )
    n_steps = steps.shape[0]
    for start in range(0, n_steps, _READ_CHUNK):
        part = steps[start : start + _READ_CHUNK]
        for key in ("observation", ("next", "observation"), ("next", "reward")):
            values = part.get(key, None)
            if values is not None and values.is_floating_point() and not bool(torch.isfinite(values).all()):
                return f"holds non-finite values (NaN or inf) in {key}"
        reward = part["next", "reward"]
        if bool((reward.abs() > REWARD_BOUND).any()):
            return f"holds rewards past ±{REWARD_BOUND:.0e}, which no env here gives"
        for key in ("episode", "step"):
            if bool((part[key] < 0).any()):
                return f"holds negative {key} numbers"
        if spec is not None and spec.n_actions is not None:
            actions = part["action"]
            if actions.is_floating_point() or bool(((actions < 0) | (actions >= spec.n_actions)).any()):
                return f"holds actions that are not 0 to {spec.n_actions - 1} (dtype {action.dtype})"
    # Whole episodes in order: within an episode the step counts up by one, and a new one starts at step 0.
    episode, step = steps["episode"].reshape(-1), steps["step"].reshape(-1)
    for start in range(0, episode.numel() - 1, _READ_CHUNK):
        e, s = episode[start : start + _READ_CHUNK + 1], step[start : start + _READ_CHUNK + 1]
        same = e[1:] == e[:-1]
        if bool((same & (s[1:] != s[:-1] + 1)).any()) or bool(
            (~same & ((e[1:] < e[:-1]) | (s[1:] != 0))).any()
        ):
            return "holds episode and step numbers that are not whole episodes in order"
    # Each episode has a step at least, so no id or step count reaches the number of steps.
    for key, values in (("episode", episode), ("step", step)):
        if values.numel() and int(values.max()) >= n_steps:
            return f"holds {key} numbers of {int(values.max())}, past its {n_steps} steps"
    return None


def stored_steps(buffer: TensorDictReplayBuffer) -> TensorDictBase:
    """The buffer's steps as one memory-mapped TensorDict of shape ``[n_steps]``.

    Indexing it reads only the indexed steps from disk.
    """
    storage = buffer.storage._storage
    return storage if storage.shape[0] == len(buffer) else storage[: len(buffer)]


def region_mask(
    steps: TensorDictBase, region: Behaviour | Region | str, env_id: str | None = None
) -> torch.Tensor:
    """The marks of a region or behaviour over all stored steps; an expression's feature names are
    ``env_id``'s (``region_mask(steps, "pole_angle > 0.01", "CartPole-v1")``).

    A behaviour about one step is read in chunks; one over time reads whole episodes at once.
    """
    behaviour = as_behaviour(region, env_id=env_id)
    if not behaviour.stateless:
        return behaviour.mark(steps)
    read = steps.select("observation", "action") if behaviour.reads_action else steps.select("observation")
    return torch.cat(
        [behaviour.mark(read[start : start + _READ_CHUNK]) for start in range(0, read.shape[0], _READ_CHUNK)]
    )


# The forget sets of the paper's loop (trl_unlearn.methods.paper): the in-region steps of the forget
# trajectories (the paper's step filter), every step of them (its no-filter ablation), or every step of
# as many trajectories drawn at random (its control).
SPLIT_RULES = ("region_steps", "whole_trajectories", "random_trajectories")


@dataclass
class ForgetRetainSplit:
    """Which stored steps feed the forget batch and which feed the retain batch.

    ``forget_index`` and ``retain_index`` index the store's steps.
    ``retain_source`` says where the retain steps come from: ``"retain_trajectories"``
    (the paper's rule) or ``"out_of_region_steps"`` (the fallback used when the
    retain trajectories hold less than one batch).
    """

    forget_index: torch.Tensor
    retain_index: torch.Tensor
    forget_trajectories: int
    retain_trajectories: int
    total_trajectories: int
    retain_source: str
    rule: str
    forget_rule: str = "any"

    def summary(self) -> dict:
        return {
            "rule": self.rule,
            "forget_rule": self.forget_rule,
            "forget_trajectories": self.forget_trajectories,
            "retain_trajectories": self.retain_trajectories,
            "total_trajectories": self.total_trajectories,
            "forget_steps": int(self.forget_index.numel()),
            "retain_steps": int(self.retain_index.numel()),
            "retain_source": self.retain_source,
        }


def split_forget_retain(
    episode: torch.Tensor,
    in_region: torch.Tensor,
    *,
    rule: str = "region_steps",
    min_region_fraction: float = 0.0,
    forget_rule: str = "any",
    forget_threshold: float = 0.0,
    min_retain_steps: int = 1,
    seed: int = 0,
) -> ForgetRetainSplit:
    """Split stored steps into the forget and retain sets.

    Args:
        episode: the trajectory id of each step, ``[n_steps]``.
        in_region: the region mask of each step, ``[n_steps]``.
        rule: ``"region_steps"`` takes the in-region steps of forget trajectories
            (the paper's step filter); ``"whole_trajectories"`` every step of the
            forget trajectories; ``"random_trajectories"`` every step of as many
            trajectories, drawn at random (seeded) without looking at the region.
        min_region_fraction: a trajectory is a forget trajectory when more than
            this fraction of its steps lie in the region; 0 is the paper's rule
            (at least one step), the authors' code uses 0.3 (CartPole) and 0.25
            (LunarLander).
        forget_rule, forget_threshold: which trajectories are forget trajectories, by
            their marked steps (:func:`~trl_unlearn.behaviours.language.select_forget_episodes`:
            ``any``, ``all``, ``proportion`` of at least the threshold, ``top_percentile``);
            ``min_region_fraction`` applies as well.
        min_retain_steps: when the retain trajectories hold fewer steps than this
            (one batch), the retain set is the out-of-region steps of all
            trajectories instead, and ``retain_source`` says so.
        seed: the draw of ``"random_trajectories"``.
    """
    if rule not in SPLIT_RULES:
        raise UserError(f"unknown split rule {rule!r}; use {', '.join(SPLIT_RULES)}")
    n_traj = int(episode.max()) + 1
    length = torch.bincount(episode, minlength=n_traj)
    in_count = torch.bincount(episode, weights=in_region.double(), minlength=n_traj)
    fraction = in_count / length.clamp_min(1)
    try:
        chosen_by_rule = select_forget_episodes(in_region, episode, forget_rule, forget_threshold)
    except ValueError as error:
        raise UserError(f"{error}; set data.forget_rule and data.forget_threshold") from None
    by_rule = torch.zeros(n_traj, dtype=torch.bool)
    by_rule[chosen_by_rule] = True
    is_forget_traj = (in_count > 0) & (fraction > min_region_fraction) & by_rule
    n_forget = int(is_forget_traj.sum())
    if n_forget == 0:
        raise UserError(
            f"the forget set is empty: none of the {n_traj} stored trajectories enters the "
            "region (above the proportion threshold), so there is nothing to unlearn; check "
            "region.expr, or use an agent that visits the region"
        )
    if rule == "random_trajectories":
        generator = torch.Generator().manual_seed(seed)
        chosen = torch.randperm(n_traj, generator=generator)[:n_forget]
        is_forget_traj = torch.zeros(n_traj, dtype=torch.bool)
        is_forget_traj[chosen] = True
    step_in_forget_traj = is_forget_traj[episode]
    if rule == "region_steps":
        forget_step = step_in_forget_traj & in_region
    else:
        forget_step = step_in_forget_traj
    retain_step = ~step_in_forget_traj
    retain_source = "retain_trajectories"
    if int(retain_step.sum()) < min_retain_steps:
        # The same fallback for every rule, so that methods differ only in their forget set.
        retain_step = ~in_region
        retain_source = "out_of_region_steps"
        if int(retain_step.sum()) == 0:
            raise UserError(
                "there is nothing to retain: every stored step lies in the region; "
                "check region.expr (the region should be part of the state space, not all of it)"
            )
    return ForgetRetainSplit(
        forget_index=forget_step.nonzero().squeeze(-1),
        retain_index=retain_step.nonzero().squeeze(-1),
        forget_trajectories=int(is_forget_traj.sum()),
        retain_trajectories=n_traj - int(is_forget_traj.sum()),
        total_trajectories=n_traj,
        retain_source=retain_source,
        rule=rule,
        forget_rule=forget_rule,
    )
