"""The model / objective ablation, reported as mean ± std over seeds.

*Ablation* (:func:`draw_ablation`): runs with planner episodes grouped by env label, display
label, ``world_model``, ``risk_measure`` and ``planning_horizon`` (``details``), each
against the baseline controllers measured in the same runs (``untrained``: the run's planner
on its world model before any fitting; ``greedy_h1`` and ``oracle``: the run's planner on the
true dynamics, horizon 1 and as configured; ``random``, ``zero``): mean ± std over seeds of
the control episodes' returns, all of them and the last iteration's.

Runs are grouped by the planner configuration of :func:`~torchrl_ramco.figures.risk.planner_config`
(as the alpha study groups them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_ramco.figures.controllers import CONTROLLER_NAMES, PLANNER_CONTROLLERS
from torchrl_ramco.figures.output import figure_grid, format_mean_std, write_figure
from torchrl_ramco.figures.risk import alpha_of, config_key, planner_config
from torchrl_ramco.figures.runs import Run, count_text, group_runs, load_runs, per_seed
from torchrl_ramco.figures.stats import seed_mean_std

__all__ = ["ABLATION_COLUMNS", "ablation_rows", "draw_ablation"]

#: Columns of the ablation's CSV (rows of :func:`ablation_rows`).
ABLATION_COLUMNS = (
    "env",
    "row",
    "kind",
    "label",
    "world_model",
    "risk_measure",
    "planning_horizon",
    "alphas",
    "runs",
    "seeds",
    "episodes",
    "mean",
    "std",
    "last_iteration",
    "last_episodes",
    "last_mean",
    "last_std",
)
#: Controllers measured per env, whatever the planner (one row per env).
_ENV_CONTROLLERS = ("random", "zero")
#: The configuration columns of an env's controller rows (no planner's).
_NO_CONFIG = dict.fromkeys(
    ("label", "world_model", "risk_measure", "planning_horizon", "alphas"), ""
)


def _last_iteration(run: Run) -> tuple[int, list[float]]:
    control = run.phase_rows("control")
    last = max(int(r["iteration"]) for r in control)
    return last, [float(r["return"]) for r in control if int(r["iteration"]) == last]


def _controller_rows(
    measured: Sequence[Run], controllers: Sequence[str], name: str | None, **fields: Any
) -> list[dict[str, Any]]:
    """The rows of the ``controllers`` with eval episodes in the runs ``measured``.

    Each row: ``fields``, ``row`` (``"<name or controller>: <what it is>"``), ``kind`` (the
    controller), mean ± std over seeds of its eval returns; a controller has no iterations,
    so its ``last_*`` columns are empty. ``runs`` (the run count) is a field where given, else
    the runs that measured the controller.
    """
    rows = []
    for controller in controllers:
        values = per_seed(measured, lambda r, c=controller: r.eval_returns().get(c, []))
        if not values:
            continue
        m, s, n = seed_mean_std(values)
        counted = sum(1 for r in measured if controller in r.eval_returns())
        rows.append(
            {
                "row": f"{name or controller}: {CONTROLLER_NAMES[controller]}",
                "kind": controller,
                "runs": counted,
                **fields,
                "seeds": n,
                "episodes": sum(map(len, values)),
                "mean": m,
                "std": s,
                "last_iteration": "",
                "last_episodes": 0,
                "last_mean": math.nan,
                "last_std": math.nan,
            }
        )
    return rows


def ablation_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """The ablation's table: planner configurations and the controllers measured beside them.

    Per env label: one ``planner`` row per configuration (display label, ``world_model``,
    ``risk_measure``, ``planning_horizon``) with mean ± std (``ddof=1``) over seeds of the
    per-seed mean return of all control episodes and of the last iteration's; below it the
    run's planner on other models (``untrained``, ``greedy_h1``, ``oracle``) measured in the
    same runs; then the env's ``random`` and ``zero`` controllers over all its runs.

    Returns:
        Rows with the keys :data:`ABLATION_COLUMNS`.

    Raises:
        ValueError: if no run has control episodes.
    """
    rows = []
    for env, mine in group_runs(runs, lambda r: r.env_label).items():
        planned = sorted(
            (r for r in mine if r.phase_rows("control")),
            key=lambda r: config_key(planner_config(r)),
        )
        for config, group in group_runs(planned, planner_config).items():
            label, world_model, risk, horizon = config
            alphas = sorted({a for a in (alpha_of(r) for r in group) if a is not None})
            name = f"{label}: {world_model} model, {risk}, H={horizon}"
            common = {
                "env": env,
                "label": label,
                "world_model": world_model,
                "risk_measure": risk,
                "planning_horizon": horizon,
                "alphas": "/".join(f"{a:g}" for a in alphas),
            }
            returns = per_seed(group, lambda r: [x["return"] for x in r.phase_rows("control")])
            lasts = per_seed(group, lambda r: _last_iteration(r)[1])
            m, s, n = seed_mean_std(returns)
            lm, ls, _ = seed_mean_std(lasts)
            rows.append(
                {
                    **common,
                    "row": name,
                    "kind": "planner",
                    "runs": len(group),
                    "seeds": n,
                    "episodes": sum(map(len, returns)),
                    "mean": m,
                    "std": s,
                    "last_iteration": "/".join(sorted({str(_last_iteration(r)[0]) for r in group})),
                    "last_episodes": sum(map(len, lasts)),
                    "last_mean": lm,
                    "last_std": ls,
                }
            )
            rows += _controller_rows(group, PLANNER_CONTROLLERS, name, **common, runs=len(group))
        rows += _controller_rows(mine, _ENV_CONTROLLERS, None, env=env, **_NO_CONFIG)
    if not any(r["kind"] == "planner" for r in rows):
        raise ValueError(
            f"no run with control episodes among the {len(runs)} runs: the "
            "ablation compares planners"
        )
    return rows


#: Bars of one ablation configuration: (row kind or "last", legend text, colour, hatch).
_ABLATION_BARS = (
    ("planner", "fitted model, all control episodes", "#1f77b4", None),
    ("last", "fitted model, last iteration", "#9ecae1", "//"),
    ("untrained", "untrained model (same planner)", "#d62728", None),
    ("greedy_h1", "true dynamics, H=1", "0.7", None),
    ("oracle", "true dynamics (same planner)", "0.35", None),
)


def draw_ablation(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "ablation",
    title: str | None = None,
) -> dict[str, Path]:
    """The ablation: what the model and the objective add, against the same runs' controllers.

    Args:
        run_dirs: run folders (planner runs of every configuration, any seeds).
        out_dir: output folder (created).
        stem: file names ``<stem>.png`` / ``.csv`` (:data:`ABLATION_COLUMNS`) / ``.md``.
        title: the figure's title.

    Returns:
        ``{"png", "csv", "md"}``: the written paths. The figure has one panel per env label
        and one row of points per configuration (mean over seeds, error bar the std over
        seeds): the planner on its fitted model (all control episodes; the last iteration's),
        on the untrained model, on the true dynamics at H=1 and as configured. The axis fits
        those points (:func:`_axis_limits`); the env's random and zero controllers are
        vertical lines when inside it, and named with their value in the legend.
    """
    runs = load_runs(run_dirs)
    rows = ablation_rows(runs)
    title = title or "Ablation: planner configurations against the controllers of the same runs"
    envs = list(dict.fromkeys(r["env"] for r in rows))
    configs = {
        e: list(
            dict.fromkeys(
                (r["label"], r["world_model"], r["risk_measure"], r["planning_horizon"])
                for r in rows
                if r["env"] == e and r["kind"] == "planner"
            )
        )
        for e in envs
    }
    sizes = [len(c) for c in configs.values()]
    fig, axes = figure_grid(
        10.0,
        sum(1.0 * n + 1.4 for n in sizes),
        len(envs),
        1,
        gridspec_kw={"height_ratios": [n + 1.4 for n in sizes]},
    )
    md = [
        f"# {title}",
        "",
        "Return: mean ± std (ddof=1) over seeds of each seed's mean return of the planner's "
        "control episodes (all; the last iteration's), or of the controller's eval episodes "
        "in the same runs.",
        "",
    ]
    height = 0.8 / len(_ABLATION_BARS)
    for ax, env in zip(axes[:, 0], envs):
        mine = [r for r in rows if r["env"] == env]
        labels = {c[0] for c in configs[env]}
        ticks, names = [], []
        spans: list[tuple[float, float]] = []  # every point's mean ± std: the axis fits them
        drawn: set[str] = set()
        for k, config in enumerate(configs[env]):
            y0 = len(configs[env]) - 1 - k
            group = {
                r["kind"]: r
                for r in mine
                if r["kind"] != "random"
                and r["kind"] != "zero"
                and (r["label"], r["world_model"], r["risk_measure"], r["planning_horizon"])
                == config
            }
            planner = group["planner"]
            for b, (kind, text, color, hatch) in enumerate(_ABLATION_BARS):
                source = group.get("planner" if kind == "last" else kind)
                if source is None:
                    continue
                m, s = (
                    (source["last_mean"], source["last_std"])
                    if kind == "last"
                    else (source["mean"], source["std"])
                )
                if math.isnan(m):
                    continue
                y = y0 + 0.4 - (b + 0.5) * height
                err = None if math.isnan(s) else s
                spans.append((m - (err or 0.0), m + (err or 0.0)))
                ax.errorbar(
                    m,
                    y,
                    xerr=err,
                    fmt="D" if hatch else "o",
                    color=color,
                    markeredgecolor="k",
                    markeredgewidth=0.5,
                    markersize=6,
                    capsize=3,
                    elinewidth=1.2,
                    label=None if kind in drawn else text,
                )
                drawn.add(kind)
            head = f"{config[0]}\n" if len(labels) > 1 else ""
            ticks.append(y0)
            names.append(
                f"{head}{config[1]} model, {config[2]},\nH={config[3]} "
                f"({count_text(planner['seeds'], 'seed')})"
            )
        low, high = _axis_limits(spans)
        for r in mine:
            if r["kind"] in ("random", "zero") and not math.isnan(r["mean"]):
                inside = low <= r["mean"] <= high
                ax.axvline(
                    r["mean"] if inside else math.nan,
                    color="k",
                    linestyle="--" if r["kind"] == "random" else ":",
                    linewidth=1.0,
                    label=f"{r['row']}: {r['mean']:.1f} ({count_text(r['seeds'], 'seed')})"
                    + ("" if inside else ", off the axis"),
                )
        ax.set_xlim(low, high)
        for y in range(len(configs[env]) - 1):
            ax.axhline(y + 0.5, color="0.85", linewidth=0.6)
        ax.set_yticks(ticks, names, fontsize=8)
        ax.set_ylim(-0.6, len(configs[env]) - 0.4)
        ax.set_xlabel("episode return (mean ± std over seeds)")
        only = f", {next(iter(labels))}" if len(labels) == 1 else ""
        ax.set_title(f"{env}{only}", fontsize=10)
        ax.grid(axis="x", alpha=0.3)
        ax.margins(y=0)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        md += [
            f"## {env}",
            "",
            "| row | alphas | runs | seeds | episodes | return, all | last iteration | "
            "return, last iteration (episodes) |",
            "|---|---|--:|--:|--:|--:|--:|--:|",
            *(
                f"| {r['row']} | {r['alphas']} | {r['runs']} | {r['seeds']} | {r['episodes']}"
                f" | {format_mean_std(r['mean'], r['std'])} | {r['last_iteration']} | "
                + (
                    f"{format_mean_std(r['last_mean'], r['last_std'])} ({r['last_episodes']})"
                    if r["kind"] == "planner"
                    else ""
                )
                + " |"
                for r in mine
            ),
            "",
        ]
    fig.suptitle(title, fontsize=11)
    return write_figure(fig, rows, ABLATION_COLUMNS, Path(out_dir), stem, markdown="\n".join(md))


def _axis_limits(spans: Sequence[tuple[float, float]]) -> tuple[float, float]:
    """The x range of an env's panel: every planner-type point's mean ± std, padded 8 %.

    The points of an ablation differ by far less than the distance to the random and zero
    controllers (Eidos-10: 56-63 against 0), so the axis fits the points, not zero; the
    controllers outside it are named with their value in the legend.

    Examples:
        >>> _axis_limits([(55.0, 57.0), (62.0, 63.0)])
        (54.36, 63.64)
        >>> _axis_limits([(1.0, 1.0)])
        (0.5, 1.5)
    """
    low = min(a for a, _ in spans)
    high = max(b for _, b in spans)
    pad = 0.08 * (high - low) if high > low else 0.5
    return round(low - pad, 10), round(high + pad, 10)
