"""What the methods share: the seeds of their fresh episodes, and one distillation loop."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn

from trl_unlearn.common.errors import NonFiniteError

__all__ = [
    "AVOID_CHECK",
    "INPUT_EDIT_CHECK",
    "INPUT_EDIT_SEARCH",
    "ONLINE_CHECK",
    "ONLINE_PROBE",
    "ONLINE_ROUNDS",
    "PLAN_CHECK",
    "EpisodeSeeds",
    "distil",
]


@dataclass(frozen=True)
class EpisodeSeeds:
    """A stream of episode seeds: from ``start``, ``per_run`` apart for each run seed."""

    start: int
    per_run: int

    def __call__(self, run_seed: int | None, offset: int = 0) -> int:
        """The first seed of run ``run_seed``'s episodes (None: 0), ``offset`` further on."""
        return self.start + self.per_run * (run_seed or 0) + offset


# Apart from the store's episode seeds (from 0), the evaluation's (10,000 plus the run's seed) and
# the env check's most likely actions' (10,000,000 above its own): no episode that chooses or
# accepts an edit reports it. Within a stream, runs of different seeds may share episodes (input_edit:
# seed 118's search, seed 18's check).
AVOID_CHECK = EpisodeSeeds(20_000_000, 10_000)
INPUT_EDIT_SEARCH = EpisodeSeeds(30_000_000, 100_000)
INPUT_EDIT_CHECK = EpisodeSeeds(40_000_000, 100_000)
PLAN_CHECK = EpisodeSeeds(50_000_000, 10_000)
ONLINE_ROUNDS = EpisodeSeeds(60_000_000, 100_000)
ONLINE_CHECK = EpisodeSeeds(70_000_000, 100_000)
ONLINE_PROBE = EpisodeSeeds(80_000_000, 100_000)


def distil(
    module: nn.Module,
    loss_module: nn.Module,
    optimizer: torch.optim.Optimizer,
    batches: Iterable[TensorDictBase],
    *,
    restore: dict,
    what: str,
    first_step: int = 1,
    after_step: Callable[[int, TensorDictBase], None] | None = None,
) -> None:
    """One step of ``optimizer`` on ``loss_distill + loss_anchor`` of ``loss_module`` per batch, in order.

    A loss that is not finite puts ``restore`` (a state dict of ``module``) back and raises
    :class:`~trl_unlearn.common.errors.NonFiniteError` naming ``what`` and the step (counted from
    ``first_step``); ``after_step(step, losses)`` follows every step.
    """
    for step, batch in enumerate(batches, first_step):
        out = loss_module(batch)
        total = out["loss_distill"] + out["loss_anchor"]
        if not torch.isfinite(total):
            module.load_state_dict(restore)
            raise NonFiniteError(f"{what} became {total.item()} at step {step}; lower method.lr")
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        if after_step is not None:
            after_step(step, out)
