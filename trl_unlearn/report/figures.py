"""The report's figures (the paper's Figures 1-4) and each run's own pictures."""

from __future__ import annotations

import csv
import os
import statistics
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from trl_unlearn.common.errors import UserError
from trl_unlearn.envs.gridworlds import ROOMS, grid_features
from trl_unlearn.methods import REGISTRY, colour, order, run_name
from trl_unlearn.report.paper_numbers import observation_label, region_dims, section_of

__all__ = ["read_curve", "report_figures"]

ORIGINAL_COLOUR = "tab:gray"
# A method's colour is its registry entry's; its second and later presets or variants
# differ from its first by line style, marker and hatch.
_LINESTYLES = ("-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)))
_MARKERS = ("o", "D", "^", "s", "P", "v")
_HATCHES = ("", "//", "..", "xx")
# A level drawn across a plot of curves is dashed, whatever its group's line style.
_LEVELS = ("--", ":", "-.", (0, (1, 4)))


def read_curve(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / "curve.csv"
    if not path.is_file():
        return []
    with path.open() as handle:
        return [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()}
            for row in csv.DictReader(handle)
        ]


def _groups(metrics: list[dict], section: tuple[str, str]) -> dict[str, list[dict]]:
    """The runs of a section (env, region) by the report's groups (a table row each, ``_group``), in table order."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for m in metrics:
        if section_of(m) == section:
            name = m.get("_group") or run_name(m["method"], m.get("method_config", {}).get("preset"))
            groups[name].append(m)
    return dict(sorted(groups.items(), key=lambda item: (order(item[1][0]["method"]), item[0])))


def _styles(groups: dict[str, list[dict]]) -> dict[str, dict]:
    seen: dict[str, int] = defaultdict(int)
    styles = {}
    for name, runs in groups.items():
        method = runs[0]["method"]
        k = seen[method]
        seen[method] += 1
        styles[name] = {
            "color": colour(method),
            "linestyle": _LINESTYLES[k % len(_LINESTYLES)],
            "marker": _MARKERS[k % len(_MARKERS)],
            "hatch": _HATCHES[k % len(_HATCHES)],
            "level": _LEVELS[k % len(_LEVELS)],
        }
    return styles


def _curves(runs: list[dict], x_key: str) -> list[list[dict]]:
    return [c for c in (read_curve(m["_path"]) for m in runs) if c and x_key in c[0]]


def _originals(groups: dict[str, list[dict]]) -> list[dict]:
    """The agents before unlearning, once per (base agent, eval seed)."""
    return list({(m["agent"]["fingerprint"], m["seed"]): m for v in groups.values() for m in v}.values())


def _legend(ax) -> None:
    # Beside the plot: a legend of many groups inside it would cover their lines.
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def _title(section: tuple[str, str]) -> str:
    env, region = section
    return f"{env}, region {region}"


def _save(fig, path: Path, dpi: int = 110, *, layout: bool = True) -> None:
    """Write the figure whole or not at all (a full disk leaves the previous file, or none), and close it."""
    if layout:
        fig.tight_layout()
    partial = path.with_name(f".{path.name}.tmp")
    try:
        fig.savefig(partial, dpi=dpi, format=path.suffix.lstrip("."))
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
        plt.close(fig)


# Figure 1's band, named once: the caption, the title and the legend all say this.
CURVE_BAND = "band: ± std over the runs, as in the tables"
_FEWEST_FOR_BAND = 2


def held_frf(curve: list[dict], start: float) -> list[tuple[float, float]]:
    """(step, FRF of the agent the run holds after it) for each row of a run's curve: a kept round's own
    FRF; an undone round's (``kept`` 0) that of the candidate the run went back to, its lowest-FRF kept
    round so far (``online`` restores it) or, before any, the start (``start``, the step-0 point)."""
    points, best = [], None
    for row in curve:
        kept = row.get("kept", 1)
        if kept != kept or kept:  # no kept column (NaN), or kept
            value = row["frf"]
            if best is None or value < best:
                best = value
        else:
            value = best if best is not None and best < start else start
        points.append((row["step"], value))
    return points


def curve_points(stepping: list[tuple[dict, list[dict]]]) -> dict:
    """A group's Figure 1 line from its stepping runs: the steps, and at each the mean and population std
    (the tables' ±) of the held FRF over the runs that reached it, and how many did."""
    by_step: dict[float, list[float]] = defaultdict(list)
    for m, curve in stepping:
        by_step[0.0].append(m["before"]["frf"])
        for step, value in held_frf(curve, m["before"]["frf"]):
            by_step[step].append(value)
    steps = sorted(by_step)
    values = [np.array(by_step[step]) for step in steps]
    return {
        "steps": np.array(steps, dtype=float),
        "mean": np.array([v.mean() for v in values]),
        "std": np.array([v.std() for v in values]),
        "runs": np.array([len(v) for v in values]),
    }


def table_frf(runs: list[dict]) -> tuple[float, float]:
    """The table's FRF after of a group: mean ± population std over all its runs (``tables._mean_std``)."""
    values = [m["after"]["frf"] for m in runs if not np.isnan(m["after"]["frf"])]
    if not values:
        return float("nan"), float("nan")
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def curve_episodes(curves: list[list[dict]]) -> str:
    """How many fresh episodes each run's point of a curve rests on (``episodes`` of curve.csv), or ""."""
    counts = sorted(
        {int(row["episodes"]) for c in curves for row in c if not np.isnan(row.get("episodes", np.nan))}
    )
    if not counts:
        return ""
    return f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"


def figure_unlearning_curves(metrics: list[dict], section: tuple[str, str], path: Path) -> list[str]:
    """FRF over unlearning steps (a round, for ``online``), a line per group that takes them, with
    :data:`CURVE_BAND`; each line starts at its runs' FRF before and ends beside a diamond at the
    table's FRF after (mean ± std over all the group's runs).

    Runs of one group may take different numbers of steps (``online`` stops when its target is reached):
    each step's mean is over the runs that reached it, so no run's last steps are dropped; where fewer
    than two runs remain the line goes on faint, without a band. An undone round is drawn at the agent
    the run holds after it (:func:`held_frf`), not at the candidate it threw away.
    """
    groups = _groups(metrics, section)
    styles = _styles(groups)
    drawn = {}
    for name, runs in groups.items():
        # Only the runs that took steps: a run of the set-point path has no curve, and its FRF before
        # would weigh on step 0 alone.
        stepping = [(m, c) for m in runs if (c := read_curve(m["_path"])) and "step" in c[0]]
        if stepping:
            drawn[name] = (runs, stepping)
    if not drawn:
        return []
    fig, ax = plt.subplots(figsize=(9, 3.8))
    # Bands of many groups over one another would hide the lines.
    band_alpha = max(0.04, 0.3 / len(drawn))
    episodes = curve_episodes([c for _, stepping in drawn.values() for _, c in stepping])
    for name, (runs, stepping) in drawn.items():
        line = curve_points(stepping)
        steps, mean, std = line["steps"], line["mean"], line["std"]
        banded = line["runs"] >= _FEWEST_FOR_BAND
        style = styles[name]
        common = {"color": style["color"], "ls": style["linestyle"]}
        if banded.any():
            # The stretch of two or more runs; the one-run tail drawn faint from its last such step.
            last = int(np.nonzero(banded)[0][-1])
            label = f"{name} (n={len(stepping)}" + (
                f" of {len(runs)}: the runs that took steps)" if len(stepping) < len(runs) else ")"
            )
            ax.plot(steps[: last + 1], mean[: last + 1], marker=".", label=label, **common)
            ax.fill_between(
                steps[: last + 1], (mean - std)[: last + 1], (mean + std)[: last + 1],
                alpha=band_alpha, color=style["color"],
            )  # fmt: skip
            tail = slice(last, None)
        else:
            last, tail = -1, slice(None)
        if last < len(steps) - 1:
            ax.plot(steps[tail], mean[tail], marker=".", alpha=0.35, lw=0.8, **common,
                    label=f"{name}: steps one run reached" if last >= 0 else f"{name} (one run)")  # fmt: skip
        after, spread = table_frf(runs)
        ax.errorbar(
            [steps[-1]], [after], yerr=[spread] if len(runs) > 1 else None,
            color=style["color"], marker="D", ls="none", capsize=3,
        )  # fmt: skip
    ax.plot([], [], "kD", ls="none", label="after: the table's FRF (mean ± std over all the group's runs)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(
        "unlearning step (online: round; 0: before)"
        + (f"\neach run's point at a round rests on {episodes} fresh episodes" if episodes else "")
    )
    ax.set_ylabel("forget-region fraction")
    ax.set_title(
        f"{_title(section)}: FRF by step, the mean over the runs that reached it\n{CURVE_BAND}", fontsize=9
    )
    _legend(ax)
    _save(fig, path)
    return list(drawn)


def figure_retraining(metrics: list[dict], section: tuple[str, str], path: Path) -> list[str]:
    """The env-trained groups' FRF and return over their frames, the others' end marked.

    The env-trained methods are those whose registry entry ``trains_in_env`` (PPO on a region-shaped
    reward); a search that also counts env frames (input_edit, ours's set-point path) is drawn as the
    others are, by its end."""
    groups = _groups(metrics, section)
    styles = _styles(groups)
    stepping = {
        name: curves
        for name, runs in groups.items()
        if all(m["method"] in REGISTRY and REGISTRY[m["method"]].trains_in_env for m in runs) and (curves := _curves(runs, "frames"))
    }
    if not stepping:
        return []
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for name, curves in stepping.items():
        style = styles[name]
        for i, curve in enumerate(curves):
            frames = [row["frames"] for row in curve]
            line = {"color": style["color"], "ls": style["linestyle"], "alpha": 0.7}
            top.plot(frames, [row["frf"] for row in curve], label=name if i == 0 else None, **line)
            bottom.plot(frames, [row["return_mean"] for row in curve], **line)
    stored = [name for name in groups if name not in stepping]
    for name in stored:
        runs, style = groups[name], styles[name]
        line = {"color": style["color"], "ls": style["level"], "lw": 1}
        top.axhline(np.mean([m["after"]["frf"] for m in runs]), label=f"{name}, after", **line)
        bottom.axhline(np.mean([m["after"]["return_mean"] for m in runs]), **line)
    _legend(top)
    top.set_ylabel("FRF")
    bottom.set_ylabel("return (shaping off)")
    bottom.set_xlabel("environment frames")
    top.set_title(f"{_title(section)}: env-budget methods on the shaped reward", fontsize=9)
    _save(fig, path)
    return [*stepping, *stored]


def figure_frf_vs_return(metrics: list[dict], section: tuple[str, str], path: Path) -> list[str]:
    """Per-seed FRF against return, one colour per method and one marker per group."""
    groups = _groups(metrics, section)
    if not groups:
        return []
    styles = _styles(groups)
    fig, ax = plt.subplots(figsize=(8.5, 4.2))
    originals = _originals(groups)
    ax.scatter(
        [m["before"]["frf"] for m in originals],
        [m["before"]["return_mean"] for m in originals],
        marker="x",
        color=ORIGINAL_COLOUR,
        label="original",
    )
    for name, runs in groups.items():
        ax.scatter(
            [m["after"]["frf"] for m in runs],
            [m["after"]["return_mean"] for m in runs],
            marker=styles[name]["marker"],
            color=styles[name]["color"],
            label=name,
            alpha=0.8,
        )
    ax.set_xlabel("forget-region fraction (lower is better)")
    ax.set_ylabel("return")
    ax.set_title(f"{_title(section)}: per seed (ideal: upper left)", fontsize=9)
    _legend(ax)
    _save(fig, path)
    return list(groups)


def figure_summary_bars(metrics: list[dict], section: tuple[str, str], path: Path) -> list[str]:
    """FRF, return and the mean of each observation dimension the region reads, per group."""
    groups = _groups(metrics, section)
    if not groups:
        return []
    styles = _styles(groups)
    rows = {"original": [(m["before"], ORIGINAL_COLOUR, "") for m in _originals(groups)]}
    for name, runs in groups.items():
        rows[name] = [(m["after"], styles[name]["color"], styles[name]["hatch"]) for m in runs]
    names = list(rows)
    env, region = section
    dims = region_dims(region, env, [m for runs in groups.values() for m in runs])
    measures = [("FRF", lambda r: r["frf"]), ("return", lambda r: r["return_mean"])]
    measures += [(f"mean {observation_label(env, dim)}", lambda r, d=dim: r["obs_mean"][d]) for dim in dims]
    fig, axes = plt.subplots(
        len(measures), 1, figsize=(max(6, 0.9 * len(names)), 2.4 * len(measures)), sharex=True
    )
    for ax, (ylabel, value) in zip(axes, measures, strict=True):
        values = [np.array([value(result) for result, _, _ in rows[name]]) for name in names]
        ax.bar(
            names,
            [v.mean() for v in values],
            yerr=[v.std() for v in values],
            color=[rows[name][0][1] for name in names],
            hatch=[rows[name][0][2] for name in names],
            capsize=3,
        )
        ax.set_ylabel(ylabel)
    axes[-1].tick_params(axis="x", labelrotation=30)
    axes[0].set_title(f"{_title(section)}: mean ± std over seeds", fontsize=9)
    _save(fig, path)
    return list(groups)


# The report's figures, each file named by what it shows (then the env, and the region's number).
REPORT_FIGURES = (
    (
        "curves",
        "FRF over the unlearning steps, a line per method that takes gradient steps, each step's mean over "
        f"the runs that reached it ({CURVE_BAND}; a stretch that rests on one run is drawn faint, without a "
        "band); an undone round is drawn at the agent the run went back to, its best kept round or the "
        "start; the diamond is the table's FRF after (mean ± std over all the group's runs)",
    ),
    ("retraining", "FRF and return over the env frames of the methods that train in the env"),
    ("frf_vs_return", "FRF against return after unlearning, one point per run"),
    ("summary", "FRF, return and the observation means the region reads, per method (mean ± std over seeds)"),
)


def report_figures(metrics: list[dict], out_dir: Path) -> dict[str, tuple[str, list[str]]]:
    """Write the report's figures; each file name with its caption and the groups (table rows) it draws."""
    draw = {
        "curves": figure_unlearning_curves,
        "retraining": figure_retraining,
        "frf_vs_return": figure_frf_vs_return,
        "summary": figure_summary_bars,
    }
    made = {}
    sections = sorted({section_of(m) for m in metrics})
    for section in sections:
        env, _ = section
        short = env.split("-")[0].lower()
        regions_of_env = [s for s in sections if s[0] == env]
        if len(regions_of_env) > 1:
            short += f"_region{regions_of_env.index(section) + 1}"
        for kind, caption in REPORT_FIGURES:
            name = f"{kind}_{short}.png"
            drawn = draw[kind](metrics, section, out_dir / name)
            if drawn:
                made[name] = (f"{caption}; {_title(section)}", drawn)
    return made


def run_figures(
    output_dir: Path,
    curve: list[dict],
    before,
    after,
    region,
    env_id: str,
    method: str = "",
    env_steps: int | None = None,
    judged_against: dict | None = None,
) -> list[str]:
    """A run's own pictures: ``curve.png`` (FRF and return over the run) and
    ``occupancy.png`` (where the agent spends its time before and after, region shaded),
    in the colour of ``method`` (its registry name).

    ``before`` and ``after`` are :class:`~trl_unlearn.agents.evaluation.EvalResult` with
    their observations; ``env_steps`` the run's total (the after point's place on an env-step axis);
    ``judged_against`` the start's FRF and return that the rounds were judged against (``online``'s
    ``start``, from the stored episodes), drawn as a dashed line where it differs from the evaluation's.
    """
    import torch

    made = []
    if curve:
        x_key = "env_steps" if "env_steps" in curve[0] else "step" if "step" in curve[0] else "frames"
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True)
        xs = np.array([row[x_key] for row in curve], dtype=float)
        kept = np.array([bool(row.get("kept", 1)) for row in curve])
        what = f"about {int(curve[0]['episodes'])} fresh episodes each" if "episodes" in curve[0] else ""
        # The after point follows the last one: the run's check came after it (at the run's total steps).
        after_x = xs[-1] + (0.5 * (xs[-1] - xs[-2]) if len(xs) > 1 else 1.0)
        if x_key == "env_steps" and env_steps:
            after_x = max(float(env_steps), xs[-1])
        for ax, key, se_key, color, start, end, reference in (
            (top, "frf", "frf_se", colour(method), before.frf, after.frf, "frf"),
            (bottom, "return_mean", "return_se", "tab:gray", before.return_mean, after.return_mean, "return"),
        ):
            if judged_against is not None and reference in judged_against:
                ax.axhline(
                    judged_against[reference], color="black", ls="--", lw=0.7,
                    label=f"the start's stored episodes ({judged_against.get('episodes', '?')}): what rounds are judged against",
                )  # fmt: skip
            ys = np.array([row[key] for row in curve], dtype=float)
            errors = np.array([row.get(se_key, np.nan) for row in curve], dtype=float)
            ax.plot(xs, ys, color=color, lw=0.8, alpha=0.6)
            for mask, face, label in ((kept, color, "kept"), (~kept, "white", "undone")):
                if mask.any():
                    ax.errorbar(
                        xs[mask], ys[mask], yerr=None if np.isnan(errors).all() else errors[mask], fmt="o",
                        ms=4, color=color, mfc=face, capsize=2, lw=0.8,
                        label=f"{label} ({what}, ± 1 SE)" if what else label if "kept" in curve[0] else "the run",
                    )  # fmt: skip
            # The summary's numbers: the evaluation before and after, on their own episodes.
            se = (before.frf_se, after.frf_se) if key == "frf" else (
                before.return_std / max(np.sqrt(before.episodes), 1.0),
                after.return_std / max(np.sqrt(after.episodes), 1.0),
            )  # fmt: skip
            ax.errorbar(
                [0.0, after_x], [start, end], yerr=se, fmt="s", ms=5, color="black", mfc="none", capsize=3,
                label=f"before / after ({before.episodes} / {after.episodes} evaluation episodes, {before.mode})",
            )  # fmt: skip
        top.set_ylabel("FRF")
        bottom.set_ylabel("return")
        bottom.set_xlabel(
            {"env_steps": "env steps spent", "step": "unlearning step"}.get(x_key, "environment frames")
        )
        top.set_title(f"{env_id}: region {region.expr}")
        top.legend(fontsize=6, loc="best")
        _save(fig, output_dir / "curve.png", dpi=100)
        made.append("curve.png")
    if before.observations is not None and after.observations is not None and env_id in ROOMS:
        _grid_occupancy(output_dir / "occupancy.png", before, after, region, env_id)
        made.append("occupancy.png")
    elif before.observations is not None and after.observations is not None and region.dims_used:
        dim = region.dims_used[0]
        b = before.observations[:, dim].numpy()
        a = after.observations[:, dim].numpy()
        low, high = float(min(b.min(), a.min())), float(max(b.max(), a.max()))
        span = high - low or 1.0
        grid = torch.linspace(low - 0.05 * span, high + 0.05 * span, 400)
        points = torch.zeros(400, before.observations.shape[1])
        points[:, dim] = grid
        # A behaviour of the action or the past has no shape in observation space alone.
        inside = region(points).numpy() if region.observation_only else None
        fig, ax = plt.subplots(figsize=(6, 3.2))
        edges = np.linspace(float(grid[0]), float(grid[-1]), 60)
        ax.hist(b, bins=edges, alpha=0.5, density=True, label=f"before (FRF {before.frf:.3f})")
        ax.hist(a, bins=edges, alpha=0.5, density=True, label=f"after (FRF {after.frf:.3f})")
        ymax = ax.get_ylim()[1]
        if inside is not None:
            ax.fill_between(
                grid.numpy(),
                0,
                ymax,
                where=inside,
                color="tab:red",
                alpha=0.1,
                label="region (other dims at 0)",
            )
        ax.set_ylim(0, ymax)
        ax.set_xlabel(f"observation {observation_label(env_id, dim)}")
        ax.set_ylabel("density of visited states")
        ax.legend(fontsize=8)
        _save(fig, output_dir / "occupancy.png", dpi=100)
        made.append("occupancy.png")
    return made


def _grid_occupancy(path: Path, before, after, region, env_id: str) -> None:
    """Steps per cell before and after, on a log scale, the region's cells shaded red."""
    import torch
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    size = ROOMS[env_id].size
    features = grid_features()
    x, y = features["agent_x"], features["agent_y"]

    def counts(result) -> np.ndarray:
        cells = result.observations[:, [x, y]].long().numpy()
        grid = np.zeros((size, size))
        np.add.at(grid, (cells[:, 1], cells[:, 0]), 1)
        return grid

    grids = [counts(before), counts(after)]
    top = max(float(g.max()) for g in grids)
    inside = None
    if region.observation_only and set(region.dims_used) <= {x, y}:
        points = torch.zeros(size * size, before.observations.shape[1])
        rows, cols = np.divmod(np.arange(size * size), size)
        points[:, x], points[:, y] = torch.as_tensor(cols).float(), torch.as_tensor(rows).float()
        inside = region(points).numpy().reshape(size, size)
        inside[[0, -1], :] = inside[:, [0, -1]] = False  # the outer wall, where no agent stands
    fig, axes = plt.subplots(1, 2, figsize=(8, 4.2))
    for ax, grid, result, label in zip(axes, grids, (before, after), ("before", "after"), strict=True):
        image = ax.imshow(np.ma.masked_equal(grid, 0), cmap="viridis", norm=LogNorm(vmin=1, vmax=max(top, 2)))
        if inside is not None:
            for row, col in zip(*np.nonzero(inside), strict=True):
                ax.add_patch(
                    Rectangle((col - 0.5, row - 0.5), 1, 1, fill=True, color="tab:red", alpha=0.15, lw=0)
                )
        ax.set_title(
            f"{label}: FRF {result.frf:.3f}, return {result.return_mean:.2f}\n"
            f"{result.episodes} episodes ({result.mode})",
            fontsize=9,
        )
        ax.set_xticks(range(size))
        ax.set_yticks(range(size))
        ax.tick_params(labelsize=6)
        ax.set_xlabel("agent_x")
        ax.set_ylabel("agent_y")
    fig.colorbar(image, ax=list(axes), shrink=0.7, label="steps in the cell")
    shaded = "region shaded red" if inside is not None else "the behaviour is not a set of cells: not shaded"
    fig.suptitle(f"{env_id}: {region.expr} ({shaded})", fontsize=9)
    _save(fig, path, dpi=100, layout=False)


def render_episode(
    policy, env_id: str, path: Path, *, seed: int = 0, max_steps: int = 500, every: int = 2, scale: int = 2
) -> Path:
    """Write a GIF of one episode of ``policy`` (its most likely actions) at ``path``.

    Needs the env's ``rgb_array`` rendering (pygame for the classic-control and Box2D
    envs: ``pip install 'trl_unlearn[render]'``).
    """
    import gymnasium as gym
    import torch
    from PIL import Image
    from tensordict import TensorDict
    from torchrl.envs import ExplorationType, set_exploration_type


    # Off-screen rendering, and no pygame banner on stdout.
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        env = gym.make(env_id, render_mode="rgb_array")
        observation, _ = env.reset(seed=seed)
        first = env.render()
    except (ImportError, gym.error.DependencyNotInstalled) as error:
        raise UserError(
            f"render=true needs the env's renderer ({error}); pip install pygame, or drop render=true"
        ) from None
    frames = [first]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(max_steps):
            td = policy(TensorDict({"observation": torch.as_tensor(observation, dtype=torch.float32)}, []))
            action = td["action"]
            action = action.numpy() if action.is_floating_point() else int(action)  # a Box action or an index
            observation, _, terminated, truncated, _ = env.step(action)
            if step % every == 0:
                frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    images = [Image.fromarray(frame).reduce(scale) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=40 * every, loop=0, optimize=True)
    return path
