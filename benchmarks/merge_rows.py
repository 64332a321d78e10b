"""Rows files merged run by run: a later file's run replaces an earlier one's of the same agent, region and seed.

    python benchmarks/merge_rows.py online.jsonl routed.jsonl > runs.jsonl

For a held-out set run in parts: the rows of one version of a method, with some of its runs
rerun at another (the routed runs of ``ours`` beside the rounds' of the same agents).
"""

from __future__ import annotations

import json
import sys


def key(row: dict) -> tuple:
    agent = row.get("agent", {})
    return row["region"], agent.get("path") or agent.get("label"), row["seed"]


def main(paths: list[str]) -> None:
    merged: dict[tuple, dict] = {}
    for path in paths:
        with open(path) as handle:
            for line in handle:
                if line.strip():
                    row = json.loads(line)
                    merged[key(row)] = row
    for row in merged.values():
        print(json.dumps(row))


if __name__ == "__main__":
    main(sys.argv[1:])
