"""One writer per cached artefact, and a cache folder checked before work starts.

An agent or a trajectory store in the cache is made by whichever process needs
it first. :func:`writer_lock` makes that one process at a time: a second one
waits, then finds the finished artefact and reuses it, instead of training from
the first one's live checkpoint or overwriting what it saved. The lock is an
``flock`` on a ``<artefact>.lock`` file (``filelock``); the kernel releases it
when its holder dies, so a killed run never leaves a lock that blocks the next.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout

from trl_unlearn.errors import UserError

__all__ = ["check_cache_dir", "remove_stale_temporaries", "writer_lock"]

log = logging.getLogger("trl_unlearn")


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
