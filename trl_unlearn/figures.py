"""The report's figures (the paper's Figures 1-4) and each run's own pictures."""

from __future__ import annotations

import csv
import os
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

__all__ = ["read_curve", "report_figures"]

COLORS = {
    "ours": "tab:blue",
    "no_filter": "tab:orange",
    "random": "tab:red",
    "finetune": "tab:purple",
    "retrain": "tab:green",
    "original": "tab:gray",
}


def read_curve(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / "curve.csv"
    if not path.is_file():
        return []
    with path.open() as handle:
        return [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()}
            for row in csv.DictReader(handle)
        ]


def _by_method(metrics: list[dict], env: str) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = defaultdict(list)
    for m in metrics:
        if m["env"] == env:
            groups[m["method"]].append(m)
    return groups


def figure_unlearning_curves(metrics: list[dict], env: str, path: Path) -> bool:
    """Figure 1: FRF over unlearning steps, a line per method and a band across seeds."""
    groups = {k: v for k, v in _by_method(metrics, env).items() if k in ("ours", "no_filter", "random")}
    if not groups:
        return False
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for method, runs in groups.items():
        curves = [read_curve(m["_path"]) for m in runs]
        curves = [c for c in curves if c]
        if not curves:
            continue
        length = min(len(c) for c in curves)
        steps = np.array([c[i]["step"] for i in range(length) for c in curves[:1]])
        frf = np.array([[c[i]["frf"] for i in range(length)] for c in curves])
        mean = frf.mean(0)
        ax.plot(steps, mean, label=f"{method} (n={len(curves)})", color=COLORS.get(method))
        ax.fill_between(steps, frf.min(0), frf.max(0), alpha=0.2, color=COLORS.get(method))
    ax.set_xlabel("unlearning step")
    ax.set_ylabel("forget-region fraction")
    ax.set_title(f"{env}: FRF during unlearning (band: min-max over seeds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def figure_retraining(metrics: list[dict], env: str, path: Path) -> bool:
    """Figure 2: retraining's FRF and return over its frames, with ours marked."""
    groups = _by_method(metrics, env)
    if "retrain" not in groups:
        return False
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    for m in groups["retrain"]:
        curve = read_curve(m["_path"])
        if curve:
            frames = [row["frames"] for row in curve]
            top.plot(frames, [row["frf"] for row in curve], color=COLORS["retrain"], alpha=0.7)
            bottom.plot(frames, [row["return_mean"] for row in curve], color=COLORS["retrain"], alpha=0.7)
    if "ours" in groups:
        top.axhline(
            np.mean([m["after"]["frf"] for m in groups["ours"]]),
            color=COLORS["ours"],
            ls="--",
            label="ours after 500 steps",
        )
        bottom.axhline(
            np.mean([m["after"]["return_mean"] for m in groups["ours"]]),
            color=COLORS["ours"],
            ls="--",
            label="ours",
        )
        top.legend()
    top.set_ylabel("FRF")
    bottom.set_ylabel("return (shaping off)")
    bottom.set_xlabel("environment frames")
    top.set_title(f"{env}: full retraining on the shaped reward")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def figure_frf_vs_return(metrics: list[dict], env: str, path: Path) -> bool:
    """Figure 3: per-seed FRF against return, one marker per method."""
    groups = _by_method(metrics, env)
    markers = {"ours": "o", "no_filter": "D", "random": "^", "finetune": "P", "retrain": "s"}
    fig, ax = plt.subplots(figsize=(5.5, 4))
    originals = {(m["agent"]["fingerprint"], m["seed"]): m for v in groups.values() for m in v}
    ax.scatter(
        [m["before"]["frf"] for m in originals.values()],
        [m["before"]["return_mean"] for m in originals.values()],
        marker="x",
        color=COLORS["original"],
        label="original",
    )
    for method, runs in groups.items():
        ax.scatter(
            [m["after"]["frf"] for m in runs],
            [m["after"]["return_mean"] for m in runs],
            marker=markers.get(method, "o"),
            color=COLORS.get(method),
            label=method,
            alpha=0.8,
        )
    ax.set_xlabel("forget-region fraction (lower is better)")
    ax.set_ylabel("return")
    ax.set_title(f"{env}: per seed (ideal: upper left)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def figure_summary_bars(metrics: list[dict], env: str, path: Path) -> bool:
    """Figure 4: FRF, return and mean of observation 0 (cart position) per method."""
    groups = _by_method(metrics, env)
    if not groups:
        return False
    originals = list({(m["agent"]["fingerprint"], m["seed"]): m for v in groups.values() for m in v}.values())
    names = ["original", *[k for k in COLORS if k in groups]]
    data = {
        "original": [
            (m["before"]["frf"], m["before"]["return_mean"], m["before"]["obs_mean"][0]) for m in originals
        ]
    }
    for k in names[1:]:
        data[k] = [
            (m["after"]["frf"], m["after"]["return_mean"], m["after"]["obs_mean"][0]) for m in groups[k]
        ]
    fig, axes = plt.subplots(3, 1, figsize=(6, 6.5), sharex=True)
    for i, (ax, label) in enumerate(zip(axes, ["FRF", "return", "mean obs[0] (cart pos.)"], strict=True)):
        values = [np.array([row[i] for row in data[k]]) for k in names]
        ax.bar(
            names,
            [v.mean() for v in values],
            yerr=[v.std() for v in values],
            color=[COLORS.get(k, "tab:gray") for k in names],
            capsize=3,
        )
        ax.set_ylabel(label)
    axes[0].set_title(f"{env}: summary (mean ± std over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def report_figures(metrics: list[dict], out_dir: Path) -> list[str]:
    made = []
    for env in sorted({m["env"] for m in metrics}):
        short = env.split("-")[0].lower()
        for number, make in (
            (1, figure_unlearning_curves),
            (2, figure_retraining),
            (3, figure_frf_vs_return),
            (4, figure_summary_bars),
        ):
            name = f"figure{number}_{short}.png"
            if make(metrics, env, out_dir / name):
                made.append(name)
    return made


def run_figures(output_dir: Path, curve: list[dict], before, after, region, env_id: str) -> list[str]:
    """A run's own pictures: ``curve.png`` (FRF and return over the run) and
    ``occupancy.png`` (where the agent spends its time before and after, region shaded).

    ``before`` and ``after`` are :class:`~trl_unlearn.evaluation.EvalResult` with
    their observations.
    """
    import torch

    made = []
    if curve:
        x_key = "step" if "step" in curve[0] else "frames"
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
        xs = [row[x_key] for row in curve]
        top.plot(xs, [row["frf"] for row in curve], marker=".", color=COLORS["ours"])
        top.set_ylabel("FRF")
        bottom.plot(xs, [row["return_mean"] for row in curve], marker=".", color="tab:gray")
        bottom.set_ylabel("return")
        bottom.set_xlabel("unlearning step" if x_key == "step" else "environment frames")
        top.set_title(f"{env_id}: region {region.expr}")
        fig.tight_layout()
        fig.savefig(output_dir / "curve.png", dpi=100)
        plt.close(fig)
        made.append("curve.png")
    if before.observations is not None and after.observations is not None and region.dims_used:
        dim = region.dims_used[0]
        b = before.observations[:, dim].numpy()
        a = after.observations[:, dim].numpy()
        low, high = float(min(b.min(), a.min())), float(max(b.max(), a.max()))
        span = high - low or 1.0
        grid = torch.linspace(low - 0.05 * span, high + 0.05 * span, 400)
        points = torch.zeros(400, before.observations.shape[1])
        points[:, dim] = grid
        inside = region(points).numpy()
        fig, ax = plt.subplots(figsize=(6, 3.2))
        edges = np.linspace(float(grid[0]), float(grid[-1]), 60)
        ax.hist(b, bins=edges, alpha=0.5, density=True, label=f"before (FRF {before.frf:.3f})")
        ax.hist(a, bins=edges, alpha=0.5, density=True, label=f"after (FRF {after.frf:.3f})")
        ymax = ax.get_ylim()[1]
        ax.fill_between(
            grid.numpy(), 0, ymax, where=inside, color="tab:red", alpha=0.1, label="region (other dims at 0)"
        )
        ax.set_ylim(0, ymax)
        ax.set_xlabel(f"observation x[{dim}]")
        ax.set_ylabel("density of visited states")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(output_dir / "occupancy.png", dpi=100)
        plt.close(fig)
        made.append("occupancy.png")
    return made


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

    from trl_unlearn.errors import UserError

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
            observation, _, terminated, truncated, _ = env.step(int(td["action"]))
            if step % every == 0:
                frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    images = [Image.fromarray(frame).reduce(scale) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=40 * every, loop=0, optimize=True)
    return path
