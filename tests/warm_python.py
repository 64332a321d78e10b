"""A Python with the heavy libraries imported, that forks a fresh process for each CLI run of the suite.

Importing torch, tensordict (which imports ``torch._dynamo``) and torchrl takes about 4 s,
most of a bad-input run and a large part of the suite (about 70 CLI runs). This server
imports those libraries once and, per request, forks a child that runs
``python -m <module>`` (or ``python <script>``) as the interpreter would: ``sys.argv``,
``sys.path``, the environment, the working folder and fresh stdio on files the test reads,
with Python's exit status and shutdown (threads joined, ``atexit``, flushed streams).
``trl_unlearn`` itself is never imported here, so each child imports it, and its start-up
handlers, anew. Forking after ``import torch`` is what torch's own ``DataLoader`` does.

What a warm child cannot show (start-up time, a Ctrl-C during the imports, an installed
wheel) is tested with real subprocesses: ``run_cli(warm=False)``, ``tests/test_packaging.py``,
the Ctrl-C and kill tests.

Protocol, one JSON object per line: the test writes ``{"argv", "env", "cwd", "stdout",
"stderr", "module" | "script"}``; the server answers ``{"pid"}`` at the fork and
``{"returncode"}`` when the child ends (negative: killed by that signal, as ``subprocess``).
"""

from __future__ import annotations

import json
import os
import sys

# What ``trl_unlearn`` imports that takes the time; the package itself is imported by each child.
HEAVY = ("numpy", "gymnasium", "hydra", "omegaconf", "torch", "tensordict", "torchrl.collectors",
         "torchrl.data", "torchrl.envs", "torchrl.modules", "torchrl.objectives")  # fmt: skip


def _run_child(request: dict) -> None:
    """In the forked child: become ``python -m module`` and never return."""
    status = 1
    try:
        os.setpgid(0, 0)  # a timeout kills the child's own children too
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
            os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
        # Streams as Python opens them on files: stdout block-buffered, stderr line-buffered.
        sys.stdin = sys.__stdin__ = open(0, closefd=False, encoding="utf-8")  # noqa: SIM115
        sys.stdout = sys.__stdout__ = open(1, "w", closefd=False, encoding="utf-8")  # noqa: SIM115
        sys.stderr = sys.__stderr__ = open(  # noqa: SIM115
            2, "w", buffering=1, closefd=False, encoding="utf-8", errors="backslashreplace"
        )
        import runpy
        import threading

        try:
            if "script" in request:
                script = os.path.abspath(request["script"])
                sys.path[:] = [os.path.dirname(script), *_BASE_PATH]
                sys.argv = [request["script"], *request["argv"]]
                runpy.run_path(script, run_name="__main__")
            else:
                sys.path[:] = [os.getcwd(), *_BASE_PATH]
                sys.argv = ["-m", *request["argv"]]  # what ``python -m`` shows while it imports the package
                runpy.run_module(request["module"], run_name="__main__", alter_sys=True)
            status = 0
        except SystemExit as exit_:
            status = _exit_status(exit_.code)
        except BaseException:
            sys.excepthook(*sys.exc_info())
            status = 1
        threading._shutdown()
        import atexit

        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                status = 120
    finally:
        os._exit(status)


def _exit_status(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def serve() -> None:
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            _run_child(request)
        print(json.dumps({"pid": pid}), flush=True)
        _, wait_status = os.waitpid(pid, 0)
        print(json.dumps({"returncode": os.waitstatus_to_exitcode(wait_status)}), flush=True)


if __name__ == "__main__":
    # The server's own folder is not a child's; a child puts its cwd or script folder first.
    _BASE_PATH = sys.path[1:]
    import importlib

    for name in HEAVY:
        importlib.import_module(name)

    serve()
