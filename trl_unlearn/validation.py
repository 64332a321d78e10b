"""Checks of a resolved config before anything runs: a wrong value is one clear line.

Hydra already refuses unknown keys and unknown group options; this catches values of
the wrong type or range (``method.steps=abc``, ``eval.episodes=-3``) before they
reach TorchRL, where they would surface as a traceback far from their cause.
"""

from __future__ import annotations

import importlib.util
import math
from typing import Any

from trl_unlearn.errors import UserError

__all__ = ["check_config"]


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number(v: Any) -> bool:
    # inf and nan are numbers to YAML, and no setting here means anything with them.
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


POSITIVE_INT = ("a positive integer", lambda v: _int(v) and v > 0)
NONNEGATIVE_INT = ("a non-negative integer", lambda v: _int(v) and v >= 0)
POSITIVE = ("a positive finite number", lambda v: _number(v) and v > 0)
NONNEGATIVE = ("a non-negative finite number", lambda v: _number(v) and v >= 0)
NUMBER = ("a finite number", _number)
FRACTION = ("a number in [0, 1)", lambda v: _number(v) and 0 <= v < 1)
DISCOUNT = ("a number in (0, 1)", lambda v: _number(v) and 0 < v < 1)
INT = ("an integer", _int)
BOOL = ("true or false", lambda v: isinstance(v, bool))
# Env seeds must be non-negative (numpy); each seed below 2**31 keeps the sums the
# pipeline seeds with (eval.seed + seed, seed + frames) in range as well.
SEED = ("an integer from 0 to 2147483647", lambda v: _int(v) and 0 <= v < 2**31)
PATH = ("a path or null", lambda v: isinstance(v, str) and v.strip() != "")
# The package each TorchRL logger backend imports.
LOGGER_PACKAGES = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def one_of(*choices: str) -> tuple[str, Any]:
    return f"one of {', '.join(choices)}", lambda v: v in choices


SCHEMA: dict[str, tuple[str, Any]] = {
    "seed": SEED,
    "base_seed": SEED,
    "cache_dir": PATH,
    "stage": one_of("pretrain", "collect", "unlearn"),
    "progress": BOOL,
    "render": BOOL,
    "method.steps": NONNEGATIVE_INT,
    "method.lr": POSITIVE,
    "method.alpha": NONNEGATIVE,
    "method.beta": NONNEGATIVE,
    "method.policy_loss": one_of("nll", "ppo"),
    "method.split": one_of("ours", "no_filter", "random"),
    "method.forget_batch_size": POSITIVE_INT,
    "method.retain_batch_size": POSITIVE_INT,
    "method.batch_size": POSITIVE_INT,
    "method.kl_budget": POSITIVE,
    "method.rounds": POSITIVE_INT,
    "method.support_quantile": ("a number in [0, 0.5)", lambda v: _number(v) and 0 <= v < 0.5),
    "method.evaluation_steps": NONNEGATIVE_INT,
    "method.cost_gamma": DISCOUNT,
    "method.critic_steps": NONNEGATIVE_INT,
    "method.critics": POSITIVE_INT,
    "method.critic_lr": POSITIVE,
    "method.critic_hidden": POSITIVE_INT,
    "method.confidence": NONNEGATIVE,
    "method.max_region_share": ("a number in (0, 1]", lambda v: isinstance(v, (int, float)) and 0 < v <= 1),
    "method.return_tolerance": NONNEGATIVE,
    "method.min_evidence": NONNEGATIVE,
    "method.max_kl": NONNEGATIVE,
    "method.env_steps": POSITIVE_INT,
    "method.eval_every_frames": POSITIVE_INT,
    "method.shaping": one_of("replace", "add"),
    "method.penalty": NUMBER,
    "method.checkpoint_every": POSITIVE_INT,
    "agent.total_frames": POSITIVE_INT,
    "agent.frames_per_batch": POSITIVE_INT,
    "agent.compile": BOOL,
    "agent.num_envs": POSITIVE_INT,
    "agent.epochs": POSITIVE_INT,
    "agent.minibatch_size": POSITIVE_INT,
    "agent.lr": POSITIVE,
    "agent.gamma": DISCOUNT,
    "agent.gae_lambda": ("a number in [0, 1]", lambda v: _number(v) and 0 <= v <= 1),
    "agent.clip_epsilon": POSITIVE,
    "agent.entropy_coeff": NONNEGATIVE,
    "agent.critic_coeff": NONNEGATIVE,
    "agent.max_grad_norm": POSITIVE,
    "agent.normalize_advantage": BOOL,
    "agent.checkpoint_every": POSITIVE_INT,
    "agent.path": PATH,
    "data.episodes": POSITIVE_INT,
    "data.seed": SEED,
    "data.path": PATH,
    "data.min_region_fraction": FRACTION,
    "eval.episodes": ("an integer of at least 2", lambda v: _int(v) and v >= 2),
    "eval.curve_episodes": POSITIVE_INT,
    "eval.every": POSITIVE_INT,
    "eval.mode": one_of("sampled", "deterministic"),
    "eval.seed": SEED,
    "logger.backend": (f"null or one of {', '.join(LOGGER_PACKAGES)}", lambda v: v in LOGGER_PACKAGES),
}


# The settings whose null means something (the default cache, no logger, the cached agent or store).
NULLABLE = {"cache_dir", "agent.path", "data.path", "logger.backend"}


def _get(config: dict, dotted: str) -> tuple[bool, Any]:
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def check_config(config: dict) -> None:
    """Raise :class:`UserError` for the first value of the wrong type or range."""
    for key, (expected, accepts) in SCHEMA.items():
        present, value = _get(config, key)
        if present and not (value is None and key in NULLABLE) and not accepts(value):
            raise UserError(f"{key} must be {expected}, got {value!r}; fix the override or the config file")
    agent = config.get("agent", {})
    frames, envs = agent.get("frames_per_batch"), agent.get("num_envs")
    if isinstance(frames, int) and isinstance(envs, int) and envs > 0 and frames % envs:
        raise UserError(
            f"agent.frames_per_batch={frames} is not a multiple of agent.num_envs={envs}; "
            f"pick a multiple, e.g. agent.frames_per_batch={frames // envs * envs or envs}"
        )
    backend = config.get("logger", {}).get("backend")
    package = LOGGER_PACKAGES.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        raise UserError(
            f"logger={backend} needs the {package} package, which is not installed; "
            f"pip install {package}, or use logger=csv or logger=none"
        )
    region = config.get("region", {}).get("expr")
    if not isinstance(region, str):
        raise UserError(
            f"region.expr must be a string expression, got {region!r}; e.g. region.expr='x[0] > 0'"
        )
    neighbourhood = config.get("region", {}).get("neighbourhood")
    if neighbourhood is not None and not isinstance(neighbourhood, str):
        raise UserError(
            f"region.neighbourhood must be a string expression or null, got {neighbourhood!r}; "
            "e.g. region.neighbourhood='|x[4]| > 0.15'"
        )
