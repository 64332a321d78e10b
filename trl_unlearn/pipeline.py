"""The run, stage by stage: agent -> trajectories -> unlearning -> evaluation -> outputs.

Each stage reads what the one before wrote (an agent file, a trajectory store, a
run folder) and every cached artefact is keyed by a fingerprint of the settings
that decide its content, so a cache is reused only when it matches. The Hydra
entry point (``__main__``) is a thin layer over :func:`run`.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import platform
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

from trl_unlearn import __version__
from trl_unlearn.agents import Agent, fingerprint, load_agent, make_agent, save_agent
from trl_unlearn.artefacts import remove_stale_temporaries, writer_lock
from trl_unlearn.avoidance import AvoidanceConfig, AvoidanceWarning, avoid
from trl_unlearn.data import (
    collect_trajectories,
    load_trajectories,
    region_mask,
    split_forget_retain,
    stored_steps,
)
from trl_unlearn.envs import EnvSpec, env_spec, make_env
from trl_unlearn.errors import UserError
from trl_unlearn.evaluation import EvalResult, evaluate
from trl_unlearn.regions import Region
from trl_unlearn.stats import retain_stability
from trl_unlearn.training import PPOConfig, train_ppo
from trl_unlearn.transforms import RegionRewardShaping
from trl_unlearn.unlearning import UnlearningConfig, UnlearningWarning, unlearn

__all__ = [
    "SHIPPED_AGENTS",
    "EvalConfig",
    "default_cache_dir",
    "get_agent",
    "get_trajectories",
    "pretrain",
    "run",
    "train_agent",
]

log = logging.getLogger("trl_unlearn")

SHIPPED_AGENTS = Path(__file__).parent / "pretrained"
CURVE_LOSSES = ("loss_forget", "loss_retain", "loss_anchor")


def default_cache_dir() -> Path:
    return Path(os.environ.get("TRL_UNLEARN_CACHE", "~/.cache/trl_unlearn")).expanduser()


@dataclass
class EvalConfig:
    """How the agent is evaluated before, during and after unlearning."""

    episodes: int = 100
    curve_episodes: int = 20
    every: int = 25
    mode: str = "sampled"
    seed: int = 10_000


# --- agents -----------------------------------------------------------------


def agent_fingerprint(env_id: str, seed: int, ppo: PPOConfig, hidden: int = 64) -> str:
    settings = asdict(ppo)
    # Every agent trained before PPOConfig.compile existed is an eager one: leaving
    # the eager default out of the hash keeps their names, the shipped agents' among them.
    if not settings["compile"]:
        del settings["compile"]
    return fingerprint({"env_id": env_id, "seed": seed, "ppo": settings, "hidden": hidden})


def agent_filename(env_id: str, seed: int, ppo: PPOConfig) -> str:
    return f"{env_id}-seed{seed}-{agent_fingerprint(env_id, seed, ppo)}.pt"


def pretrain(
    env_id: str,
    ppo: PPOConfig,
    seed: int,
    path: Path,
    *,
    progress: bool = True,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = 50_000,
) -> Agent:
    """Train a PPO agent from scratch and save it, with what made it, at ``path``.

    With ``checkpoint_path``, training checkpoints every ``checkpoint_every``
    frames and resumes from a checkpoint it finds there.
    """
    spec = env_spec(env_id)
    torch.manual_seed(seed)
    agent = make_agent(env_id, spec.obs_dim, spec.n_actions)
    env = make_env(env_id, ppo.num_envs)
    result = train_ppo(
        agent,
        env,
        ppo,
        seed=seed,
        progress=progress,
        checkpoint_path=checkpoint_path,
        checkpoint_every=checkpoint_every,
        description=f"pretrain {env_id} seed {seed}",
    )
    env.close()
    agent.metadata.update(
        seed=seed,
        ppo=asdict(ppo),
        fingerprint=agent_fingerprint(env_id, seed, ppo),
        env_steps=result.env_steps,
        gradient_steps=result.gradient_steps,
        wall_time_s=round(result.wall_time_s, 1),
        library_version=__version__,
        torch_version=str(torch.__version__),
        machine=platform.machine(),
    )
    save_agent(agent, path)
    if checkpoint_path is not None:
        Path(checkpoint_path).unlink(missing_ok=True)
    return agent


def agent_label(metadata: dict, base_seed: int) -> str:
    """How reports name an agent: its training seed, and its frames if it is a snapshot."""
    seed = metadata.get("seed", base_seed)
    frames = metadata.get("snapshot_frames")
    return f"{seed}@{frames // 1000}k" if frames else str(seed)


def _load_cached_agent(path: Path, env_id: str, expected: str) -> Agent:
    spec = env_spec(env_id)
    agent = load_agent(path, env_id=env_id, obs_dim=spec.obs_dim, n_actions=spec.n_actions)
    if agent.metadata.get("fingerprint") != expected:
        # The name promises settings the file's own record contradicts.
        raise UserError(
            f"cached agent {path} was made with other settings (fingerprint "
            f"{agent.metadata.get('fingerprint')}, expected {expected}); delete it to retrain"
        )
    return agent


def train_agent(
    env_id: str,
    ppo: PPOConfig,
    seed: int,
    target: Path,
    *,
    progress: bool = True,
    checkpoint_every: int = 50_000,
) -> Agent:
    """The agent at ``target``, trained now unless it is there, one process at a time.

    A process that finds another one training it waits, then reuses the agent
    that one saved; a checkpoint is only ever resumed by the lock's holder.
    """
    with writer_lock(target, "training"):
        if target.is_file():
            log.info("reusing %s, trained by another process", target)
            return _load_cached_agent(target, env_id, agent_fingerprint(env_id, seed, ppo))
        checkpoint = target.with_suffix(".ckpt")
        remove_stale_temporaries(target)
        remove_stale_temporaries(checkpoint)
        return pretrain(
            env_id,
            ppo,
            seed,
            target,
            progress=progress,
            checkpoint_path=checkpoint,
            checkpoint_every=checkpoint_every,
        )


def get_agent(
    env_id: str, ppo: PPOConfig, seed: int, *, cache_dir: Path, path: str | None = None, progress: bool = True
) -> tuple[Agent, Path]:
    """The agent for (env, seed, PPO settings): given, shipped, cached, or trained now."""
    spec = env_spec(env_id)
    if path:
        return load_agent(path, env_id=env_id, obs_dim=spec.obs_dim, n_actions=spec.n_actions), Path(path)
    name = agent_filename(env_id, seed, ppo)
    expected = agent_fingerprint(env_id, seed, ppo)
    for candidate in (SHIPPED_AGENTS / name, cache_dir / "agents" / name):
        if candidate.is_file():
            return _load_cached_agent(candidate, env_id, expected), candidate
    target = cache_dir / "agents" / name
    log.info(
        "no agent for %s seed %d with these settings: training one (%d frames) into %s",
        env_id,
        seed,
        ppo.total_frames,
        target,
    )
    return train_agent(env_id, ppo, seed, target, progress=progress), target


# --- trajectories -------------------------------------------------------------


def get_trajectories(
    agent: Agent, *, episodes: int, seed: int, cache_dir: Path, path: str | None = None, progress: bool = True
):
    """The agent's trajectory store: given, cached, or collected now (one process at a time).

    The store is keyed by the agent's weights (``Agent.content_hash``), not by the
    settings its metadata claims: an edited agent never reuses the store of the one it came from.
    """
    expect = {"agent_content_hash": agent.content_hash(), "episodes": episodes, "seed": seed}
    if path:
        return load_trajectories(path, env_id=agent.env_id, expect=expect), Path(path)
    key = fingerprint(expect)
    target = cache_dir / "trajectories" / f"{agent.env_id}-{key}"
    if not target.is_dir():
        with writer_lock(target, "collecting"):
            if not target.is_dir():
                remove_stale_temporaries(target)
                log.info("collecting %d episodes of %s into %s", episodes, agent.env_id, target)
                collect_trajectories(
                    agent.policy,
                    agent.env_id,
                    target,
                    episodes=episodes,
                    seed=seed,
                    metadata={
                        "agent_content_hash": expect["agent_content_hash"],
                        "agent_fingerprint": agent.metadata.get("fingerprint"),
                    },
                    progress=progress,
                )
    return load_trajectories(target, env_id=agent.env_id, expect=expect), target


# --- evaluation -------------------------------------------------------------


def evaluate_both_modes(
    agent: Agent, env_id: str, region: Region, config: EvalConfig, seed: int
) -> dict[str, EvalResult]:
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


RANDOM_EPISODES, RANDOM_SEED = 100, 0


def random_return(env_id: str, cache_dir: Path) -> float:
    """The mean return of a uniformly random policy on ``env_id``: the zero of retain stability.

    Measured once per env (100 seeded episodes) and cached in ``cache_dir/baselines``;
    where the cache cannot be written it is measured again, a second or two.
    """
    path = cache_dir / "baselines" / f"{env_id}-random-{RANDOM_EPISODES}ep-seed{RANDOM_SEED}.json"
    try:
        return float(json.loads(path.read_text())["return_mean"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    spec = env_spec(env_id)
    uniform = make_agent(env_id, spec.obs_dim, spec.n_actions)
    with torch.no_grad():
        for parameter in uniform.module.parameters():
            parameter.zero_()  # zero logits: every action equally likely
    result = evaluate(
        uniform.policy,
        env_id,
        Region("x[0] > 0"),
        episodes=RANDOM_EPISODES,
        seed=RANDOM_SEED,
        warn_unvisited=False,
    )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(
            {
                "env_id": env_id,
                "episodes": RANDOM_EPISODES,
                "seed": RANDOM_SEED,
                "return_mean": result.return_mean,
            },
            path,
        )
    except OSError as error:
        log.warning("could not cache the random policy's return in %s (%s)", path, error)
    return result.return_mean


def _summary(results: dict[str, EvalResult], primary: str) -> dict:
    out = results[primary].to_dict()
    out["modes"] = {mode: result.to_dict() for mode, result in results.items()}
    return out


# --- the run ----------------------------------------------------------------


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
            for key in ("frf", "frf_se", "return_mean", "return_std"):
                logger.log_scalar(f"{when}/{mode}/{key}", float(result[key]), step=final)
    logger.log_scalar("retain_stability", float(metrics["retain_stability"]), step=final)


def build_region(expr: str, spec: EnvSpec) -> Region:
    region = Region(expr)
    region.check_obs_dim(spec.obs_dim, spec.env_id)
    return region


@contextlib.contextmanager
def _replacing(path: Path):
    """A temporary file beside ``path``, renamed over it on success and removed on failure.

    Its name is unique, so two writers never write into each other's file, and a
    write that fails (a full disk) leaves neither half a file nor a temporary.
    """
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(data: dict, path: Path) -> None:
    """Write JSON atomically: a temporary file renamed into place."""
    with _replacing(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def write_curve(rows: list[dict], path: Path) -> None:
    if not rows:
        return
    with _replacing(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def run(
    *,
    env_id: str,
    region_expr: str,
    method: dict[str, Any],
    ppo: PPOConfig,
    region_neighbourhood: str | None = None,
    base_seed: int,
    seed: int,
    output_dir: Path,
    eval_config: EvalConfig = EvalConfig(),
    data: dict[str, Any] | None = None,
    agent_path: str | None = None,
    cache_dir: Path | None = None,
    progress: bool = True,
    plots: bool = True,
    logger: dict[str, Any] | None = None,
    render: bool = False,
) -> dict:
    """One run of ``method``; writes ``metrics.json``, ``curve.csv`` and the agent to ``output_dir``.

    ``method`` is the method's settings (``conf/method/*.yaml``): ``name`` picks
    one of :data:`METHODS`. ``region_neighbourhood`` (an expression containing
    the region) is where ``avoid`` may change the policy; by default everywhere.
    ``metrics.json`` is written last, so a run folder with one is a finished run.
    """
    started = time.perf_counter()
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    data = {"episodes": 1000, "seed": 0, "min_region_fraction": 0.0, "path": None, **(data or {})}
    spec = env_spec(env_id)
    region = build_region(region_expr, spec)
    neighbourhood = build_region(region_neighbourhood, spec) if region_neighbourhood else None
    name = method["name"]
    if name not in METHODS:
        raise UserError(f"unknown method {name!r}; use method= one of {', '.join(METHODS)}")
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    # An earlier run's result must not outlive this run's start in its folder.
    (output_dir / "metrics.json").unlink(missing_ok=True)

    agent, agent_file = get_agent(
        env_id, ppo, base_seed, cache_dir=cache_dir, path=agent_path, progress=progress
    )
    eval_seed = eval_config.seed + seed
    before = evaluate_both_modes(agent, env_id, region, eval_config, eval_seed)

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
        env_id=env_id,
        region=region,
        neighbourhood=neighbourhood,
        method=method,
        ppo=ppo,
        seed=seed,
        data=data,
        cache_dir=cache_dir,
        eval_config=eval_config,
        curve_point=curve_point,
        progress=progress,
        output_dir=output_dir,
    )
    outcome = METHODS[name](context)
    after = evaluate_both_modes(outcome.agent, env_id, region, eval_config, eval_seed)

    primary = eval_config.mode
    frf_before, frf_after = before[primary].frf, after[primary].frf
    return_before, return_after = before[primary].return_mean, after[primary].return_mean
    chance = random_return(env_id, cache_dir)
    metrics = {
        "env": env_id,
        "region": region.expr,
        "method": name,
        "seed": seed,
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
        "method_config": dict(method),
        "agent": {
            "path": str(agent_file),
            "seed": base_seed,
            "fingerprint": agent.metadata.get("fingerprint"),
            "content_hash": agent.content_hash(),
            "label": agent_label(agent.metadata, base_seed),
        },
        "eval": asdict(eval_config),
        "versions": {"trl_unlearn": __version__, "torch": str(torch.__version__)},
    }
    save_agent(outcome.agent, output_dir / "agent.pt")
    write_curve(outcome.curve, output_dir / "curve.csv")
    logger_options = dict(logger or {})
    backend = logger_options.pop("backend", None)
    log_metrics(
        make_logger(backend, output_dir, f"{name}_seed{seed}", **logger_options), metrics, outcome.curve
    )
    if plots:
        from trl_unlearn.figures import run_figures

        run_figures(output_dir, outcome.curve, before[primary], after[primary], region, env_id)
    if render:
        from trl_unlearn.figures import render_episode

        render_episode(agent.policy, env_id, output_dir / "before.gif", seed=eval_seed)
        render_episode(outcome.agent.policy, env_id, output_dir / "after.gif", seed=eval_seed)
    write_json(metrics, output_dir / "metrics.json")
    return metrics


# --- the methods --------------------------------------------------------------


@dataclass
class MethodContext:
    agent: Agent
    env_id: str
    region: Region
    neighbourhood: Region | None
    method: dict[str, Any]
    ppo: PPOConfig
    seed: int
    data: dict[str, Any]
    cache_dir: Path
    eval_config: EvalConfig
    curve_point: Callable[[Agent], dict]
    progress: bool
    output_dir: Path


@dataclass
class MethodOutcome:
    agent: Agent
    gradient_steps: int
    env_steps: int
    curve: list[dict]
    extra: dict = field(default_factory=dict)


def _stored_data(ctx: MethodContext) -> tuple[TensorDictBase, dict]:
    """The agent's trajectory store (cached or collected now) and its record for metrics.json."""
    data = ctx.data
    buffer, data_dir = get_trajectories(
        ctx.agent,
        episodes=data["episodes"],
        seed=data["seed"],
        cache_dir=ctx.cache_dir,
        path=data["path"],
        progress=ctx.progress,
    )
    return stored_steps(buffer), {"path": str(data_dir), **{k: v for k, v in data.items() if k != "path"}}


def stored_data_method(ctx: MethodContext) -> MethodOutcome:
    """ours, no_filter, random: unlearning on the stored trajectories, no env step."""
    method = ctx.method
    steps, data_record = _stored_data(ctx)
    config = UnlearningConfig(
        steps=method["steps"],
        lr=method["lr"],
        alpha=method["alpha"],
        beta=method["beta"],
        policy_loss=method["policy_loss"],
        forget_batch_size=method["forget_batch_size"],
        retain_batch_size=method["retain_batch_size"],
        max_kl=method.get("max_kl") or 0.0,
        seed=ctx.seed,
    )
    split = split_forget_retain(
        steps["episode"],
        region_mask(steps, ctx.region),
        rule=method["split"],
        min_region_fraction=ctx.data["min_region_fraction"],
        min_retain_steps=config.retain_batch_size,
        seed=ctx.seed,
    )
    if split.retain_source != "retain_trajectories":
        log.warning(
            "only %d of %d stored trajectories stay out of the region (less than one retain "
            "batch): the retain batch is drawn from the %d out-of-region steps of all trajectories",
            split.retain_trajectories,
            split.total_trajectories,
            split.retain_index.numel(),
        )
    log.info("forget/retain split: %s", split.summary())
    unlearned = ctx.agent.clone()
    curve: list[dict] = []

    def record(step: int, current: Agent, losses: dict) -> None:
        row = {"step": step, **ctx.curve_point(current)}
        row.update({key: round(losses[key], 6) if key in losses else "" for key in CURVE_LOSSES})
        curve.append(row)

    with warnings.catch_warnings():
        # A stop at the KL limit is reported in metrics.json and the summary instead.
        warnings.simplefilter("ignore", UnlearningWarning)
        result = unlearn(
            unlearned,
            steps,
            split,
            config,
            on_step=record,
            every=ctx.eval_config.every,
            progress=ctx.progress,
        )
    if result.stopped:
        log.warning("%s", result.stopped)
    extra = {
        "split": split.summary(),
        "kl_to_start": result.kl_to_start,
        "stopped": result.stopped,
        "data": data_record,
    }
    return MethodOutcome(unlearned, result.gradient_steps, 0, curve, extra)


def env_method(ctx: MethodContext) -> MethodOutcome:
    """finetune (from the agent) and retrain (from scratch): PPO on the region-shaped reward."""
    method = ctx.method
    if method["name"] == "finetune":
        agent = ctx.agent.clone()
    else:
        spec = env_spec(ctx.env_id)
        torch.manual_seed(ctx.seed)
        agent = make_agent(ctx.env_id, spec.obs_dim, spec.n_actions)
    ppo = replace(ctx.ppo, total_frames=int(method["env_steps"]))
    shaping = RegionRewardShaping(ctx.region, mode=method["shaping"], penalty=method["penalty"])
    env = TransformedEnv(make_env(ctx.env_id, ppo.num_envs), shaping)
    every = int(method["eval_every_frames"])
    curve = [{"frames": 0, **ctx.curve_point(agent)}]

    def record(frames: int, current: Agent) -> None:
        if frames // every > curve[-1]["frames"] // every or frames >= ppo.total_frames:
            curve.append({"frames": frames, **ctx.curve_point(current)})

    # Resumable: a killed finetune/retrain run picks up at its last checkpoint in its run folder.
    checkpoint = ctx.output_dir / "training.ckpt"
    result = train_ppo(
        agent,
        env,
        ppo,
        seed=ctx.seed,
        on_batch=record,
        progress=ctx.progress,
        description=method["name"],
        checkpoint_path=checkpoint,
        checkpoint_every=int(method.get("checkpoint_every", 50_000)),
    )
    checkpoint.unlink(missing_ok=True)
    env.close()
    extra = {"shaping": {"mode": method["shaping"], "penalty": method["penalty"]}}
    return MethodOutcome(agent, result.gradient_steps, result.env_steps, curve, extra)


def avoid_method(ctx: MethodContext) -> MethodOutcome:
    """avoid: distil into the cost-edited target, from stored data (trl_unlearn.avoidance)."""
    method = ctx.method
    steps, data_record = _stored_data(ctx)
    in_region = region_mask(steps, ctx.region)
    if not bool(in_region.any()):
        raise UserError(
            "the stored trajectories never enter the region: there is nothing to avoid; "
            "check region.expr, or use an agent that visits the region"
        )
    editable = None
    if ctx.neighbourhood is not None:
        editable = region_mask(steps, ctx.neighbourhood)
        outside = int((in_region & ~editable).sum())
        if outside:
            raise UserError(
                f"region.neighbourhood {ctx.neighbourhood.expr!r} does not contain the region "
                f"{ctx.region.expr!r} ({outside} of {int(in_region.sum())} stored in-region steps lie "
                "outside it); set region.neighbourhood to a neighbourhood of the region, or null to edit everywhere"
            )
    config = AvoidanceConfig(
        steps=method["steps"],
        lr=method["lr"],
        batch_size=method["batch_size"],
        kl_budget=method["kl_budget"],
        rounds=method["rounds"],
        support_quantile=method["support_quantile"],
        evaluation_steps=method["evaluation_steps"],
        beta=method["beta"],
        cost_gamma=method["cost_gamma"],
        critic_steps=method["critic_steps"],
        critics=method["critics"],
        critic_lr=method["critic_lr"],
        critic_hidden=method["critic_hidden"],
        confidence=method["confidence"],
        max_region_share=method["max_region_share"],
        return_tolerance=method["return_tolerance"],
        min_evidence=method["min_evidence"],
        seed=ctx.seed,
    )
    unlearned = ctx.agent.clone()
    curve: list[dict] = []

    def record(step: int, current: Agent, losses: dict) -> None:
        curve.append(
            {
                "step": step,
                **ctx.curve_point(current),
                "loss_distill": round(losses["loss_distill"], 6) if losses else "",
                "kl_to_target": round(losses["kl_to_target"], 6) if losses else "",
            }
        )

    with warnings.catch_warnings():
        # The run reports a declined or shortened edit in metrics.json and its summary, in one line each.
        warnings.simplefilter("ignore", AvoidanceWarning)
        result = avoid(
            unlearned,
            steps,
            in_region,
            config,
            on_step=record,
            every=ctx.eval_config.every,
            progress=ctx.progress,
            editable=editable,
        )
    if result.declined:
        log.warning("avoid declined: %s", result.declined)
    extra = {
        "critic_gradient_steps": result.critic_gradient_steps,
        "avoidance": {
            **result.summary(),
            "neighbourhood": ctx.neighbourhood.expr if ctx.neighbourhood is not None else None,
        },
        "declined": result.declined,
        "data": data_record,
    }
    return MethodOutcome(unlearned, result.gradient_steps, 0, curve, extra)


METHODS: dict[str, Callable[[MethodContext], MethodOutcome]] = {
    "avoid": avoid_method,
    "ours": stored_data_method,
    "no_filter": stored_data_method,
    "random": stored_data_method,
    "finetune": env_method,
    "retrain": env_method,
}
