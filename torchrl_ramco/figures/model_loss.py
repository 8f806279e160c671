"""Fig. 5 of the paper (sec. 6.1): world-model training loss against epochs, by warm-up agent.

:func:`draw_fig5`: the training loss (Eq. 5) against epochs, one panel per env, one line per
warm-up agent: the mean ± std over seeds (sample std, ``ddof=1``, as every figure of the
package), the seed count in the legend. The runs and what Figs 5-7 share are
:mod:`torchrl_ramco.figures.model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.model import (
    WARMUP_COLORS,
    _by_env,
    _cell,
    _marks,
    _mean_std,
    _obs_dim,
    _title,
    _warmup_color,
    _warmup_key,
    _warmup_of,
    model_runs,
)
from torchrl_ramco.figures.output import figure_grid, write_figure
from torchrl_ramco.figures.runs import Run, group_runs, seeds_text

__all__ = ["FIG5_COLUMNS", "draw_fig5", "loss_rows"]

#: Columns of :func:`draw_fig5`'s CSV (:func:`loss_rows`).
FIG5_COLUMNS = (
    "env",
    "warmup",
    "epoch",
    "train_loss_mean",
    "train_loss_std",
    "holdout_loss_mean",
    "holdout_loss_std",
    "seeds",
)


def loss_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """Fig. 5's numbers: per env, warm-up and epoch, the mean and std over seeds.

    Epoch ``e`` (1-based) averages the seeds whose run has that epoch; ``seeds`` counts them.
    The std is the sample std over seeds (``ddof=1``; NaN for one seed).

    Examples:
        >>> from pathlib import Path
        >>> runs = [Run(Path(str(s)), {"algorithm": "model_study", "seed": s, "env": "eidos",
        ...             "details": {"warmup": "random", "env_label": "Eidos-10",
        ...                         "train_loss": loss, "holdout_loss": []}}, [])
        ...         for s, loss in ((0, [2.0, 1.0]), (1, [4.0, 3.0]))]
        >>> [(r["epoch"], r["train_loss_mean"], round(r["train_loss_std"], 4), r["seeds"])
        ...  for r in loss_rows(runs)]
        [(1, 3.0, 1.4142, 2), (2, 2.0, 1.4142, 2)]
    """
    rows = []
    for env, env_runs in _by_env(runs).items():
        by_warmup = group_runs(env_runs, _warmup_of)
        for warmup in sorted(by_warmup, key=_warmup_key):
            mine = by_warmup[warmup]
            train = [list(map(float, r.details.get("train_loss", []))) for r in mine]
            holdout = [list(map(float, r.details.get("holdout_loss", []))) for r in mine]
            for e in range(max(len(t) for t in train)):
                t = [x[e] for x in train if len(x) > e]
                h = [x[e] for x in holdout if len(x) > e]
                rows.append(
                    {
                        "env": env,
                        "warmup": warmup,
                        "epoch": e + 1,
                        **_mean_std("train_loss", t),
                        **_mean_std("holdout_loss", h),
                        "seeds": len(t),
                    }
                )
    return rows


def draw_fig5(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "fig5",
    title: str | None = None,
    log_scale: bool = True,
    columns: int = 3,
    holdout: bool = True,
) -> dict[str, Path]:
    """Fig. 5: world-model training loss (Eq. 5) against epochs, per env and warm-up agent.

    One panel per env (at most ``columns`` per row), one line per warm-up agent (random, SAC,
    PPO): the mean over seeds of the per-epoch training loss, shaded ± the sample std over
    seeds, the seed count in the legend. The loss is ``FitResult.train_loss``: Eq. 5's squared
    error of the normalised state delta, summed over the state dims, per transition, dropout
    on, L2 term left out. With ``holdout``, the mean holdout loss (the same error on the fixed
    held-out split of the warm-up data, without dropout) is drawn dashed: where it rises while
    the training loss falls, the model overfits (the paper shows the training loss only).

    Args:
        run_dirs: run folders (``results.json`` and ``episodes.csv`` each).
        out_dir: output folder (created).
        stem: file names ``<stem>.png``, ``<stem>.csv`` (:data:`FIG5_COLUMNS`), ``<stem>.md``.
        title: figure title (default: names the figure and the warm-up size).
        log_scale: a logarithmic loss axis.
        columns: panels per row.
        holdout: also draw the holdout loss (dashed).

    Returns:
        ``{"png", "csv", "md"}``: the written paths.
    """
    runs = model_runs(run_dirs)
    rows = loss_rows(runs)
    by_env = _by_env(runs)
    frames = sorted({int(r.details.get("warmup_frames", r.results["real_steps"])) for r in runs})
    title = _title(
        title,
        "Fig. 5: world-model training loss (Eq. 5) by warm-up data, "
        f"{'/'.join(map(str, frames))} warm-up steps, mean ± std over seeds",
    )
    cols = max(1, min(columns, len(by_env)))
    n_rows = math.ceil(len(by_env) / cols)
    fig, axes = figure_grid(4.4 * cols, 3.4 * n_rows + 0.4, n_rows, cols)
    for ax in axes.flat[len(by_env) :]:
        ax.set_visible(False)
    for ax, (env, env_runs) in zip(axes.flat, by_env.items()):
        by_warmup = group_runs(env_runs, _warmup_of)
        others = [w for w in sorted(by_warmup) if w not in WARMUP_COLORS]
        dashed = False
        for warmup in sorted(by_warmup, key=_warmup_key):
            pts = [r for r in rows if r["env"] == env and r["warmup"] == warmup]
            x = np.array([p["epoch"] for p in pts])
            y = np.array([p["train_loss_mean"] for p in pts])
            s = np.array([p["train_loss_std"] for p in pts])
            color = _warmup_color(warmup, others)
            ax.plot(
                x,
                y,
                color=color,
                linewidth=1.6,
                label=f"{warmup} warm-up ({seeds_text(by_warmup[warmup])})",
            )
            if np.isfinite(s).any():
                low = np.maximum(y - s, y * 1e-3) if log_scale else y - s
                ax.fill_between(x, low, y + s, color=color, alpha=0.18, linewidth=0)
            h = np.array([p["holdout_loss_mean"] for p in pts])
            if holdout and np.isfinite(h).any():
                ax.plot(x, h, color=color, linewidth=1.0, linestyle="--", alpha=0.9)
                dashed = True
        dims = sorted({_obs_dim(r) for r in env_runs} - {None})
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss, Eq. 5 (per transition)")
        from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator

        if log_scale:
            ax.set_yscale("log")
            plain = FuncFormatter(lambda v, _: f"{v:g}")
            ax.yaxis.set_major_locator(LogLocator(base=10))
            ax.yaxis.set_minor_locator(LogLocator(base=10, subs=(2.0, 5.0)))
            ax.yaxis.set_major_formatter(plain)
            ax.yaxis.set_minor_formatter(plain)
        off = _loss_limits(ax, [r for r in rows if r["env"] == env], log_scale) if holdout else ""
        ax.set_title(f"{env} ({'/'.join(map(str, dims))} state dims){off}", fontsize=10)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3, which="both")
        handles, _ = ax.get_legend_handles_labels()
        if dashed:
            handles.append(
                ax.plot(
                    [],
                    [],
                    color="0.3",
                    linestyle="--",
                    linewidth=1.0,
                    label="holdout loss (no dropout), mean",
                )[0]
            )
        ax.legend(handles=handles, fontsize=7.5)
    fig.suptitle(title, fontsize=11)
    md = _fig5_markdown(title, runs, rows)
    return write_figure(fig, rows, FIG5_COLUMNS, Path(out_dir), stem, markdown=md)


def _loss_limits(ax: Any, rows: Sequence[Mapping[str, Any]], log_scale: bool) -> str:
    """Keep the y axis on the training losses where a holdout curve runs off by far.

    A holdout loss more than 10x above (or below) the training curves' range (one held-out
    transition outside the training data's support can make it 1e11) is cut at the axis;
    returns the note for the panel title then, else ``""``.
    """
    train = np.array([r["train_loss_mean"] for r in rows], float)
    spread = np.array([r["train_loss_std"] for r in rows], float)
    held = np.array([r["holdout_loss_mean"] for r in rows], float)
    train, held = train[np.isfinite(train)], held[np.isfinite(held)]
    if not train.size or not held.size:
        return ""
    top = float(np.max(train + np.nan_to_num(spread[: train.size], nan=0.0)))
    low = float(np.min(train))
    if log_scale:
        inside = held[(held >= low / 10) & (held <= top * 10)]
    else:
        span = top - low
        inside = held[(held >= low - 10 * span) & (held <= top + 10 * span)]
    if inside.size == held.size:
        return ""
    lo, hi = min(low, float(inside.min(initial=low))), max(top, float(inside.max(initial=top)))
    if log_scale:
        ax.set_ylim(lo / 1.5, hi * 1.5)
    else:
        ax.set_ylim(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
    return "\n(a holdout curve is off the axis: see the CSV)"


def _fig5_markdown(title: str, runs: Sequence[Run], rows: Sequence[Mapping[str, Any]]) -> str:
    marks = _marks(runs, "validation") or sorted({r["epoch"] for r in rows})[-1:]
    md = [
        f"# {title}",
        "",
        "Train loss (Eq. 5: squared error of the normalised state delta summed over the state "
        "dims, per transition, dropout on, L2 term excluded): mean ± sample std over seeds "
        "(seeds in brackets) at the epoch marks.",
        "",
        "| env | warm-up | " + " | ".join(f"epoch {m}" for m in marks) + " |",
        "|---|---|" + "--:|" * len(marks),
    ]
    index = {(r["env"], r["warmup"], r["epoch"]): r for r in rows}
    for env, warmup in dict.fromkeys((r["env"], r["warmup"]) for r in rows):
        cells = []
        for m in marks:
            r = index.get((env, warmup, m))
            cells.append("n/a" if r is None else _cell(r, "train_loss"))
        md.append(f"| {env} | {warmup} | " + " | ".join(cells) + " |")
    return "\n".join(md)
