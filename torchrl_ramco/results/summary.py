"""``results.json``: the summary of a run's rows, with the same top-level keys for every algorithm.

:func:`results_summary` reads a run's :mod:`~torchrl_ramco.results.rows` (the training
episodes, the ``eval`` rows by controller, the last ``LAST_K`` training episodes) into the
mapping every run folder holds as ``results.json``; ``docs/architecture.md`` ("Results
format") is the definition.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from torchrl_ramco._checks import check_choice, check_float, check_int
from torchrl_ramco._versions import library_versions
from torchrl_ramco.results.rows import TRAINING_PHASES, check_rows

__all__ = ["LAST_K", "RESULTS_KEYS", "mean", "phase_returns", "results_summary", "std"]

#: Training episodes that ``results.json``'s ``*_last`` keys average over, by default.
LAST_K = 3
#: Top-level keys of :func:`results_summary` (``results.json``), in this order.
RESULTS_KEYS: tuple[str, ...] = (
    "algorithm",
    "env",
    "seed",
    "real_steps",
    "wall_s",
    "episodes",
    "returns",
    "real_steps_end",
    "phases",
    "last_k",
    "return_mean_last",
    "return_std_last",
    "forward_m_last",
    "final_return",
    "eval",
    "details",
    "versions",
)


def mean(values: Sequence[float]) -> float:
    """Mean, NaN for no values."""
    return math.fsum(values) / len(values) if values else math.nan


def std(values: Sequence[float]) -> float:
    """Population standard deviation (the spread of the episodes measured), NaN for none."""
    if not values:
        return math.nan
    m = mean(values)
    return math.sqrt(math.fsum((v - m) ** 2 for v in values) / len(values))


def results_summary(
    rows: Iterable[Mapping[str, Any]],
    *,
    algorithm: str,
    env: str | None,
    seed: int | None,
    real_steps: int,
    wall_s: float,
    details: Mapping[str, Any] | None = None,
    last_k: int = LAST_K,
    versions: Mapping[str, str | None] | None = None,
) -> dict[str, Any]:
    """``results.json`` of a run: the same keys (:data:`RESULTS_KEYS`) for every algorithm.

    Args:
        rows: the run's :func:`episode_row` rows (or :func:`read_episodes_csv`'s).
        algorithm: the run's algorithm: the name of every training row.
        env: the env's name (every row's ``env``), or ``None``.
        seed: the run's seed (every row's ``seed``), or ``None``.
        real_steps: real training transitions of the run (can exceed the last row's
            ``real_steps_end``: a warm-up's unfinished last episode has no row).
        wall_s: the run's wall seconds.
        details: algorithm-specific results (RAMCO: per-iteration rows, validation, ...),
            stored as they are under ``"details"``.
        last_k: training episodes the ``*_last`` keys average over.
        versions: ``{"python", "torchrl_ramco", "torch", ...: version or None}`` to record;
            ``None``: this process's (:func:`~torchrl_ramco._versions.library_versions`).

    Returns:
        ``{"algorithm", "env", "seed", "real_steps", "wall_s"}`` as given;
        ``"episodes"``: number of training episodes (phases :data:`TRAINING_PHASES`), and of
        each, in order, ``"returns"``, ``"real_steps_end"`` and ``"phases"``;
        ``"last_k"``; ``"return_mean_last"`` / ``"return_std_last"`` / ``"forward_m_last"``:
        mean, population std and mean forward displacement of the last ``last_k`` training
        episodes; ``"final_return"``: the last training episode's (NaN where there is none);
        ``"eval"``: ``{name: {"episodes", "return_mean", "return_std", "returns",
        "real_steps_end", "forward_m", "hazard_steps", "flip_steps"}}`` of the ``eval`` rows
        by ``algorithm`` in first-seen order (``forward_m``, ``hazard_steps``, ``flip_steps``:
        their means; NaN where the env has none); ``"details"``; ``"versions"``. The training
        episodes' ``hazard_steps`` and ``flip_steps`` are in ``episodes.csv`` only.

    Raises:
        ValueError: if a row is malformed, a training row's algorithm is not ``algorithm``,
            or a row's env / seed is not ``env`` / ``seed``.
    """
    rows = check_rows(rows)
    last_k = check_int("last_k", last_k, minimum=1)
    for k, row in enumerate(rows):
        if row["phase"] != "eval" and row["algorithm"] != algorithm:
            raise ValueError(
                f"rows[{k}]: a {row['phase']} row must have algorithm {algorithm!r}, "
                f"got {row['algorithm']!r}"
            )
        if (row["env"], row["seed"]) != (env, seed):
            raise ValueError(
                f"rows[{k}]: env and seed must be {env!r} and {seed!r} (the run's), "
                f"got {row['env']!r} and {row['seed']!r}"
            )
    train = [r for r in rows if r["phase"] != "eval"]
    last = train[-last_k:]
    by_name: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        if row["phase"] == "eval":
            by_name.setdefault(row["algorithm"], []).append(row)
    evaluations = {}
    for name, group in by_name.items():
        returns = [r["return"] for r in group]
        evaluations[name] = {
            "episodes": len(group),
            "return_mean": mean(returns),
            "return_std": std(returns),
            "returns": returns,
            "real_steps_end": [r["real_steps_end"] for r in group],
            "forward_m": mean([r["forward_m"] for r in group]),
            "hazard_steps": mean([r["hazard_steps"] for r in group]),
            "flip_steps": mean([r["flip_steps"] for r in group]),
        }
    out = {
        "algorithm": algorithm,
        "env": env,
        "seed": seed,
        "real_steps": check_int("real_steps", real_steps, minimum=0),
        "wall_s": check_float("wall_s", wall_s, low=0.0),
        "episodes": len(train),
        "returns": [r["return"] for r in train],
        "real_steps_end": [r["real_steps_end"] for r in train],
        "phases": [r["phase"] for r in train],
        "last_k": last_k,
        "return_mean_last": mean([r["return"] for r in last]),
        "return_std_last": std([r["return"] for r in last]),
        "forward_m_last": mean([r["forward_m"] for r in last]),
        "final_return": train[-1]["return"] if train else math.nan,
        "eval": evaluations,
        "details": dict(details or {}),
        "versions": dict(library_versions() if versions is None else versions),
    }
    return out


def phase_returns(results: Mapping[str, Any], phase: str) -> list[float]:
    """Returns of a :func:`results_summary`'s training episodes of one phase, in order.

    Examples:
        >>> r = {"returns": [1.0, 2.0, 3.0], "phases": ["warmup", "control", "control"]}
        >>> phase_returns(r, "control")
        [2.0, 3.0]
    """
    check_choice("phase", phase, TRAINING_PHASES)
    return [ret for ret, p in zip(results["returns"], results["phases"]) if p == phase]
