"""Checks of a config before anything runs: a wrong value is one clear line.

The config dataclasses (:mod:`trl_unlearn.app.config` and each method's own) are the
schema: Hydra checks types against them while it composes (``method.steps=abc``),
and each field's :func:`setting` carries the range this module checks
(``eval.episodes=-3``), so a bad value stops before it reaches TorchRL, where it
would surface as a traceback far from its cause. Hydra's own composition errors are
reformatted into the same one line by :func:`composition_error`.
"""

from __future__ import annotations

import dataclasses
import difflib
import errno
import math
import re
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from trl_unlearn.common.errors import UserError

# Configs ship inside the wheel (trl_unlearn/conf); in a checkout they are ../conf.
_PACKAGE_DIR = Path(__file__).resolve().parents[1]
CONFIG_DIR = _PACKAGE_DIR / "conf" if (_PACKAGE_DIR / "conf").is_dir() else _PACKAGE_DIR.parent / "conf"


def user_presets(group: str) -> list[str]:
    """The options of a config group a user picks: not a schema (``<name>_schema``, what presets
    are checked against) and not an env's tuning (``<method>_<env>``, applied by ``conf/tuning/``)."""
    envs = {path.stem for path in (CONFIG_DIR / "env").glob("*.yaml")}
    names = sorted(path.stem for path in (CONFIG_DIR / group).glob("*.yaml"))
    return [
        name
        for name in names
        if not name.endswith("_schema") and not any(name.endswith(f"_{e}") for e in envs)
    ]


__all__ = [
    "Check",
    "bad_value",
    "check_count",
    "check_settings",
    "checked_config",
    "composition_error",
    "dotted_value",
    "fields_of",
    "is_number",
    "setting",
    "user_presets",
]

Check = tuple[str, Callable[[Any], bool]]


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    # inf and nan are numbers to YAML, and no setting here means anything with them.
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# Far beyond any budget a run on one machine finishes (a CPU steps CartPole ~1e4 times a
# second), and well inside the int64 that tensors and numpy hold a count as.
MAX_COUNT = 10**9
POSITIVE_INT: Check = (f"a positive integer up to {MAX_COUNT}", lambda v: _int(v) and 0 < v <= MAX_COUNT)
NONNEGATIVE_INT: Check = (
    f"a non-negative integer up to {MAX_COUNT}",
    lambda v: _int(v) and 0 <= v <= MAX_COUNT,
)
POSITIVE: Check = ("a positive finite number", lambda v: is_number(v) and v > 0)
NONNEGATIVE: Check = ("a non-negative finite number", lambda v: is_number(v) and v >= 0)
NUMBER: Check = ("a finite number", is_number)
FRACTION: Check = ("a number in [0, 1)", lambda v: is_number(v) and 0 <= v < 1)
UNIT: Check = ("a number in [0, 1]", lambda v: is_number(v) and 0 <= v <= 1)
SHARE: Check = ("a number in (0, 1]", lambda v: is_number(v) and 0 < v <= 1)
FEATURE_NAMES: Check = (
    "a mapping of names to observation indices, such as {speed: 3}",
    lambda v: isinstance(v, dict) and all(isinstance(k, str) and _int(i) and i >= 0 for k, i in v.items()),
)
NAMES: Check = (
    "a non-empty list of feature names, such as [agent_x, agent_y]",
    lambda v: isinstance(v, list) and len(v) > 0 and all(isinstance(name, str) and name for name in v),
)
DISCOUNT: Check = ("a number in (0, 1)", lambda v: is_number(v) and 0 < v < 1)
BOOL: Check = ("true or false", lambda v: isinstance(v, bool))
# Env seeds must be non-negative (numpy); each seed below 2**31 keeps the sums the
# pipeline seeds with (eval.seed + seed, seed + frames) in range as well.
SEED: Check = ("an integer from 0 to 2147483647", lambda v: _int(v) and 0 <= v < 2**31)
PATH: Check = ("a path or null", lambda v: isinstance(v, str) and v.strip() != "")
# The package each TorchRL logger backend imports.
LOGGER_PACKAGES = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}
LOGGER: Check = (f"null or one of {', '.join(LOGGER_PACKAGES)}", lambda v: v in LOGGER_PACKAGES)


def one_of(*choices: str) -> Check:
    return f"one of {', '.join(choices)}", lambda v: v in choices


def integers(low: int, high: int) -> Check:
    """An integer in ``[low, high]``: a count of episodes a run can finish (a billion of them it cannot)."""
    return f"an integer from {low:,} to {high:,}", lambda v: _int(v) and low <= v <= high


def at_least(low: int) -> Check:
    return f"an integer from {low} to {MAX_COUNT}", lambda v: _int(v) and low <= v <= MAX_COUNT


def check_count(name: str, value: Any, what: str) -> None:
    """:class:`UserError` unless ``value`` is a positive integer (up to :data:`MAX_COUNT`), for the Python API."""
    if not POSITIVE_INT[1](value):
        raise UserError(f"{name} must be {POSITIVE_INT[0]}, got {value!r}; {what}")


def up_to(high: float) -> Check:
    return f"a number in (0, {high:g}]", lambda v: is_number(v) and 0 < v <= high


def below(high: float) -> Check:
    return f"a number in [0, {high})", lambda v: is_number(v) and 0 <= v < high


def setting(default: Any, check: Check) -> Any:
    """A dataclass field with a default and the range :func:`check_config` holds it to.

    A mutable default (a dict, a list) is copied for each instance.
    """
    if isinstance(default, (dict, list)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata={"check": check})
    return dataclasses.field(default=default, metadata={"check": check})


def _nullable(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)


def fields_of(cls: type, prefix: str = "") -> Iterator[tuple[str, Check, bool]]:
    """``(dotted key, check, nullable)`` for every checked field of the dataclass ``cls``, nested ones too."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            yield from fields_of(hint, f"{prefix}{f.name}.")
        elif "check" in f.metadata:
            yield f"{prefix}{f.name}", f.metadata["check"], _nullable(hint)


def dotted_value(config: dict, dotted: str) -> tuple[bool, Any]:
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def check_settings(settings: Any, name: str = "config") -> None:
    """Raise :class:`UserError` for the first field of the dataclass instance ``settings`` outside its range:
    what :func:`check_config` holds the CLI's settings to, for a config built in Python (``OnlineConfig(...)``)."""
    values = dataclasses.asdict(settings)
    for key, (expected, accepts), nullable in fields_of(type(settings)):
        present, value = dotted_value(values, key)
        if present and not (value is None and nullable) and not accepts(value):
            raise UserError(f"{name}.{key} must be {expected}, got {value!r}; build the config with a value in range")


def checked_config(config: Any, cls: type, function: str) -> Any:
    """``config`` when it is a ``cls`` with every setting in range, else one :class:`UserError` naming it."""
    if not isinstance(config, cls):
        raise UserError(
            f"{function}() takes config as {'an' if cls.__name__[0] in 'AEIOU' else 'a'} {cls.__name__}, got {type(config).__name__}; build one with "
            f"{cls.__name__}(...)"
        )
    check_settings(config)
    return config


def bad_value(key: str, expected: str, value: Any) -> UserError:
    return UserError(f"{key} must be {expected}, got {value!r}; fix the override or the config file")


def composition_error(error: Exception) -> UserError:
    """Hydra's error for a config it could not compose, as the one line :func:`check_config` would write.

    A value that does not fit its field's type (``agent.clip_epsilon=abc``,
    ``eval.seed=null``) reads as a range error does; anything else (an unknown key
    or option, an override Hydra cannot parse) keeps Hydra's words on one line.
    """
    cause = error.__cause__
    key = getattr(cause, "full_key", None)
    first = str(getattr(cause, "msg", cause)).splitlines()[0] if cause is not None else ""
    if type(cause).__name__ == "ValidationError" and key:
        # The dataclass the value was refused by (the chosen method's, for method.*) has the check.
        cls = getattr(cause, "object_type", None)
        declared = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        field = declared.get(key.rsplit(".", 1)[-1])
        if field is not None and "check" in field.metadata:
            return bad_value(key, field.metadata["check"][0], cause.value)
        return UserError(f"{key}: {first}; fix the override or the config file")
    if type(cause).__name__ == "ConfigAttributeError" and key:
        # The settings beside the mistyped one are the fields of the dataclass that refused it.
        cls = getattr(cause, "object_type", None)
        prefix, _, last = key.rpartition(".")
        names = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else []
        close = difflib.get_close_matches(last, names, n=1)
        guess = f"; did you mean {prefix + '.' if prefix else ''}{close[0]}?" if close else ""
        return UserError(f"{key} is not a setting{guess} (`python -m trl_unlearn --cfg job` lists the settings)")
    # Hydra's listing of the search path says nothing about the mistake.
    text = str(error).split("\nConfig search path")[0]
    text = re.sub(r":\s*\n\t", ": ", text).replace("\n\t", ", ")
    # Hydra lists every file of a group; a user picks among the presets.
    listed = re.search(r"Available options in '(\w+)': (.*)$", text)
    if listed and (CONFIG_DIR / listed.group(1)).is_dir():
        shown = ", ".join(
            name for name in listed.group(2).split(", ") if name in user_presets(listed.group(1))
        )
        text = text[: listed.start(2)] + shown
        asked = re.search(r"Could not find '\w+/([^']+)'", text)
        close = asked and difflib.get_close_matches(asked.group(1), shown.split(", "), n=1)
        if close:
            text = f"{listed.group(1)}={asked.group(1)} is not a preset; did you mean {listed.group(1)}={close[0]}? (one of: {shown})"
        elif asked:
            text = f"{listed.group(1)}={asked.group(1)} is not a preset; pick one of: {shown}"
    if "Error parsing override" in text:
        # `region.expr=action == 1 and ...` unquoted: the shell hands Hydra `==`, `1`, `and` as overrides.
        text += (
            "; quote an override whose value has spaces or == whole: region.expr='action == 1 and x[0] > 0'"
        )
    return UserError(" ".join(text.split()))


_REGION_OVERRIDE = re.compile(r"^(\+{0,2}region\.(?:expr|neighbourhood)=)(.*)$", re.DOTALL)


def _quote(value: str) -> str:
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _split_outside_parentheses(value: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for position, character in enumerate(value):
        depth += {"(": 1, ")": -1}.get(character, 0)
        if character == "," and depth == 0:
            parts.append(value[start:position])
            start = position + 1
    return [*parts, value[start:]]


def quote_region_overrides(overrides: list[str], *, multirun: bool = False) -> list[str]:
    """Quote ``region.expr=x[0] > 0`` (and ``region.neighbourhood=...``) for Hydra's override grammar.

    The shell strips the quotes of ``region.expr='x[0] > 0'``, and Hydra then
    reads ``[`` and ``|`` as its own syntax. A value the user already quoted for
    Hydra (``"region.expr='...'"``) is left alone. In a multirun, commas outside
    parentheses separate behaviours (the language has commas only inside ``in (1, 3)``),
    so ``-m 'region.expr=x[0] > 0,x[1] > 0'`` is a sweep over two, as Hydra's own lists are.
    """
    quoted = []
    for arg in overrides:
        match = _REGION_OVERRIDE.match(arg)
        if match and match.group(2) != "null" and not match.group(2).startswith(("'", '"')):
            values = _split_outside_parentheses(match.group(2)) if multirun else [match.group(2)]
            arg = match.group(1) + ",".join(_quote(value.strip()) for value in values)
        quoted.append(arg)
    return quoted


MAX_RECORD_BYTES = 64 << 20
"""The largest record (a run's metrics.json, its job_overrides.json) read: far past any the package writes."""


def read_record(path: Path, limit: int = MAX_RECORD_BYTES) -> str:
    """The text of a record the package wrote, or ``OSError`` for what is not one: a link (to another run's
    file, or to ``/dev/zero``), a device, a FIFO (which would block the reader), a file past ``limit``."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        raise OSError(errno.EINVAL, "not a regular file the package wrote", str(path))
    if path.stat().st_size > limit:
        raise OSError(errno.EFBIG, f"larger than {limit} bytes", str(path))
    return path.read_text()
