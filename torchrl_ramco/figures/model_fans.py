"""Fig. 6 of the paper (sec. 6.1): open-loop prediction fans of the world model.

:func:`draw_fig6`: prediction fans after a random warm-up, one row per env, one column per
epoch mark: the state averaged over its dims, true against sampled open-loop predictions.
Fans of different seeds are different random action sequences and are not averaged: one seed
is drawn (the lowest, or ``seed``). The runs and what Figs 5-7 share are
:mod:`torchrl_ramco.figures.model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.model import _by_env, _marks, _num, _title, model_runs
from torchrl_ramco.figures.output import figure_grid, write_figure
from torchrl_ramco.figures.runs import Run

__all__ = ["FIG6_COLUMNS", "draw_fig6", "fan_rows"]

#: Columns of :func:`draw_fig6`'s CSV (:func:`fan_rows`), then one per stored percentile.
FIG6_COLUMNS = ("env", "seed", "epochs", "step", "truth", "mean", "std")


def _fan_run(runs: Sequence[Run], seed: int | None) -> Run:
    if seed is None:
        return min(runs, key=lambda r: (-1 if r.seed is None else r.seed, str(r.path)))
    mine = [r for r in runs if r.seed == seed]
    if not mine:
        raise ValueError(f"no model-study run of seed {seed} for {runs[0].env_label}")
    return mine[0]


def fan_rows(run: Run) -> list[dict[str, Any]]:
    """One run's fans as rows: per epoch mark and step, truth, mean, std and percentiles.

    The percentile columns are named as stored (``p5``, ``p25``, ...).
    """
    rows = []
    for mark in sorted(run.details.get("fan", {}), key=int):
        fan = run.details["fan"][mark]
        for t in range(int(fan["steps"])):
            row = {
                "env": run.env_label,
                "seed": run.seed,
                "epochs": int(mark),
                "step": t,
                "truth": float(fan["truth"][t]),
                "mean": float(fan["mean"][t]),
                "std": float(fan["std"][t]),
            }
            row.update({name: float(v[t]) for name, v in fan["percentiles"].items()})
            rows.append(row)
    return rows


def _band(percentiles: Mapping[str, Sequence[float]]) -> list[tuple[str, str]]:
    """Pairs of percentile names ``(low, high)`` symmetric about the median, outermost first."""
    names = sorted(percentiles, key=lambda n: float(n[1:]))
    return [(names[k], names[-1 - k]) for k in range(len(names) // 2)]


def draw_fig6(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "fig6",
    title: str | None = None,
    warmup: str = "random",
    seed: int | None = None,
) -> dict[str, Path]:
    """Fig. 6: prediction fans after a ``warmup`` warm-up, one row per env, one column per mark.

    Each panel: the true state of a held-out random-action episode averaged over its ``N``
    dims (raw units; black dots), the model's open-loop predictions from its first state with
    the same actions (fresh dropout masks at every step): the stored sample lines (light), the
    percentile bands (outer and inner), and the samples' mean (dark).

    Args:
        run_dirs: run folders.
        out_dir: output folder (created).
        stem: file names ``<stem>.png``, ``<stem>.csv`` (:data:`FIG6_COLUMNS`, then the
            percentiles), ``<stem>.md``.
        title: figure title.
        warmup: the warm-up agent whose runs are drawn (paper: random).
        seed: the seed drawn per env; default the lowest.

    Returns:
        ``{"png", "csv", "md"}``: the written paths.
    """
    runs = model_runs(run_dirs, warmup)
    by_env = _by_env(runs)
    chosen = {env: _fan_run(env_runs, seed) for env, env_runs in by_env.items()}
    marks = _marks(list(chosen.values()), "fan")
    if not marks:
        raise ValueError("the model-study runs hold no prediction fan (details['fan'])")
    title = _title(
        title,
        f"Fig. 6: open-loop prediction fans after a {warmup} warm-up, "
        "state averaged over its dims (raw units)",
    )
    fig, axes = figure_grid(3.9 * len(marks), 2.9 * len(by_env) + 0.5, len(by_env), len(marks))
    rows: list[dict[str, Any]] = []
    md = [
        f"# {title}",
        "",
        "Per env and epoch mark: the run drawn, the mean absolute gap between the samples' "
        "mean and the truth over the fan's steps, the share of true points inside the "
        "outermost percentile band, and the samples that diverged (left out).",
        "",
        "| env | seed | epochs | steps | samples | mean abs gap | inside band | diverged |",
        "|---|--:|--:|--:|--:|--:|--:|--:|",
    ]
    percentile_names: list[str] = []
    for r, (env, run) in enumerate(chosen.items()):
        rows += fan_rows(run)
        for c, mark in enumerate(marks):
            ax = axes[r, c]
            fan = run.details.get("fan", {}).get(str(mark))
            if fan is None:
                ax.text(
                    0.5,
                    0.5,
                    "no fan at this mark",
                    ha="center",
                    va="center",
                    transform=ax.transAxes,
                )
                continue
            steps = np.arange(int(fan["steps"]))
            limits = _fan_limits(fan)
            # Diverging samples (1e30) are drawn cut at a few ranges outside the axis.
            show = (lambda v: np.asarray(v, float)) if limits is None else _clipper(limits)
            for line in fan.get("lines", []):
                ax.plot(steps, show(line), color="tab:blue", alpha=0.18, linewidth=0.6)
            bands = _band(fan["percentiles"])
            for k, (lo, hi) in enumerate(bands):
                ax.fill_between(
                    steps,
                    show(fan["percentiles"][lo]),
                    show(fan["percentiles"][hi]),
                    color="tab:blue",
                    alpha=0.15 + 0.12 * k,
                    linewidth=0,
                    label=f"{lo[1:]}-{hi[1:]}th percentile",
                )
            ax.plot(
                steps,
                show(fan["mean"]),
                color="navy",
                linewidth=1.6,
                label=f"mean of {fan['num_samples']} samples",
            )
            ax.plot(steps, fan["truth"], ".", color="black", markersize=3.5, label="ground truth")
            if limits is not None:
                ax.set_ylim(*limits)
            clipped = ", y clipped" if limits is not None else ""
            ax.set_title(f"{env}\n{mark} epochs, seed {run.seed}{clipped}", fontsize=9)
            ax.set_xlabel("prediction step")
            ax.set_ylabel(f"state, mean of {fan['observation_dim']} dims")
            ax.grid(alpha=0.3)
            if r == 0 and c == 0:
                ax.legend(fontsize=7, loc="best")
            for name in fan["percentiles"]:
                if name not in percentile_names:
                    percentile_names.append(name)
            md.append(_fan_line(env, run, mark, fan, bands))
    fig.suptitle(title, fontsize=11)
    for row in rows:
        for name in percentile_names:
            row.setdefault(name, math.nan)
    columns = (*FIG6_COLUMNS, *sorted(percentile_names, key=lambda n: float(n[1:])))
    return write_figure(fig, rows, columns, Path(out_dir), stem, markdown="\n".join(md))


def _fan_limits(fan: Mapping[str, Any], margin: float = 2.0) -> tuple[float, float] | None:
    """The truth's range plus ``margin`` times it on each side, where the predictions leave it.

    ``None`` (Matplotlib's own limits) when every drawn prediction stays inside that range;
    otherwise (a diverging model, e.g. 1e30) the y axis is limited to it.
    """
    truth = np.asarray(fan["truth"], float)
    drawn = [fan["mean"], *fan["percentiles"].values(), *fan.get("lines", [])]
    values = np.concatenate([np.asarray(v, float).ravel() for v in drawn])
    lo, hi = float(truth.min()), float(truth.max())
    span = max(hi - lo, 1e-6 * max(1.0, abs(lo), abs(hi)))
    low, high = lo - margin * span, hi + margin * span
    values = values[np.isfinite(values)]
    if values.size and low <= values.min() and values.max() <= high:
        return None
    return low, high


def _clipper(limits: tuple[float, float]) -> Any:
    low, high = limits
    pad = 3.0 * (high - low)
    return lambda v: np.clip(np.asarray(v, float), low - pad, high + pad)


def _fan_line(env: str, run: Run, mark: int, fan: Mapping[str, Any], bands: list) -> str:
    truth, avg = np.asarray(fan["truth"], float), np.asarray(fan["mean"], float)
    gap = float(np.mean(np.abs(avg[1:] - truth[1:]))) if truth.size > 1 else math.nan
    if bands:
        lo, hi = (np.asarray(fan["percentiles"][n], float) for n in bands[0])
        inside = (
            f"{np.mean((truth[1:] >= lo[1:]) & (truth[1:] <= hi[1:])):.0%} "
            f"({bands[0][0][1:]}-{bands[0][1][1:]}th)"
        )
    else:
        inside = "n/a"
    return (
        f"| {env} | {run.seed} | {mark} | {int(fan['steps']) - 1} | {fan['num_samples']} | "
        f"{_num(gap)} | {inside} | {fan.get('non_finite_samples', 0)} |"
    )
