"""The alpha study, reported with honest statistics.

*Alpha study* (:func:`draw_alpha_study`, the risk study the paper names as future work):
the runs of an MPC planner (RAMCO, and PETS / MBMF, whose ``details`` carry the same
``alpha``, ``world_model`` and ``risk_measure``) grouped by env label, planner configuration
and CVaR level ``alpha`` (``details["alpha"]``); on the planner's ``control`` episodes,
per group, with a two-stage bootstrap 95 % CI each
(:func:`~torchrl_ramco.figures.stats.bootstrap_ci`: seeds, then episodes within seeds):

* the mean return (mean over seeds of the per-seed means);
* the std over seeds of the per-seed means (``ddof=1``): how much the outcome depends on
  the seed, the spread Fig. 9's claim is about;
* CVaR_0.1 of the episode returns (the mean of the worst 10 %, all seeds' episodes);
* the fraction of catastrophic episodes: ``hazard_steps + flip_steps > 0`` (the episode
  entered the env's hazard region, or the robot flipped, where ``episodes.csv`` records it:
  :func:`~torchrl_ramco.figures.runs.hazard_of`), or a return below the 5th
  percentile of the ``random`` controller's episodes of the same env label (all runs'
  ``eval`` rows pooled: a fixed reference, not a spread).

The model / objective ablation is :mod:`torchrl_ramco.figures.ablation`; it groups runs by
the same planner configuration (:func:`planner_config`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_ramco.figures.output import figure_grid, format_number, write_figure
from torchrl_ramco.figures.runs import Run, group_runs, hazard_of, label_key, load_runs, per_seed
from torchrl_ramco.figures.stats import (
    BOOTSTRAP_RESAMPLES,
    bootstrap_ci,
    catastrophic_flags,
    mean,
    statistic,
)

__all__ = [
    "ALPHA_COLUMNS",
    "alpha_of",
    "alpha_rows",
    "config_key",
    "draw_alpha_study",
    "planner_config",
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


def alpha_of(run: Run) -> float | None:
    """A run's CVaR level, ``details["alpha"]``; ``None`` where it has none."""
    alpha = run.details.get("alpha")
    return None if alpha is None else float(alpha)


def planner_config(run: Run) -> tuple[str, str, str, str]:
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


def config_key(config: tuple[str, str, str, str]) -> tuple:
    """Sort key of a configuration: paper label order, model, measure, H as a number."""
    horizon = (0, int(config[3])) if config[3].isdigit() else (1, 0)  # H=2 before H=10
    return label_key(config[0]), config[1], config[2], horizon


def _config_order(item: tuple[tuple[tuple[str, str, str, str], float], Any]) -> tuple:
    (config, alpha), _ = item
    return config_key(config), alpha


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
        runs: any runs; those with ``details["alpha"]`` and ``control`` episodes (RAMCO, PETS,
            MBMF) are grouped, every run of an env label contributes its ``random`` eval episodes to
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
        ValueError: if no run has an alpha and control episodes.
    """
    ci = {"num_resamples": num_resamples, "level": level, "seed": seed}
    rows = []
    by_env = group_runs(runs, lambda r: r.env_label)
    for env, mine in by_env.items():
        threshold, random_episodes = random_threshold(mine, random_quantile)
        planned = [r for r in mine if alpha_of(r) is not None and r.phase_rows("control")]
        keyed = group_runs(planned, lambda r: (planner_config(r), alpha_of(r)))
        for (config, alpha), group in sorted(keyed.items(), key=_config_order):
            returns = per_seed(group, lambda r: [x["return"] for x in r.phase_rows("control")])
            hazards = per_seed(group, lambda r: [hazard_of(x) for x in r.phase_rows("control")])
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
            "no run with details['alpha'] and control episodes (RAMCO, PETS, MBMF) among the "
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
        f"The planner's (`control`) episodes per env, planner and alpha. Mean: mean over seeds "
        f"of the per-seed means; std over seeds: sample std (ddof=1) of the per-seed means; "
        f"CVaR_{cvar_alpha:g}: mean of the worst ceil({cvar_alpha:g} n) episode returns (all "
        f"seeds); catastrophic: fraction of episodes that entered the hazard or flipped "
        f"(hazard_steps + flip_steps > 0) "
        f"or returned below the {100 * random_quantile:g}th percentile of the random "
        f"controller's episodes of the env. Brackets: {pct} two-stage bootstrap CI (seeds, then "
        f"episodes within seeds; B = {resamples}, percentile).",
        "",
        f"| env | planner | alpha | runs | seeds | episodes | mean [{pct} CI] | std over seeds "
        f"[CI] | CVaR_{cvar_alpha:g} [CI] | catastrophic [CI] | entered hazard / flipped | random p"
        f"{100 * random_quantile:g} (episodes) |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        hazard = (
            f"{format_number(r['hazard_fraction'])} of {r['hazard_episodes']}"
            if r["hazard_episodes"]
            else "no hazard or flip info"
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
    title = title or "Alpha study: the planner's episodes against the CVaR level alpha"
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
            # A percentile interval need not contain its point estimate (the std over few seeds
            # sits outside its bootstrap interval when resamples repeat seeds): clip at 0.
            err = np.clip(np.vstack([y - low, high - y]), 0.0, None)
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
    md = _alpha_markdown(title, rows, cvar_alpha, random_quantile, level, num_resamples)
    return write_figure(fig, rows, ALPHA_COLUMNS, Path(out_dir), stem, markdown=md)
