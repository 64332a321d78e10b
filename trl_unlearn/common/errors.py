"""The one exception type that reaches the user as a one-line message, and how a Ctrl-C ends the CLI.

Nothing heavy is imported here: the package imports this before torch, to catch a Ctrl-C
in the seconds those imports take.
"""

import atexit
import contextlib
import functools
import logging
import os
import signal
import sys
from pathlib import Path
from typing import NoReturn


class UserError(Exception):
    """Bad input or a bad artefact: the message names the problem and the fix.

    The CLI prints ``error: <message>`` and exits with status 2, without a
    traceback; library callers can catch it like any other exception.
    """


class NonFiniteError(UserError):
    """A loss or parameter went NaN or Inf during an edit: the agent is put back, and the fix is a lower step size."""


_interrupted = False


def request_interrupt() -> None:
    """Record a Ctrl-C, so that long loops raise it at their next safe point.

    Python drops a ``KeyboardInterrupt`` that lands in a ``__del__`` or a callback
    ("Exception ignored in ..."); the CLI's SIGINT handler records it here as well,
    and :func:`raise_if_interrupted` raises it again where nothing can swallow it.
    """
    global _interrupted
    _interrupted = True


def raise_if_interrupted() -> None:
    if _interrupted:
        raise KeyboardInterrupt


def interrupt_requested() -> bool:
    return _interrupted


def exit_interrupted(message: str) -> None:
    """Print ``error: <message>`` and end the process with status 130, now.

    For a Ctrl-C where no clean-up is pending (while starting, or after the run has
    ended): ``os._exit`` runs no handlers that a second Ctrl-C could interrupt again.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    try:
        os.write(2, f"error: {message}\n".encode())
    finally:
        os._exit(130)


STARTING = (
    "interrupted while starting, before any work: nothing was written; rerun the command to start again"
)


def _interrupted_while_starting(signum, frame) -> None:
    exit_interrupted(STARTING)


# The package's commands: ``python -m <one of these>``.
COMMANDS = ("trl_unlearn", "trl_unlearn.__main__", "trl_unlearn.report", "trl_unlearn.features", "trl_unlearn.check.audit")


def _starting_the_cli() -> bool:
    """Whether this process is one of the package's commands (:data:`COMMANDS`, ``trl-unlearn``), still importing."""
    if sys.argv[:1] == ["-m"]:
        # Python's -m: argv[0] is "-m" while the module named after it is found (and its package imported).
        return bool(set(COMMANDS) & set(getattr(sys, "orig_argv", ())))
    return bool(sys.argv) and Path(sys.argv[0]).name == "trl-unlearn"


def command(main):
    """Decorate a command's ``main(argv)`` (the report, the features, the audit): a Ctrl-C or SIGTERM at any
    moment is one line and exit 130; what it writes is written whole or not at all, so nothing is left half-done."""

    @functools.wraps(main)
    def wrapper(argv=None):
        def interrupt(signum, frame):
            raise KeyboardInterrupt

        previous = [(s, signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM)]
        with contextlib.suppress(ValueError):  # not the main thread: Python's own handling stays
            for signum, _ in previous:
                signal.signal(signum, interrupt)
        try:
            return main(argv)
        except KeyboardInterrupt:
            print("error: interrupted: nothing half-written was left; rerun the command", file=sys.stderr)
            return 130
        finally:
            with contextlib.suppress(ValueError, TypeError):
                for signum, handler in previous:
                    # In a command's own process the work is done and written: a Ctrl-C while it exits
                    # changes nothing (the starting handler's "before any work" would be untrue).
                    ended = handler is _interrupted_while_starting
                    signal.signal(signum, signal.SIG_IGN if ended else handler)

    return wrapper


def install_early_interrupt_handler(replacing=None) -> None:
    """Make a Ctrl-C or SIGTERM during the CLI's imports one line and exit 130 (the CLI installs its own next).

    Only in the CLI's own process, and only over Python's default handler (or ``replacing``, the
    first one ``_startup`` set before this module was imported, put back to the default elsewhere):
    a program that imports the library keeps its Ctrl-C.
    """
    starting = _starting_the_cli()
    # SIGTERM (a scheduler's, timeout's) as SIGINT: its default action ended the process with 143 and no line.
    for signum, default in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL)):
        current = signal.getsignal(signum)
        if current is default or (replacing is not None and current is replacing):
            with contextlib.suppress(ValueError):  # not the main thread
                signal.signal(signum, _interrupted_while_starting if starting else default)


def reader_gone() -> None:
    """After a BrokenPipeError on stdout (``| head``): nothing more can be written to it, and the
    interpreter's own flush at exit would fail again, so stdout goes to /dev/null."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def print_for_reader(text: str) -> None:
    """Print to stdout; a reader that has stopped reading (``| head``) ends it quietly, not with a traceback."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        reader_gone()


def end_process(status: int) -> NoReturn:
    """Exit now, after what the interpreter's teardown must do: the libraries' exit handlers and the logs.

    The rest of the teardown takes seconds after torch, and in it Python hands SIGINT back to its
    default action: a Ctrl-C there killed the process with no line.
    """
    atexit._run_exitfuncs()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status)
