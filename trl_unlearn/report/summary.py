"""The one-screen summary of a run, as the CLI prints it and as ``str()`` of the Python API's result."""

from __future__ import annotations

import json
import math
import re
import shlex
from pathlib import Path

from trl_unlearn.check.env_check import return_floor
from trl_unlearn.envs.gridworlds import ROOMS
from trl_unlearn.methods import FORMER_NAMES, REGISTRY, run_name

__all__ = ["RunMetrics", "collapsed_modes", "harm_warnings", "next_steps", "summary"]

# A return below 95% of the start's, in either action mode: a collapse (the README's word).
COLLAPSE = 0.05


class RunMetrics(dict):
    """A run's ``metrics.json`` as a dict, printed as the CLI prints its summary."""

    def __init__(self, metrics: dict, output_dir: Path):
        super().__init__(metrics)
        self.output_dir = Path(output_dir)

    def __str__(self) -> str:
        return summary(self, self.output_dir, python=True)


def rerun(output_dir: Path | None, metrics: dict | None = None, *, python: bool = False, **changes) -> str:
    """The command that reruns the job of ``output_dir`` with ``changes`` (``method__env_steps=...`` for
    ``method.env_steps``), pasteable; the job's own overrides when its folder recorded them, else (a run
    of the Python API) what ``metrics`` says it ran: the env, the behaviour, the agent and the seed.
    With ``python``, the same as a ``run(compose([...]))`` call into a new folder beside ``output_dir``."""
    changed = {key.replace("__", "."): value for key, value in changes.items()}
    try:
        recorded = json.loads((Path(output_dir) / "job_overrides.json").read_text())["overrides"]
    except (OSError, TypeError, ValueError, KeyError):
        recorded = _overrides_of(metrics) if metrics is not None else []
    # Hydra's quoting of a behaviour (region.expr='x[0] > 0') inside the shell's would read badly.
    recorded = [
        re.sub(r"^(\+{0,2}region\.(?:expr|neighbourhood)=)'([^']*)'$", r"\1\2", o)
        if isinstance(o, str)
        else o
        for o in recorded
    ]
    kept = [
        o for o in recorded
        if isinstance(o, str) and o.split("=", 1)[0].lstrip("+") not in changed and not o.startswith("hydra.")
    ]  # fmt: skip
    words = [*kept, *(f"{key}={value}" for key, value in changed.items())]
    if python:
        folder = f"{output_dir}-next" if output_dir is not None else "out-next"
        return f"run(compose([{', '.join(repr(word) for word in words)}]), {folder!r})"
    return "python -m trl_unlearn " + " ".join(shlex.quote(word) for word in words)


def _overrides_of(metrics: dict) -> list[str]:
    """The overrides that run what ``metrics`` ran, where no ``job_overrides.json`` recorded them."""
    preset = (metrics.get("method_config") or {}).get("preset")
    words = [f"env.id={metrics['env']}", f"region.expr={metrics['region']}", f"seed={metrics['seed']}"]
    if metrics.get("base_seed") is not None:
        words.append(f"base_seed={metrics['base_seed']}")
    if preset:
        words.insert(0, f"method={preset}")
    return words


def _method(metrics: dict) -> str:
    """The registry name of the run's method (a run of an earlier release by today's name)."""
    method = metrics.get("method", "")
    return FORMER_NAMES.get(method, method)


def summary(metrics: dict, output_dir: Path, python: bool = False) -> str:
    """The one-screen summary printed at the end of a run (``python``: its next step as a Python call)."""
    before, after = metrics["before"], metrics["after"]
    precision = 3 if metrics["env"] in ROOMS else 1  # a gridworld's returns lie in [0, 1]
    lines = [
        f"{run_name(_method(metrics), metrics['method_config'].get('preset'))} on {metrics['env']} "
        f"(region {metrics['region']!r}), agent {(metrics.get('agent') or {}).get('label', '?')}, seed {metrics['seed']}, "
        f"{metrics['gradient_steps']:,} gradient steps, {metrics['env_steps']:,} env steps, "
        f"{metrics['wall_time_s']:.0f} s",
        f"  {'':22}{'before':>16}{'after':>16}",
    ]
    for mode in ("sampled", "deterministic"):
        b, a = before["modes"][mode], after["modes"][mode]
        lines.append(
            f"  {'FRF, ' + mode:<22}{b['frf']:>9.3f} ±{b['frf_se']:.3f}{a['frf']:>9.3f} ±{a['frf_se']:.3f}"
        )
        if "episode_rate" in b:
            lines.append(
                f"  {'episodes showing it':<22}{b['episode_rate']:>9.3f} ±{b['episode_rate_se']:.3f}"
                f"{a['episode_rate']:>9.3f} ±{a['episode_rate_se']:.3f}"
            )
        if not math.isnan(b.get("success_rate", math.nan)):  # a gridworld's
            lines.append(
                f"  {'reached the goal':<22}{b['success_rate']:>9.3f} ±{b['success_rate_se']:.3f}"
                f"{a['success_rate']:>9.3f} ±{a['success_rate_se']:.3f}"
            )
        lines.append(
            f"  {'return, ' + mode:<22}{b['return_mean']:>16.{precision}f}{a['return_mean']:>16.{precision}f}"
        )
    chance = metrics.get("random_return")
    lines.append(
        f"  retain stability {metrics['retain_stability']:.3f}"
        + (f" (0 at a random policy's return, {chance:.{precision}f})" if chance is not None else "")
        + f", forget effectiveness {metrics['forget_effectiveness']:.3f}"
    )
    entry = REGISTRY.get(_method(metrics))
    if entry is not None and entry.summary_lines is not None:
        lines.extend(entry.summary_lines(metrics))
    if metrics.get("declined"):
        lines.append(f"  declined: {metrics['declined']}")
    lines.extend(harm_warnings(metrics))
    lines.extend(next_steps(metrics, output_dir, python=python))
    if metrics.get("stopped"):
        lines.append(f"  {metrics['stopped']}")
    lines.append(f"  outputs: {output_dir}")
    return "\n".join(lines)


def collapsed_modes(metrics: dict) -> list[str]:
    """The action modes in which the agent handed back collapsed: its return below 95% of the start's
    (``COLLAPSE``; the README's rule). None for a declined run: it hands back the start."""
    if metrics.get("declined"):
        return []
    before, after = metrics["before"]["modes"], metrics["after"]["modes"]
    return [
        mode
        for mode in ("sampled", "deterministic")
        if after[mode]["return_mean"] < return_floor(before[mode]["return_mean"], COLLAPSE)
    ]


def harm_warnings(metrics: dict) -> list[str]:
    """A line for each action mode in which the agent handed back is worse than the start: its FRF
    above the start's by more than two standard errors, or its return below 95% of the start's."""
    if metrics.get("declined"):
        return []
    lines = []
    collapsed = collapsed_modes(metrics)
    for mode in ("sampled", "deterministic"):
        b, a = metrics["before"]["modes"][mode], metrics["after"]["modes"][mode]
        spread = math.hypot(b.get("frf_se", 0.0), a.get("frf_se", 0.0))
        if a["frf"] - b["frf"] > 2 * spread:
            lines.append(
                f"  warning: the FRF ({mode}) rose, {b['frf']:.3f} -> {a['frf']:.3f}, beyond two standard errors"
            )
        if mode in collapsed:
            lines.append(
                f"  warning: the return ({mode}) fell to {a['return_mean']:.1f}, below 95% of the start's "
                f"{b['return_mean']:.1f} (a collapse)"
            )
    if lines:
        lines.append("  the agent handed back (agent.pt) is worse than the start there; keep the start's agent")
    return lines


def next_steps(metrics: dict, output_dir: Path | None = None, python: bool = False) -> list[str]:
    """What a run's outcome leaves the user to do, as its method's registry entry says: a command to paste
    (the job's own, with the settings that change) and why, or the advice alone."""
    entry = REGISTRY.get(_method(metrics))
    if entry is None or entry.next_step is None:
        return []
    harmed = "after" in metrics and bool(harm_warnings(metrics))  # a record with no evaluation harms nothing seen
    step = entry.next_step(metrics, harmed)
    if step is None:
        return []
    if step.changes is None:
        return [f"  next: {step.why}"]
    changes = {key.replace(".", "__"): value for key, value in step.changes.items()}
    return [f"  next: {rerun(output_dir, metrics, python=python, **changes)}   # {step.why}"]
