"""The Hydra callbacks of a multirun: its report when it ends, and one line with exit status 2 when a job failed."""

from __future__ import annotations

import sys
from pathlib import Path

from trl_unlearn.common.errors import UserError
from trl_unlearn.report.tables import build_report


class ReportCallback:
    """A Hydra callback that writes the report into the sweep folder when a multirun ends.

    Enable it with ``hydra.callbacks.report._target_=trl_unlearn.app.callbacks.ReportCallback``
    (the ``experiment/paper_*`` configs do).
    """

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            build_report(sweep_dir)
            print(f"report: {sweep_dir / 'report.md'}")
        except UserError as error:
            print(f"error: no report for {sweep_dir}: {error}", file=sys.stderr)

    def __getattr__(self, name):
        if name.startswith("on_"):
            return lambda *args, **kwargs: None
        raise AttributeError(name)


class FailedJobs:
    """A Hydra callback that ends a multirun with one line and exit status 2 when a job failed.

    A failed job writes ``error.txt`` and returns, so the launcher runs the others
    (``trl_unlearn.__main__``); this says which failed once all have ended, after
    any report callback listed after it (Hydra calls end callbacks in reverse order).
    It is on in ``conf/config.yaml``.
    """

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        failed = sorted(sweep_dir.rglob("error.txt"))
        if not failed:
            if not (sweep_dir / "report.md").is_file():  # no ReportCallback wrote one
                print(f"sweep done: its table and figures: python -m trl_unlearn.report {sweep_dir}")
            return
        jobs = len({p.parent for p in sweep_dir.rglob(".hydra")}) or len(failed)
        first = failed[0]
        reason = first.read_text().strip().splitlines()[0] if first.read_text().strip() else "see its log"
        print(
            f"error: {len(failed)} of {jobs} jobs failed ({first.parent.relative_to(sweep_dir)}: {reason}); "
            f"each failed job's error.txt says why; fix and rerun the sweep with hydra.sweep.dir={sweep_dir}: "
            "finished jobs are skipped",
            file=sys.stderr,
        )
        # SystemExit passes Hydra's callback guard (it catches Exception) and sets the exit status.
        sys.exit(2)

    def __getattr__(self, name):
        if name.startswith("on_"):
            return lambda *args, **kwargs: None
        raise AttributeError(name)
