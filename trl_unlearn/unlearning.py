"""Moved to :mod:`trl_unlearn.methods.paper`; this module keeps the old imports working."""

from trl_unlearn.methods.paper import (
    NonFiniteError,
    UnlearningConfig,
    UnlearningResult,
    UnlearningWarning,
    compute_advantages,
    unlearn,
)

__all__ = [
    "NonFiniteError",
    "UnlearningConfig",
    "UnlearningResult",
    "UnlearningWarning",
    "compute_advantages",
    "unlearn",
]
