"""Imported first by the package: in a command's process, a Ctrl-C during the imports is one line and 130.

``python -m trl_unlearn`` imports the package, torch and Hydra for seconds before
``__main__.cli`` can install its handler; Python's own would print a traceback meanwhile.
The first handler needs only ``signal``, ``os`` and ``sys``, imported already when Python starts:
importing the errors module (``logging`` among its imports) took long enough for a Ctrl-C to land in it.
"""

import os
import signal
import sys


def _interrupted(signum, frame) -> None:
    # The words of common.errors.STARTING, which cannot be imported yet.
    os.write(
        2,
        b"error: interrupted while starting, before any work: nothing was written; rerun the command to start again\n",
    )
    os._exit(130)


if sys.argv[:1] == ["-m"] or os.path.basename(sys.argv[0] if sys.argv else "") == "trl-unlearn":
    for _signum in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(_signum) in (signal.default_int_handler, signal.SIG_DFL):
            try:
                signal.signal(_signum, _interrupted)
            except ValueError:  # not the main thread
                break

from trl_unlearn.common.errors import install_early_interrupt_handler  # noqa: E402

install_early_interrupt_handler(replacing=_interrupted)
