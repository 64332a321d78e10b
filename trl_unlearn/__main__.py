"""``python -m trl_unlearn``: the Hydra entry point, a thin layer over :mod:`trl_unlearn.app.pipeline`."""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import signal
import sys
import tempfile
import traceback
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

# Importing the config and the registry stores their schemas in Hydra's ConfigStore.
import trl_unlearn.methods  # noqa: F401
from trl_unlearn.app.config import CONFIG_DIR
from trl_unlearn.common.errors import (
    UserError,
    end_process,
    exit_interrupted,
    interrupt_requested,
    reader_gone,
    request_interrupt,
)
from trl_unlearn.common.threads import speaking_cli
from trl_unlearn.common.validation import composition_error, quote_region_overrides

__all__ = ["CONFIG_DIR", "cli", "main"]

log = logging.getLogger("trl_unlearn")


# Writes that fail for want of space: the disk, the quota, or a file-size limit (ulimit -f).
_NO_SPACE = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
# torch reports the same failures of its own writers (torch.save, memory-mapped files) as RuntimeError.
_NO_SPACE_TEXT = re.compile(r"No space left|File too large|Disk quota|file write failed|failed writing", re.I)
INTERRUPTED = (
    "interrupted: cached agents and stores are whole or absent, a training checkpoint is kept, "
    "nothing half-written is; rerun the same command to go on from there"
)


def _sweep_hint(error: Exception, args: list[str], multirun: bool) -> str:
    """A setting refused in a sweep over a group (``-m method=finetune,ppo_lagrangian method.x=1``): Hydra
    composes the sweep's first config with the group's default before it sweeps (hydra#2888), so the
    setting was looked for in the default's schema. The fix is ``++``: every swept config then holds it,
    and those whose schema names it check and read it (``check_config``'s forced keys)."""
    text = str(error)
    match = re.match(r"(\w+)\.([\w.]+) is not a setting", text)
    if not (multirun and match):
        return text
    group = match.group(1)
    swept = any(re.fullmatch(rf"{group}=[^=]*,.*", arg) for arg in args)
    if not swept:
        return text
    override = next((a for a in args if a.startswith(f"{group}.{match.group(2)}=")), f"{group}.{match.group(2)}=...")
    return (
        f"{text}; in a sweep over {group}=, Hydra checks the other overrides against the default {group} first: "
        f"write ++{override} (the swept ones that have the setting read it), or one sweep per {group}"
    )


def _no_space(error: BaseException) -> str | None:
    """What ran out (the disk, a quota, a file-size limit) if ``error`` or one it arose from is that, else None.

    torch's zip writer raises its own RuntimeError ("unexpected pos ...") over the OSError of the failed write.
    """
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in _NO_SPACE:
            return f"{error.strerror}, writing {error.filename}" if error.filename else str(error.strerror)
        if isinstance(error, RuntimeError) and _NO_SPACE_TEXT.search(str(error)):
            return " ".join(str(error).split())
        error = error.__cause__ or error.__context__
    return None


def _fail(output_dir: Path, message: str, status: int, multirun: bool) -> None:
    # The run's log file gets the line; the console gets it once, as `error: ...`, not also as a log record.
    record = log.makeRecord(log.name, logging.ERROR, __file__, 0, "%s", (message,), None)
    logging.raiseExceptions = False  # a log file on a full disk must not print its own traceback
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)
    print(f"error: {message}", file=sys.stderr)
    _write_marker(output_dir / "error.txt", f"{message}\n")
    if not multirun:
        sys.exit(status)
    # A job of a sweep returns: the other jobs run, and FailedJobs ends the sweep with one line.


def _write_marker(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all, never through a link planted there: a temporary file beside it,
    renamed over it (which replaces a symlink, not its target). Best effort: with the disk full, the line on
    stderr is what the user gets, and no empty marker is left."""
    tmp = None
    try:
        handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(handle, "w") as file:
            file.write(text)
        os.chmod(tmp, 0o644)  # as write_text made it, not mkstemp's 0600
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _hydras_own(error: OSError) -> bool:
    """Whether ``error`` came from Hydra making or writing the run folder, before any job ran (``main``)."""
    frames = traceback.extract_tb(error.__traceback__)
    return not any(frame.filename == __file__ and frame.name in ("main", "_run") for frame in frames)


@hydra.main(config_path=str(CONFIG_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict | None:
    # One thread is as fast or faster for these small networks on 2 cores, and
    # lets parallel sweep jobs share the machine.
    torch.set_num_threads(1)
    from trl_unlearn.app import cli

    hydra_config = HydraConfig.get()
    output_dir = Path(hydra_config.runtime.output_dir)
    multirun = hydra_config.mode == RunMode.MULTIRUN
    with contextlib.ExitStack() as held:
        try:
            # Held until error.txt is written: a run waiting for this folder clears it only afterwards.
            held.enter_context(cli.artefacts.run_folder_lock(output_dir))
        except UserError as error:
            _fail(output_dir, str(error), 2, multirun)
            return None
        return _run(cfg, cli, hydra_config, output_dir, multirun)


def _run(cfg: DictConfig, cli, hydra_config, output_dir: Path, multirun: bool) -> dict | None:
    try:
        with speaking_cli():
            return cli.dispatch(
                cfg,
                output_dir,
                preset=hydra_config.runtime.choices.get("method"),
                overrides=list(hydra_config.overrides.task),
            )
    except UserError as error:
        _fail(output_dir, str(error), 2, multirun)
    except MemoryError:
        _out_of_memory(cli, output_dir, "a memory allocation failed", multirun)
    except (OSError, RuntimeError) as error:
        if isinstance(error, RuntimeError) and "can't allocate memory" in str(error):
            _out_of_memory(cli, output_dir, " ".join(str(error).split())[:160], multirun)
            return None
        what = _no_space(error)
        if what is None:
            raise
        # The outputs this run wrote before the disk filled are parts of a result that is not there.
        with contextlib.suppress(OSError):
            cli.pipeline.clear_outputs(output_dir)
        if "writing" not in what:
            what += f", writing into the run folder {output_dir} or the cache"
        _fail(
            output_dir,
            f"the disk is full or a file-size limit was reached ({what}); free some space or raise "
            "the limit and rerun: nothing half-written was kept",
            1,
            multirun,
        )
    except KeyboardInterrupt:
        print(f"error: {INTERRUPTED}", file=sys.stderr)
        sys.exit(130)
    return None


def _out_of_memory(cli, output_dir: Path, what: str, multirun: bool) -> None:
    with contextlib.suppress(OSError):
        # Whatever the run wrote before it ran out is part of a result that is not there.
        cli.pipeline.clear_outputs(output_dir)
    _fail(
        output_dir,
        f"out of memory ({what}); lower agent.frames_per_batch, agent.num_envs, data.episodes or eval.episodes, "
        "or free memory, and rerun",
        1,
        multirun,
    )


def _on_interrupt(signum, frame) -> None:
    if interrupt_requested():
        # A second Ctrl-C while the first one's clean-up runs: a temporary it leaves is removed next time.
        exit_interrupted(INTERRUPTED)
    request_interrupt()
    raise KeyboardInterrupt


def _on_interrupt_after_the_run(signum, frame) -> None:
    exit_interrupted("interrupted after the run had ended: everything it wrote is whole")


def _quiet_about_a_full_disk(unraisable) -> None:
    if _no_space(unraisable.exc_value) is None:
        sys.__unraisablehook__(unraisable)


# What Hydra writes into a run folder before the run's own checks: its log and .hydra/ (multirun.yaml in a sweep's).
_HYDRA_WRITES = ("__main__.log", ".hydra", "config.yaml", "hydra.yaml", "overrides.yaml", "multirun.yaml")


def _planted_link(overrides: list[str]) -> Path | None:
    """A symbolic link where Hydra will write, in a run or sweep folder named on the command line.

    Hydra opens these before the run starts, and writing through a link would change its target;
    a folder Hydra names itself (a new timestamped one) holds nothing yet.
    """
    for override in overrides:
        key, _, value = override.partition("=")
        if key.lstrip("+") not in ("hydra.run.dir", "hydra.sweep.dir") or not value or "${" in value:
            continue
        root = Path(value).expanduser()
        # The run folder, .hydra/ in it, and a sweep's job folders one level down with their .hydra/.
        folders = [root, root / ".hydra"]
        with contextlib.suppress(OSError):
            if root.is_dir() and not root.is_symlink():
                jobs = [job for job in root.iterdir() if job.is_dir() and not job.is_symlink()]
                folders += [folder for job in jobs[:10_000] for folder in (job, job / ".hydra")]
        for folder in folders:
            for name in _HYDRA_WRITES:
                with contextlib.suppress(OSError):
                    if (folder / name).is_symlink():
                        return folder / name
    return None


def cli() -> None:
    """The console entry point: ``python -m trl_unlearn`` and ``trl-unlearn``."""
    # Past a file-size limit, a write fails (EFBIG, one line above) instead of killing the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    # A process started with Ctrl-C ignored (`cmd &` in a script, nohup) keeps ignoring it.
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    if not ignored:
        signal.signal(signal.SIGINT, _on_interrupt)
    # A full disk has been said in one line; a library's logger failing to close on it again is not news.
    sys.unraisablehook = _quiet_about_a_full_disk
    # A job scheduler's or `timeout`'s SIGTERM cleans up as a Ctrl-C does (no temporary store left behind).
    signal.signal(signal.SIGTERM, _on_interrupt)
    multirun = any(
        arg in ("-m", "--multirun") or arg.lower() == "hydra.mode=multirun" for arg in sys.argv[1:]
    )
    sys.argv = [sys.argv[0], *quote_region_overrides(sys.argv[1:], multirun=multirun)]
    planted = _planted_link(sys.argv[1:])
    if planted is not None:
        print(
            f"error: {planted} is a symbolic link where the run writes its own file; remove it or pick another "
            "hydra.run.dir (or hydra.sweep.dir)",
            file=sys.stderr,
        )
        end_process(2)
    asked_for_traceback = os.environ.get("HYDRA_FULL_ERROR") == "1"
    # Hydra prints a config it cannot compose over several lines and exits 1; raised
    # instead, its error becomes the same one line and exit status as a bad value.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    status = 0
    try:
        main()
    except KeyboardInterrupt:
        # Ctrl-C outside a job: while Hydra starts, or between the jobs of a sweep.
        exit_interrupted(INTERRUPTED)
    except (HydraException, OmegaConfBaseException) as error:
        if asked_for_traceback:
            raise
        print(f"error: {_sweep_hint(composition_error(error), sys.argv[1:], multirun)}", file=sys.stderr)
        status = 2
    except BrokenPipeError:
        # `--help | head`: the reader has what it wanted; nothing more can be written to it.
        reader_gone()
    except (OSError, RuntimeError) as error:
        what = _no_space(error)
        if what is not None:
            # Hydra's own writes (the run folder's .hydra/ config) come before any of ours.
            print(
                f"error: the disk is full or a file-size limit was reached ({what}); free some space or raise "
                "the limit and rerun: the run has not started",
                file=sys.stderr,
            )
            status = 1
        elif isinstance(error, OSError) and _hydras_own(error) and not asked_for_traceback:
            # Hydra makes the run folder (a file there, a read-only disk) before any handling of ours runs.
            print(
                f"error: run folder {error.filename or '(hydra.run.dir)'} cannot be made or written "
                f"({error.strerror or error}); point hydra.run.dir (hydra.sweep.dir for a sweep) at a "
                "writable folder",
                file=sys.stderr,
            )
            status = 2
        else:
            raise
    except SystemExit as exit:
        if isinstance(exit.code, str):
            print(exit.code, file=sys.stderr)
        status = exit.code if isinstance(exit.code, int) else 0 if exit.code is None else 1
    finally:
        # Hydra's exit and the interpreter's shutdown run outside any handler of ours.
        if not ignored:
            signal.signal(signal.SIGINT, _on_interrupt_after_the_run)
    end_process(status)


if __name__ == "__main__":
    cli()
