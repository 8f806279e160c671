"""Small helpers of :class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` (private)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import CSVLogger, Logger


def _check_kwargs(
    name: str, kwargs: Mapping[str, Any] | None, fn: Any, reserved: tuple[str, ...]
) -> dict[str, Any]:
    kwargs = dict(kwargs or {})
    allowed = set(inspect.signature(fn).parameters) - set(reserved)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"{name}: unknown keys {unknown}; allowed: {sorted(allowed)}")
    return kwargs


def _returns(rollouts: TensorDictBase) -> list[float]:
    """Undiscounted return of every episode of ``(num_episodes, T)`` rollouts."""
    return [float(r) for r in rollouts.get(("next", "reward")).sum(dim=(-2, -1))]


def _episode_ends(data: TensorDictBase, num_episodes: int, total: int) -> list[int]:
    """Real step (index in D, 1-based) at which each finished warm-up episode ended."""
    flat = data.reshape(-1)
    done = flat.get(("next", "done")).reshape(-1)
    ends = (torch.nonzero(done).reshape(-1) + 1).tolist()
    if len(ends) == num_episodes:
        return ends
    # Agents that report returns differently from the done flags: spread them evenly.
    return [round(total * (k + 1) / max(num_episodes, 1)) for k in range(num_episodes)]


def _prefixed(prefix: str, metrics: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        if isinstance(value, torch.Tensor):
            value = value.float().mean().item()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"{prefix}{key}"] = float(value)
    return out


def _mean_infos(infos: list[dict[str, float]]) -> dict[str, float]:
    keys = {k for info in infos for k in info}
    return {k: sum(i[k] for i in infos if k in i) / sum(k in i for i in infos) for k in keys}


def _rewrite_csv(logger: Logger) -> None:
    """Make TorchRL's append-only CSV files agree with the restored (checkpointed) scalars.

    A run killed after its last checkpoint has appended rows that the resumed run logs again;
    rewriting each file from the restored in-memory history removes those duplicates.
    """
    if not isinstance(logger, CSVLogger):
        return
    experiment = logger.experiment
    for handle in experiment.files.values():
        handle.close()
    experiment.files.clear()
    folder = Path(experiment.log_dir) / "scalars"
    for path in folder.glob("**/*.csv"):
        path.unlink()
    for name, rows in experiment.scalars.items():
        path = folder / f"{name}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{step},{value}\n" for step, value in rows))
