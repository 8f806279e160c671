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

from torchrl_ramco.figures.runs import (
    LABEL_ORDER,
    Run,
    count_text,
    figure_grid,
    format_mean_std,
    group_runs,
    integer_ticks,
    label_color,
    label_key,
    load_runs,
    per_seed,
    seed_key,
    seeds_text,
    write_figure,
)
from torchrl_ramco.figures.stats import binned_curve, mean, seed_mean_std, seed_std, step_grid

__all__ = [
    "BASELINE_CONTROLLERS",
    "CURVE_COLUMNS",
    "controller_means",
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
#: ``eval`` controllers drawn as reference lines, in legend order.
BASELINE_CONTROLLERS = ("random", "zero", "greedy_h1", "untrained", "oracle")
#: Controllers that are a run's own planner (on the true dynamics / the untrained model): PETS'
#: CEM and MBMF's random shooting measure other planners than RAMCO's under the same name.
PLANNER_CONTROLLERS = ("greedy_h1", "untrained", "oracle")
_CONTROLLER_STYLE = {
    "random": ("0.55", (0, (4, 2))),
    "zero": ("0.3", (0, (1, 1.5))),
    "greedy_h1": ("0.0", (0, (6, 2, 1, 2))),
    "untrained": ("0.45", (0, (2, 2))),
    "oracle": ("0.0", (0, (9, 3))),
}
_CONTROLLER_NAMES = {
    "random": "random actions",
    "zero": "zero action",
    "greedy_h1": "planner on the true dynamics, H=1",
    "untrained": "planner on the untrained model",
    "oracle": "planner on the true dynamics",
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


def _draw_controllers(ax: Any, controllers: Mapping[str, Mapping[str, float]]) -> list[Any]:
    handles = []
    for name, c in controllers.items():
        if math.isnan(c["mean"]):
            continue
        color, style = _CONTROLLER_STYLE.get(name, ("0.6", "--"))
        text = _CONTROLLER_NAMES.get(name, name)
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
    fig, axes = figure_grid(11.0, 4.6 * len(by_env), len(by_env))
    table: list[dict[str, Any]] = []
    md = [f"# {title}", ""]
    for ax, (env, mine) in zip(axes[:, 0], by_env.items()):
        edges = step_grid([[r["real_steps_end"] for r in run.training] for run in mine], num_bins)
        rows = curve_rows(mine, edges)
        controllers = controller_means(mine)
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
            for phase, (style, marker) in _PHASE_LINE.items():
                pts = [r for r in rows if r["label"] == label and r["phase"] == phase]
                if not pts:
                    continue
                x = np.array([p["step"] for p in pts])
                y = np.array([p["mean"] for p in pts])
                s = np.array([p["std"] for p in pts])
                thin = phase == "warmup"
                ax.plot(
                    x,
                    y,
                    color=color,
                    linestyle=style,
                    marker=marker,
                    markersize=3.5 if marker else 0,
                    linewidth=1.0 if thin else 1.6,
                    alpha=0.8 if thin else 1.0,
                )
                if np.isfinite(s).any():
                    ax.fill_between(
                        x, y - s, y + s, color=color, alpha=0.15 if not thin else 0.08, linewidth=0
                    )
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
        handles += _draw_controllers(ax, controllers)
        ax.set_title(f"{env}: mean ± std over seeds, bins of {width} real steps", fontsize=10)
        ax.set_xlabel("real environment steps (episode end)")
        ax.set_ylabel("episode return")
        ax.set_xlim(0, edges[-1])
        integer_ticks(ax.xaxis)
        ax.grid(alpha=0.3)
        ax.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
        )
        md += _curve_markdown(env, mine, rows, controllers, spans, width)
    fig.suptitle(title)
    return write_figure(fig, table, CURVE_COLUMNS, Path(out_dir), stem, markdown="\n".join(md))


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
