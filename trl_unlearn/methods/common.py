"""What the methods that edit from stored data share: one distillation loop."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from tensordict import TensorDictBase
from torch import nn

from trl_unlearn.errors import NonFiniteError

__all__ = ["distil"]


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
    :class:`~trl_unlearn.errors.NonFiniteError` naming ``what`` and the step (counted from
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
