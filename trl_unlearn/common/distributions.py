"""What fixes a policy at a state, the KL between two policies, and a draw from given noise: written once.

A categorical policy is fixed by its log-probabilities ``[N, n_actions]``; a ``TanhNormal`` (or
any normal) policy by ``(loc, scale)`` of its pre-tanh normal, whose KL is the action's KL too (a
KL is unchanged by a bijection such as tanh).
"""

from __future__ import annotations

import torch

__all__ = ["distribution_parameters", "parameters_kl", "sample_from_uniforms"]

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


def sample_from_uniforms(distribution, uniforms: torch.Tensor) -> torch.Tensor:
    """A draw of ``distribution`` (batch ``[N]``) made from ``uniforms`` ``[N, d]`` in (0, 1), by inverse CDF.

    Two policies given the same uniforms draw the same action wherever they agree and nearby ones
    where they nearly do: common random numbers, which pair two agents' sampled episodes. A
    categorical reads column 0 against its cumulative probabilities; a (tanh-)normal maps each
    column through the normal quantile, then the distribution's own transforms (its tanh and
    rescaling to the action's bounds), as ``rsample`` does with a normal draw.
    """
    if hasattr(distribution, "logits"):
        cumulative = distribution.probs.cumsum(-1)
        index = (cumulative < uniforms[..., :1]).sum(-1)
        return index.clamp_max(cumulative.shape[-1] - 1)
    # A uniform of exactly 0 would be an infinite pre-tanh draw: an action on the bound, scored -inf.
    quantile = torch.special.ndtri(uniforms.clamp(1e-7, 1 - 1e-7))
    draw = distribution.loc + distribution.scale * quantile
    for transform in getattr(distribution, "transforms", ()):
        draw = transform(draw)
    return draw
