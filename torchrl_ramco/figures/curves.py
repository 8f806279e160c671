"""Learning curves (paper Figs 8, 10-12) over seeds.

They read only the run folders' ``results.json`` and ``episodes.csv``
(:mod:`torchrl_ramco.figures.runs`) and report every number as a mean ± sample std
(``ddof=1``) over seeds, with the seed count beside it; the episodes of different seeds are
never pooled into one population for a spread (:mod:`torchrl_ramco.figures.stats`).

*Learning curves* (:func:`draw_learning_curves`): per env label one panel; per algorithm
label and training phase one line, the mean over seeds of each run's mean return per bin of a
common real-step grid (x: the episodes' ``real_steps_end``), with a ± std band. The phases are
separate lines with their own style (warm-up dotted, planner episodes solid with triangles,
PPO's own update episodes dashed with squares, model-free training solid): a RAMCO run with a
PPO warm-up interleaves planner and PPO-update episodes, and one line through both would
zigzag between the two policies' returns. RAMCO's warm-up period is shaded; the baseline
controllers (``eval`` rows: random, zero, greedy_h1, untrained, oracle) are horizontal lines
at their mean over seeds.

Fig. 9's final-return histograms are :mod:`torchrl_ramco.figures.final_returns`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.controllers import controller_means, draw_controllers
from torchrl_ramco.figures.output import figure_grid, format_mean_std, integer_ticks, write_figure
from torchrl_ramco.figures.runs import (
    LABEL_ORDER,
    Run,
    group_runs,
    label_color,
    label_key,
    load_runs,
    per_seed,
    seed_key,
    seeds_text,
)
from torchrl_ramco.figures.stats import binned_curve, seed_mean_std, step_grid

__all__ = [
    "CURVE_COLUMNS",
    "curve_rows",
    "draw_fig8",
    "draw_fig10",
    "draw_fig11",
    "draw_fig12",
    "draw_learning_curves",
]

#: Training phases in drawing order, with their legend names.
PHASE_NAMES = {
    "warmup": "warm-up episodes",
    "control": "planner (control) episodes",
    "update": "PPO update episodes",
    "train": "training episodes",
}
_PHASE_LINE = {
    "warmup": (":", "o"),
    "control": ("-", "^"),
    "update": ("--", "s"),
    "train": ("-", None),
}
#: Columns of the learning curves' CSV (rows of :func:`curve_rows`).
CURVE_COLUMNS = (
    "env",
    "label",
    "phase",
    "bin_start",
    "bin_end",
    "step",
    "runs",
    "seeds",
    "episodes",
    "mean",
    "std",
)


def curve_rows(runs: Sequence[Run], edges: Sequence[int]) -> list[dict[str, Any]]:
    """The learning curves of one env's runs on a real-step grid, one row per drawn point.

    For every display label and training phase, each run's returns are averaged per bin
    (:func:`~torchrl_ramco.figures.stats.binned_curve`); runs of one seed are averaged first;
    a point is the mean and sample std (``ddof=1``; NaN with one seed) over the seeds that
    have an episode of that phase in the bin.

    Args:
        runs: the runs of one env label.
        edges: ``(num_bins + 1,)`` grid (:func:`~torchrl_ramco.figures.stats.step_grid`).

    Returns:
        Rows with the keys :data:`CURVE_COLUMNS` (``step``: the bin's centre), by label in
        :func:`~torchrl_ramco.figures.runs.label_key` order, phase, then bin.
    """
    edges = np.asarray(edges)
    rows = []
    labelled = group_runs(sorted(runs, key=lambda r: label_key(r.label)), lambda r: r.label)
    for label, mine in labelled.items():
        for phase in PHASE_NAMES:
            by_seed: dict[Any, list[np.ndarray]] = {}
            counts = np.zeros(edges.size - 1, dtype=int)
            runs_with = np.zeros(edges.size - 1, dtype=int)
            for k, run in enumerate(mine):
                rows_ = run.phase_rows(phase)
                if not rows_:
                    continue
                means, n = binned_curve(
                    [r["real_steps_end"] for r in rows_], [r["return"] for r in rows_], edges
                )
                by_seed.setdefault(seed_key(run, k), []).append(means)
                counts += n
                runs_with += n > 0
            if not by_seed:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins: NaN by design
                seeds = np.stack([np.nanmean(np.stack(v), 0) for v in by_seed.values()])
                present = (~np.isnan(seeds)).sum(0)  # (num_bins,)
                means = np.nanmean(seeds, 0)
                stds = np.where(present > 1, np.nanstd(seeds, 0, ddof=1), np.nan)
            for j in np.flatnonzero(present):
                rows.append(
                    {
                        "env": mine[0].env_label,
                        "label": label,
                        "phase": phase,
                        "bin_start": int(edges[j]),
                        "bin_end": int(edges[j + 1]),
                        "step": 0.5 * float(edges[j] + edges[j + 1]),
                        "runs": int(runs_with[j]),
                        "seeds": int(present[j]),
                        "episodes": int(counts[j]),
                        "mean": float(means[j]),
                        "std": float(stds[j]),
                    }
                )
    return rows


def _warmup_spans(runs: Sequence[Run]) -> dict[int, list[str]]:
    """``{warm-up end: RAMCO labels}`` of the RAMCO runs (the period every curve shades)."""
    spans: dict[int, list[str]] = {}
    for run in runs:
        if run.is_ramco and run.warmup_end:
            labels = spans.setdefault(run.warmup_end, [])
            if run.label not in labels:
                labels.append(run.label)
    return dict(sorted(spans.items()))


def draw_learning_curves(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "learning_curves",
    title: str | None = None,
    num_bins: int = 40,
) -> dict[str, Path]:
    """Learning curves of any runs: mean ± std over seeds at equal real steps (Figs 8, 10-12).

    Args:
        run_dirs: run folders (each with ``results.json`` and ``episodes.csv``).
        out_dir: output folder (created).
        stem: file names ``<stem>.png``, ``<stem>.csv`` (:data:`CURVE_COLUMNS`, then one row
            per baseline controller with ``phase = "eval"``), ``<stem>.md``.
        title: the figure's title (default: names the envs).
        num_bins: bins of the real-step grid per env (fewer where episodes are long, see
            :func:`~torchrl_ramco.figures.stats.step_grid`).

    Returns:
        ``{"png", "csv", "md"}``: the written paths.
    """
    runs = load_runs(run_dirs)
    by_env = group_runs(runs, lambda r: r.env_label)
    title = title or f"Learning curves on {', '.join(by_env)}: mean ± std over seeds"
    panels = []
    for env, mine in by_env.items():
        edges = step_grid([[r["real_steps_end"] for r in run.training] for run in mine], num_bins)
        rows, controllers = curve_rows(mine, edges), controller_means(mine)
        panels.append((env, mine, edges, rows, controllers, zoom_band(rows, controllers)))
    ratios = [r for p in panels for r in ((1.0, 0.55) if p[-1] else (1.0,))]
    fig, axes = figure_grid(11.0, 4.6 * sum(ratios), len(ratios), 1,
                            gridspec_kw={"height_ratios": ratios})  # fmt: skip
    table: list[dict[str, Any]] = []
    md = [f"# {title}", ""]
    ax_iter = iter(axes[:, 0])
    for env, mine, edges, rows, controllers, band in panels:
        ax = next(ax_iter)
        spans = _warmup_spans(mine)
        table += rows
        table += [
            {
                "env": env,
                "label": name,
                "phase": "eval",
                "bin_start": None,
                "bin_end": None,
                "step": None,
                "runs": c["runs"],
                "seeds": c["seeds"],
                "episodes": c["episodes"],
                "mean": c["mean"],
                "std": c["std"],
            }
            for name, c in controllers.items()
        ]
        width = int(edges[1] - edges[0])
        handles = []
        labelled = group_runs(mine, lambda r: r.label)
        others = [lb for lb in labelled if lb not in LABEL_ORDER]
        if spans:
            handles.append(
                ax.axvspan(
                    0,
                    max(spans),
                    color="0.5",
                    alpha=0.13,
                    linewidth=0,
                    label="RAMCO warm-up period",
                )
            )
        for end, labels in spans.items() if len(spans) > 1 else ():
            handles.append(
                ax.axvline(
                    end,
                    color=label_color(labels[0], others),
                    linewidth=1.0,
                    linestyle=(0, (1, 1)),
                    label=f"warm-up end, {', '.join(labels)}: {end} steps",
                )
            )
        for label, lruns in labelled.items():
            color = label_color(label, others)
            _plot_phases(ax, [r for r in rows if r["label"] == label], color)
            handles.append(
                ax.plot([], [], color=color, linewidth=2.5, label=f"{label}, {seeds_text(lruns)}")[
                    0
                ]
            )
        present = [p for p in _PHASE_LINE if any(r["phase"] == p for r in rows)]
        for phase in present:
            style, marker = _PHASE_LINE[phase]
            handles.append(
                ax.plot(
                    [], [], color="0.2", linestyle=style, marker=marker, label=PHASE_NAMES[phase]
                )[0]
            )
        handles += draw_controllers(ax, controllers)
        ax.set_title(f"{env}: mean ± std over seeds, bins of {width} real steps", fontsize=10)
        ax.set_xlim(0, edges[-1])
        _label_axes(ax)
        ax.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
        )
        md += _curve_markdown(env, mine, rows, controllers, spans, width)
        if band:  # the top of the panel, where RAMCO and the planner baselines sit
            zoom = next(ax_iter)
            for label in labelled:
                _plot_phases(zoom, [r for r in rows if r["label"] == label],
                             label_color(label, others))  # fmt: skip
            draw_controllers(zoom, controllers)
            zoom.set_ylim(*band)
            zoom.set_xlim(max(spans) if spans else 0, edges[-1])
            zoom.set_title(f"{env}, zoom on returns {band[0]:.4g} to {band[1]:.4g} (same lines)",
                           fontsize=9)  # fmt: skip
            _label_axes(zoom)
    fig.suptitle(title)
    return write_figure(fig, table, CURVE_COLUMNS, Path(out_dir), stem, markdown="\n".join(md))


def _label_axes(ax: Any) -> None:
    """Axis labels, integer step ticks and the grid of a learning-curve panel (main or zoom)."""
    ax.set_xlabel("real environment steps (episode end)")
    ax.set_ylabel("episode return")
    integer_ticks(ax.xaxis)
    ax.grid(alpha=0.3)


def _plot_phases(ax: Any, rows: Sequence[Mapping[str, Any]], color: str) -> None:
    """One label's curve rows, one line (and ± std band) per phase in its phase style."""
    for phase, (style, marker) in _PHASE_LINE.items():
        pts = [r for r in rows if r["phase"] == phase]
        if not pts:
            continue
        x = np.array([p["step"] for p in pts])
        y = np.array([p["mean"] for p in pts])
        s = np.array([p["std"] for p in pts])
        thin = phase == "warmup"
        ax.plot(x, y, color=color, linestyle=style, marker=marker,
                markersize=3.5 if marker else 0, linewidth=1.0 if thin else 1.6,
                alpha=0.8 if thin else 1.0)  # fmt: skip
        if np.isfinite(s).any():
            ax.fill_between(x, y - s, y + s, color=color, alpha=0.08 if thin else 0.15,
                            linewidth=0)  # fmt: skip


def zoom_band(
    rows: Sequence[Mapping[str, Any]], controllers: Mapping[str, Mapping[str, float]]
) -> tuple[float, float] | None:
    """The return range of a zoom panel, or ``None`` when the panel's top is readable as is.

    The candidates are each label's last binned mean of its planner or training phase and the
    controllers' means. Those within 5 % of the panel's range of the best one form the top
    band; when two or more lie there, they differ by less than the main axis resolves
    (Eidos-10: RAMCO 62.5-62.9, greedy 61.9, the true dynamics 62.7, on an axis from -1 to 63),
    and the band, padded, is returned.

    Examples:
        >>> rows = [{"label": a, "phase": "control", "step": 10, "mean": m}
        ...         for a, m in (("A", 62.5), ("B", 62.9), ("C", 0.0))]
        >>> zoom_band(rows, {"oracle": {"mean": 62.7}})
        (62.3, 63.1)
        >>> zoom_band(rows[1:], {}) is None  # one value at the top: nothing to separate
        True
    """
    finals: dict[str, float] = {}
    for r in rows:
        if r["phase"] in ("control", "train") and math.isfinite(r["mean"]):
            finals[r["label"]] = r["mean"]  # rows are in step order: the last bin wins
    values = [*finals.values(), *(c["mean"] for c in controllers.values())]
    values = [v for v in values if math.isfinite(v)]
    every = [r["mean"] for r in rows if math.isfinite(r["mean"])] + values
    if len(values) < 2 or max(every) == min(every):
        return None
    top = max(values)
    band = [v for v in values if top - v <= 0.05 * (max(every) - min(every))]
    if len(band) < 2:
        return None
    pad = max(0.5 * (top - min(band)), 1e-3 * abs(top), 1e-6)
    return round(min(band) - pad, 10), round(top + pad, 10)


def _curve_markdown(
    env: str,
    runs: Sequence[Run],
    rows: Sequence[Mapping[str, Any]],
    controllers: Mapping[str, Mapping[str, float]],
    spans: Mapping[int, list[str]],
    width: int,
) -> list[str]:
    lines = [f"## {env}", ""]
    if spans:
        text = "; ".join(f"{', '.join(v)}: {k} steps" for k, v in spans.items())
        lines += [f"RAMCO warm-up: {text}.", ""]
    lines += [
        f"Return: mean ± std (ddof=1) over seeds of each seed's mean return; last bin: the "
        f"last {width}-step bin in which the phase has episodes; all: every episode of the "
        f"phase.",
        "",
        "| algorithm | phase | seeds | episodes | steps | last bin: return (seeds) | all: return |",
        "|---|---|--:|--:|--:|--:|--:|",
    ]
    labelled = group_runs(runs, lambda r: r.label)
    for label, mine in labelled.items():
        for phase in PHASE_NAMES:
            pts = [r for r in rows if r["label"] == label and r["phase"] == phase]
            if not pts:
                continue
            last = pts[-1]
            groups = per_seed(
                mine, lambda run, phase=phase: [r["return"] for r in run.phase_rows(phase)]
            )
            m, s, n = seed_mean_std(groups)
            episodes = sum(len(g) for g in groups)
            lines.append(
                f"| {label} | {phase} | {n} | {episodes} | {pts[0]['bin_start']}-"
                f"{last['bin_end']} | {format_mean_std(last['mean'], last['std'])} "
                f"({last['seeds']}) | {format_mean_std(m, s)} |"
            )
    for name, c in controllers.items():
        lines.append(
            f"| {name} (controller) | eval | {c['seeds']} | {c['episodes']} | | | "
            f"{format_mean_std(c['mean'], c['std'])} |"
        )
    return [*lines, ""]


def _paper_curves(
    number: int, run_dirs: Sequence[Path], out_dir: Path, **options: Any
) -> dict[str, Path]:
    options.setdefault("stem", f"fig{number}")
    if options.get("title") is None:
        envs = ", ".join(dict.fromkeys(r.env_label for r in load_runs(run_dirs)))
        options["title"] = f"Fig. {number}: learning curves on {envs} (mean ± std over seeds)"
    return draw_learning_curves(run_dirs, out_dir, **options)


def draw_fig8(run_dirs: Sequence[Path], out_dir: Path, **options: Any) -> dict[str, Path]:
    """Fig. 8 (AntX learning curves): :func:`draw_learning_curves` into ``fig8.*``."""
    return _paper_curves(8, run_dirs, out_dir, **options)


def draw_fig10(run_dirs: Sequence[Path], out_dir: Path, **options: Any) -> dict[str, Path]:
    """Fig. 10 (Eidos-10 learning curves): :func:`draw_learning_curves` into ``fig10.*``."""
    return _paper_curves(10, run_dirs, out_dir, **options)


def draw_fig11(run_dirs: Sequence[Path], out_dir: Path, **options: Any) -> dict[str, Path]:
    """Fig. 11 (Eidos-100 learning curves): :func:`draw_learning_curves` into ``fig11.*``."""
    return _paper_curves(11, run_dirs, out_dir, **options)


def draw_fig12(run_dirs: Sequence[Path], out_dir: Path, **options: Any) -> dict[str, Path]:
    """Fig. 12 (Eidos-1000 learning curves): :func:`draw_learning_curves` into ``fig12.*``."""
    return _paper_curves(12, run_dirs, out_dir, **options)
