"""The settings of a run, one dataclass per Hydra config group, bound to ``conf/`` through Hydra's ConfigStore.

Each dataclass is the schema of its group: its fields' defaults, types and ranges
(:func:`~trl_unlearn.common.validation.setting`) live here and nowhere else, and each field
says what it is in the line below it. ``conf/config.yaml`` lists ``config_schema``
(:class:`RunConfig`) first, so every group it composes is checked against its
dataclass; a method's yaml lists its own schema (``<name>_schema``, stored by
:func:`trl_unlearn.methods.register`). The same dataclasses are the Python API's:
``pipeline.run(RunConfig(method=AvoidanceConfig(kl_budget=0.07)), output_dir)`` is a
run of the CLI's.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.errors import HydraException
from omegaconf import MISSING, DictConfig, open_dict
from omegaconf.errors import OmegaConfBaseException

from trl_unlearn.agents.training import PPOConfig
from trl_unlearn.behaviours.language import FORGET_RULES
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.validation import (
    BOOL,
    CONFIG_DIR,
    FEATURE_NAMES,
    FRACTION,
    LOGGER,
    LOGGER_PACKAGES,
    NONNEGATIVE,
    PATH,
    POSITIVE_INT,
    SEED,
    Check,
    bad_value,
    composition_error,
    dotted_value,
    fields_of,
    integers,
    is_number,
    one_of,
    quote_region_overrides,
    setting,
)
from trl_unlearn.methods import REGISTRY

__all__ = [
    "CONFIG_DIR",
    "AgentConfig",
    "DataConfig",
    "EnvConfig",
    "EvalConfig",
    "LoggerConfig",
    "RegionConfig",
    "RunConfig",
    "check_config",
    "compose",
    "schema",
]


EXPRESSION = ("a string expression such as 'x[0] > 0'", lambda v: isinstance(v, str))


@dataclass
class AgentConfig(PPOConfig):
    """The agent unlearned (``agent/ppo.yaml``): the PPO settings that train it, and where it comes from.

    Changing a PPO setting names a different agent: it is trained (and cached)
    instead of the shipped one.
    """

    total_frames: int | None = setting(None, POSITIVE_INT)
    """environment frames of training (null: env.pretrain_frames)"""
    path: str | None = setting(None, PATH)
    """an agent file to use instead of the shipped or cached one"""
    checkpoint_every: int = setting(50_000, POSITIVE_INT)
    """frames between resumable checkpoints while training (not part of the agent's identity)"""


@dataclass
class DataConfig:
    """The trajectory store (``data/default.yaml``): episodes of the base agent with sampled actions."""

    episodes: int = setting(1000, integers(1, 1_000_000))
    """episodes stored"""
    seed: int = setting(0, SEED)
    """the store's episode seeds (shared by all unlearning seeds)"""
    min_region_fraction: float = setting(0.0, FRACTION)
    """a forget trajectory has more than this fraction of its steps in the region (0: any step)"""
    forget_rule: str = setting("any", one_of(*FORGET_RULES))
    """which stored episodes are forget episodes (the paper-loss methods): any marked step; all steps
    marked; a proportion of at least forget_threshold; a share of marked steps in the top
    forget_threshold percent of the episodes'"""
    forget_threshold: float = setting(0.0, NONNEGATIVE)
    """proportion: a fraction in (0, 1]; top_percentile: a percentage in (0, 100]; unused otherwise"""
    path: str | None = setting(None, PATH)
    """a store to use instead of the cached one"""


@dataclass
class EvalConfig:
    """How the agent is evaluated before, during and after unlearning (``eval/default.yaml``)."""

    episodes: int = setting(100, integers(2, 100_000))
    """episodes before and after, per action mode"""
    curve_episodes: int = setting(20, integers(1, 100_000))
    """episodes per curve point"""
    every: int = setting(25, POSITIVE_INT)
    """unlearning steps between curve points"""
    mode: str = setting("sampled", one_of("sampled", "deterministic"))
    """the action mode of the headline numbers"""
    seed: int = setting(10_000, SEED)
    """episode seeds start at this plus the run's seed"""


@dataclass
class EnvConfig:
    """The environment (``env/*.yaml``, which also pick the env's default region)."""

    name: str = "cartpole"
    """a short name for run folders"""
    id: str = "CartPole-v1"
    """any Gymnasium id with a discrete action space and a flat observation"""
    base_seed: int = setting(44, SEED)
    """the training seed of the env's shipped agent, the one unlearned by default"""
    pretrain_frames: int = setting(500_000, POSITIVE_INT)
    """frames of PPO that train a missing agent"""
    features: dict[str, int] = setting({}, FEATURE_NAMES)
    """names of observation dimensions a behaviour may use ({speed: 3}), added to those
    trl_unlearn.behaviours.language.FEATURES gives the env id (CartPole's cart_position, LunarLander's angle)"""


@dataclass
class RegionConfig:
    """The behaviour to unlearn (``region/*.yaml``), in the language of ``trl_unlearn.behaviours.language``."""

    expr: str = setting("x[0] > 0", EXPRESSION)
    """a region of observations (x[0] > 0, |angle| > 0.2), or a behaviour over the action and
    time (action == 2 and |angle| > 0.2; for 5 steps: ...; ... then within 20 steps: ...)"""
    neighbourhood: str | None = setting(None, EXPRESSION)
    """where method=avoid may change the policy, an expression containing the region (null: everywhere)"""


@dataclass
class LoggerConfig:
    """The TorchRL metrics logger (``logger/*.yaml``); ``metrics.json`` and ``curve.csv`` are written either way."""

    backend: str | None = setting("csv", LOGGER)
    """csv, tensorboard, wandb, mlflow, or null for none"""
    offline: bool | None = setting(None, BOOL)
    """wandb only: log offline, to sync later with `wandb sync`"""

    def options(self) -> dict[str, Any]:
        """The keyword arguments of the backend's TorchRL logger."""
        return {"offline": self.offline} if self.offline is not None else {}


@dataclass
class RunConfig:
    """One run: env + region + method + seed (``conf/config.yaml``)."""

    method: Any = MISSING
    """the method's settings: an instance of its registry entry's config class (``method=<preset>``)"""
    env: EnvConfig = field(default_factory=EnvConfig)
    """the environment"""
    region: RegionConfig = field(default_factory=RegionConfig)
    """the region whose behaviour is unlearned"""
    agent: AgentConfig = field(default_factory=AgentConfig)
    """the agent unlearned and how it is trained when missing"""
    data: DataConfig = field(default_factory=DataConfig)
    """the trajectory store the stored-data methods read"""
    eval: EvalConfig = field(default_factory=EvalConfig)
    """the evaluation before, during and after"""
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    """the metrics logger"""
    seed: int = setting(42, SEED)
    """the unlearning seed: batch draws, evaluation episodes, random selection"""
    base_seed: int | None = setting(None, SEED)
    """the training seed of the agent unlearned (null: env.base_seed, the shipped agent)"""
    stage: str = setting("unlearn", one_of("pretrain", "collect", "unlearn"))
    """pretrain: train and save agent seed=seed; collect: store its trajectories; unlearn: the whole run"""
    cache_dir: str | None = setting(None, PATH)
    """where agents, stores and baselines are cached (null: $TRL_UNLEARN_CACHE or ~/.cache/trl_unlearn)"""
    progress: bool = setting(True, BOOL)
    """progress bars"""
    render: bool = setting(False, BOOL)
    """write before.gif and after.gif of one episode each (needs pygame)"""

    @property
    def agent_seed(self) -> int:
        """The training seed of the agent unlearned."""
        return self.base_seed if self.base_seed is not None else self.env.base_seed

    def ppo(self) -> PPOConfig:
        """The PPO settings that decide the agent (its fingerprint's), without where it is kept."""
        settings = {f.name: getattr(self.agent, f.name) for f in fields(PPOConfig)}
        if settings["total_frames"] is None:
            settings["total_frames"] = self.env.pretrain_frames
        return PPOConfig(**settings)


ConfigStore.instance().store(name="config_schema", node=RunConfig)


COMPOSED_PRESET = "_trl_unlearn_preset"


def compose(overrides: Sequence[str] = ()) -> DictConfig:
    """The config that ``python -m trl_unlearn <overrides>`` runs, composed in this process.

    ``OmegaConf.to_object`` of it is the :class:`RunConfig` for ``pipeline.run``. A
    config Hydra cannot compose raises :class:`~trl_unlearn.common.errors.UserError` with the
    CLI's one line.
    """
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Sequence):
        raise UserError(
            f"compose() takes a list of overrides, got {type(overrides).__name__} {overrides!r}; "
            f"pass them as a list, such as compose([{overrides!r}])"
            if isinstance(overrides, str)
            else f"compose() takes a list of overrides, got {type(overrides).__name__}; pass them as a list, "
            "such as compose(['method=paper'])"
        )
    bad = [override for override in overrides if not isinstance(override, str)]
    if bad:
        raise UserError(
            f"compose() takes overrides as strings, got {bad[0]!r} ({type(bad[0]).__name__}); "
            "write each as key=value, such as compose(['method=paper', 'seed=1'])"
        )
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            # Quoted as the CLI quotes them: region.expr=x[2] > 0.01 as typed, not Hydra's grammar.
            quoted = quote_region_overrides(list(overrides))
            config = hydra_compose("config", overrides=quoted, return_hydra_config=True)
    except (HydraException, OmegaConfBaseException) as error:
        raise composition_error(error) from None
    choices = config.hydra.runtime.choices
    with open_dict(config):
        del config["hydra"]
    # The preset it was composed from (method=ours), which run() records and names the run by as the CLI
    # does; an attribute of this object, not a key of the config, so that the config stays the schema's.
    object.__setattr__(config, COMPOSED_PRESET, choices.get("method"))
    return config


def schema(method: type) -> dict[str, tuple[Check, bool]]:
    """The checks of a run's config, ``(check, nullable)`` by dotted key: the run's fields, and ``method.*``
    from the method's config class."""
    return {
        key: (check, nullable)
        for key, check, nullable in [*fields_of(RunConfig), *fields_of(method, "method.")]
    }


def _unknown_key(config: dict, cls: type, prefix: str = "", forced: frozenset = frozenset()) -> str | None:
    """The first key of ``config`` that is no field of the dataclass ``cls`` (nested ones too) and was not
    forced in (``forced``: keys set with ``++``), or None."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    for key, value in config.items():
        if key not in fields:
            if f"{prefix}{key}" in forced:
                continue
            return f"{prefix}{key}"
        hint = hints[key]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            found = _unknown_key(value, hint, f"{prefix}{key}.", forced)
            if found is not None:
                return found
    return None


def check_config(config: dict, forced: frozenset = frozenset()) -> None:
    """Raise :class:`UserError` for the first value of the wrong type or range in a resolved config, or a key
    no setting reads; ``forced``: keys set with ``++`` (add or override), which a sweep over methods of
    different settings sets on all of them, read by those that have them."""
    method = config.get("method")
    name = method.get("name") if isinstance(method, dict) else None
    if name not in REGISTRY:
        raise UserError(f"method.name must be one of {', '.join(REGISTRY)}, got {name!r}; pick a method=")
    for key, ((expected, accepts), nullable) in schema(REGISTRY[name].config).items():
        present, value = dotted_value(config, key)
        if present and not (value is None and nullable) and not accepts(value):
            raise bad_value(key, expected, value)
    added = _unknown_key(config, RunConfig, "", forced) or _unknown_key(
        method, REGISTRY[name].config, "method.", forced
    )
    if added is not None:
        # `+key=value` adds a key Hydra's schema does not hold; no part of the run would read it.
        raise UserError(
            f"{added} is not a setting (added with +?); `python -m trl_unlearn --cfg job` lists them"
        )
    agent = config.get("agent", {})
    frames, envs = agent.get("frames_per_batch"), agent.get("num_envs")
    if isinstance(frames, int) and isinstance(envs, int) and envs > 0 and frames % envs:
        raise UserError(
            f"agent.frames_per_batch={frames} is not a multiple of agent.num_envs={envs}; "
            f"pick a multiple, e.g. agent.frames_per_batch={frames // envs * envs or envs}"
        )
    data = config.get("data", {})
    rule, threshold = data.get("forget_rule"), data.get("forget_threshold")
    bound = {"proportion": 1, "top_percentile": 100}.get(rule)
    if bound is not None and is_number(threshold) and not 0 < threshold <= bound:
        raise UserError(
            f"data.forget_rule={rule} needs data.forget_threshold in (0, {bound}], got {threshold}; "
            f"e.g. data.forget_threshold={0.5 if bound == 1 else 10}"
        )
    backend = config.get("logger", {}).get("backend")
    package = LOGGER_PACKAGES.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        raise UserError(
            f"logger={backend} needs the {package} package, which is not installed; "
            f"pip install {package}, or use logger=csv or logger=none"
        )
