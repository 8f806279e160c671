"""The alpha study and the model / objective ablations, reported with honest statistics.

*Alpha study* (:func:`draw_alpha_study`, the risk study the paper names as future work):
RAMCO runs grouped by env label and CVaR level ``alpha`` (``details["alpha"]``); on the
planner's ``control`` episodes, per group, with a two-stage bootstrap 95 % CI each
(:func:`~torchrl_ramco.figures.stats.bootstrap_ci`: seeds, then episodes within seeds):

* the mean return (mean over seeds of the per-seed means);
* the std over seeds of the per-seed means (``ddof=1``): how much the outcome depends on
  the seed, the spread Fig. 9's claim is about;
* CVaR_0.1 of the episode returns (the mean of the worst 10 %, all seeds' episodes);
* the fraction of catastrophic episodes: ``hazard_steps > 0`` (the episode entered the
  env's hazard region, where ``episodes.csv`` records it), or a return below the 5th
  percentile of the ``random`` controller's episodes of the same env label (all runs'
  ``eval`` rows pooled: a fixed reference, not a spread).

*Ablation* (:func:`draw_ablation`): runs with planner episodes grouped by env label, display
label, ``world_model``, ``risk_measure`` and ``planning_horizon`` (``details``), each
against the baseline controllers measured in the same runs (``untrained``: the run's planner
on its world model before any fitting; ``greedy_h1`` and ``oracle``: the run's planner on the
true dynamics, horizon 1 and as configured; ``random``, ``zero``): mean ± std over seeds of
the control episodes' returns, all of them and the last iteration's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.runs import (
    Run,
    count_text,
    figure_grid,
    format_mean_std,
    format_number,
    group_runs,
    hazard_of,
    label_key,
    load_runs,
    write_table,
)
from torchrl_ramco.figures.stats import (
    BOOTSTRAP_RESAMPLES,
    bootstrap_ci,
    catastrophic_flags,
    mean,
    seed_mean_std,
    statistic,
)
from torchrl_ramco.plots import save_figure

__all__ = [
    "ABLATION_COLUMNS",
    "ALPHA_COLUMNS",
    "ablation_rows",
    "alpha_rows",
    "draw_ablation",
    "draw_alpha_study",
    "random_threshold",
]

#: Columns of the alpha study's CSV (rows of :func:`alpha_rows`); ``*_low`` / ``*_high``: the
#: bootstrap CI of the column before them.
ALPHA_COLUMNS = (
    "env",
    "config",
    "alpha",
    "runs",
    "seeds",
    "episodes",
    "mean",
    "mean_low",
    "mean_high",
    "seed_std",
    "seed_std_low",
    "seed_std_high",
    "cvar",
    "cvar_low",
    "cvar_high",
    "catastrophic",
    "catastrophic_low",
    "catastrophic_high",
    "hazard_episodes",
    "hazard_fraction",
    "random_threshold",
    "random_episodes",
)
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
#: Controllers that are the run's own planner on another model (one row per configuration).
_PLANNER_CONTROLLERS = ("untrained", "greedy_h1", "oracle")
_CONTROLLER_TEXT = {
    "untrained": "planner on the untrained model",
    "greedy_h1": "planner on the true dynamics, H=1",
    "oracle": "planner on the true dynamics",
    "random": "random actions",
    "zero": "zero action",
}


def _seed_key(run: Run, k: int) -> Any:
    return run.seed if run.seed is not None else f"run {k}"


def _per_seed(runs: Sequence[Run], values_of: Any) -> list[list[float]]:
    """``values_of(run)`` gathered per seed (runs of one seed together), empty seeds dropped."""
    groups: dict[Any, list[float]] = {}
    for k, run in enumerate(runs):
        groups.setdefault(_seed_key(run, k), []).extend(values_of(run))
    return [g for g in groups.values() if g]


def random_threshold(runs: Sequence[Run], quantile: float = 0.05) -> tuple[float, int]:
    """The ``quantile`` of the ``random`` controller's returns over all the runs' eval rows.

    Returns:
        ``(threshold, episodes)``: numpy's linear-interpolated percentile of the pooled
        returns, and how many there are; ``(NaN, 0)`` without ``random`` rows.
    """
    values = [v for run in runs for v in run.eval_returns().get("random", [])]
    if not values:
        return math.nan, 0
    return float(np.quantile(np.asarray(values), quantile)), len(values)


def _alpha_of(run: Run) -> float | None:
    alpha = run.details.get("alpha")
    return None if alpha is None else float(alpha)


def _config(run: Run) -> tuple[str, str, str, str]:
    """What a run's planner is, but alpha: display label, world model, risk measure, H."""
    d = run.details
    horizon = d.get("planning_horizon")
    return (
        run.label,
        str(d.get("world_model", "n/a")),
        str(d.get("risk_measure", "n/a")),
        "n/a" if horizon is None else str(int(horizon)),
    )


def _config_text(config: tuple[str, str, str, str]) -> str:
    return f"{config[0]}: {config[1]} model, {config[2]}, H={config[3]}"


def _config_key(config: tuple[str, str, str, str]) -> tuple:
    """Sort key of a configuration: paper label order, model, measure, H as a number."""
    horizon = (0, int(config[3])) if config[3].isdigit() else (1, 0)  # H=2 before H=10
    return label_key(config[0]), config[1], config[2], horizon


def _config_order(item: tuple[tuple[tuple[str, str, str, str], float], Any]) -> tuple:
    (config, alpha), _ = item
    return _config_key(config), alpha


def alpha_rows(
    runs: Sequence[Run],
    *,
    cvar_alpha: float = 0.1,
    random_quantile: float = 0.05,
    num_resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """The alpha study's table: one row per env label, planner configuration and alpha.

    A configuration is everything of the planner but alpha that ``details`` names: the
    display label (the warm-up), ``world_model``, ``risk_measure`` and ``planning_horizon``;
    runs of different configurations are never merged.

    Args:
        runs: any runs; the RAMCO runs with ``details["alpha"]`` and ``control`` episodes are
            grouped, every run of an env label contributes its ``random`` eval episodes to
            the catastrophe threshold (:func:`random_threshold`).
        cvar_alpha: tail fraction of the reported CVaR (0.1: CVaR_0.1).
        random_quantile: quantile of the random controller's returns below which an episode
            is catastrophic.
        num_resamples: bootstrap resamples.
        level: CI coverage.
        seed: bootstrap generator seed.

    Returns:
        Rows with the keys :data:`ALPHA_COLUMNS`, by env label, configuration, then alpha.

    Raises:
        ValueError: if no run is a RAMCO run with an alpha and control episodes.
    """
    ci = {"num_resamples": num_resamples, "level": level, "seed": seed}
    rows = []
    by_env = group_runs(runs, lambda r: r.env_label)
    for env, mine in by_env.items():
        threshold, random_episodes = random_threshold(mine, random_quantile)
        ramco = [
            r for r in mine if r.is_ramco and _alpha_of(r) is not None and r.phase_rows("control")
        ]
        keyed = group_runs(ramco, lambda r: (_config(r), _alpha_of(r)))
        for (config, alpha), group in sorted(keyed.items(), key=_config_order):
            returns = _per_seed(group, lambda r: [x["return"] for x in r.phase_rows("control")])
            hazards = _per_seed(group, lambda r: [hazard_of(x) for x in r.phase_rows("control")])
            flags = [catastrophic_flags(g, h, threshold).tolist() for g, h in zip(returns, hazards)]
            known = [h for g in hazards for h in g if not math.isnan(h)]
            row: dict[str, Any] = {
                "env": env,
                "config": _config_text(config),
                "alpha": alpha,
                "runs": len(group),
                "seeds": len(returns),
                "episodes": sum(len(g) for g in returns),
            }
            for name, data, stat, extra in (
                ("mean", returns, "mean", {}),
                ("seed_std", returns, "seed_std", {}),
                ("cvar", returns, "cvar", {"alpha": cvar_alpha}),
                ("catastrophic", flags, "fraction", {}),
            ):
                row[name] = statistic(stat, data, **extra)
                row[f"{name}_low"], row[f"{name}_high"] = bootstrap_ci(data, stat, **extra, **ci)
            row.update(
                hazard_episodes=len(known),
                hazard_fraction=mean([float(h > 0) for h in known]),
                random_threshold=threshold,
                random_episodes=random_episodes,
            )
            rows.append(row)
    if not rows:
        raise ValueError(
            "no RAMCO run with details['alpha'] and control episodes among the "
            f"{len(runs)} runs: the alpha study needs them"
        )
    return rows


def _ci_text(row: Mapping[str, Any], name: str) -> str:
    low, high = row[f"{name}_low"], row[f"{name}_high"]
    if math.isnan(low):
        return format_number(row[name])
    return f"{format_number(row[name])} [{format_number(low)}, {format_number(high)}]"


def _alpha_markdown(
    title: str,
    rows: Sequence[Mapping[str, Any]],
    cvar_alpha: float,
    random_quantile: float,
    level: float,
    resamples: int,
) -> str:
    pct = f"{100 * level:g} %"
    lines = [
        f"# {title}",
        "",
        f"RAMCO's planner (`control`) episodes per env and alpha. Mean: mean over seeds of the "
        f"per-seed means; std over seeds: sample std (ddof=1) of the per-seed means; "
        f"CVaR_{cvar_alpha:g}: mean of the worst ceil({cvar_alpha:g} n) episode returns (all "
        f"seeds); catastrophic: fraction of episodes that entered the hazard (hazard_steps > 0) "
        f"or returned below the {100 * random_quantile:g}th percentile of the random "
        f"controller's episodes of the env. Brackets: {pct} two-stage bootstrap CI (seeds, then "
        f"episodes within seeds; B = {resamples}, percentile).",
        "",
        f"| env | planner | alpha | runs | seeds | episodes | mean [{pct} CI] | std over seeds "
        f"[CI] | CVaR_{cvar_alpha:g} [CI] | catastrophic [CI] | entered hazard | random p"
        f"{100 * random_quantile:g} (episodes) |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        hazard = (
            f"{format_number(r['hazard_fraction'])} of {r['hazard_episodes']}"
            if r["hazard_episodes"]
            else "no hazard info"
        )
        lines.append(
            f"| {r['env']} | {r['config']} | {r['alpha']:g} | {r['runs']} | {r['seeds']} | "
            f"{r['episodes']} | "
            f"{_ci_text(r, 'mean')} | {_ci_text(r, 'seed_std')} | {_ci_text(r, 'cvar')} | "
            f"{_ci_text(r, 'catastrophic')} | {hazard} | "
            f"{format_number(r['random_threshold'])} ({r['random_episodes']}) |"
        )
    return "\n".join(lines)


def draw_alpha_study(
    run_dirs: Sequence[Path],
    out_dir: Path,
    *,
    stem: str = "alpha",
    title: str | None = None,
    cvar_alpha: float = 0.1,
    random_quantile: float = 0.05,
    num_resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> dict[str, Path]:
    """The alpha study: mean, std over seeds, CVaR and catastrophes against alpha.

    Args:
        run_dirs: run folders (the RAMCO runs of the sweep, and any run whose ``random``
            eval rows should enter the catastrophe threshold).
        out_dir: output folder (created).
        stem: file names ``<stem>.png`` / ``.csv`` (:data:`ALPHA_COLUMNS`) / ``.md``.
        title: the figure's title.
        cvar_alpha: tail fraction of the reported CVaR.
        random_quantile: quantile of the random controller's returns below which an episode
            is catastrophic.
        num_resamples: bootstrap resamples.
        level: CI coverage.
        seed: bootstrap generator seed.

    Returns:
        ``{"png", "csv", "md"}``: the written paths. The figure has one panel per metric
        against alpha (log axis), one line per env label, error bars the bootstrap CIs.
    """
    runs = load_runs(run_dirs)
    rows = alpha_rows(
        runs,
        cvar_alpha=cvar_alpha,
        random_quantile=random_quantile,
        num_resamples=num_resamples,
        level=level,
        seed=seed,
    )
    title = title or "Alpha study: RAMCO's planner episodes against the CVaR level alpha"
    panels = (
        ("mean", "mean return"),
        ("seed_std", "std over seeds of the mean return"),
        ("cvar", f"CVaR$_{{{cvar_alpha:g}}}$ of episode returns"),
        ("catastrophic", f"catastrophic episodes (hazard, or < random p{100 * random_quantile:g})"),
    )
    fig, axes = figure_grid(11.0, 7.6, 2, 2)
    lines = list(dict.fromkeys((r["env"], r["config"]) for r in rows))
    several = len({c for _, c in lines}) > 1
    alphas = sorted({r["alpha"] for r in rows})
    for ax, (name, text) in zip(axes.ravel(), panels):
        for k, (env, config) in enumerate(lines):
            mine = [r for r in rows if (r["env"], r["config"]) == (env, config)]
            # A small horizontal offset per line keeps overlapping error bars apart.
            x = np.array([r["alpha"] for r in mine]) * (1.0 + 0.04 * (k - (len(lines) - 1) / 2))
            y = np.array([r[name] for r in mine])
            low = np.array([r[f"{name}_low"] for r in mine])
            high = np.array([r[f"{name}_high"] for r in mine])
            err = np.vstack([y - low, high - y])
            seeds = sorted({r["seeds"] for r in mine})
            ax.errorbar(
                x,
                y,
                yerr=np.where(np.isfinite(err), err, 0.0),
                marker="o",
                capsize=3,
                color=f"C{k}",
                label=f"{env}{f', {config}' if several else ''} "
                f"({'/'.join(map(str, seeds))} seed{'s' if seeds != [1] else ''})",
            )
        ax.set_xscale("log")
        ax.set_xlim(min(alphas) / 1.5, max(alphas) * 1.5)
        ax.set_xticks(alphas, [f"{a:g}" for a in alphas])
        ax.minorticks_off()
        ax.set_xlabel("CVaR level alpha (1 = risk-neutral)")
        ax.set_ylabel(text)
        ax.grid(alpha=0.3)
        if name == "catastrophic":
            ax.set_ylim(-0.03, max(1.03, ax.get_ylim()[1]))
    if several:
        fig.legend(
            *axes[0, 0].get_legend_handles_labels(), loc="outside lower center", fontsize=8, ncols=2
        )
    else:
        axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        f"{title}\n(error bars: {100 * level:g} % bootstrap CI over seeds and episodes)",
        fontsize=11,
    )
    png = save_figure(fig, Path(out_dir) / f"{stem}.png")
    md = _alpha_markdown(title, rows, cvar_alpha, random_quantile, level, num_resamples)
    csv_path, md_path = write_table(rows, ALPHA_COLUMNS, Path(out_dir), stem, markdown=md)
    return {"png": png, "csv": csv_path, "md": md_path}


def _last_iteration(run: Run) -> tuple[int, list[float]]:
    control = run.phase_rows("control")
    last = max(int(r["iteration"]) for r in control)
    return last, [float(r["return"]) for r in control if int(r["iteration"]) == last]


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
    nan = math.nan
    for env, mine in group_runs(runs, lambda r: r.env_label).items():
        planned = sorted(
            (r for r in mine if r.phase_rows("control")),
            key=lambda r: _config_key(_config(r)),
        )
        for config, group in group_runs(planned, _config).items():
            label, world_model, risk, horizon = config
            alphas = sorted({a for a in (_alpha_of(r) for r in group) if a is not None})
            name = f"{label}: {world_model} model, {risk}, H={horizon}"
            common = {
                "env": env,
                "label": label,
                "world_model": world_model,
                "risk_measure": risk,
                "planning_horizon": horizon,
                "alphas": "/".join(f"{a:g}" for a in alphas),
            }
            returns = _per_seed(group, lambda r: [x["return"] for x in r.phase_rows("control")])
            lasts = _per_seed(group, lambda r: _last_iteration(r)[1])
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
            for controller in _PLANNER_CONTROLLERS:
                values = _per_seed(group, lambda r, c=controller: r.eval_returns().get(c, []))
                if not values:
                    continue
                m, s, n = seed_mean_std(values)
                rows.append(
                    {
                        **common,
                        "row": f"{name}: {_CONTROLLER_TEXT[controller]}",
                        "kind": controller,
                        "runs": len(group),
                        "seeds": n,
                        "episodes": sum(map(len, values)),
                        "mean": m,
                        "std": s,
                        "last_iteration": "",
                        "last_episodes": 0,
                        "last_mean": nan,
                        "last_std": nan,
                    }
                )
        for controller in _ENV_CONTROLLERS:
            values = _per_seed(mine, lambda r, c=controller: r.eval_returns().get(c, []))
            if not values:
                continue
            m, s, n = seed_mean_std(values)
            rows.append(
                {
                    "env": env,
                    "row": f"{controller}: {_CONTROLLER_TEXT[controller]}",
                    "kind": controller,
                    "label": "",
                    "world_model": "",
                    "risk_measure": "",
                    "planning_horizon": "",
                    "alphas": "",
                    "runs": sum(1 for r in mine if controller in r.eval_returns()),
                    "seeds": n,
                    "episodes": sum(map(len, values)),
                    "mean": m,
                    "std": s,
                    "last_iteration": "",
                    "last_episodes": 0,
                    "last_mean": nan,
                    "last_std": nan,
                }
            )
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
        and one group of horizontal bars per configuration (mean over seeds, error bar the
        std over seeds): the planner on its fitted model (all control episodes; the last
        iteration's), on the untrained model, on the true dynamics at H=1 and as configured;
        the env's random and zero controllers are vertical lines.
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
                ax.barh(
                    y,
                    m,
                    height=height * 0.9,
                    xerr=None if math.isnan(s) else s,
                    color=color,
                    hatch=hatch,
                    edgecolor="k",
                    linewidth=0.4,
                    capsize=2.5,
                    label=None if kind in drawn else text,
                )
                drawn.add(kind)
            head = f"{config[0]}\n" if len(labels) > 1 else ""
            ticks.append(y0)
            names.append(
                f"{head}{config[1]} model, {config[2]},\nH={config[3]} "
                f"({count_text(planner['seeds'], 'seed')})"
            )
        for r in mine:
            if r["kind"] in ("random", "zero") and not math.isnan(r["mean"]):
                ax.axvline(
                    r["mean"],
                    color="k",
                    linestyle="--" if r["kind"] == "random" else ":",
                    linewidth=1.0,
                    label=f"{r['row']} ({count_text(r['seeds'], 'seed')})",
                )
        ax.set_yticks(ticks, names, fontsize=8)
        ax.set_ylim(-0.6, len(configs[env]) - 0.4)
        ax.set_xlabel("episode return (mean ± std over seeds)")
        only = f", {next(iter(labels))}" if len(labels) == 1 else ""
        ax.set_title(f"{env}{only}", fontsize=10)
        ax.grid(axis="x", alpha=0.3)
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
    png = save_figure(fig, Path(out_dir) / f"{stem}.png")
    csv_path, md_path = write_table(
        rows, ABLATION_COLUMNS, Path(out_dir), stem, markdown="\n".join(md)
    )
    return {"png": png, "csv": csv_path, "md": md_path}
