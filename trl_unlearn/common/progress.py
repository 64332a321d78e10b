"""Progress bars that stay quiet where users expect quiet.

A bar is shown on an interactive terminal and hidden in multirun workers, under
CI, when ``TRL_UNLEARN_PROGRESS=0``, or when the caller asks for none.
"""

from __future__ import annotations

import os
import sys

from tqdm.auto import tqdm

__all__ = ["progress_bar"]


def progress_bar(*, total: int, desc: str, unit: str, enabled: bool = True, initial: int = 0) -> tqdm:
    disabled = not enabled or os.environ.get("TRL_UNLEARN_PROGRESS", "1") == "0" or not sys.stderr.isatty()
    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        unit_scale=True,
        disable=disabled,
        leave=False,
        dynamic_ncols=True,
    )
