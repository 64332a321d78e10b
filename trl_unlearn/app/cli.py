"""From a composed Hydra config to pipeline calls; the only module that reads ``cfg``."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from trl_unlearn.app import pipeline
from trl_unlearn.app.config import RunConfig, check_config
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.validation import read_record
from trl_unlearn.report.summary import summary
from trl_unlearn.report.tables import metrics_problem
from trl_unlearn.store import artefacts
from trl_unlearn.store.trajectories import store_hash

log = logging.getLogger("trl_unlearn")


# The overrides of the job that wrote this folder's config.yaml and metrics.json: the report
# tells a metrics.json from a later job's .hydra/overrides.yaml by it (a job killed before it
# cleared the folder).
JOB_OVERRIDES = "job_overrides.json"
# Every file a job writes into its folder, beside what the run itself writes.
JOB_FILES = (*pipeline.RUN_FILES, "error.txt", JOB_OVERRIDES, "config.yaml")


def finished_result(output_dir: Path, config_text: str, agent_hash: str | None) -> dict | None:
    """The metrics of a run of this very config, agent and store that finished in ``output_dir``, or None.

    Finished means ``metrics.json`` readable, ``config.yaml`` equal to this config, no
    ``error.txt``, the agent's content hash equal to ``agent_hash`` (the agent this run
    would start from now) and the store it read, if any, still holding the content it
    had: a new file behind ``agent.path`` or ``data.path`` is a new run.
    """
    try:
        if (output_dir / "error.txt").exists() or (output_dir / "config.yaml").read_text() != config_text:
            return None
        metrics = json.loads(read_record(output_dir / "metrics.json"))
        agent_file = output_dir / "agent.pt"
        if agent_file.is_symlink() or not agent_file.is_file():  # no agent handed back: not finished
            return None
        # A metrics.json the summary and the report cannot read (a stub, a hand edit) is no finished run.
        if metrics_problem(metrics) is not None or agent_hash is None:
            return None
        if metrics.get("record_hash") != artefacts.record_hash(metrics):  # edited by hand, or an older run's
            return None
        if metrics["agent"]["content_hash"] != agent_hash:
            return None
        data = metrics.get("data")
        if data is not None and store_hash(data["path"]) != data["content_hash"]:
            return None
        return metrics
    except (OSError, ValueError, KeyError, TypeError, RecursionError, UserError):
        return None


def forget_result(output_dir: Path, config_text: str | None = None) -> None:
    """Remove what an earlier run left in ``output_dir``, before this one starts.

    Whatever happens next (a bad value, a crash, Ctrl-C), the folder then never shows
    another run's ``metrics.json``, agent, curve or figures beside this run's ``.hydra/``.
    The checkpoint a killed run of this very config left is kept, to be resumed; another
    config's is not.
    """
    for name in ("error.txt", JOB_OVERRIDES):
        (output_dir / name).unlink(missing_ok=True)
    pipeline.clear_outputs(output_dir)
    try:
        same_config = config_text is not None and (output_dir / "config.yaml").read_text() == config_text
    except OSError:
        same_config = False
    if not same_config:
        for name in ("config.yaml", "training.ckpt"):
            (output_dir / name).unlink(missing_ok=True)


def _forced(overrides: list[str] | None) -> frozenset:
    """The keys the command line set with ``++`` (add or override)."""
    return frozenset(o.split("=", 1)[0][2:] for o in overrides or () if o.startswith("++"))


def _current_agent_hash(cfg: DictConfig, resolved: dict, forced: frozenset) -> str | None:
    """The content hash of the agent this config starts from now, or None where there is none yet."""
    try:
        check_config(resolved, forced)
        config: RunConfig = OmegaConf.to_object(cfg)
        cache_dir = _cache_dir(config)
        ppo = config.ppo()
        found = artefacts.agent_file(
            config.env.id, ppo, config.agent_seed, cache_dir=cache_dir, path=config.agent.path
        )
        if found is None or not found.is_file():
            return None
        agent, _ = artefacts.get_agent(
            config.env.id, ppo, config.agent_seed, cache_dir=cache_dir, path=config.agent.path, progress=False
        )
        return agent.content_hash()
    except (UserError, OSError, OmegaConfBaseException):
        # The run itself meets the same fault and reports it.
        return None


def _cache_dir(config: RunConfig) -> Path:
    # cache_dir=null is the default cache, not a folder named "None".
    if config.cache_dir is None:
        return artefacts.default_cache_dir()
    return Path(config.cache_dir).expanduser()


def _check_given_path(key: str, path: str | None, wanted: str) -> None:
    """One line for ``agent.path`` / ``data.path`` naming what is there instead of what it needs."""
    if path is None:
        return
    given = Path(path)
    if not given.exists():
        raise UserError(f"{key}={path} does not exist; point it at {wanted}, or drop it")
    wants_folder = "folder" in wanted
    if given.is_dir():
        found = None if wants_folder else "a folder"
    elif given.is_file():
        found = "a file" if wants_folder else None
    else:
        found = "not a regular file (a device, a pipe or a socket)"
    if found is not None:
        raise UserError(f"{key}={path} is {found}; point it at {wanted}, or drop it")


def dispatch(
    cfg: DictConfig, output_dir: Path, preset: str | None = None, overrides: list[str] | None = None
) -> dict | None:
    """Run the composed config in ``output_dir``; the caller holds the folder (:func:`artefacts.run_folder_lock`)."""
    # A folder where a file goes is the user's: refused before anything is removed or written.
    pipeline.check_output_names(output_dir, JOB_FILES, "hydra.run.dir")
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as error:
        forget_result(output_dir)
        raise UserError(f"the config does not resolve: {error}".replace("\n", " ")) from None
    inputs = {key: (resolved.get(key.split(".")[0]) or {}).get("path") for key in ("agent.path", "data.path")}
    pipeline.check_inputs_kept(output_dir, inputs, ("error.txt", JOB_OVERRIDES))
    config_text = OmegaConf.to_yaml(resolved)
    if resolved.get("stage") == "unlearn":
        finished = finished_result(
            output_dir, config_text, _current_agent_hash(cfg, resolved, _forced(overrides))
        )
        if finished is not None:
            # A rerun of a sweep in its old folder: this job already finished with this config.
            log.info("skipping: %s already holds a finished run of this config, agent and store", output_dir)
            if overrides is not None:
                # Other overrides may spell the same config: they are this folder's now.
                artefacts.write_json({"overrides": list(overrides)}, output_dir / JOB_OVERRIDES)
            return finished
    forget_result(output_dir, config_text)
    check_config(resolved, _forced(overrides))
    config: RunConfig = OmegaConf.to_object(cfg)
    cache_dir = _cache_dir(config)
    artefacts.check_cache_dir(cache_dir)
    _check_given_path("agent.path", config.agent.path, "an agent file (stage=pretrain makes one)")
    _check_given_path("data.path", config.data.path, "a store folder (stage=collect makes one)")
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
    if overrides is not None:
        artefacts.write_json({"overrides": list(overrides)}, output_dir / JOB_OVERRIDES)
    metrics = pipeline.run(config, output_dir, preset=preset)
    print(summary(metrics, output_dir))
    return metrics
