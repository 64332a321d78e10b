"""A results folder's runs as one file of rows, ``runs.jsonl``, and back to run folders.

    python benchmarks/compact_results.py OUT --order a b     # OUT's run folders (OUT/runs/a, ...) -> OUT/runs.jsonl
    python benchmarks/compact_results.py --rows OUT/runs/a OUT/runs/b       # print those rows
    python benchmarks/compact_results.py --expand benchmarks/results/heldout_b /tmp/heldout_b   # and back
    python benchmarks/compact_results.py --all        # how benchmarks/results was converted

A *row* is one run: its ``metrics.json``, every field as the run wrote it, with the fields that
say which run it is first:

- ``run``: the run folder, relative to the results folder (``cart_right/0_avoid_seed42``; ``.``
  for a folder that is itself the run); ``sweep``: its first part, the sweep the scripts name;
- ``overrides``: the job's ``.hydra/overrides.yaml`` (what it was run with), where it has one;
- ``curve``: its ``curve.csv`` as columns (``{"step": [...], "frf": [...], ...}``), only in the
  folders whose figures draw curves (the report's figures 1 and 2, ``budget_curve.png``);
- ``error``: a failed job's ``error.txt``, in place of its metrics.

The folders that ``benchmarks/regenerate.py`` reruns (its headlines, and the held-out checks of
the default method) keep their rows as ``runs.jsonl``; the older folders, which nothing reruns, as
``runs.jsonl.gz`` (the same lines, compressed: ``zcat runs.jsonl.gz | head -1``), which keeps the
whole results folder under 5 MB. ``--expand`` writes the rows back as run folders
(``metrics.json``, ``curve.csv``, ``.hydra/overrides.yaml``, ``error.txt``): what ``python -m
trl_unlearn.report.tables`` reads. :func:`read_rows` gives the scripts' tables the rows of a rows file,
of a folder holding one, or of a folder of run folders (a fresh sweep).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import re
import shutil
import sys
from pathlib import Path

import yaml

ROWS = "runs.jsonl"
PACKED = "runs.jsonl.gz"
# Hydra's copies of a sweep's config, and the runs' own pictures: no table or figure reads them.
SWEEP_COPIES = ("multirun.yaml", "multirun_*.yaml")
PICTURES = ("curve.png", "occupancy.png")
IDENTITY = ("run", "sweep", "overrides", "curve", "error")
# Written by a job of its own; --all leaves it as that job writes it.
SKIP = ("heldout_ours_fresh",)
# The folders regenerate.py reruns, with rows kept as plain text (the others: PACKED).
PLAIN = (
    "default_run",
    "heldout_b",
    "heldout_c",
    "heldout_d",
    "heldout_d_offline",
    "do_no_harm",
    "behaviours",
    "behaviours_heldout",
    "paper_cartpole",
    "heldout_ours",
    "heldout_ours_guard",
    "lunarlander_ours",
)


def _cell(text: str):
    if text == "":
        return None
    return int(text) if re.fullmatch(r"-?\d+", text) else float(text)


def read_curve_csv(path: Path) -> dict[str, list] | None:
    """``curve.csv`` as columns, in its header's order; an empty cell as None."""
    with path.open() as handle:
        rows = list(csv.reader(handle))
    if not rows:
        return None
    header, body = rows[0], rows[1:]
    return {name: [_cell(row[i]) if i < len(row) else None for row in body] for i, name in enumerate(header)}


def curve_csv(curve: dict[str, list]) -> str:
    """The columns back as ``curve.csv`` text (floats at full precision)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = list(curve)
    writer.writerow(names)
    for values in zip(*(curve[name] for name in names), strict=True):
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in values])
    return out.getvalue()


def run_folders(root: Path) -> list[Path]:
    """Every run folder under ``root`` (one with metrics.json, error.txt or a job's .hydra/), in path order."""
    root = Path(root)
    found = {p.parent for p in root.rglob("metrics.json")} | {p.parent for p in root.rglob("error.txt")}
    found |= {p.parent for p in root.rglob(".hydra") if p.is_dir()}
    return sorted(found)


def _relative(folder: Path, root: Path) -> str:
    parts = folder.relative_to(root).parts
    # A script that keeps its run folders in runs/ (not committed) names them without it.
    if parts and parts[0] == "runs":
        parts = parts[1:]
    return "/".join(parts) or "."


def make_row(folder: Path, root: Path, *, curve: bool = True, sweep: str | None = None) -> dict:
    """The row of the run in ``folder``, named relative to ``root``."""
    folder, root = Path(folder), Path(root)
    run = _relative(folder, root)
    row: dict = {"run": run, "sweep": sweep or (run.split("/")[0] if run != "." else root.name)}
    overrides = folder / ".hydra" / "overrides.yaml"
    if overrides.is_file():
        row["overrides"] = yaml.safe_load(overrides.read_text()) or []
    error = folder / "error.txt"
    metrics_file = folder / "metrics.json"
    if error.is_file() or not metrics_file.is_file():
        row["error"] = error.read_text() if error.is_file() else "no metrics.json: failed or unfinished"
        return row
    metrics = json.loads(metrics_file.read_text())
    clash = sorted(set(metrics) & set(IDENTITY))
    if clash:
        raise SystemExit(f"error: {metrics_file} has fields named like a row's own: {', '.join(clash)}")
    row.update(metrics)
    if curve and (folder / "curve.csv").is_file():
        columns = read_curve_csv(folder / "curve.csv")
        if columns is not None:
            row["curve"] = columns
    return row


def rows_of(sweeps: list[Path], *, curve: bool = True) -> list[dict]:
    """The rows of the run folders under each of ``sweeps``, sweep by sweep in the order given.

    A sweep's runs are named below its parent (``cart_right/0_avoid_seed42``), so the rows of
    ``OUT/runs/cart_right`` and of ``OUT/cart_right`` are the same."""
    rows = []
    for sweep in map(Path, sweeps):
        for folder in run_folders(sweep):
            rows.append(make_row(folder, sweep.parent, curve=curve, sweep=sweep.name))
    return rows


def dumps(row: dict) -> str:
    return json.dumps(row, ensure_ascii=False, separators=(",", ":"))


def format_rows(rows: list[dict]) -> str:
    return "".join(dumps(row) + "\n" for row in rows)


def write_rows(rows: list[dict], path: Path) -> None:
    """Write ``rows`` to ``path``: plain text, or gzip for a ``.gz`` (its bytes the same each time)."""
    text = format_rows(rows).encode()
    if path.suffix == ".gz":
        path.write_bytes(gzip.compress(text, compresslevel=9, mtime=0))
    else:
        path.write_bytes(text)


def rows_file(folder: Path) -> Path | None:
    """The rows file of a results folder, plain or packed (None: it has none)."""
    for name in (ROWS, PACKED):
        if (Path(folder) / name).is_file():
            return Path(folder) / name
    return None


def load_rows(path: Path) -> list[dict]:
    """The rows of a rows file, failed jobs included; rows of an older file that name no run
    (``heldout_table.py --rows`` before 0.3.0) are named ``<sweep>/row<k>``."""
    path = Path(path)
    data = path.read_bytes()
    text = (gzip.decompress(data) if path.suffix == ".gz" else data).decode()
    rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    counts: dict[str, int] = {}
    for row in rows:
        if "run" not in row:
            sweep = row.setdefault("sweep", path.parent.name)
            counts[sweep] = counts.get(sweep, 0) + 1
            row["run"] = f"{sweep}/row{counts[sweep] - 1}"
    return [{"run": row["run"], **{k: v for k, v in row.items() if k != "run"}} for row in rows]


def read_rows(source: Path, *, curve: bool = True, failed: bool = False) -> list[dict]:
    """The rows of a rows file, of a folder holding one, or of a folder of run folders; the
    failed jobs' rows (``error``) only with ``failed``."""
    source = Path(source)
    path = source if source.is_file() else rows_file(source)
    if path is not None:
        rows = load_rows(path)
    else:
        rows = [make_row(folder, source, curve=curve) for folder in run_folders(source)]
    return [row for row in rows if failed or "error" not in row]


def metrics_of(row: dict) -> dict:
    """The run's ``metrics.json``: its row less the fields that name the run."""
    return {k: v for k, v in row.items() if k not in IDENTITY}


def expand(rows: list[dict], dest: Path) -> Path:
    """Write each row back as its run folder under ``dest``: what the report reads."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for row in rows:
        folder = dest / row["run"]
        folder.mkdir(parents=True, exist_ok=True)
        if "overrides" in row:
            (folder / ".hydra").mkdir(exist_ok=True)
            (folder / ".hydra" / "overrides.yaml").write_text(
                yaml.safe_dump(
                    row["overrides"], default_flow_style=False, allow_unicode=True, sort_keys=False
                )
            )
        if "error" in row:
            (folder / "error.txt").write_text(row["error"])
            continue
        (folder / "metrics.json").write_text(json.dumps(metrics_of(row), indent=2) + "\n")
        if row.get("curve"):
            (folder / "curve.csv").write_text(curve_csv(row["curve"]))
    return dest


def quantise_figure(path: Path) -> None:
    """A figure as a 256-colour PNG: a third of the size, and matplotlib's plots hold few enough
    colours that what they show does not change."""
    from PIL import Image

    with Image.open(path) as image:
        if image.mode == "P":
            return
        small = image.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    small.save(path, optimize=True)


def quantise_figures(folder: Path) -> None:
    for path in sorted(Path(folder).glob("*.png")):
        quantise_figure(path)


def order_rows(rows: list[dict], order: list[str] | None = None) -> list[dict]:
    """Rows sweep by sweep, the sweeps of ``order`` first (the order a table lists them), then
    by name; a sweep's rows keep their order (their folders' path order)."""
    rank = {name: i for i, name in enumerate(order or [])}
    return sorted(
        rows,
        key=lambda row: (rank.get(row["sweep"], len(rank)), "" if row["sweep"] in rank else row["sweep"]),
    )


def sweep_folder(run: str) -> str:
    """The sweep a row's job belongs to: its parent for a job of a multirun (``3_avoid_seed42``),
    the run itself for a single run (``hydra.run.dir``)."""
    head, _, last = run.rpartition("/")
    return head if re.match(r"\d+_", last) else run


def compact(
    folder: Path,
    *,
    curve: bool = True,
    order: list[str] | None = None,
    packed: bool | None = None,
    keep_runs: bool = True,
) -> list[dict]:
    """Fold the run folders under ``folder`` into its rows file, and quantise its figures.

    A job's row replaces the rows of its sweep that the file held (a sweep rerun replaces the
    sweep); the file's other rows stay. Run folders in ``folder/runs/`` (not committed) stay
    (``keep_runs``), the others are removed, with the sweeps' Hydra copies and the runs' pictures. ``curve`` keeps the
    runs' curves (leave them out where no figure draws them, :func:`draws_curves`); ``packed`` (default: as the folder's rows file is, else plain) writes ``runs.jsonl.gz``."""
    folder = Path(folder)
    existing = rows_file(folder)
    packed = (existing is not None and existing.name == PACKED) if packed is None else packed
    runs = run_folders(folder)
    new = [make_row(run, folder, curve=curve) for run in runs]
    rerun = {sweep_folder(row["run"]) for row in new}
    old = [row for row in (load_rows(existing) if existing else []) if sweep_folder(row["run"]) not in rerun]
    rows = order_rows(old + new, order or table_order(folder))
    if not curve:
        for row in rows:
            row.pop("curve", None)
    names = [row["run"] for row in rows]
    if len(set(names)) != len(names):
        raise SystemExit(f"error: two rows of {folder} name the same run")
    path = folder / (PACKED if packed else ROWS)
    write_rows(rows, path)
    if existing and existing != path:
        existing.unlink()
    kept = folder / "runs" if keep_runs else None
    for run in runs:
        if run == folder:
            for name in ("metrics.json", "curve.csv", "error.txt", *PICTURES):
                (run / name).unlink(missing_ok=True)
            shutil.rmtree(run / ".hydra", ignore_errors=True)
        elif kept is None or not run.is_relative_to(kept):
            shutil.rmtree(run, ignore_errors=True)
    for pattern in SWEEP_COPIES:
        for extra in folder.rglob(pattern):
            if kept is None or not extra.is_relative_to(kept):
                extra.unlink()
    for sub in sorted((p for p in folder.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        if not any(sub.iterdir()):
            sub.rmdir()  # a sweep folder left empty
    quantise_figures(folder)
    return rows


def draws_curves(folder: Path) -> bool:
    """Whether a figure of the folder draws its runs' curves: the report's (figures 1 and 2, FRF
    over unlearning steps or env frames) or ``budget_table.py``'s ``budget_curve.png``."""
    return (Path(folder) / "report.md").is_file() or (Path(folder) / "budget_curve.png").is_file()


def table_order(folder: Path) -> list[str]:
    """The sweeps in the order ``table.md`` lists them (``## <sweep>: ...``, heldout_table.py's)."""
    table = Path(folder) / "table.md"
    if not table.is_file():
        return []
    return list(dict.fromkeys(re.findall(r"^## ([^:\s]+):", table.read_text(), flags=re.M)))


def drop_figures(folder: Path) -> None:
    """Remove a folder's report figures, and say in its report, where it linked them, how to draw them."""
    folder = Path(folder)
    names = sorted(p.name for p in folder.glob("figure*.png"))
    for name in names:
        (folder / name).unlink()
    report = folder / "report.md"
    if not names or not report.is_file():
        return
    note = (
        f"Not kept in the tree ({', '.join(names)}); they are drawn from the rows, with this report, by "
        f"`python benchmarks/regenerate.py --report {folder.name} --out /tmp/reports`."
    )
    text = report.read_text()
    lines, noted = [], False
    for line in text.splitlines():
        if re.fullmatch(r"!\[(.+)\]\(\1\)", line) and line[2 : line.index("]")] in names:
            if not noted:
                lines.append(note)
                noted = True
            continue
        lines.append(line)
    report.write_text("\n".join(lines) + "\n" if noted else text.rstrip("\n") + "\n\n" + note + "\n")


def compact_all(results: Path) -> None:
    """Every folder of ``results`` that holds run folders or rows, each as :func:`compact` leaves it.

    The folders of :data:`PLAIN` keep plain rows and their figures; the others are packed, and
    their report figures dropped (``regenerate.py --report`` draws them from the rows)."""
    for folder in sorted(p for p in Path(results).iterdir() if p.is_dir()):
        if folder.name in SKIP or not (run_folders(folder) or rows_file(folder)):
            continue
        rows = compact(folder, curve=draws_curves(folder), packed=folder.name not in PLAIN, keep_runs=False)
        if folder.name not in PLAIN:
            drop_figures(folder)
        print(f"{folder}: {len(rows)} rows")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", type=Path, nargs="*")
    parser.add_argument("--rows", action="store_true", help="print the rows of these sweep folders")
    parser.add_argument("--expand", action="store_true", help="ROWS DEST: write the rows back as run folders")
    parser.add_argument(
        "--all", action="store_true", help="compact every folder of benchmarks/results (or of PATH)"
    )
    parser.add_argument("--packed", action="store_true", help="write runs.jsonl.gz")
    parser.add_argument("--no-curves", action="store_true", help="leave the curves out of the rows")
    parser.add_argument(
        "--order", nargs="*", default=[], help="these sweeps first, in this order (a table's)"
    )
    args = parser.parse_args()
    if args.all:
        compact_all(args.paths[0] if args.paths else Path(__file__).resolve().parent / "results")
    elif args.rows:
        sys.stdout.write(format_rows(rows_of(args.paths, curve=not args.no_curves)))
    elif args.expand:
        if len(args.paths) != 2:
            parser.error("--expand takes a rows file (or a folder holding one) and a destination")
        source, dest = args.paths
        expand(read_rows(source, failed=True), dest)
    else:
        for folder in args.paths:
            rows = compact(folder, curve=not args.no_curves, order=args.order, packed=args.packed or None)
            print(f"{folder}: {len(rows)} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
