"""What fixes a policy at a state, and the KL between two policies: written once, for every method and loss.

A categorical policy is fixed by its log-probabilities ``[N, n_actions]``; a ``TanhNormal`` (or
any normal) policy by ``(loc, scale)`` of its pre-tanh normal, whose KL is the action's KL too (a
KL is unchanged by a bijection such as tanh).
"""

from __future__ import annotations

import torch

__all__ = ["distribution_parameters", "parameters_kl"]

Parameters = torch.Tensor | tuple[torch.Tensor, torch.Tensor]


def distribution_parameters(distribution) -> Parameters:
    """Log-probabilities of a distribution with ``logits``, else ``(loc, scale)`` of its (pre-tanh) normal."""
    if hasattr(distribution, "logits"):
        return torch.log_softmax(distribution.logits, dim=-1)
    return distribution.loc, distribution.scale


def parameters_kl(start: Parameters, current: Parameters) -> torch.Tensor:
    """Per-state ``KL(start ‖ current)`` of two :func:`distribution_parameters`, summed over action dimensions."""
    if isinstance(start, torch.Tensor):
        return (start.exp() * (start - current)).sum(-1)
    normal = torch.distributions.Normal
    return torch.distributions.kl_divergence(normal(*start), normal(*current)).sum(-1)
