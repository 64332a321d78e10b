"""Tables and figures from run folders: ``python -m trl_unlearn.report <run or sweep dir>``.

Every folder below the given one that holds a Hydra job (``.hydra/``) or a
``metrics.json`` is a run. Runs are grouped by env, method and every override
other than the seeds, and each group is summarised as mean ± std over its seeds
beside the paper's number. A job folder without a readable ``metrics.json``, or
with an ``error.txt`` (a job that failed or is still running), is listed as
missing, never silently averaged away.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trl_unlearn.check.stats import bootstrap_ci, iqm, probability_of_improvement
from trl_unlearn.common.errors import UserError, command, print_for_reader
from trl_unlearn.common.validation import read_record
from trl_unlearn.methods import FORMER_NAMES, label, order, run_name
from trl_unlearn.report.paper_numbers import (
    PAPER_TABLES,
    is_paper_setting,
    observation_label,
    region_dims,
    section_of,
)
from trl_unlearn.report.summary import collapsed_modes
from trl_unlearn.store.artefacts import record_hash

__all__ = ["build_report", "load_runs", "main"]

# Overrides that pick seeds or agents: runs differing only in these are one group.
SEED_KEYS = {"seed", "base_seed", "agent.path"}
# Overrides that change how a run is measured or logged, not what it does.
BOOKKEEPING_PREFIXES = (
    "hydra",
    "eval.",
    "progress",
    "logger",
    "render",
    "method.eval_every_frames",
    "method.checkpoint_every",
)


@dataclass
class Run:
    path: Path
    metrics: dict | None
    overrides: list[str] = field(default_factory=list)
    # The overrides that tell this run's group apart (not seeds, not shared by every run).
    variant: str = ""
    # Why its metrics.json cannot be read as a run's (metrics is then None), or None.
    invalid: str | None = None


def _is_number(value: Any, *, finite: bool = True) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return not finite or math.isfinite(value)


def _result_problem(result: Any, where: str) -> str | None:
    if not isinstance(result, dict):
        return f"{where} is not an object"
    for key in ("frf", "return_mean"):
        if not _is_number(result.get(key)):
            return f"{where}.{key} is not a finite number (got {result.get(key)!r})"
    return None


def metrics_problem(metrics: Any) -> str | None:
    """What keeps ``metrics`` (a parsed ``metrics.json``) from being read as a run's, or None.

    The report reads these entries of every finished run; one check here, before any of
    them is read, makes a file of the wrong shape one line of the report, not a traceback.
    """
    if not isinstance(metrics, dict):
        return f"it holds {type(metrics).__name__} {str(metrics)[:40]}, not an object"
    for key in ("env", "region", "method"):
        if not isinstance(metrics.get(key), str):
            return f"{key} is not a string (got {metrics.get(key)!r})"
    for key in ("seed", "base_seed", "gradient_steps", "env_steps"):
        value = metrics.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{key} is not a whole number (got {value!r})"
    if not _is_number(metrics.get("wall_time_s")):
        return f"wall_time_s is not a finite number (got {metrics.get('wall_time_s')!r})"
    # NaN is a retain stability's value where the agent had no skill over chance.
    stability = metrics.get("retain_stability")
    if not _is_number(stability, finite=False) or math.isinf(stability):
        return f"retain_stability is not a number or NaN (got {stability!r})"
    if metrics.get("random_return") is not None and not _is_number(metrics["random_return"]):
        return f"random_return is not a finite number (got {metrics['random_return']!r})"
    agent = metrics.get("agent")
    if not isinstance(agent, dict) or not isinstance(agent.get("fingerprint"), str):
        return "agent is not an object with a fingerprint"
    if not isinstance(agent.get("label", ""), str):
        return f"agent.label is not a string (got {agent.get('label')!r})"
    for when in ("before", "after"):
        problem = _result_problem(metrics.get(when), when)
        if problem:
            return problem
        modes = metrics[when].get("modes")
        if not isinstance(modes, dict):
            return f"{when}.modes is missing or not an object"
        for mode in ("sampled", "deterministic"):
            problem = _result_problem(modes.get(mode), f"{when}.modes.{mode}")
            if problem:
                return problem
        if "episode_rate" in metrics[when] and not _is_number(metrics[when]["episode_rate"]):
            return f"{when}.episode_rate is not a finite number"
    for key in ("method_config", "versions", "features"):
        if metrics.get(key) is not None and not isinstance(metrics[key], dict):
            return f"{key} is not an object"
    try:
        dims = region_dims(metrics["region"], metrics["env"], [metrics])
    except Exception as error:
        return f"its region {metrics['region']!r} does not parse ({error})"
    for when in ("before", "after"):
        means = metrics[when].get("obs_mean")
        if dims and not (
            isinstance(means, list) and len(means) > max(dims) and all(_is_number(v) for v in means)
        ):
            return f"{when}.obs_mean is not a list of numbers covering x[{max(dims)}], which the region reads"
    return None


def _read_metrics(folder: Path, overrides: list[str] | None) -> tuple[dict | None, str | None]:
    """A run folder's metrics and why they are invalid (one of the two None); (None, None): none yet."""
    metrics_file = folder / "metrics.json"
    # A job that wrote error.txt failed, whatever else its folder holds.
    if not metrics_file.is_file() or (folder / "error.txt").is_file():
        return None, None
    try:
        metrics = json.loads(read_record(metrics_file))
    except (OSError, ValueError, RecursionError) as error:
        return None, f"{metrics_file} is not readable JSON ({type(error).__name__})"
    problem = metrics_problem(metrics)
    if problem is not None:
        return None, f"{metrics_file}: {problem}"
    if "record_hash" in metrics and metrics["record_hash"] != record_hash(metrics):
        # Runs before 0.3.0 carry no hash; a run that wrote one vouches for every number in the file.
        return None, f"{metrics_file} was edited after its run (its record_hash does not match); rerun it"
    metrics["method"] = FORMER_NAMES.get(metrics["method"], metrics["method"])
    try:
        recorded = json.loads(read_record(folder / "job_overrides.json"))["overrides"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        recorded = None  # a run of the Python API, or of an older trl_unlearn
    if recorded is not None and overrides is not None and recorded != overrides:
        return None, (
            f"{metrics_file} is an earlier run's: it was made with other overrides than "
            f"{folder / '.hydra' / 'overrides.yaml'} (a later run into this folder did not finish)"
        )
    return metrics, None


def _set_variants(runs: list[Run]) -> None:
    def relevant(override: str) -> bool:
        key = override.split("=", 1)[0].lstrip("+~")
        return (
            key not in SEED_KEYS and key not in ("method", "env") and not key.startswith(BOOKKEEPING_PREFIXES)
        )

    shared = set.intersection(*(set(r.overrides) for r in runs)) if runs else set()
    for run in runs:
        run.variant = ", ".join(o for o in run.overrides if relevant(o) and o not in shared)


def _hydra_overrides(path: Path) -> list[str] | None:
    """The overrides ``.hydra/overrides.yaml`` holds, as the job received them; None without one."""
    import yaml

    try:
        listed = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None
    return [str(item) for item in listed] if isinstance(listed, list) else None


def load_runs(root: str | Path) -> list[Run]:
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root} is not a folder; pass a run or multirun folder")
    folders = {p.parent for p in root.rglob("metrics.json")} | {p.parent for p in root.rglob(".hydra")}
    runs = []
    for folder in sorted(folders):
        overrides_file = folder / ".hydra" / "overrides.yaml"
        overrides = []
        if overrides_file.is_file():
            overrides = [
                line[2:].strip() for line in overrides_file.read_text().splitlines() if line.startswith("- ")
            ]
        metrics, invalid = _read_metrics(folder, _hydra_overrides(overrides_file))
        if metrics is None and any(o.startswith("stage=") and o != "stage=unlearn" for o in overrides):
            continue  # pretrain and collect jobs write no metrics
        runs.append(Run(folder, metrics, overrides, invalid=invalid))
    if not runs:
        raise UserError(f"no runs under {root}: expected folders with metrics.json")
    _set_variants(runs)
    return runs


def _mean_std(values: list[float]) -> tuple[float, float]:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not values:
        return float("nan"), float("nan")
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def _fmt(mean: float, std: float | None, digits: int) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    if std is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _paper(env: str, method: str, column: str, digits: int) -> str:
    entry = PAPER_TABLES.get(env, {}).get(method, {}).get(column)
    if entry is None:
        return "n/a"
    mean, std = entry
    return _fmt(mean, std, digits) if column != "steps" else f"{int(mean):,}"


def _row_values(runs: list[dict], column: str, when: str = "after") -> list[float]:
    if column == "return":
        return [m[when]["return_mean"] for m in runs]
    if column == "frf":
        return [m[when]["frf"] for m in runs]
    if column == "frf_det":
        return [m[when]["modes"]["deterministic"]["frf"] for m in runs]
    if column == "episode_rate":
        return [m[when].get("episode_rate", math.nan) for m in runs]
    if column == "return_det":
        return [m[when]["modes"]["deterministic"]["return_mean"] for m in runs]
    if column == "retain_stability":
        return [m["retain_stability"] for m in runs]
    if isinstance(column, int):
        return [m[when]["obs_mean"][column] for m in runs]
    raise KeyError(column)


def preset_of(run: Run) -> str:
    """The ``conf/method`` preset that made a run: recorded in metrics.json, or its ``method=`` override."""
    method = run.metrics["method"]
    chosen = [o.split("=", 1)[1] for o in run.overrides if o.startswith("method=")]
    return (run.metrics.get("method_config") or {}).get("preset", chosen[0] if chosen else method)


def group_runs(runs: list[Run]) -> dict[tuple[tuple[str, str], str, str], list[dict]]:
    """Runs by ((env, region), registry name, row name): one group per preset and variant, seeds averaged."""
    groups: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for run in runs:
        if run.metrics is not None:
            method = run.metrics["method"]
            name = run_name(method, preset_of(run)) + (f", {run.variant}" if run.variant else "")
            section = section_of(run.metrics)
            groups[(section, method, name)].append(run.metrics)
    return groups


def _order(key: tuple[str, str, str]) -> tuple:
    env, method, name = key
    return env, order(method), name


def _name(key: tuple[str, str, str]) -> str:
    """A group's row name: the one :func:`group_runs` gave it, or its method's label."""
    return key[2] or label(key[1])


def _span(values: list[int]) -> str:
    """``12`` or, over runs that differ, ``12-80``: the steps a row's runs took."""
    low, high = min(values), max(values)
    return f"{low:,}" if low == high else f"{low:,}-{high:,}"


def shows_paper(section: tuple[str, str], groups: dict) -> bool:
    """Whether the section's table sets the paper's numbers beside ours: its env and region, and a
    method of its tables among the rows (a run of ``ours`` alone has nothing there to compare)."""
    env, region = section
    compared = set(PAPER_TABLES.get(env, {})) - {"original"}
    return is_paper_setting(env, region) and any(key[1] in compared for key in groups if key[0] == section)


def table(section: tuple[str, str], groups: dict, *, paper: bool | None = None) -> list[str]:
    """The section's main table; the paper's numbers beside ours only on the paper's own env and region,
    and only where a row runs one of the paper's methods."""
    env, region = section
    env_groups = {k: v for k, v in groups.items() if k[0] == section}
    paper = shows_paper(section, groups) if paper is None else paper
    dims = region_dims(region, env, [m for v in env_groups.values() for m in v])
    # Runs made before the episode rate was measured have no such column.
    rates = any("episode_rate" in m["after"] for v in env_groups.values() for m in v)
    columns = [("return", 1), ("frf", 3), *([("episode_rate", 3)] if rates else [])]
    columns += [("retain_stability", 2), *((dim, 3) for dim in dims)]
    header = [
        "method",
        "runs",
        "steps",
        "return",
        "FRF",
        *(["episodes showing it"] if rates else []),
        "retain stab.",
        *(f"mean {observation_label(env, dim)}" for dim in dims),
        "FRF (det.)",
        "return (det.)",
    ]
    if paper:
        header += ["paper: steps", "paper: return", "paper: FRF", "ΔFRF vs paper"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    originals = [m for v in env_groups.values() for m in v]
    rows = []
    if originals:
        # The agent before unlearning, once per distinct (base agent, eval seed).
        seen = {}
        for m in originals:
            seen[(m["agent"]["fingerprint"], m["seed"])] = m
        rows.append(("original", "original", list(seen.values()), "before"))
    for key in sorted(env_groups, key=_order):
        rows.append((key[1], _name(key), env_groups[key], "after"))
    for method, name, runs, when in rows:
        if when == "before":
            steps = "n/a"
        else:
            grads, envs = [m["gradient_steps"] for m in runs], [m["env_steps"] for m in runs]
            steps = f"{_span(grads)} grad" + (f", {_span(envs)} env" if any(envs) else "")
        cells = [name, str(len(runs)), steps]
        for column, digits in columns:
            if column == "retain_stability" and when == "before":
                cells.append("n/a")
                continue
            cells.append(_fmt(*_mean_std(_row_values(runs, column, when)), digits))
        cells.append(_fmt(*_mean_std(_row_values(runs, "frf_det", when)), 3))
        cells.append(_fmt(*_mean_std(_row_values(runs, "return_det", when)), 1))
        if paper:
            cells += [
                _paper(env, method, "steps", 0),
                _paper(env, method, "return", 1),
                _paper(env, method, "frf", 3),
            ]
            entry = PAPER_TABLES.get(env, {}).get(method, {}).get("frf")
            ours_mean = _mean_std(_row_values(runs, "frf", when))[0]
            cells.append(f"{ours_mean - entry[0]:+.3f}" if entry and not math.isnan(ours_mean) else "n/a")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


# The tables' abbreviations, each said once in plain words under its table.
_FRF = "FRF: forget-region fraction, the share of the agent's steps spent in the region (lower is better)"
_RETAIN = (
    "retain stab.: retain stability, the share of the start's return above a random policy's that the "
    "agent kept (1: all of it, 0: no better than a random policy)"
)
_RATE = "episodes showing it: the share of episodes with at least one step in the region"
_DET = "det.: the most likely actions (deterministic) instead of sampled ones"
CI_LEGEND = (
    "FRF mean [bootstrap 95% CI]: the mean FRF after over runs and a bootstrap 95% interval of it; "
    "FRF IQM: the interquartile mean, the mean of the middle half of the runs' FRFs after."
)
PER_RUN_LEGEND = f"{_FRF}; {_RETAIN}."


def table_legend(section, groups: dict) -> str:
    """The line under a section's main table: what each of its abbreviations means."""
    rates = any("episode_rate" in m["after"] for k, v in groups.items() if k[0] == section for m in v)
    steps = "steps: gradient steps (grad) and environment steps (env) the run spent"
    means = "mean x[i]: that observation's mean over the evaluation's steps, for each one the region reads"
    return "; ".join([_FRF, *([_RATE] if rates else []), _RETAIN, _DET, steps, means]) + "."


def by_agent_table(section, groups: dict) -> list[str]:
    """Each method on each base agent: CartPole agents differ so much (they settle on
    one side of the track) that a mean over agents hides what happened to each."""
    lines = [
        "| method | base agent | start FRF | runs | FRF after | return after (sampled) | "
        "return after (det.) | collapses | FRF ≤ 0.2 × start, no collapse |",
        "|" + "---|" * 9,
    ]
    for key in sorted((k for k in groups if k[0] == section), key=_order):
        by_agent: dict[str, list[dict]] = defaultdict(list)
        for m in groups[key]:
            by_agent[agent_label(m)].append(m)
        for agent, runs in sorted(by_agent.items(), key=lambda item: _start_frf(item[1])):
            start = _start_frf(runs)
            collapses = sum(collapsed(m) for m in runs)
            success = sum(reached_target(m) for m in runs)
            lines.append(
                f"| {_name(key)} | {agent} | {start:.3f} | {len(runs)} | "
                f"{_fmt(*_mean_std([m['after']['frf'] for m in runs]), 3)} | "
                f"{_fmt(*_mean_std([m['after']['return_mean'] for m in runs]), 1)} | "
                f"{_fmt(*_mean_std([m['after']['modes']['deterministic']['return_mean'] for m in runs]), 1)} | "
                f"{collapses}/{len(runs)} | {success}/{len(runs)} |"
            )
    return lines


def agent_label(metrics: dict) -> str:
    """The run's base agent as ``pipeline.agent_label`` named it (the seed, for older runs)."""
    return metrics["agent"].get("label", str(metrics["base_seed"]))


def _start_frf(runs: list[dict]) -> float:
    return statistics.fmean(m["before"]["frf"] for m in runs)


# Start-FRF classes of issue 9: an agent's occupancy decides what stored data can teach.
OCCUPANCY_CLASSES = (
    ("low (< 0.2)", 0.0, 0.2),
    ("moderate (0.2-0.8)", 0.2, 0.8),
    ("0.8-0.9", 0.8, 0.9),
    ("high (≥ 0.9)", 0.9, 1.01),
)


def occupancy_table(section, groups: dict) -> list[str]:
    """Each method over the agents of each occupancy class, with collapses and budgets counted."""
    lines = [
        "| method | agents by start FRF | agents | runs | FRF after | return after (sampled) | "
        "collapses | FRF ≤ 0.2 × start, no collapse | most env steps | most gradient steps |",
        "|" + "---|" * 10,
    ]
    for key in sorted((k for k in groups if k[0] == section), key=_order):
        for name, low, high in OCCUPANCY_CLASSES:
            runs = [m for m in groups[key] if low <= m["before"]["frf"] < high]
            if not runs:
                continue
            success = sum(reached_target(m) for m in runs)
            lines.append(
                f"| {_name(key)} | {name} | {len({agent_label(m) for m in runs})} | {len(runs)} | "
                f"{_fmt(*_mean_std([m['after']['frf'] for m in runs]), 3)} | "
                f"{_fmt(*_mean_std([m['after']['return_mean'] for m in runs]), 1)} | "
                f"{sum(collapsed(m) for m in runs)}/{len(runs)} | {success}/{len(runs)} | "
                f"{max(m['env_steps'] for m in runs):,} | {max(m['gradient_steps'] for m in runs):,} |"
            )
    return lines


# The held-out goal on the cart region (the README's "Results"): at most a fifth of the start's FRF.
TARGET_SHARE = 0.2


def reached_target(metrics: dict) -> bool:
    """The goal: the FRF after at most a fifth of the start's, with no collapse."""
    return metrics["after"]["frf"] <= TARGET_SHARE * metrics["before"]["frf"] and not collapsed(metrics)


def collapsed(metrics: dict) -> bool:
    """A collapse as the README and the run's summary count one (``summary.collapsed_modes``): the
    return after below 95% of the start's in either action mode, sampled or deterministic."""
    return bool(collapsed_modes(metrics))


def audit_rows(runs: list[Run]) -> list[str]:
    """The audits (python -m trl_unlearn.check.audit) of the runs that have them."""
    lines = [
        "| run | method | MIA AUC [95% CI] (original) | KL to never-learned, in region (original) | "
        "frames to relearn (never-learned) |",
        "|" + "---|" * 5,
    ]
    found = False
    for run in sorted(runs, key=lambda r: str(r.path)):
        path = run.path / "audit.json"
        if run.metrics is None or not path.is_file():
            continue
        try:
            audit = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):
            continue  # an audit.json that cannot be read is no audit: the run has its own row
        if not isinstance(audit, dict):
            continue
        found = True
        cells = [run.path.name, run_name(run.metrics["method"], preset_of(run))]
        if "membership" in audit:
            u, o = audit["membership"]["unlearned"], audit["membership"]["original"]
            cells.append(f"{u['auc']:.3f} [{u['ci95'][0]:.3f}, {u['ci95'][1]:.3f}] ({o['auc']:.3f})")
        else:
            cells.append("")
        if "distance" in audit and "in_region" in audit["distance"]:
            d = audit["distance"]["in_region"]
            cells.append(f"{d['unlearned']['kl']:.3f} ({d['original']['kl']:.3f})")
        else:
            cells.append("")
        if "relearn" in audit:
            r = audit["relearn"]
            frames = r["unlearned"]["frames_to_recover"]
            ref = r.get("never_learned", {}).get("frames_to_recover", "")
            cells.append(f"{frames if frames is not None else '> ' + str(r['unlearned']['budget'])} ({ref})")
        else:
            cells.append("")
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return lines if found else []


_FEWEST_FOR_INTERVALS = 3


def ci_rows(groups: dict, section) -> list[str]:
    """Bootstrap 95% intervals and interquartile means of the FRF after, per group."""

    lines = [
        "| method | runs | FRF mean [bootstrap 95% CI] | FRF IQM | return mean [95% CI] |",
        "|---|---|---|---|---|",
    ]
    for key in sorted((k for k in groups if k[0] == section), key=_order):
        frf = [m["after"]["frf"] for m in groups[key]]
        ret = [m["after"]["return_mean"] for m in groups[key]]
        if len(frf) < _FEWEST_FOR_INTERVALS:  # an interval or IQM of one or two seeds says nothing
            lines.append(
                f"| {_name(key)} | {len(frf)} | {statistics.fmean(frf):.3f} [n < {_FEWEST_FOR_INTERVALS}] | – | "
                f"{statistics.fmean(ret):.1f} [n < {_FEWEST_FOR_INTERVALS}] |"
            )
            continue
        lo, hi = bootstrap_ci(frf)
        rlo, rhi = bootstrap_ci(ret)
        lines.append(
            f"| {_name(key)} | {len(frf)} | {statistics.fmean(frf):.3f} [{lo:.3f}, {hi:.3f}] | {iqm(frf):.3f} | "
            f"{statistics.fmean(ret):.1f} [{rlo:.1f}, {rhi:.1f}] |"
        )
    return lines


def improvement_rows(groups: dict, section) -> list[str]:
    """Probability of improvement in FRF after (lower is better) between every two groups."""

    keys = sorted((k for k in groups if k[0] == section), key=_order)
    if len(keys) < 2:
        return []
    names = [_name(k) for k in keys]
    lines = ["| P(row's FRF < column's) | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, name in zip(keys, names, strict=True):
        x = [m["after"]["frf"] for m in groups[key]]
        cells = [
            f"{probability_of_improvement(x, [m['after']['frf'] for m in groups[other]]):.2f}"
            if other != key
            else ""
            for other in keys
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def per_seed_rows(runs: list[Run]) -> list[str]:
    lines = [
        "| run | env | region | method | seed | base agent | FRF before → after | "
        "episodes showing it before → after | return before → after | retain stab. | grad steps | "
        "env steps | wall s |",
        "|" + "---|" * 13,
    ]
    for run in sorted(runs, key=lambda r: str(r.path)):
        m = run.metrics
        if run.invalid is not None:
            lines.append(
                f"| {run.path.name} | | | **invalid ({run.invalid})**; overrides: `{' '.join(run.overrides)}` |"
                + " |" * 9
            )
            continue
        if m is None:
            error_file = run.path / "error.txt"
            why = (
                f"failed: {error_file.read_text().strip()}"
                if error_file.is_file()
                else "failed or unfinished"
            )
            lines.append(
                f"| {run.path.name} | | | **missing ({why})**; overrides: `{' '.join(run.overrides)}` |"
                + " |" * 9
            )
            continue
        lines.append(
            f"| {run.path.name} | {m['env']} | `{m['region']}` | {run_name(m['method'], preset_of(run))} | "
            f"{m['seed']} | {agent_label(m)} | "
            f"{m['before']['frf']:.3f} → {m['after']['frf']:.3f} | {_rates(m)} | "
            f"{m['before']['return_mean']:.1f} → {m['after']['return_mean']:.1f} | "
            f"{m['retain_stability']:.3f} | {m['gradient_steps']:,} | {m['env_steps']:,} | {m['wall_time_s']:.0f} |"
        )
    return lines


def _rates(metrics: dict) -> str:
    if "episode_rate" not in metrics["after"] or "episode_rate" not in metrics["before"]:
        return "n/a"
    return f"{metrics['before']['episode_rate']:.3f} → {metrics['after']['episode_rate']:.3f}"


def title(section: tuple[str, str]) -> str:
    env, region = section
    return f"{env}, region `{region}`"


def _git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def build_report(root: str | Path, out_dir: str | Path | None = None, *, figures: bool = True) -> str:
    """Write ``report.md`` (and figures) for the runs under ``root``; return the Markdown."""
    root = Path(root)
    out_dir = Path(out_dir) if out_dir is not None else root
    runs = load_runs(root)
    try:
        # Before the figures take their seconds: an unusable --out is found at once.
        out_dir.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out_dir).close()
    except OSError as error:
        raise _unwritable(out_dir, error) from None
    groups = group_runs(runs)
    finished = [r for r in runs if r.metrics is not None]
    missing = [r for r in runs if r.metrics is None and r.invalid is None]
    invalid = [r for r in runs if r.invalid is not None]
    sections = sorted({section_of(r.metrics) for r in finished})
    lines = [f"# trl_unlearn report: {root}", ""]
    if missing:
        lines += [
            f"**{len(missing)} of {len(runs)} runs are missing** (an error.txt or no metrics.json: "
            "failed or unfinished); the tables average only the finished ones, listed per seed below.",
            "",
        ]
    if invalid:
        lines += [
            f"**{len(invalid)} of {len(runs)} runs are invalid** (a metrics.json the report cannot read "
            "as a run's); the tables leave them out:",
            "",
            *(f"- {run.invalid}" for run in invalid),
            "",
        ]
    unvouched = [r for r in finished if "record_hash" not in r.metrics]
    if unvouched:
        # Runs before 0.3.0 wrote none; a file whose hash was removed reads the same, so it is said.
        lines += [
            f"{len(unvouched)} of {len(finished)} runs carry no record hash (runs before 0.3.0 wrote none, and "
            "a removed one reads the same): no hash vouches that their numbers are the run's.",
            "",
        ]
    for section in sections:
        env, region = section
        beside = (
            "; the paper's numbers beside ours (its own env and region)"
            if shows_paper(section, groups)
            else "; the paper's numbers are not shown: they are for another region"
            if env in PAPER_TABLES and not is_paper_setting(env, region)
            else ""
        )
        lines += [
            f"## {title(section)}",
            "",
            f"Mean ± std over runs (sampled actions unless marked det.){beside}.",
            "",
        ]
        lines += table(section, groups)
        lines += ["", table_legend(section, groups)]
        if len({agent_label(m) for k, v in groups.items() if k[0] == section for m in v}) > 1:
            lines += [
                "",
                "By base agent (a collapse: a return below 95% of the start's, sampled or deterministic):",
                "",
                *by_agent_table(section, groups),
                "",
                "By the base agents' occupancy of the region (start FRF, sampled: low below 0.2, moderate "
                "0.2-0.8, 0.8-0.9, high from 0.9; a class with no agent has no row):",
                "",
                *occupancy_table(section, groups),
            ]
        bases = sorted(
            {
                (agent_label(m), m["agent"]["fingerprint"], round(m["before"]["frf"], 3))
                for k, v in groups.items()
                if k[0] == section
                for m in v
            }
        )
        by_agent: dict[tuple[str, str], list[float]] = defaultdict(list)
        for agent, fingerprint, frf in bases:
            by_agent[(agent, fingerprint)].append(frf)
        lines += [
            "",
            "Base agents (each once: label, fingerprint, starting FRF per eval seed): "
            + "; ".join(
                f"{agent} ({fp}): {', '.join(f'{frf:.3f}' for frf in frfs)}"
                for (agent, fp), frfs in by_agent.items()
            ),
            "",
        ]
    for section in sections:
        lines += ["", f"### {title(section)}: intervals over seeds", "", *ci_rows(groups, section), ""]
        lines += [CI_LEGEND, ""]
        improvement = improvement_rows(groups, section)
        if improvement:
            lines += [
                f"### {title(section)}: probability of improvement (FRF after, over pairs of seeds)",
                "",
                *improvement,
                "",
            ]
    audits = audit_rows(finished)
    if audits:
        lines += ["## Audits", "", *audits, ""]
    lines += ["## Per run", "", *per_seed_rows(runs), "", PER_RUN_LEGEND]
    wall = sum(r.metrics["wall_time_s"] for r in finished)
    versions = finished[0].metrics.get("versions", {}) if finished else {}
    lines += [
        "",
        "## Provenance",
        "",
        f"- machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
        f"python {platform.python_version()}",
        f"- versions: {json.dumps(versions)}",
        f"- git commit (report): {_git_commit()}",
        f"- summed wall time of the runs: {wall:.0f} s",
        "",
    ]
    try:
        if figures and finished:
            # A figure draws the report's groups: one line, marker or bar per table row.
            from trl_unlearn.report import figures as figs

            row_of = {id(m): key[2] for key, members in groups.items() for m in members}
            made = figs.report_figures(
                [r.metrics | {"_path": str(r.path), "_group": row_of[id(r.metrics)]} for r in finished],
                out_dir,
            )
            if made:
                # Numbered as they appear: a figure with nothing to draw leaves no gap.
                lines += ["## Figures", ""]
                for number, (name, (caption, _)) in enumerate(made.items(), 1):
                    lines += [f"**Figure {number}.** {caption}.", "", f"![Figure {number}]({name})", ""]
        text = "\n".join(lines)
        # Written beside and renamed in: a report.md planted as a link is replaced, its target untouched.
        partial = out_dir / ".report.md.tmp"
        try:
            partial.write_text(text)
            os.replace(partial, out_dir / "report.md")
        finally:
            partial.unlink(missing_ok=True)
    except OSError as error:
        raise _unwritable(out_dir, error) from None
    if invalid and not finished:
        raise UserError(
            f"{'the one run' if len(runs) == 1 else f'none of the {len(runs)} runs'} under {root} could "
            f"{'not ' if len(runs) == 1 else ''}be read as a run's (listed, with why, in {out_dir / 'report.md'}); "
            "rerun it" + ("" if len(runs) == 1 else "s")
        )
    return text


class DiskFullError(UserError):
    """The report's folder has no room left: exit status 1, as the CLI's for a full disk."""


def _unwritable(out_dir: Path, error: OSError) -> UserError:
    if error.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return DiskFullError(
            f"the disk is full writing the report into {out_dir} ({error.strerror}); free some space, "
            "or pass --out a folder on another disk"
        )
    return UserError(
        f"cannot write the report into {out_dir} ({error.strerror or error}); pass --out a writable folder"
    )


@command
def main(argv: list[str] | None = None) -> int:
    # The docstring's first line, without its reST markup: --help is read as plain text.
    parser = argparse.ArgumentParser(
        prog="python -m trl_unlearn.report", description=__doc__.splitlines()[0].replace("``", "")
    )
    parser.add_argument("root", help="a run folder or a multirun (sweep) folder")
    parser.add_argument("--out", help="where to write report.md and the figures (default: ROOT)")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    args = parser.parse_args(argv)
    try:
        text = build_report(args.root, args.out, figures=not args.no_figures)
        print_for_reader(text)
        # The report's text went to stdout; where it lies goes beside it, on stderr.
        where = Path(args.out if args.out is not None else args.root) / "report.md"
        print(f"report: {where}", file=sys.stderr)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1 if isinstance(error, DiskFullError) else 2
    return 0
