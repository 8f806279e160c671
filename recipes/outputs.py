"""Outputs of a RAMCO run: ``results.json``, ``episodes.csv``, plots and the summary table.

Everything a run writes for people and for the figure code to read, from a finished
``RAMCOTrainer``; :mod:`utils` builds the run, this module reports it.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from torchrl_ramco.plots import plot_learning_curve, plot_multi_step_error, plot_return_histogram
from torchrl_ramco.trainers.ramco import RAMCOTrainer

#: Controllers of no skill: the verdict compares RAMCO with the best of them.
TRIVIAL_BASELINES = ("random", "zero", "greedy_h1")


def write_outputs(trainer: RAMCOTrainer, cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Plots, ``episodes.csv`` and ``results.json`` in the run folder; returns the results."""
    summary = trainer.summary()
    baselines = summary["baselines"]
    episodes = [e for e in trainer.episodes if e["phase"] != "baseline"]
    plot_learning_curve(
        [e["steps"] for e in episodes],
        [e["return"] for e in episodes],
        run_dir / "learning_curve.png",
        warmup_steps=trainer.warmup_frames,
        baselines={name: b["return_mean"] for name, b in baselines.items()},
        title=f"RAMCO on {cfg.env.name}, {cfg.warmup.name} warm-up",
        phases=[e["phase"] for e in episodes],
    )
    ramco = [e["return"] for e in trainer.episodes if e["phase"] == "ramco"]
    plot_return_histogram(ramco, run_dir / "return_histogram.png")
    if trainer.validation is not None:
        plot_multi_step_error(trainer.validation, run_dir / "multi_step_error.png")
    write_episodes_csv(trainer.episodes, run_dir / "episodes.csv")
    random_baseline = baselines.get("random", {"return_mean": math.nan, "returns": []})
    results = {
        **summary,
        "ramco_returns": ramco,
        "baseline_return": random_baseline["return_mean"],  # the random policy's
        "baseline_returns": random_baseline["returns"],
        "env": cfg.env.name,
        "warmup": cfg.warmup.name,
        "alpha": float(cfg.planner.alpha),
        "planning_horizon": int(cfg.planner.planning_horizon),
        "seed": int(cfg.seed),
        "validation": None if trainer.validation is None else trainer.validation.to_dict(),
    }
    (run_dir / "results.json").write_text(json.dumps(results, indent=2))
    return results


EPISODE_COLUMNS = (
    "algorithm",
    "phase",
    "iteration",
    "episode",
    "real_steps",
    "return",
    "forward_m",
)


def write_episodes_csv(episodes: list[dict[str, Any]], path: Path) -> Path:
    """One row per real episode: ``algorithm`` is ``ramco`` or the baseline's name.

    ``phase``: ``baseline``, ``warmup``, ``ramco`` (controlled rollouts) or ``update`` (PPO's
    own); ``iteration``: -1 before the first; ``episode``: index within (algorithm, phase,
    iteration); ``real_steps``: transitions in D when it ended (0 for baselines, not in D);
    ``forward_m``: forward displacement in metres (empty without a position, e.g. Eidos).
    """
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(EPISODE_COLUMNS)
        for e in episodes:
            forward = e.get("forward_m", math.nan)
            writer.writerow(
                [
                    e.get("algorithm", "random" if e["phase"] == "baseline" else "ramco"),
                    e["phase"],
                    e["iteration"],
                    e.get("episode", ""),
                    e["steps"],
                    repr(float(e["return"])),
                    "" if math.isnan(forward) else repr(float(forward)),
                ]
            )
    return path


def format_summary(results: dict[str, Any]) -> str:
    """The summary table printed at the end of a run (Markdown), and a one-line verdict.

    The verdict compares RAMCO's last iteration with the best measured controller of no skill
    (:data:`TRIVIAL_BASELINES`), and quotes the planner on the true dynamics when it was run.
    """
    baselines = results.get("baselines", {})
    iterations = results["iterations"]
    forward = any(
        not math.isnan(v)
        for v in [b["forward_m"] for b in baselines.values()]
        + [r.get("forward_m", math.nan) for r in iterations]
    )
    head = "| controller | return mean | return std | episodes |"
    rule = "|---|--:|--:|--:|"
    if forward:
        head, rule = head + " forward m |", rule + "--:|"
    head, rule = head + " ms per action |", rule + "--:|"

    def row(name: str, mean: float, std: str, n: Any, fwd: float, ms: float) -> str:
        cells = [name, f"{mean:.3f}", std, str(n)]
        if forward:
            cells.append("" if math.isnan(fwd) else f"{fwd:.3f}")
        cells.append("" if math.isnan(ms) else f"{ms:.1f}")
        return "| " + " | ".join(cells) + " |"

    lines = [
        f"RAMCO on {results['env']} with {results['warmup']} warm-up: "
        f"{results['real_steps']} real steps, {results['wall_seconds']:.0f} s, "
        f"{results['fallbacks']} planner fallbacks",
        head,
        rule,
    ]
    for name, b in baselines.items():
        n = len(b["returns"])
        std = f"{b['return_std']:.3f}" if n > 1 else ""
        lines.append(
            row(
                f"{name} (baseline)",
                b["return_mean"],
                std,
                n,
                b["forward_m"],
                b["planner_ms_per_step"],
            )
        )
    lines.append(row("warm-up, all episodes", results["warmup_return"], "", "", math.nan, math.nan))
    lines.append(
        row("warm-up, last episodes", results["warmup_return_last"], "", "", math.nan, math.nan)
    )
    for r in iterations:
        std = f"{r['return_std']:.3f}" if r["episodes"] > 1 else ""
        lines.append(
            row(
                f"RAMCO iteration {int(r['iteration'])}",
                r["return_mean"],
                std,
                int(r["episodes"]),
                r.get("forward_m", math.nan),
                r["planner_ms_per_step"],
            )
        )
    lines.append(verdict(results))
    return "\n".join(lines)


def verdict(results: dict[str, Any]) -> str:
    """One line: RAMCO's last iteration against the best trivial baseline (measured values)."""
    baselines = results.get("baselines", {})
    trivial = {n: b["return_mean"] for n, b in baselines.items() if n in TRIVIAL_BASELINES}
    last = results["iterations"][-1]["return_mean"] if results["iterations"] else math.nan
    if not trivial:
        line = f"verdict: RAMCO (last iteration) {last:.1f}; no trivial baseline was measured"
    else:
        best = max(trivial, key=trivial.get)
        beats = "beats it" if last > trivial[best] else "does NOT beat it"
        line = (
            f"verdict: RAMCO (last iteration) vs best trivial controller ({best}): "
            f"{last:.1f} vs {trivial[best]:.1f} — {beats}"
        )
    if "oracle" in baselines:
        line += f"; planner on the true dynamics (oracle): {baselines['oracle']['return_mean']:.1f}"
    return line
