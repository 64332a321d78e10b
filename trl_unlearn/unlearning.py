"""Moved to :mod:`trl_unlearn.methods.paper`; this module keeps the old imports working for one release."""

import warnings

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

warnings.warn(
    "trl_unlearn.unlearning is now trl_unlearn.methods.paper (or import from trl_unlearn); the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
