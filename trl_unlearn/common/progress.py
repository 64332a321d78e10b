"""Progress that stays quiet where users expect quiet, and says where it is where no bar can be drawn.

A bar is shown on an interactive terminal. Where stderr is not one (a sweep's job, a pipe, a log
file) the same progress is one log line at each quarter, so a long stage is never minutes of
silence. Nothing is shown under ``TRL_UNLEARN_PROGRESS=0`` or when the caller asks for none.
"""

from __future__ import annotations

import logging
import os
import sys
import time

from tqdm.auto import tqdm

__all__ = ["progress_bar"]

log = logging.getLogger("trl_unlearn")


class _LoggedProgress:
    """What a bar would show, as a log line each time a quarter of ``total`` is passed."""

    def __init__(self, total: int, desc: str, unit: str, initial: int):
        self.total, self.desc, self.unit, self.done = total, desc, unit, initial
        self.started = time.perf_counter()
        self.quarter = self._quarter()

    def _quarter(self) -> int:
        return 4 * self.done // self.total if self.total else 0

    def update(self, n: int = 1) -> None:
        self.done += n
        quarter = self._quarter()
        if self.quarter < quarter < 4:
            log.info(
                "%s: %s of %s %ss (%d%%), %.0f s",
                self.desc,
                f"{self.done:,}",
                f"{self.total:,}",
                self.unit,
                100 * self.done // self.total,
                time.perf_counter() - self.started,
            )
        self.quarter = quarter

    def close(self) -> None:
        pass


def progress_bar(
    *, total: int, desc: str, unit: str, enabled: bool = True, initial: int = 0
) -> tqdm | _LoggedProgress:
    if not enabled or os.environ.get("TRL_UNLEARN_PROGRESS", "1") == "0":
        return tqdm(total=total, disable=True)
    if not sys.stderr.isatty():
        return _LoggedProgress(total, desc, unit, initial)
    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        unit_scale=True,
        leave=False,
        dynamic_ncols=True,
    )
