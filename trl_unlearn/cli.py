"""From a composed Hydra config to pipeline calls; the only module that reads ``cfg``."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from trl_unlearn import artefacts, pipeline
from trl_unlearn.config import RunConfig
from trl_unlearn.errors import UserError
from trl_unlearn.gridworlds import ROOMS
from trl_unlearn.methods import run_name
from trl_unlearn.validation import check_config

log = logging.getLogger("trl_unlearn")


def finished_result(output_dir: Path, config_text: str) -> dict | None:
    """The metrics of a run of this very config that finished in ``output_dir``, or None.

    Finished means ``metrics.json`` readable, ``config.yaml`` equal to this config
    and no ``error.txt``: a folder's result belongs to its config and its outcome.
    """
    try:
        if (output_dir / "error.txt").exists() or (output_dir / "config.yaml").read_text() != config_text:
            return None
        return json.loads((output_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        return None


def forget_result(output_dir: Path) -> None:
    """Remove what an earlier run left in ``output_dir`` as its outcome, before this one starts.

    Whatever happens next (a bad value, a crash, Ctrl-C), the folder then never
    shows another config's ``metrics.json`` beside this run's ``.hydra/``.
    """
    for name in ("metrics.json", "error.txt"):
        (output_dir / name).unlink(missing_ok=True)


def dispatch(cfg: DictConfig, output_dir: Path, preset: str | None = None) -> dict | None:
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as error:
        forget_result(output_dir)
        raise UserError(f"the config does not resolve: {error}".replace("\n", " ")) from None
    config_text = OmegaConf.to_yaml(resolved)
    if resolved.get("stage") == "unlearn":
        finished = finished_result(output_dir, config_text)
        if finished is not None:
            # A rerun of a sweep in its old folder: this job already finished with this config.
            log.info("skipping: %s already holds a finished run of this config", output_dir)
            return finished
    forget_result(output_dir)
    check_config(resolved)
    config: RunConfig = OmegaConf.to_object(cfg)
    # cache_dir=null is the default cache, not a folder named "None".
    cache_dir = (
        Path(config.cache_dir).expanduser() if config.cache_dir is not None else artefacts.default_cache_dir()
    )
    artefacts.check_cache_dir(cache_dir)
    for key, path in (("agent.path", config.agent.path), ("data.path", config.data.path)):
        if path is not None and not Path(path).exists():
            raise UserError(f"{key}={path} does not exist; point it at an existing one, or drop it")
    ppo = config.ppo()
    if config.stage == "pretrain":
        target = cache_dir / "agents" / artefacts.agent_filename(config.env.id, config.seed, ppo)
        agent = artefacts.train_agent(
            config.env.id,
            ppo,
            config.seed,
            target,
            progress=config.progress,
            checkpoint_every=config.agent.checkpoint_every,
        )
        log.info(
            "saved agent %s seed %d (%d frames) to %s",
            config.env.id,
            config.seed,
            agent.metadata["env_steps"],
            target,
        )
        print(target)
        return None
    if config.stage == "collect":
        agent, _ = artefacts.get_agent(
            config.env.id,
            ppo,
            config.agent_seed,
            cache_dir=cache_dir,
            path=config.agent.path,
            progress=config.progress,
        )
        _, path = artefacts.get_trajectories(
            agent,
            episodes=config.data.episodes,
            seed=config.data.seed,
            cache_dir=cache_dir,
            path=config.data.path,
            progress=config.progress,
        )
        print(path)
        return None
    (output_dir / "config.yaml").write_text(config_text)
    # Which conf/method/*.yaml made the run: method=paper and method=paper_tuned share a name.
    metrics = pipeline.run(config, output_dir, preset=preset)
    print(summary(metrics, output_dir))
    return metrics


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
    if metrics.get("declined"):
        lines.append(f"  declined: {metrics['declined']}")
    lines.extend(_next_steps(metrics))
    if metrics.get("stopped"):
        lines.append(f"  {metrics['stopped']}")
    lines.append(f"  outputs: {output_dir}")
    return "\n".join(lines)


def _next_steps(metrics: dict) -> list[str]:
    """What a run's outcome leaves the user to know: where to turn, and how far its check can see."""
    online = metrics.get("online")
    if online is not None and metrics.get("declined"):
        return [f"  next: rerun with {_online_next(metrics['method_config'], online)}"]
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
