"""The paper's reported numbers (its CartPole and LunarLander tables), and what the observations are,
for side-by-side reports.

Values are (mean, std) where the paper gives a spread, else (mean, None); None
where the paper reports nothing ("n/a").
"""

from __future__ import annotations

import re

from trl_unlearn.behaviours.language import Behaviour

# The regions of the paper's two experiments: its numbers are set beside ours only for these.
PAPER_REGIONS = {"CartPole-v1": "x[0] > 0", "LunarLander-v3": "|x[4]| > 0.2"}

# What each observation dimension is (Gymnasium's documentation), for tables and axes.
OBSERVATION_NAMES = {
    "CartPole-v1": ("cart position", "cart velocity", "pole angle", "pole angular velocity"),
    "LunarLander-v3": (
        "x",
        "y",
        "x velocity",
        "y velocity",
        "angle",
        "angular velocity",
        "left leg contact",
        "right leg contact",
    ),
}


def spelled_alike(region: str) -> str:
    """One spelling of a region for grouping: ``x[0]>0`` and ``x [ 0 ] > 0`` read ``x[0] > 0``."""
    text = re.sub(r"\s*\[\s*(\d+)\s*\]", r"[\1]", region.strip())
    text = re.sub(r"\s*(>=|<=|==|!=|>|<)\s*", r" \1 ", text)
    return re.sub(r"\s+", " ", text).strip()


def section_of(metrics: dict) -> tuple[str, str]:
    """A run's section of the report and its figures: its env and its region, spelled alike."""
    return metrics["env"], spelled_alike(metrics["region"])


def is_paper_setting(env: str, region: str) -> bool:
    """Whether ``region`` on ``env`` is the paper's own (spacing aside)."""
    paper = PAPER_REGIONS.get(env)
    return paper is not None and paper.replace(" ", "") == region.replace(" ", "")


def observation_label(env: str, dim: int) -> str:
    """``x[dim]`` with its name where the env is known: ``x[0] cart position``."""
    names = OBSERVATION_NAMES.get(env, ())
    return f"x[{dim}] {names[dim]}" if dim < len(names) else f"x[{dim}]"


PAPER_TABLES: dict[str, dict[str, dict[str, tuple[float, float | None] | None]]] = {
    "CartPole-v1": {
        "original": {
            "steps": None,
            "return": (500.0, 0.0),
            "frf": (0.365, 0.175),
            "retain_stability": None,
            "cart_position": (-0.046, None),
        },
        "paper": {
            "steps": (500, None),
            "return": (500.0, 0.0),
            "frf": (0.038, 0.005),
            "retain_stability": (1.00, None),
            "cart_position": (-0.655, None),
        },
        "no_filter": {
            "steps": (500, None),
            "return": (500.0, 0.0),
            "frf": (0.043, 0.008),
            "retain_stability": (1.00, None),
            "cart_position": (-0.407, None),
        },
        "random": {
            "steps": (500, None),
            "return": (500.0, 0.0),
            "frf": (0.427, 0.291),
            "retain_stability": (1.00, None),
            "cart_position": (-0.023, None),
        },
        "finetune": {
            "steps": (50_000, None),
            "return": (500.0, 0.0),
            "frf": (0.043, 0.009),
            "retain_stability": (1.00, None),
            "cart_position": None,
        },
        "retrain": {
            "steps": (500_000, None),
            "return": (79.1, 22.3),
            "frf": (0.057, 0.022),
            "retain_stability": (0.16, None),
            "cart_position": None,
        },
    },
    "LunarLander-v3": {
        "original": {"steps": None, "return": (230.5, 95.8), "frf": (0.189, None), "retain_stability": None},
        "paper": {
            "steps": (500, None),
            "return": (231.4, 11.5),
            "frf": (0.154, 0.030),
            "retain_stability": (1.00, None),
        },
        "random": {
            "steps": (500, None),
            "return": (192.8, 52.3),
            "frf": (0.177, 0.063),
            "retain_stability": (0.84, None),
        },
        "finetune": {
            "steps": (50_000, None),
            "return": (269.9, 1.7),
            "frf": (0.103, 0.038),
            "retain_stability": (1.17, None),
        },
    },
}


def region_dims(region: str, env: str | None = None, runs: list[dict] = ()) -> tuple[int, ...]:
    """The observation dimensions a region or behaviour reads: the report shows and plots their means.

    Feature names of the runs' own (``env.features``, kept in metrics.json) are read as they were.
    """
    features = next((m["features"] for m in runs if m.get("features")), None)
    return Behaviour(region, env_id=env, features=features).dims_used
