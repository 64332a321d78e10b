"""``python -m trl_unlearn``: the Hydra entry point, a thin layer over :mod:`trl_unlearn.pipeline`."""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from trl_unlearn.errors import UserError

log = logging.getLogger("trl_unlearn")

# Configs ship inside the wheel (trl_unlearn/conf); in a checkout they are ../conf.
_PACKAGE_DIR = Path(__file__).resolve().parent
CONFIG_DIR = _PACKAGE_DIR / "conf" if (_PACKAGE_DIR / "conf").is_dir() else _PACKAGE_DIR.parent / "conf"


@hydra.main(config_path=str(CONFIG_DIR), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict | None:
    # One thread is as fast or faster for these small networks on 2 cores, and
    # lets parallel sweep jobs share the machine.
    torch.set_num_threads(1)
    from trl_unlearn import cli

    hydra_config = HydraConfig.get()
    output_dir = Path(hydra_config.runtime.output_dir)
    try:
        return cli.dispatch(cfg, output_dir, preset=hydra_config.runtime.choices.get("method"))
    except UserError as error:
        log.error("%s", error)
        print(f"error: {error}", file=sys.stderr)
        if hydra_config.mode == RunMode.MULTIRUN:
            # Raise, not exit: the launcher records this job as failed and runs the others.
            (output_dir / "error.txt").write_text(f"{error}\n")
            raise
        sys.exit(2)


_REGION_OVERRIDE = re.compile(r"^(\+{0,2}region\.(?:expr|neighbourhood)=)(.*)$", re.DOTALL)


def quote_region_overrides(argv: list[str]) -> list[str]:
    """Quote ``region.expr=x[0] > 0`` (and ``region.neighbourhood=...``) for Hydra's override grammar.

    The shell strips the quotes of ``region.expr='x[0] > 0'``, and Hydra then
    reads ``[`` and ``|`` as its own syntax. A value the user already quoted for
    Hydra (``"region.expr='...'"``) is left alone.
    """
    quoted = []
    for arg in argv:
        match = _REGION_OVERRIDE.match(arg)
        if match and match.group(2) != "null" and not match.group(2).startswith(("'", '"')):
            value = match.group(2).replace("\\", "\\\\").replace("'", "\\'")
            arg = f"{match.group(1)}'{value}'"
        quoted.append(arg)
    return quoted


def cli() -> None:
    """The console entry point: ``python -m trl_unlearn`` and ``trl-unlearn``."""
    sys.argv = quote_region_overrides(sys.argv)
    main()


if __name__ == "__main__":
    cli()
