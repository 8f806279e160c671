"""Fig. 7 of the paper (sec. 6.1): multi-step prediction error of the world model.

:func:`draw_fig7`: heatmaps of the multi-step error (Eq. 7) after a random warm-up, env ×
horizon, one panel per epoch mark, the mean over seeds in every cell. The runs and what
Figs 5-7 share are :mod:`torchrl_ramco.figures.model`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.model import (
    _by_env,
    _cell,
    _env_key,
    _marks,
    _mean_std,
    _obs_dim,
    _seed_count,
    _title,
    model_runs,
)
from torchrl_ramco.figures.output import figure_grid, write_figure
from torchrl_ramco.figures.runs import Run
from torchrl_ramco.figures.stats import mean

__all__ = ["FIG7_COLUMNS", "draw_fig7", "multi_step_rows"]

#: Columns of :func:`draw_fig7`'s CSV (:func:`multi_step_rows`).
FIG7_COLUMNS = (
    "env",
    "observation_dim",
    "epochs",
    "horizon",
    "mse_normalized_mean",
    "mse_normalized_std",
    "mse_raw_mean",
    "mse_raw_std",
    "windows",
    "seeds",
)


def multi_step_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """Fig. 7's numbers: per env, epoch mark and horizon, the mean and std over seeds.

    A horizon longer than every validation episode of a run (``skipped_horizons``) has no
    value there: a cell with no seed is NaN (``seeds`` 0).
    """
    rows = []
    for env, env_runs in _by_env(runs).items():
        dims = sorted({_obs_dim(r) for r in env_runs} - {None})
        for mark in _marks(env_runs, "validation"):
            tables = [r.details["validation"].get(str(mark)) for r in env_runs]
            tables = [t for t in tables if t is not None]
            horizons = sorted(
                {int(h) for t in tables for h in (*t["horizons"], *t.get("skipped_horizons", []))}
            )
            for h in horizons:
                cells = [
                    (t["mse_normalized"][i], t["mse_raw"][i], t["num_windows"][i])
                    for t in tables
                    for i, th in enumerate(t["horizons"])
                    if int(th) == h
                ]
                z = [float(c[0]) for c in cells]
                raw = [float(c[1]) for c in cells]
                with np.errstate(invalid="ignore"):  # a diverged seed (inf): NaN std
                    rows.append(
                        {
                            "env": env,
                            "observation_dim": "/".join(map(str, dims)),
                            "epochs": mark,
                            "horizon": h,
                            **_mean_std("mse_normalized", z),
                            **_mean_std("mse_raw", raw),
                            "windows": mean([float(c[2]) for c in cells]),
                            "seeds": len(cells),
                        }
                    )
    return rows


def draw_fig7(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "fig7",
    title: str | None = None,
    warmup: str = "random",
    normalized: bool = True,
    vmax: float | None = None,
) -> dict[str, Path]:
    """Fig. 7: multi-step error (Eq. 7) heatmaps, env × horizon, one panel per epoch mark.

    Every cell is the mean over seeds of ``ValidationTable.mse_normalized`` (the squared error
    of the Eq. 8 mean prediction summed over the env's ``N`` state dims, each dim z-scored by
    the model normaliser's std, averaged over the ``T_val`` steps and every window of the
    held-out random episodes), or of ``mse_raw`` (raw units) with ``normalized=False``; the
    value is written in the cell, on a colour scale shared by the panels (logarithmic; lighter
    is smaller, as the paper's). "n/a": no validation episode is that long.

    Args:
        run_dirs: run folders.
        out_dir: output folder (created).
        stem: file names ``<stem>.png``, ``<stem>.csv`` (:data:`FIG7_COLUMNS`), ``<stem>.md``.
        title: figure title.
        warmup: the warm-up agent whose runs are drawn (paper: random).
        normalized: z-scored (default) or raw errors in the image (the CSV holds both).
        vmax: where the colour scale saturates (larger values and ``inf`` get the top colour,
            their value still written). Default: z-scored, 10 x the largest ``N`` of the
            figure (predicting every state as the mean state scores about ``N``); raw, the
            largest finite value.

    Returns:
        ``{"png", "csv", "md"}``: the written paths.
    """
    runs = model_runs(run_dirs, warmup)
    rows = multi_step_rows(runs)
    if not rows:
        raise ValueError(
            "the model-study runs hold no multi-step validation (details['validation'])"
        )
    key = "mse_normalized_mean" if normalized else "mse_raw_mean"
    unit = "z-scored" if normalized else "raw units"
    envs = sorted(dict.fromkeys(r["env"] for r in rows), key=_env_key)
    marks = sorted({r["epochs"] for r in rows})
    horizons = sorted({r["horizon"] for r in rows})
    title = _title(
        title,
        f"Fig. 7: multi-step MSE (Eq. 7) after a {warmup} warm-up, summed "
        f"over the N state dims, {unit}; mean over {_seed_count(runs)}",
    )
    index = {(r["env"], r["epochs"], r["horizon"]): r for r in rows}
    grid = np.full((len(marks), len(envs), len(horizons)), np.nan)
    for (env, mark, h), r in index.items():
        grid[marks.index(mark), envs.index(env), horizons.index(h)] = r[key]
    norm, capped = _colour_norm(grid, rows, normalized, vmax)
    fig, axes = figure_grid(
        2.6 + len(marks) * (0.62 * len(horizons) + 0.5),
        1.5 + 0.5 * len(envs),
        1,
        len(marks),
        sharey=True,
    )
    image = None
    dims = {r["env"]: r["observation_dim"] for r in rows}
    for c, mark in enumerate(marks):
        ax = axes[0, c]
        shown = grid[c] if norm is None else np.clip(grid[c], norm.vmin, norm.vmax)  # inf: top
        image = ax.imshow(np.ma.masked_invalid(shown), cmap="YlOrRd", norm=norm, aspect="auto")
        ax.set_facecolor("0.85")
        for i, env in enumerate(envs):
            for j, h in enumerate(horizons):
                r = index.get((env, mark, h))
                v = grid[c, i, j]
                text = "n/a" if r is None or r["seeds"] == 0 else _short(v)
                dark = norm is not None and not np.isnan(v) and norm(shown[i, j]) > 0.6
                ax.text(
                    j,
                    i,
                    text,
                    ha="center",
                    va="center",
                    fontsize=7.5,
                    color="white" if dark else "black",
                )
        ax.set_xticks(range(len(horizons)), [str(h) for h in horizons])
        ax.set_yticks(range(len(envs)), [f"{e} (N={dims[e]})" for e in envs])
        ax.set_xlabel("prediction horizon $T_{val}$ (steps)")
        ax.set_title(f"{mark} epochs", fontsize=10)
    if image is not None and norm is not None:
        bar = fig.colorbar(
            image, ax=axes[0, :].tolist(), shrink=0.9, extend="max" if capped else "neither"
        )
        label = f"MSE summed over N dims ({unit})"
        if capped:
            label += f"\ncolour capped at {_short(norm.vmax)}"
        bar.set_label(label, fontsize=8)
    fig.suptitle(title, fontsize=10)
    md = _fig7_markdown(title, rows, marks, horizons, normalized)
    return write_figure(fig, rows, FIG7_COLUMNS, Path(out_dir), stem, markdown=md)


def _colour_norm(
    grid: np.ndarray, rows: Sequence[Mapping[str, Any]], normalized: bool, vmax: float | None
) -> tuple[Any, bool]:
    """Fig. 7's logarithmic colour scale and whether it is capped below the largest value."""
    from matplotlib.colors import LogNorm

    positive = grid[np.isfinite(grid) & (grid > 0)]
    if not positive.size:
        return None, False
    if vmax is None:
        if normalized:
            dims = [int(d) for r in rows for d in str(r["observation_dim"]).split("/") if d]
            vmax = 10.0 * max(dims) if dims else float(positive.max())
        else:
            vmax = float(positive.max())
    top = min(float(vmax), float(positive.max()))
    low = min(float(positive.min()), top / 10)
    capped = bool((grid[~np.isnan(grid)] > top).any())
    return LogNorm(low, top), capped


def _short(value: float) -> str:
    if not math.isfinite(value):
        return "inf" if value > 0 else "n/a"
    return f"{value:.2g}" if abs(value) < 100 else f"{value:.3g}"


def _fig7_markdown(
    title: str,
    rows: Sequence[Mapping[str, Any]],
    marks: Sequence[int],
    horizons: Sequence[int],
    normalized: bool,
) -> str:
    prefix = "mse_normalized" if normalized else "mse_raw"
    unit = "each z-scored by the model normaliser's std" if normalized else "in raw units"
    md = [
        f"# {title}",
        "",
        "Multi-step MSE (Eq. 7, Eq. 8's mean of K dropout samples per step) summed over the "
        f"env's N state dims, {unit}: mean ± sample std over seeds (seeds in brackets). n/a: "
        "no validation episode is that long.",
    ]
    index = {(r["env"], r["epochs"], r["horizon"]): r for r in rows}
    envs = list(dict.fromkeys(r["env"] for r in rows))
    for mark in marks:
        md += [
            "",
            f"## {mark} epochs",
            "",
            "| env | N | " + " | ".join(f"T_val={h}" for h in horizons) + " |",
            "|---|--:|" + "--:|" * len(horizons),
        ]
        for env in envs:
            cells = []
            for h in horizons:
                r = index.get((env, mark, h))
                if r is None or r["seeds"] == 0:
                    cells.append("n/a")
                else:
                    cells.append(_cell(r, prefix))
            dim = next(r["observation_dim"] for r in rows if r["env"] == env)
            md.append(f"| {env} | {dim} | " + " | ".join(cells) + " |")
    return "\n".join(md)
