"""Input validation and non-finite reporting for ``DropoutWorldModel``."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from torchrl_ramco._checks import (
    ArgumentError,
    check_choice,
    check_float,
    check_int,
    check_int_sequence,
)


class NonFinitePredictionError(RuntimeError):
    """A prediction from finite inputs contained nan or inf (a diverged or broken model)."""


def broadcast_inputs(
    observation: Tensor, action: Tensor, observation_dim: int, action_dim: int, dtype: torch.dtype
) -> tuple[Tensor, Tensor]:
    """Checks the feature sizes, broadcasts the leading dims and casts to ``dtype``."""
    if observation.ndim == 0 or observation.shape[-1] != observation_dim:
        raise ValueError(
            f"observation must have shape (..., {observation_dim}), got {tuple(observation.shape)}"
        )
    if action.ndim == 0 or action.shape[-1] != action_dim:
        raise ValueError(f"action must have shape (..., {action_dim}), got {tuple(action.shape)}")
    if observation.shape[:-1] != action.shape[:-1]:
        try:
            lead = torch.broadcast_shapes(observation.shape[:-1], action.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"observation {tuple(observation.shape)} and action {tuple(action.shape)} "
                "have leading dims that do not broadcast"
            ) from err
        observation = observation.expand(*lead, observation_dim)
        action = action.expand(*lead, action_dim)
    return observation.to(dtype), action.to(dtype)


def check_architecture(
    observation_dim: int,
    action_dim: int,
    hidden_sizes: Sequence[int],
    dropout: float | Sequence[float],
    activation: str,
    activations: Sequence[str],
) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """Checks the constructor's sizes, ``dropout`` and ``activation``.

    Returns:
        ``(hidden_sizes, dropout)`` as tuples, ``dropout`` with one value per layer.
    """
    check_int("observation_dim", observation_dim, minimum=1)
    check_int("action_dim", action_dim, minimum=1)
    hidden_sizes = check_int_sequence("hidden_sizes", hidden_sizes, minimum=1)
    check_choice("activation", activation, activations)
    num_layers = len(hidden_sizes) + 1
    drops = (dropout,) * num_layers if isinstance(dropout, (int, float)) else tuple(dropout)
    if len(drops) != num_layers:
        raise ArgumentError(
            "dropout", f" must be one value or one per layer ({num_layers}), got {dropout!r}"
        )
    drops = tuple(check_float("dropout", d, 0.0, 1.0, high_open=True) for d in drops)
    return hidden_sizes, drops


def check_mode(
    mode: str,
    modes: Sequence[str],
    masks: Sequence[Tensor] | None,
    in_features: Sequence[int],
) -> Sequence[Tensor] | None:
    """Checks ``mode`` and that ``masks`` are given exactly for ``mode="fixed"``."""
    check_choice("mode", mode, modes)
    if mode == "fixed":
        return check_masks(masks, in_features)
    if masks is not None:
        raise ValueError(f"masks are only used with mode='fixed', got mode={mode!r}")
    return None


def check_masks(masks: Sequence[Tensor] | None, in_features: Sequence[int]) -> Sequence[Tensor]:
    """Checks that ``masks`` holds one ``(..., in_features[l])`` tensor per layer."""
    if masks is None:
        raise ValueError("mode='fixed' needs masks (see sample_masks)")
    if len(masks) != len(in_features):
        raise ValueError(f"masks must hold {len(in_features)} tensors, got {len(masks)}")
    for i, (m, f) in enumerate(zip(masks, in_features)):
        if m.ndim == 0 or m.shape[-1] != f:
            raise ValueError(f"masks[{i}] must have shape (..., {f}), got {tuple(m.shape)}")
    return masks


def check_sample_masks(
    masks: Sequence[Tensor], in_features: Sequence[int], num_samples: int, batch: Sequence[int]
) -> Sequence[Tensor]:
    """Checks masks for ``K = num_samples`` samples of a ``batch``: ``(..., 1 or K, f_l)``.

    Every mask needs its own K axis just before the features, so that a ``(M, f)`` particle
    mask cannot broadcast its particle axis onto K, and must broadcast to ``(*batch, K, f_l)``
    without growing it.
    """
    masks = check_masks(masks, in_features)
    target = (*batch, num_samples)
    for i, m in enumerate(masks):
        ok = m.ndim >= 2 and m.shape[-2] in (1, num_samples)
        try:
            ok = ok and torch.broadcast_shapes(m.shape[:-1], target) == target
        except RuntimeError:
            ok = False
        if not ok:
            raise ValueError(
                f"masks[{i}] must broadcast to (*batch, num_samples, f) = "
                f"{(*target, in_features[i])} with a K axis of size 1 or "
                f"num_samples={num_samples} before the features (e.g. "
                f"sample_masks((M, {num_samples}))), got {tuple(m.shape)}"
            )
    return masks


def raise_non_finite(prediction: Tensor, observation: Tensor, action: Tensor) -> None:
    """Raises the error that explains a non-finite ``prediction``.

    Raises:
        ValueError: when the inputs were already non-finite.
        NonFinitePredictionError: when finite inputs gave a non-finite prediction.
    """
    for name, t in (("observation", observation), ("action", action)):
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains non-finite values (nan or inf)")
    bad = ~torch.isfinite(prediction).all(-1)
    raise NonFinitePredictionError(
        f"the world model predicted nan/inf for {int(bad.sum())} of {bad.numel()} rows from "
        "finite inputs (diverged weights or normaliser?); set model.check_finite = False "
        "to skip this check"
    )
