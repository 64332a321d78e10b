"""From a composed Hydra config to pipeline calls; the only module that reads ``cfg``."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from trl_unlearn import artefacts, pipeline
from trl_unlearn.config import RunConfig
from trl_unlearn.errors import UserError
from trl_unlearn.summary import summary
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
