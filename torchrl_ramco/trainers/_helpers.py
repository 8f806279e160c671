"""What :class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` reports to its logger (private).

An iteration's summary row (``results.json``'s ``details.iterations``) and its logger scalars
(named as in ``docs/recipes.md``, "Logged metrics"), metric dicts made scalars, and a restored
``CSVLogger``'s files made to agree with its checkpointed history.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torchrl.record.loggers import CSVLogger, Logger

from torchrl_ramco.fitting.validation import ValidationTable
from torchrl_ramco.results.summary import mean, std
from torchrl_ramco.trainers.rollout import PlannerPolicy


def iteration_row(
    iteration: int,
    rows: list[dict[str, Any]],
    policy: PlannerPolicy,
    fallbacks: int,
    model_train_loss: float,
) -> dict[str, float]:
    """The summary of an iteration's controlled episodes (its results ``rows``)."""
    returns = [r["return"] for r in rows]
    return {
        "iteration": float(iteration),
        "episodes": float(len(rows)),
        "return_mean": mean(returns),
        "return_std": std(returns),
        "forward_m": mean([r["forward_m"] for r in rows]),
        "planner_ms_per_step": mean(policy.planning_ms),
        "fallbacks": float(fallbacks),
        "model_train_loss": model_train_loss,
    }


def iteration_metrics(
    row: Mapping[str, float],
    policy: PlannerPolicy,
    validation: ValidationTable,
    losses: Mapping[str, Any] | None,
) -> dict[str, float]:
    """Logger scalars of an iteration: rollouts, planner, validation and policy update."""
    metrics = {
        "rollout/return_mean": row["return_mean"],
        "rollout/return_std": row["return_std"],
        "planner/ms_per_step": row["planner_ms_per_step"],
        "planner/fallbacks": row["fallbacks"],
        "steps/iteration": row["iteration"],
    }
    metrics.update(prefixed("planner/", mean_infos(policy.infos)))
    metrics.update(prefixed("validation/", validation.to_dict()))
    metrics.update(prefixed("policy/", losses or {}))
    return metrics


def prefixed(prefix: str, metrics: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        if isinstance(value, torch.Tensor):
            value = value.float().mean().item()
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"{prefix}{key}"] = float(value)
    return out


def mean_infos(infos: list[dict[str, float]]) -> dict[str, float]:
    keys = {k for info in infos for k in info}
    return {k: sum(i[k] for i in infos if k in i) / sum(k in i for i in infos) for k in keys}


def rewrite_csv(logger: Logger) -> None:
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
