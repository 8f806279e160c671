"""What every optimiser keeps and takes: its evolving state and the checks of its values."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import Tensor

from torchrl_ramco._checks import check_float

__all__ = ["OptimizerState", "as_bound", "broadcast_value", "check_spread"]


@dataclasses.dataclass
class OptimizerState:
    """Evolving state common to all optimisers.

    Attributes:
        mean: centre of the search distribution, ``(*batch, dim)``.
        best_solution: best candidate told so far, ``(*batch, dim)`` (the initial mean until a
            finite loss has been told).
        best_loss: its loss, ``(*batch,)`` (``+inf`` until a finite loss has been told).
        generation: number of ``tell`` calls.
        num_evaluations: number of candidates told per problem.
    """

    mean: Tensor
    best_solution: Tensor
    best_loss: Tensor
    generation: int
    num_evaluations: int


def check_spread(name: str, value: Any) -> float | Tensor | None:
    """``None``, a float ``> 0`` or a floating tensor of positive finite values (kept as is)."""
    if not isinstance(value, Tensor) or value.numel() == 1:
        return None if value is None else check_float(name, value, 0.0, low_open=True)
    if not value.is_floating_point() or not bool(
        (torch.isfinite(value) & (value > 0)).all() and value.numel() > 0
    ):
        raise ValueError(
            f"{name} must be a float > 0 or a floating tensor of positive finite values, "
            f"got {value!r}"
        )
    return value.detach().clone()


def broadcast_value(value: Tensor | float, shape: torch.Size, like: Tensor, name: str) -> Tensor:
    """``value`` as a tensor like ``like`` broadcast to ``shape`` (a copy), or ValueError."""
    value = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    try:
        return torch.broadcast_to(value, shape).clone()
    except RuntimeError as err:
        raise ValueError(
            f"{name} of shape {tuple(value.shape)} does not broadcast to {tuple(shape)}"
        ) from err


def as_bound(bound: Tensor | float | None, like: Tensor, name: str) -> Tensor | None:
    """A box bound broadcast to ``like`` (``None`` stays ``None``); NaN raises."""
    if bound is None:
        return None
    bound = broadcast_value(bound, like.shape, like, name)
    if torch.isnan(bound).any():
        raise ValueError(f"{name} contains NaN")
    return bound
