"""Moved to :mod:`trl_unlearn.methods.avoid`; this module keeps the old imports working for one release."""

import warnings

from trl_unlearn.methods.avoid import (
    AvoidanceConfig,
    AvoidanceResult,
    AvoidanceWarning,
    avoid,
    costly_steps,
    supported_advantage,
)

__all__ = [
    "AvoidanceConfig",
    "AvoidanceResult",
    "AvoidanceWarning",
    "avoid",
    "costly_steps",
    "supported_advantage",
]

warnings.warn(
    "trl_unlearn.avoidance is now trl_unlearn.methods.avoid (or import from trl_unlearn); the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
