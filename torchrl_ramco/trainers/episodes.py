"""The episode log of a RAMCO run: one row per real episode, and what is read off it.

:class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` appends one row (a plain dict, so that it
is checkpointed as it is) per real episode of every phase: ``{"algorithm", "phase",
"iteration", "episode", "steps", "return", "forward_m", ...}``. ``algorithm`` is ``"ramco"``
or a baseline's name; ``forward_m`` the forward displacement in metres (NaN without a
position). The recipe writes the rows to ``episodes.csv``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

ForwardFn = Callable[[TensorDictBase], torch.Tensor]


def episode_row(
    algorithm: str,
    phase: str,
    iteration: int,
    episode: int,
    steps: int,
    ret: float,
    forward_m: float,
    **extra: float,
) -> dict[str, Any]:
    """One row of the log (``steps``: transitions in D when the episode ended)."""
    return {
        "algorithm": algorithm,
        "phase": phase,
        "iteration": iteration,
        "episode": episode,
        "steps": steps,
        "return": ret,
        "forward_m": forward_m,
        **extra,
    }


def rollout_forward(fn: ForwardFn | None, rollouts: TensorDictBase) -> list[float]:
    """Forward displacement of each ``(num_episodes, T)`` episode (NaN without ``fn``)."""
    if fn is None:
        return [math.nan] * rollouts.shape[0]
    return [float(d) for d in fn(rollouts)]


def segment_forward(
    fn: ForwardFn | None, data: TensorDictBase, ends: Sequence[int], batched: bool
) -> list[float]:
    """Forward displacement of the episodes of an agent's flat data ending at ``ends``.

    Only an unbatched env's data are in time order (a batch's are ordered by env, then time)
    and only done-flag ends delimit episodes: otherwise NaN.
    """
    flat = data.reshape(-1)
    done = int(flat.get(("next", "done")).sum())
    if fn is None or batched or done != len(ends):
        return [math.nan] * len(ends)
    starts = [0, *ends[:-1]]
    return [float(fn(flat[a:b].unsqueeze(0))[0]) for a, b in zip(starts, ends)]


def mean(values: Sequence[float]) -> float:
    """Mean, NaN for no values."""
    return sum(values) / len(values) if values else math.nan


def baseline_summary(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Statistics of each baseline's episodes, by name in first-seen order.

    Returns:
        ``{name: {"return_mean", "return_std", "returns", "forward_m", "planner_ms_per_step"}}``
        over the rows with ``phase == "baseline"``.
    """
    by_name: dict[str, list[dict[str, Any]]] = {}
    for e in rows:
        if e["phase"] == "baseline":
            by_name.setdefault(e.get("algorithm", "random"), []).append(e)
    out = {}
    for name, group in by_name.items():
        returns = [e["return"] for e in group]
        out[name] = {
            "return_mean": mean(returns),
            "return_std": float(torch.tensor(returns).std(unbiased=False)),
            "returns": returns,
            "forward_m": mean([e.get("forward_m", math.nan) for e in group]),
            "planner_ms_per_step": mean([e.get("ms_per_step", math.nan) for e in group]),
        }
    return out
