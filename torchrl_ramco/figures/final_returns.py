"""Final-return histograms (paper Fig. 9) over seeds, drawn from run folders.

They read only the run folders' ``results.json`` and ``episodes.csv``
(:mod:`torchrl_ramco.figures.runs`) and report every number as a mean ± sample std
(``ddof=1``) over seeds, with the seed count beside it
(:mod:`torchrl_ramco.figures.stats`).

*Final returns* (:func:`draw_final_returns`, Fig. 9): the training episodes that end after
RAMCO's warm-up (the same real-step threshold for every algorithm of the env, as the paper
drops "the warm-up phase of RAMCO and the corresponding period of other methods"), one
histogram per algorithm (episodes of all seeds), and a table of the mean ± std over seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.output import (
    figure_grid,
    format_mean_std,
    format_number,
    integer_ticks,
    write_figure,
)
from torchrl_ramco.figures.runs import (
    LABEL_ORDER,
    Run,
    count_text,
    group_runs,
    label_color,
    label_key,
    load_runs,
    per_seed,
)
from torchrl_ramco.figures.stats import mean, seed_mean_std, seed_std

__all__ = [
    "FINAL_COLUMNS",
    "draw_fig9",
    "draw_final_returns",
    "final_return_rows",
    "final_threshold",
]

#: Columns of Fig. 9's CSV (rows of :func:`final_return_rows`).
FINAL_COLUMNS = (
    "env",
    "label",
    "phases",
    "after_steps",
    "runs",
    "seeds",
    "episodes",
    "mean",
    "std",
    "within_seed_std",
    "min",
    "max",
)


def final_threshold(runs: Sequence[Run]) -> int:
    """Real steps after which an env's episodes count as final (Fig. 9).

    The largest warm-up end of the env's RAMCO runs (the paper drops RAMCO's warm-up and the
    same period of the other methods); without a RAMCO run, the largest warm-up end of any
    run; 0 without warm-up.
    """
    ramco = [r.warmup_end for r in runs if r.is_ramco and r.warmup_end]
    if ramco:
        return max(ramco)
    return max((r.warmup_end for r in runs if r.warmup_end), default=0)


def final_return_rows(
    runs: Sequence[Run], after_steps: int
) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    """Fig. 9's numbers for one env: training episodes ending after ``after_steps``.

    Per display label, the episodes of every training phase but PPO's own ``update``
    episodes (a separate group, ``"<label>, PPO update"``: another policy's returns); per seed
    their mean; then the mean and sample std (``ddof=1``) over seeds, the mean over seeds of
    the within-seed std (``ddof=1``), and the min / max episode.

    Returns:
        ``(rows, returns)``: rows with the keys :data:`FINAL_COLUMNS`, and each group's
        returns (all seeds) for the histogram.
    """
    rows, pooled = [], {}
    labelled = group_runs(sorted(runs, key=lambda r: label_key(r.label)), lambda r: r.label)
    for label, mine in labelled.items():
        for name, keep in (
            (label, lambda p: p != "update"),
            (f"{label}, PPO update", lambda p: p == "update"),
        ):
            per_run: dict[Run, list[float]] = {}
            phases: dict[str, None] = {}
            for run in mine:
                chosen = [
                    r
                    for r in run.training
                    if keep(r["phase"]) and r["real_steps_end"] > after_steps
                ]
                if chosen:
                    per_run[run] = [float(r["return"]) for r in chosen]
                    phases.update(dict.fromkeys(r["phase"] for r in chosen))
            if not per_run:
                continue
            groups = per_seed(mine, lambda r, per_run=per_run: per_run.get(r, []))
            m, s, n = seed_mean_std(groups)
            values = np.concatenate([np.asarray(g) for g in groups])
            within = [seed_std(g) for g in groups]
            pooled[name] = values
            rows.append(
                {
                    "env": mine[0].env_label,
                    "label": name,
                    "phases": "+".join(phases),
                    "after_steps": int(after_steps),
                    "runs": len(per_run),
                    "seeds": n,
                    "episodes": int(values.size),
                    "mean": m,
                    "std": s,
                    "within_seed_std": mean([w for w in within if not math.isnan(w)]),
                    "min": float(values.min()),
                    "max": float(values.max()),
                }
            )
    return rows, pooled


def draw_final_returns(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "final_returns",
    title: str | None = None,
    after_steps: int | None = None,
    bins: int = 25,
) -> dict[str, Path]:
    """Histograms of the returns after RAMCO's warm-up, per algorithm and env (Fig. 9).

    Args:
        run_dirs: run folders.
        out_dir: output folder (created).
        stem: file names (``<stem>.png``, ``.csv`` with :data:`FINAL_COLUMNS`, ``.md``).
        title: the figure's title.
        after_steps: the real-step threshold for every env; default: per env,
            :func:`final_threshold`.
        bins: histogram bins (the same edges for every algorithm of an env).

    Returns:
        ``{"png", "csv", "md"}``: the written paths.
    """
    runs = load_runs(run_dirs)
    by_env = group_runs(runs, lambda r: r.env_label)
    title = title or f"Returns after the warm-up period on {', '.join(by_env)}"
    computed = {}
    for env, mine in by_env.items():
        threshold = final_threshold(mine) if after_steps is None else int(after_steps)
        computed[env] = (threshold, *final_return_rows(mine, threshold))
    height = max(len(c[1]) for c in computed.values()) or 1
    fig, axes = figure_grid(
        6.4 * len(by_env), 1.15 * height + 1.3, height, len(by_env), sharex="col"
    )
    table, md = [], [f"# {title}", ""]
    for col, (env, (threshold, rows, pooled)) in enumerate(computed.items()):
        table += rows
        values = np.concatenate(list(pooled.values())) if pooled else np.zeros(1)
        edges = np.histogram_bin_edges(values, bins=bins)
        labels = [r["label"] for r in rows]
        others = [
            b
            for b in dict.fromkeys(lb.split(", PPO update")[0] for lb in labels)
            if b not in LABEL_ORDER
        ]
        axes[0, col].set_title(
            f"{env}: training episodes ending after {threshold} real steps\n"
            "(line: mean over seeds, band: ± std over seeds)",
            fontsize=10,
        )
        for k, ax in enumerate(axes[:, col]):
            if k >= len(rows):
                ax.set_axis_off()
                continue
            row = rows[k]
            base = row["label"].split(", PPO update")[0]
            color = label_color(base, others)
            update = row["label"] != base
            ax.hist(
                pooled[row["label"]],
                bins=edges,
                color=color,
                alpha=0.45 if update else 0.8,
                hatch="//" if update else None,
                edgecolor="white",
                linewidth=0.5,
            )
            ax.axvline(row["mean"], color="k", linewidth=1.2)
            if not math.isnan(row["std"]):
                ax.axvspan(
                    row["mean"] - row["std"],
                    row["mean"] + row["std"],
                    color="k",
                    alpha=0.12,
                    linewidth=0,
                )
            ax.text(
                1.01,
                0.5,
                f"{row['label']}\n{format_mean_std(row['mean'], row['std'])} over seeds\n"
                f"within-seed std {format_number(row['within_seed_std'])}\n"
                f"{count_text(row['seeds'], 'seed')}, {count_text(row['episodes'], 'episode')}",
                transform=ax.transAxes,
                va="center",
                ha="left",
                fontsize=8,
            )
            ax.set_xlim(edges[0], edges[-1])
            integer_ticks(ax.yaxis, nbins=3)
            ax.set_ylabel("episodes", fontsize=8)
            ax.tick_params(labelsize=8)
            ax.grid(axis="x", alpha=0.3)
            if k == len(rows) - 1:
                ax.set_xlabel("episode return")
        md += [
            f"## {env}: training episodes ending after {threshold} real steps",
            "",
            "Mean ± std (ddof=1) over seeds of each seed's mean return; within-seed std: the "
            "mean over seeds of each seed's episode std (ddof=1).",
            "",
            "| algorithm | phases | seeds | episodes | return | within-seed std | min | max |",
            "|---|---|--:|--:|--:|--:|--:|--:|",
            *(
                f"| {r['label']} | {r['phases']} | {r['seeds']} | {r['episodes']} | "
                f"{format_mean_std(r['mean'], r['std'])} | {format_number(r['within_seed_std'])} | "
                f"{format_number(r['min'])} | {format_number(r['max'])} |"
                for r in rows
            ),
            "",
        ]
    fig.suptitle(title)
    return write_figure(fig, table, FINAL_COLUMNS, Path(out_dir), stem, markdown="\n".join(md))


def draw_fig9(run_dirs: Sequence[Path], out_dir: Path, **options: Any) -> dict[str, Path]:
    """Fig. 9 (final-return histograms): :func:`draw_final_returns` into ``fig9.*``."""
    options.setdefault("stem", "fig9")
    if options.get("title") is None:
        options["title"] = "Fig. 9: returns after RAMCO's warm-up period"
    return draw_final_returns(run_dirs, out_dir, **options)
