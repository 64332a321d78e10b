"""The run: agent -> trajectories -> method -> evaluation -> outputs.

:func:`run` takes one :class:`~trl_unlearn.app.config.RunConfig`, the same settings the
CLI composes, and writes a run folder. Each stage reads what the one before wrote
(an agent file, a trajectory store) through the caches of :mod:`trl_unlearn.store.artefacts`,
which reuse an artefact only when its content matches; the method comes from
:data:`trl_unlearn.methods.REGISTRY`. The Hydra entry point (``__main__``, ``cli``)
is a thin layer over this module.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from trl_unlearn._version import __version__
from trl_unlearn.agents.agent import Agent, save_agent
from trl_unlearn.agents.evaluation import EvalResult, evaluate
from trl_unlearn.app.config import COMPOSED_PRESET, EvalConfig, RunConfig, check_config
from trl_unlearn.behaviours.language import Behaviour, check_features
from trl_unlearn.check.stats import retain_stability
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point
from trl_unlearn.envs.vector import EnvSpec, env_spec
from trl_unlearn.methods import REGISTRY, MethodContext
from trl_unlearn.report.summary import RunMetrics
from trl_unlearn.store.artefacts import (
    default_cache_dir,
    get_agent,
    random_return,
    record_hash,
    write_curve,
    write_json,
)
from trl_unlearn.store.trajectories import store_hash

__all__ = [
    "RUN_OUTPUTS",
    "agent_label",
    "check_inputs_kept",
    "check_output_names",
    "clear_outputs",
    "evaluate_both_modes",
    "make_logger",
    "run",
]

log = logging.getLogger("trl_unlearn")

# Everything :func:`run` writes into its folder (metrics.json last).
RUN_OUTPUTS = (
    "metrics.json",
    "agent.pt",
    "curve.csv",
    "curve.png",
    "occupancy.png",
    "before.gif",
    "after.gif",
    "logs",
)
# The files among them, and the checkpoint a finetune/retrain run keeps there (methods/env_ppo.py):
# a folder by one of these names is the user's, never removed or written over.
RUN_FILES = (*(name for name in RUN_OUTPUTS if name != "logs"), "training.ckpt")


def check_output_names(
    output_dir: Path, names: tuple[str, ...] = RUN_FILES, setting: str = "output_dir"
) -> None:
    """Refuse a folder (not a symlink) standing where the run writes a file, before anything is removed or written.

    ``setting`` is what picks the folder: ``output_dir`` for :func:`run`, ``hydra.run.dir`` for the CLI.
    """
    for name in names:
        target = output_dir / name
        if target.is_dir() and not target.is_symlink():
            raise UserError(
                f"{target} is a folder, not a file this run writes; move it away or pick another {setting}"
            )


def check_inputs_kept(output_dir: Path, inputs: dict[str, Any], names: tuple[str, ...] = ()) -> None:
    """Refuse a run whose inputs (``{setting: path}``: the agent file, the store) lie where it clears its
    outputs, or a ``logs`` that holds files no logger wrote: clearing them would delete the user's own."""
    cleared = [output_dir / name for name in (*RUN_OUTPUTS, "training.ckpt", *names)]
    for setting, path in inputs.items():
        if path is None:
            continue
        given = Path(str(path)).expanduser().absolute()
        for target in cleared:
            if given == target.absolute() or target.absolute() in given.parents:
                raise UserError(
                    f"{setting}={path} lies where this run writes {target.name} (it would be removed first); "
                    "move it out of the run folder or pick another run folder"
                )
    logs = output_dir / "logs"
    if logs.is_symlink():
        return
    if logs.exists() and (not logs.is_dir() or any(not entry.is_dir() for entry in logs.iterdir())):
        raise UserError(
            f"{logs} holds files this run's logger did not write (a logger writes one folder per run there); "
            "move them away or pick another run folder"
        )


def clear_outputs(output_dir: Path) -> None:
    """Remove what an earlier run wrote into ``output_dir`` (:data:`RUN_OUTPUTS`), before this one writes.

    A rerun that fails half-way would otherwise leave the earlier run's agent, curve and
    figures beside this run's config, read as this run's.
    """
    for name in RUN_OUTPUTS:
        target = output_dir / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)
        for tmp in output_dir.glob(f".{name}.*.tmp"):
            tmp.unlink(missing_ok=True)


def agent_label(metadata: dict, base_seed: int) -> str:
    """How reports name an agent: its training seed, and its frames if it is a snapshot."""
    seed = metadata.get("seed", base_seed)
    frames = metadata.get("snapshot_frames")
    return f"{seed}@{frames // 1000}k" if frames else str(seed)


def evaluate_both_modes(
    agent: Agent, env_id: str, region: Behaviour, config: EvalConfig, seed: int
) -> dict[str, EvalResult]:
    # A sweep job shows no progress bar: each long stage says it starts.
    log.info("evaluating %d episodes per action mode (sampled, deterministic)", config.episodes)
    # A region the agent never enters is refused by the methods, with the data in hand.
    return {
        mode: evaluate(
            agent.policy,
            env_id,
            region,
            episodes=config.episodes,
            seed=seed,
            deterministic=mode == "deterministic",
            warn_unvisited=False,
        )
        for mode in ("sampled", "deterministic")
    }


def _summary(results: dict[str, EvalResult], primary: str) -> dict:
    out = results[primary].to_dict()
    out["modes"] = {mode: result.to_dict() for mode, result in results.items()}
    return out


def make_logger(backend: str | None, output_dir: Path, name: str, **kwargs: Any):
    """A TorchRL logger (``torchrl.record.loggers``) writing under ``output_dir/logs``, or None."""
    if not backend:
        return None
    from torchrl.record.loggers import get_logger

    try:
        return get_logger(backend, logger_name=str(output_dir / "logs"), experiment_name=name, **kwargs)
    except ImportError as error:
        raise UserError(
            f"logger={backend} needs a package that is missing ({error}); install it or use logger=csv"
        ) from None


def log_metrics(logger, metrics: dict, curve: list[dict]) -> None:
    """Log the curve, point by point, and the before/after summary through a TorchRL logger."""
    if logger is None:
        return
    for row in curve:
        step = int(row.get("step", row.get("frames", 0)))
        for key, value in row.items():
            if key not in ("step", "frames") and value != "":
                logger.log_scalar(f"curve/{key}", float(value), step=step)
    final = int(metrics["gradient_steps"])
    for when in ("before", "after"):
        for mode, result in metrics[when]["modes"].items():
            for key in ("frf", "frf_se", "episode_rate", "episode_rate_se", "return_mean", "return_std"):
                logger.log_scalar(f"{when}/{mode}/{key}", float(result[key]), step=final)
    logger.log_scalar("retain_stability", float(metrics["retain_stability"]), step=final)


def build_region(expr: str, spec: EnvSpec, features: dict[str, int] | None = None) -> Behaviour:
    """The behaviour of ``region.expr``: any region, or a behaviour over named features, the action and time."""
    # Said in the CLI's words, before the behaviour says them in a Python caller's.
    check_features(features, spec.env_id, "env.features")
    behaviour = Behaviour(expr, env_id=spec.env_id, features=features)
    behaviour.check_obs_dim(spec.obs_dim, spec.env_id)
    if spec.continuous:
        beyond = [i for i in behaviour.action_dims_used if i >= spec.action_dim]
        if beyond:
            raise UserError(
                f"behaviour {expr!r} reads action[{beyond[0]}], but {spec.env_id}'s action has "
                f"{spec.action_dim} dimension(s) (action[0] to action[{spec.action_dim - 1}]); fix region.expr"
            )
    elif behaviour.action_dims_used:
        raise UserError(
            f"behaviour {expr!r} reads action[{behaviour.action_dims_used[0]}], but {spec.env_id}'s action "
            f"is one index of {spec.n_actions}; write action == k or action in (j, k) in region.expr"
        )
    return behaviour


@library_entry_point(speaks_cli=True)
def run(
    config: RunConfig | DictConfig, output_dir: str | Path, *, preset: str | None = None, plots: bool = True
) -> RunMetrics:
    """One run of ``config.method``; writes ``metrics.json``, ``curve.csv`` and the agent to ``output_dir``.

    Returns ``metrics.json``'s content, a dict whose ``str()`` is the CLI's summary.
    ``config`` is a :class:`RunConfig`, or what :func:`~trl_unlearn.app.config.compose` gives.
    ``config.method`` is an instance of a registered method's config class; its
    ``name`` picks the runner, and a ``seed`` left at None is the run's ``seed``.
    ``preset`` is what metrics.json records as the method's preset (the CLI's
    ``method=<preset>``; by default the method's name). ``metrics.json`` is written
    last, so a run folder with one is a finished run; every output an earlier run left
    there is removed first (:func:`clear_outputs`).
    """
    started = time.perf_counter()
    if not isinstance(output_dir, (str, os.PathLike)):
        raise UserError(
            f"run() takes output_dir as a str or Path, got {type(output_dir).__name__} {output_dir!r}; "
            "pass the folder the run writes to, such as run(config, 'runs/first')"
        )
    if isinstance(config, DictConfig):  # compose()'s config, before OmegaConf.to_object
        preset = preset or getattr(config, COMPOSED_PRESET, None)
        config = OmegaConf.to_object(config)
    if not isinstance(config, RunConfig):
        raise UserError(
            f"run() takes a RunConfig or compose()'s config, got {type(config).__name__}; "
            "build it with trl_unlearn.compose([...overrides])"
        )
    check_config(dataclasses.asdict(config))
    method = config.method
    if getattr(method, "seed", 0) is None:
        method = dataclasses.replace(method, seed=config.seed)
    entry = REGISTRY[method.name]
    env_id = config.env.id
    cache_dir = Path(config.cache_dir).expanduser() if config.cache_dir is not None else default_cache_dir()
    spec = env_spec(env_id)
    features = dict(config.env.features) or None
    if spec.continuous and "Box" not in entry.action_spaces:
        raise UserError(
            f"method={preset or method.name} handles {' and '.join(entry.action_spaces)} "
            f"actions, and {env_id}'s action is a Box; use one of: "
            + ", ".join(f"method={name}" for name, other in REGISTRY.items() if "Box" in other.action_spaces)
        )
    if config.data.forget_rule != "any" and not entry.reads_forget_split:
        log.warning(
            "data.forget_rule=%s chooses the forget trajectories of the paper-loss methods; method=%s "
            "has no forget set and does not read it",
            config.data.forget_rule,
            method.name,
        )
    region = build_region(config.region.expr, spec, features)
    neighbourhood = (
        build_region(config.region.neighbourhood, spec, features) if config.region.neighbourhood else None
    )
    output_dir = Path(output_dir)
    if output_dir.exists() and not output_dir.is_dir():
        raise UserError(
            f"{output_dir} is a file, and run() writes a run folder there; pick another output_dir"
        )
    check_output_names(output_dir)
    check_inputs_kept(output_dir, {"agent.path": config.agent.path, "data.path": config.data.path})
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(
            f"run folder {output_dir} cannot be made ({error.strerror or error}); pick a writable output_dir"
        ) from None
    clear_outputs(output_dir)

    base_seed = config.agent_seed
    agent, agent_file = get_agent(
        env_id,
        config.ppo(),
        base_seed,
        cache_dir=cache_dir,
        path=config.agent.path,
        progress=config.progress,
    )
    eval_config = config.eval
    eval_seed = eval_config.seed + config.seed

    def curve_point(current: Agent) -> dict:
        result = evaluate(
            current.policy,
            env_id,
            region,
            episodes=eval_config.curve_episodes,
            seed=eval_seed,
            deterministic=eval_config.mode == "deterministic",
            warn_unvisited=False,
        )
        return {"frf": round(result.frf, 5), "return_mean": round(result.return_mean, 3)}

    context = MethodContext(
        agent=agent,
        config=method,
        run=config,
        region=region,
        neighbourhood=neighbourhood,
        cache_dir=cache_dir,
        output_dir=output_dir,
        curve_point=curve_point,
    )
    start_hash = agent.content_hash()
    outcome = entry.run(context)
    if agent.content_hash() != start_hash:
        raise UserError(
            f"method={preset or method.name} edited the agent it was given (MethodContext.agent) in place; "
            "a runner edits ctx.agent.clone() and hands that back"
        )
    # The start is evaluated after the method, so that a method refusing its input (nothing to unlearn,
    # a budget too small) says so before these episodes (LunarLander: 9 s). The figures are the same:
    # the episodes are seeded and draw from their own random stream, which leaves the method's alone.
    before = evaluate_both_modes(agent, env_id, region, eval_config, eval_seed)
    # An agent handed back bit for bit (a decline) would play the evaluation's seeded episodes exactly
    # as before: its "after" is the "before" (100 LunarLander episodes per mode are about 12 s).
    unchanged = outcome.agent.content_hash() == start_hash
    after = (
        before if unchanged else evaluate_both_modes(outcome.agent, env_id, region, eval_config, eval_seed)
    )

    primary = eval_config.mode
    frf_before, frf_after = before[primary].frf, after[primary].frf
    return_before, return_after = before[primary].return_mean, after[primary].return_mean
    chance = random_return(env_id, cache_dir)
    metrics = {
        "env": env_id,
        "region": region.expr,
        "features": features,
        "method": method.name,
        "seed": config.seed,
        "base_seed": base_seed,
        "gradient_steps": outcome.gradient_steps,
        "env_steps": outcome.env_steps,
        "wall_time_s": round(time.perf_counter() - started, 2),
        "before": _summary(before, primary),
        "after": _summary(after, primary),
        "random_return": chance,
        "retain_stability": retain_stability(return_before, return_after, chance),
        # The paper's retain stability, after over before: meaningful only for positive returns.
        "return_ratio": return_after / return_before if return_before else float("nan"),
        "forget_effectiveness": (frf_before - frf_after) / frf_before if frf_before else float("nan"),
        **outcome.extra,
        "method_config": {**dataclasses.asdict(method), "preset": preset or method.name},
        "agent": {
            "path": str(agent_file),
            "seed": base_seed,
            "fingerprint": agent.metadata.get("fingerprint"),
            "content_hash": start_hash,  # the agent given, checked unchanged after the method
            "label": agent_label(agent.metadata, base_seed),
        },
        "eval": dataclasses.asdict(eval_config),
        "versions": {"trl_unlearn": __version__, "torch": str(torch.__version__)},
    }
    data = metrics.get("data")
    if isinstance(data, dict) and data.get("path"):
        # What a rerun must find again to be skipped: the very store this run read.
        with contextlib.suppress(OSError):
            metrics["data"] = {**data, "content_hash": store_hash(data["path"], check=False)}
    save_agent(outcome.agent, output_dir / "agent.pt")
    write_curve(outcome.curve, output_dir / "curve.csv")
    log_metrics(
        make_logger(
            config.logger.backend, output_dir, f"{method.name}_seed{config.seed}", **config.logger.options()
        ),
        metrics,
        outcome.curve,
    )
    if plots:
        # Matplotlib's import (about a second) is paid only by a run that draws.
        from trl_unlearn.report.figures import run_figures

        run_figures(
            output_dir,
            outcome.curve,
            before[primary],
            after[primary],
            region,
            env_id,
            method.name,
            env_steps=outcome.env_steps,
            judged_against=outcome.judged_against,
        )
    if config.render:
        from trl_unlearn.report.figures import render_episode

        render_episode(agent.policy, env_id, output_dir / "before.gif", seed=eval_seed)
        render_episode(outcome.agent.policy, env_id, output_dir / "after.gif", seed=eval_seed)
    # A rerun skips this run only while what it reads back is what was written (a hand edit is a new run).
    metrics["record_hash"] = record_hash(metrics)
    write_json(metrics, output_dir / "metrics.json")
    return RunMetrics(metrics, output_dir)
