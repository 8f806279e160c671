"""What Figs 5-7 of the paper (sec. 6.1, world-model learning) share: run selection and formatting.

The figures are drawn from model-study run folders: the runs of ``recipes/model_study.py``
(``algorithm == "model_study"``); every number comes from their ``results.json`` ``details``
(``docs/world_model.md``, "Figs 5-7: model study"); runs of other algorithms among
``run_dirs`` are left out (:func:`model_runs`).

* Fig. 5, :func:`~torchrl_ramco.figures.model_loss.draw_fig5`
  (:mod:`torchrl_ramco.figures.model_loss`): the training loss (Eq. 5) against epochs, one
  panel per env, one line per warm-up agent: the mean ± std over seeds (sample std,
  ``ddof=1``, as every figure of the package), the seed count in the legend.
* Fig. 6, :func:`~torchrl_ramco.figures.model_fans.draw_fig6`
  (:mod:`torchrl_ramco.figures.model_fans`): prediction fans after a random warm-up, one row
  per env, one column per epoch mark: the state averaged over its dims, true against sampled
  open-loop predictions. Fans of different seeds are different random action sequences and
  are not averaged: one seed is drawn (the lowest, or ``seed``).
* Fig. 7, :func:`~torchrl_ramco.figures.model_errors.draw_fig7`
  (:mod:`torchrl_ramco.figures.model_errors`): heatmaps of the multi-step error (Eq. 7) after
  a random warm-up, env × horizon, one panel per epoch mark, the mean over seeds in every cell.

This module holds what they share: the env and warm-up order and colours, the selection of
the runs (:func:`model_runs`) and their grouping by env and epoch mark, and the number
formatting of the tables.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_ramco.figures.output import format_mean_std
from torchrl_ramco.figures.runs import Run, group_runs, load_runs
from torchrl_ramco.figures.stats import mean, seed_std

__all__ = ["ALGORITHM", "ENV_ORDER", "WARMUP_COLORS", "model_runs"]

ALGORITHM = "model_study"
#: Panel order of the paper's envs (Fig. 5); other envs follow, sorted.
ENV_ORDER = (
    "AntX",
    "Eidos-10",
    "HalfCheetah-v5",
    "Hopper-v5",
    "Walker2d-v5",
    "InvertedDoublePendulum-v5",
)
#: Line order and colour of the warm-up agents; others follow in the palette's next colours.
WARMUP_COLORS = {"random": "#1f77b4", "sac": "#ff7f0e", "ppo": "#2ca02c", "ddpg": "#d62728"}
_OTHER_COLORS = ("#9467bd", "#8c564b", "#e377c2", "#17becf")


# ------------------------------------------------------------------------------- selection
def _env_key(env: str) -> tuple[int, str]:
    return (ENV_ORDER.index(env) if env in ENV_ORDER else len(ENV_ORDER), env)


def _warmup_key(warmup: str) -> tuple[int, str]:
    order = list(WARMUP_COLORS)
    return (order.index(warmup) if warmup in order else len(order), warmup)


def _warmup_color(warmup: str, others: Sequence[str]) -> str:
    if warmup in WARMUP_COLORS:
        return WARMUP_COLORS[warmup]
    return _OTHER_COLORS[list(others).index(warmup) % len(_OTHER_COLORS)]


def _warmup_of(run: Run) -> str:
    return str(run.details.get("warmup", "unknown"))


def model_runs(run_dirs: Sequence[Path], warmup: str | None = None) -> list[Run]:
    """The model-study runs of ``run_dirs`` (of one warm-up agent if ``warmup`` is given).

    Raises:
        ValueError: if there is none (naming the warm-ups there are).
    """
    runs = [r for r in load_runs(run_dirs) if r.algorithm == ALGORITHM]
    if not runs:
        raise ValueError(
            f"no model-study run (algorithm {ALGORITHM!r}, recipes/model_study.py) among the "
            f"{len(run_dirs)} run folders"
        )
    if warmup is None:
        return runs
    mine = [r for r in runs if _warmup_of(r) == warmup]
    if not mine:
        found = sorted({_warmup_of(r) for r in runs})
        raise ValueError(f"no model-study run with warm-up {warmup!r}; the runs have {found}")
    return mine


def _by_env(runs: Sequence[Run]) -> dict[str, list[Run]]:
    groups = group_runs(runs, lambda r: r.env_label)
    return {env: groups[env] for env in sorted(groups, key=_env_key)}


def _marks(runs: Sequence[Run], key: str) -> list[int]:
    return sorted({int(m) for r in runs for m in r.details.get(key, {})})


def _num(value: float) -> str:
    """Four significant digits; ``n/a`` for NaN."""
    return "n/a" if math.isnan(value) else f"{value:.4g}"


def _mean_std(name: str, values: Sequence[float]) -> dict[str, float]:
    """``{"<name>_mean", "<name>_std"}``: the mean and sample std (``ddof=1``) over seeds."""
    return {f"{name}_mean": mean(values), f"{name}_std": seed_std(values)}


def _cell(row: Mapping[str, Any], name: str) -> str:
    """A table cell: ``"<name>_mean ± <name>_std (seeds)"``, four significant digits."""
    return f"{format_mean_std(row[f'{name}_mean'], row[f'{name}_std'], _num)} ({row['seeds']})"


def _title(given: str | None, default: str) -> str:
    return given if given else default


def _obs_dim(run: Run) -> int | None:
    for table in run.details.get("validation", {}).values():
        return int(table["observation_dim"])
    for fan in run.details.get("fan", {}).values():
        return int(fan["observation_dim"])
    return None


def _seed_count(runs: Sequence[Run]) -> str:
    """``"3 seeds"`` per env, or ``"1-3 seeds"`` where the envs differ."""
    counts = sorted({len({r.seed for r in env_runs}) for env_runs in _by_env(runs).values()})
    text = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    return f"{text} seed{'' if counts[-1] == 1 else 's'} per env"
