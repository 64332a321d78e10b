"""How many threads torch's CPU kernels use inside the library's entry points.

The networks here are small (64 units): splitting their matrix products over threads costs
more than it saves, and on a loaded machine each extra thread waits for a core. The CLI has
always run on one thread; the Python API now does the same inside its entry points
(``evaluate``, ``avoid``, ``unlearn``, ``train_ppo``, ``collect_*``, ``run``) and restores
the caller's setting on the way out. ``TRL_UNLEARN_THREADS`` sets the number (``0``: leave
torch's own setting). Measured: ``benchmarks/bench_threads.py``, ``docs/design.md``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch

from trl_unlearn.errors import UserError

F = TypeVar("F", bound=Callable)
VARIABLE = "TRL_UNLEARN_THREADS"


def library_threads() -> int:
    """The thread count the entry points run with (``0``: torch's own setting)."""
    value = os.environ.get(VARIABLE, "1")
    try:
        threads = int(value)
    except ValueError:
        threads = -1
    if threads < 0:
        raise UserError(
            f"{VARIABLE}={value!r} is not a thread count; set it to 1 or more (0: torch's own setting)"
        )
    return threads


@contextlib.contextmanager
def scoped_threads() -> Iterator[None]:
    """Run the body on :func:`library_threads` threads, then restore the caller's setting."""
    threads = library_threads()
    previous = torch.get_num_threads()
    if threads == 0 or threads == previous:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def library_entry_point(function: F) -> F:
    """Decorate a public entry point so that it runs under :func:`scoped_threads`.

    Its warnings are raised again at the caller's line, not at a line inside the package.
    """

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        caller, caught = sys._getframe(1), []
        try:
            with warnings.catch_warnings(record=True) as caught, scoped_threads():
                return function(*args, **kwargs)
        finally:
            for warning in caught:
                warnings.warn_explicit(
                    warning.message,
                    warning.category,
                    caller.f_code.co_filename,
                    caller.f_lineno,
                    module_globals=caller.f_globals,
                )

    return wrapper  # type: ignore[return-value]
