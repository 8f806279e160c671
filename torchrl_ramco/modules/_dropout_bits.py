"""Cheap Bernoulli dropout masks from raw random bits (used by ``DropoutWorldModel``).

A mask entry needs far less than a float's worth of randomness. Drawing ``torch.rand(...) <
keep`` costs one 32-bit uniform per entry; here each entry takes 16 random bits, four per int64
draw, compared against an integer threshold (cheaper than ``torch.rand`` per mask tensor:
``benchmarks/world_model.py``); in ``"fresh"`` mode no float mask is built (the
boolean mask, viewed as uint8, multiplies the inputs and ``1/keep`` is folded into the weight). The
keep probability is rounded to a multiple of ``2**-16`` (error < 8e-6) and the mask scale uses
the rounded value, so masks have mean exactly 1.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

BITS = 16
LEVELS = 2**BITS


def keep_threshold(dropout: float) -> int:
    """Integer threshold ``t`` in ``[0, 2**16]``: keep an entry with probability ``t / 2**16``."""
    return round((1.0 - dropout) * LEVELS)


def random_bits(
    shape: Sequence[int], generator: torch.Generator | None, device: torch.device
) -> Tensor:
    """Uniform ``int16`` of ``shape``: all 16 bits random (four entries per int64 draw)."""
    n = 1
    for s in shape:
        n *= int(s)
    raw = torch.empty((n + 3) // 4, dtype=torch.int64, device=device)
    raw.random_(-(2**63), None, generator=generator)  # full 64-bit range: every bit uniform
    return raw.view(torch.int16)[:n].view(tuple(shape))


def keep_bits(
    shape: Sequence[int], threshold: int, generator: torch.Generator | None, device: torch.device
) -> Tensor:
    """Boolean ``Bernoulli(threshold / 2**16)`` of ``shape`` (``True``: keep)."""
    return random_bits(shape, generator, device) < threshold - LEVELS // 2  # int16 is signed
