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
import contextvars
import functools
import os
import re
import sys
import warnings
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch

from trl_unlearn.common.errors import UserError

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


# The messages name the CLI's settings (``method.env_steps``); a Python caller passed
# arguments and config fields instead, so its errors name those.
_SPEAKS_CLI = contextvars.ContextVar("speaks_cli", default=False)
_PYTHON_NAMES = (
    (re.compile(r"\bregion\.expr='([^']*)'"), r"'\1'"),
    (re.compile(r"\b(?:region\.expr|agent\.path)=(\S+)"), r"\1"),
    (re.compile(r"\bregion\.expr\b"), "the behaviour's expression"),
    (re.compile(r"\bagent\.path\b"), "the agent's path"),
    (re.compile(r"\benv\.id\b"), "env_id"),
    (re.compile(r"\b(?:data|eval)\.episodes\b"), "episodes"),
    (re.compile(r"\bmethod\.(\w+)="), r"\1="),
    (re.compile(r"\bmethod\.(\w+)"), r"config.\1"),
)


@contextlib.contextmanager
def speaking_cli() -> Iterator[None]:
    """Inside the body, errors keep the CLI's setting names (the CLI, and ``run`` of a composed config)."""
    token = _SPEAKS_CLI.set(True)
    try:
        yield
    finally:
        _SPEAKS_CLI.reset(token)


def in_python_names(message: str) -> str:
    """``message`` with the CLI's setting names replaced by what a Python caller passed."""
    for pattern, replacement in _PYTHON_NAMES:
        message = pattern.sub(replacement, message)
    return message


def library_entry_point(function: F | None = None, *, speaks_cli: bool = False):
    """Decorate a public entry point so that it runs under :func:`scoped_threads`.

    Its warnings are raised again at the caller's line, not at a line inside the package,
    and its errors name the arguments a Python caller passed, not the CLI's settings
    (``speaks_cli``: an entry point that takes the CLI's settings, as ``run`` does).
    """
    if function is None:
        return functools.partial(library_entry_point, speaks_cli=speaks_cli)

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        caller, caught = sys._getframe(1), []
        in_cli = speaks_cli or _SPEAKS_CLI.get()
        try:
            with (
                warnings.catch_warnings(record=True) as caught,
                scoped_threads(),
                speaking_cli() if in_cli else contextlib.nullcontext(),
            ):
                return function(*args, **kwargs)
        except UserError as error:
            if not in_cli and error.args and isinstance(error.args[0], str):
                error.args = (in_python_names(error.args[0]), *error.args[1:])
            raise
        finally:
            for warning in caught:
                # No module_globals: at the prompt (or python -c) the caller's loader cannot give its
                # source, and warnings would raise ImportError instead of printing the line.
                warnings.warn_explicit(
                    warning.message,
                    warning.category,
                    caller.f_code.co_filename,
                    caller.f_lineno,
                    registry=caller.f_globals.setdefault("__warningregistry__", {}),
                )

    return wrapper  # type: ignore[return-value]
