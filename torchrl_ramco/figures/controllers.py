"""The baseline controllers of a set of runs: what each is, its mean over seeds, its line.

Every run's ``eval`` rows measure controllers that learn nothing, against which a learning
curve or an ablation is read: ``random`` and ``zero`` actions, and the run's own planner on
the true dynamics (``oracle``; ``greedy_h1`` at horizon 1) and on its untrained world model
(``untrained``). Shared by the learning curves (:mod:`torchrl_ramco.figures.curves`) and the
ablation (:mod:`torchrl_ramco.figures.ablation`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from torchrl_ramco.figures.runs import Run, count_text, per_seed
from torchrl_ramco.figures.stats import mean, seed_std

__all__ = [
    "BASELINE_CONTROLLERS",
    "CONTROLLER_NAMES",
    "PLANNER_CONTROLLERS",
    "controller_means",
    "draw_controllers",
]

#: ``eval`` controllers drawn as reference lines, in legend order.
BASELINE_CONTROLLERS = ("random", "zero", "greedy_h1", "untrained", "oracle")
#: Controllers that are a run's own planner (on the true dynamics / the untrained model): PETS'
#: CEM and MBMF's random shooting measure other planners than RAMCO's under the same name.
PLANNER_CONTROLLERS = ("greedy_h1", "untrained", "oracle")
#: Colour and dash pattern of each controller's reference line.
CONTROLLER_STYLE = {
    "random": ("0.55", (0, (4, 2))),
    "zero": ("0.3", (0, (1, 1.5))),
    "greedy_h1": ("0.0", (0, (6, 2, 1, 2))),
    "untrained": ("0.45", (0, (2, 2))),
    "oracle": ("0.0", (0, (9, 3))),
}
#: What each controller is, in legends and table rows.
CONTROLLER_NAMES = {
    "random": "random actions",
    "zero": "zero action",
    "greedy_h1": "planner on the true dynamics, H=1",
    "untrained": "planner on the untrained model",
    "oracle": "planner on the true dynamics",
}


def controller_means(runs: Sequence[Run]) -> dict[str, dict[str, float]]:
    """Baseline controllers of the runs' ``eval`` rows: mean ± std over seeds.

    Each run's mean return of a controller is one value; runs of one seed are averaged first
    (two runs of one seed measured the same controller), then the mean and sample std over
    seeds are taken. The planner controllers (:data:`PLANNER_CONTROLLERS`) are the run's own
    planner, so where RAMCO runs are among ``runs`` only theirs count (the RAMCO planner's);
    random and zero come from every run.

    Returns:
        ``{controller: {"mean", "std", "seeds", "runs", "episodes"}}``, controllers in
        :data:`BASELINE_CONTROLLERS` order, then any other in first-seen order.
    """
    per_run: dict[str, dict[Run, list[float]]] = {}
    episodes: dict[str, int] = {}
    any_ramco = any(run.is_ramco for run in runs)
    for run in runs:
        for name, returns in run.eval_returns().items():
            if name in PLANNER_CONTROLLERS and any_ramco and not run.is_ramco:
                continue
            per_run.setdefault(name, {})[run] = [mean(returns)]
            episodes[name] = episodes.get(name, 0) + len(returns)
    names = [n for n in BASELINE_CONTROLLERS if n in per_run]
    names += [n for n in per_run if n not in names]
    out = {}
    for name in names:
        mine = per_run[name]
        seeds = [mean(g) for g in per_seed(runs, lambda r, mine=mine: mine.get(r, []))]
        out[name] = {
            "mean": mean(seeds),
            "std": seed_std(seeds),
            "seeds": len(seeds),
            "runs": len(per_run[name]),
            "episodes": episodes[name],
        }
    return out


def draw_controllers(ax: Any, controllers: Mapping[str, Mapping[str, float]]) -> list[Any]:
    """Each controller of :func:`controller_means` as a horizontal line; returns the handles."""
    handles = []
    for name, c in controllers.items():
        if math.isnan(c["mean"]):
            continue
        color, style = CONTROLLER_STYLE.get(name, ("0.6", "--"))
        text = CONTROLLER_NAMES.get(name, name)
        handles.append(
            ax.axhline(
                c["mean"],
                color=color,
                linestyle=style,
                linewidth=1.1,
                label=f"{name}: {text} ({count_text(c['seeds'], 'seed')})",
            )
        )
    return handles
