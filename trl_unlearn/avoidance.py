"""Moved to :mod:`trl_unlearn.methods.avoid`; this module keeps the old imports working."""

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
