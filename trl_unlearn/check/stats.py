"""Statistics over a handful of seeds: bootstrap intervals, IQM, probability of improvement.

A small documented implementation of what ``rliable`` (Agarwal et al., 2021)
recommends, without its dependencies: with three seeds a mean ± std says little,
so every table also gets a percentile-bootstrap 95% interval of the mean.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bootstrap_ci", "iqm", "probability_of_improvement", "retain_stability", "roc_auc"]


def bootstrap_ci(
    values, *, statistic=np.mean, level: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over ``values``."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    draws = rng.choice(values, size=(resamples, values.size), replace=True)
    stats = np.apply_along_axis(statistic, 1, draws)
    low, high = np.quantile(stats, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(low), float(high)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% (all values when fewer than 4)."""
    values = np.sort(np.asarray(values, dtype=float))
    if values.size < 4:
        return float(values.mean()) if values.size else float("nan")
    n = values.size
    return float(values[n // 4 : n - n // 4].mean())


def probability_of_improvement(x, y) -> float:
    """P(X < Y) + P(X = Y)/2 over all pairs: how often a run of X beats a run of Y (lower is better)."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    return float(((x < y) + 0.5 * (x == y)).mean())


def roc_auc(positive, negative) -> float:
    """ROC AUC of scores: P(score of a positive > score of a negative), ties counted half."""
    positive, negative = np.asarray(positive, dtype=float), np.asarray(negative, dtype=float)
    order = np.concatenate([positive, negative])
    ranks = order.argsort().argsort().astype(float) + 1
    # average ranks over ties
    _, inverse, counts = np.unique(order, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    ranks = (sums / counts)[inverse]
    n_pos, n_neg = positive.size, negative.size
    return float((ranks[:n_pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def retain_stability(before: float, after: float, random: float) -> float:
    """How much of the agent's skill survives: ``(after - random) / (before - random)``.

    Returns are measured from a uniformly random policy's return on the same env
    (:func:`trl_unlearn.store.artefacts.random_return`), so 1 is the skill kept, 0 chance
    level, and a worse agent reads lower on every env, whether its returns are
    positive (CartPole) or negative (Acrobot, MountainCar). NaN when the agent
    before was no better than chance: it had no skill to keep.
    """
    if not before > random:
        return float("nan")
    return (after - random) / (before - random)
