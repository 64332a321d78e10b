"""Measure the random policy's return on each env preset and write ``trl_unlearn/pretrained/random_returns.json``.

    python benchmarks/ship_random_returns.py           # every preset whose env's packages are installed
    python benchmarks/ship_random_returns.py --check   # exit 1 where a shipped record is not measured again

A run reads the shipped record instead of playing 100 random episodes on a fresh cache
(DoorKey's take 16 s here), where the record's package versions are the installed ones
(``trl_unlearn.store.artefacts.env_packages``). Envs whose packages are missing (MuJoCo
without its extra) are left out: a run measures them, once per cache.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trl_unlearn.common.errors import UserError  # noqa: E402
from trl_unlearn.store.artefacts import SHIPPED_RANDOM_RETURNS, random_return_record  # noqa: E402


def preset_env_ids() -> list[str]:
    return sorted({yaml.safe_load(path.read_text())["env"]["id"] for path in (ROOT / "conf" / "env").glob("*.yaml")})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="measure again and compare; write nothing")
    args = parser.parse_args()
    records = {}
    for env_id in preset_env_ids():
        try:
            records[env_id] = random_return_record(env_id)
        except (UserError, ImportError) as error:  # an extra that is not installed
            print(f"{env_id}: left out ({str(error).splitlines()[0][:120]})")
            continue
        print(f"{env_id}: {records[env_id]['return_mean']:.4f} {records[env_id]['versions']}")
    if args.check:
        shipped = json.loads(SHIPPED_RANDOM_RETURNS.read_text())
        stale = [env_id for env_id, record in records.items() if shipped.get(env_id) != record]
        print("stale: " + (", ".join(stale) if stale else "none"))
        return 1 if stale else 0
    SHIPPED_RANDOM_RETURNS.write_text(json.dumps(records, indent=1, sort_keys=True) + "\n")
    print(f"wrote {SHIPPED_RANDOM_RETURNS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
