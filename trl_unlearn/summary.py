"""The one-screen summary of a run, as the CLI prints it and as ``str()`` of the Python API's result."""

from __future__ import annotations

import math
from pathlib import Path

from trl_unlearn.gridworlds import ROOMS
from trl_unlearn.methods import run_name

__all__ = ["RunMetrics", "next_steps", "summary"]


class RunMetrics(dict):
    """A run's ``metrics.json`` as a dict, printed as the CLI prints its summary."""

    def __init__(self, metrics: dict, output_dir: Path):
        super().__init__(metrics)
        self.output_dir = Path(output_dir)

    def __str__(self) -> str:
        return summary(self, self.output_dir)


def _online_next(config: dict, online: dict) -> str:
    """The overrides that give a declined ``online`` run what it lacked: a surer check, or more rounds."""
    budget, check = config["env_steps"], config["check_steps"]
    checked = online.get("check") or {}
    floor = online["start"]["return"] - config["return_tolerance"] * abs(online["start"]["return"])
    if "return was" in checked.get("reason", "") and checked.get("return_mean", -math.inf) >= floor:
        # The check's mean kept the return; its few episodes could not tell it from a loss.
        return (
            f"method.check_steps={4 * check} method.env_steps={budget + 3 * check} "
            "(a check of more episodes tells a kept return from a lost one)"
        )
    start_frf = online["start"]["frf"]
    lowest = min((r["frf"] for r in online.get("rounds", [])), default=start_frf)
    if start_frf >= 0.5 and lowest > 0.8 * start_frf:
        # An agent that lives in the region gives its rounds no steps outside to learn from;
        # input_edit moved such CartPole agents by shifting the set-point they hold (docs/results.md).
        return (
            "method=input_edit method.env_steps=50000 (the agent lives in the region and the rounds "
            "hardly moved it; input_edit shifts the set-point it holds)"
        )
    return (
        f"method.env_steps={2 * budget} (more rounds), or method.return_tolerance=0.1 to accept a "
        "return down to 90% of the start's"
    )


def summary(metrics: dict, output_dir: Path) -> str:
    """The one-screen summary printed at the end of a run."""
    before, after = metrics["before"], metrics["after"]
    precision = 3 if metrics["env"] in ROOMS else 1  # a gridworld's returns lie in [0, 1]
    lines = [
        f"{run_name(metrics['method'], metrics['method_config'].get('preset'))} on {metrics['env']} "
        f"(region {metrics['region']!r}), seed {metrics['seed']}, "
        f"{metrics['gradient_steps']} gradient steps, {metrics['env_steps']} env steps, "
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
    online = metrics.get("online")
    if online is not None and not metrics.get("declined"):
        kept, check = online["rounds"][online["kept_round"] - 1], online["check"]
        lines.append(
            f"  online rounds: round {online['kept_round']} of {len(online['rounds'])} kept (FRF {kept['frf']:.3f} "
            f"on its own {kept['episodes']} episodes); checked on {check['episodes']} fresh episodes: passed"
        )
    route = metrics.get("route")
    if route is not None:
        lines.append(
            f"  path: the region holds {route['stored_frf']:.3f} of the stored steps (at least "
            f"method.set_point_share={route['set_point_share']:g}): input_edit's set-point search"
        )
    if metrics.get("declined"):
        lines.append(f"  declined: {metrics['declined']}")
    lines.extend(next_steps(metrics))
    if metrics.get("stopped"):
        lines.append(f"  {metrics['stopped']}")
    lines.append(f"  outputs: {output_dir}")
    return "\n".join(lines)


def next_steps(metrics: dict) -> list[str]:
    """What a run's outcome leaves the user to know: where to turn, and how far its check can see."""
    online = metrics.get("online")
    if online is not None and metrics.get("declined"):
        return [f"  next: rerun with {_online_next(metrics['method_config'], online)}"]
    if metrics.get("route") is not None and metrics.get("declined"):
        budget = metrics["method_config"]["env_steps"]
        return [
            f"  next: rerun with method.env_steps={2 * budget} (a longer search and check), or "
            "method.set_point_share=null for the online rounds instead"
        ]
    avoidance = metrics.get("avoidance") or {}
    limit = metrics["method_config"].get("max_region_share")
    if metrics.get("declined") and limit is not None and avoidance.get("region_share", 0.0) > limit:
        if metrics["env"] in ROOMS:  # input_edit cannot edit what a gridworld agent does not read
            return [
                "  next: the agent lives in the region; method=ppo_lagrangian or method=finetune learn from "
                "counted env steps (docs/gridworlds.md)"
            ]
        return [
            "  next: the agent lives in the region; method=input_edit searches an edit with a few thousand "
            "counted env steps (README, 'Methods, and which to use when')"
        ]
    if (
        metrics.get("declined")
        and metrics["method"] == "avoid"
        and metrics["env"] == "MiniGridFlat-FourRooms-v0"
    ):
        return [
            "  next: method=plan (what env=fourrooms runs by default) plans on the stored states' graph "
            "(docs/gridworlds.md)"
        ]
    check = (metrics.get("input_edit") or {}).get("check") or {}
    if check.get("passed"):
        episodes = check["episodes"]
        return [
            f"  checked on {episodes} fresh episodes: an edit that fails up to about 3 in {episodes} episodes "
            "can pass such a check unseen; a larger method.env_steps checks on more"
        ]
    return []
