"""Figs 5-7 of the paper (sec. 6.1): world-model learning, drawn from model-study run folders.

The runs are those of ``recipes/model_study.py`` (``algorithm == "model_study"``); every
number comes from their ``results.json`` ``details`` (``docs/world_model.md``, "Figs 5-7:
model study"); runs of other algorithms among ``run_dirs`` are left out.

* :func:`draw_fig5`: the training loss (Eq. 5) against epochs, one panel per env, one line per
  warm-up agent: the mean ± std over seeds (sample std, ``ddof=1``, as every figure of the
  package), the seed count in the legend.
* :func:`draw_fig6`: prediction fans after a random warm-up, one row per env, one column per
  epoch mark: the state averaged over its dims, true against sampled open-loop predictions.
  Fans of different seeds are different random action sequences and are not averaged: one
  seed is drawn (the lowest, or ``seed``).
* :func:`draw_fig7`: heatmaps of the multi-step error (Eq. 7) after a random warm-up, env ×
  horizon, one panel per epoch mark, the mean over seeds in every cell.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.runs import (
    Run,
    figure_grid,
    format_mean_std,
    group_runs,
    load_runs,
    seeds_text,
    write_figure,
)
from torchrl_ramco.figures.stats import mean, seed_std

__all__ = [
    "FIG5_COLUMNS",
    "FIG6_COLUMNS",
    "FIG7_COLUMNS",
    "draw_fig5",
    "draw_fig6",
    "draw_fig7",
    "fan_rows",
    "loss_rows",
    "model_runs",
    "multi_step_rows",
]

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
#: Columns of :func:`draw_fig6`'s CSV (:func:`fan_rows`), then one per stored percentile.
FIG6_COLUMNS = ("env", "seed", "epochs", "step", "truth", "mean", "std")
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


# ------------------------------------------------------------------------------------ Fig. 5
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


def _obs_dim(run: Run) -> int | None:
    for table in run.details.get("validation", {}).values():
        return int(table["observation_dim"])
    for fan in run.details.get("fan", {}).values():
        return int(fan["observation_dim"])
    return None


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


# ------------------------------------------------------------------------------------ Fig. 6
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


# ------------------------------------------------------------------------------------ Fig. 7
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


def _seed_count(runs: Sequence[Run]) -> str:
    """``"3 seeds"`` per env, or ``"1-3 seeds"`` where the envs differ."""
    counts = sorted({len({r.seed for r in env_runs}) for env_runs in _by_env(runs).values()})
    text = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    return f"{text} seed{'' if counts[-1] == 1 else 's'} per env"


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
