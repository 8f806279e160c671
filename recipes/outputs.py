"""Outputs of a RAMCO run: ``results.json``, ``episodes.csv``, plots and the summary table.

Everything a run writes for people and for the figure code to read, from a finished
``RAMCOTrainer``; :mod:`utils` builds the run, this module reports it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from torchrl_ramco._io import write_json
from torchrl_ramco.plots import plot_learning_curve, plot_multi_step_error, plot_return_histogram
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.results import phase_returns, write_episodes_csv

#: Controllers of no skill: the verdict compares RAMCO with the best of them.
TRIVIAL_BASELINES = ("random", "zero", "greedy_h1")


def write_outputs(trainer: RAMCOTrainer, cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Plots, ``episodes.csv`` and ``results.json`` in the run folder; returns the results.

    ``results.json`` is :meth:`RAMCOTrainer.summary` (the keys every algorithm shares, see
    ``docs/architecture.md``, "Results format"), with the run's config under ``details``:
    ``warmup`` (the warm-up agent's name), ``alpha`` and ``planning_horizon`` (the planner's).
    """
    results = trainer.summary()
    results["details"].update(
        warmup=str(cfg.warmup.name),
        alpha=float(cfg.planner.alpha),
        planning_horizon=int(cfg.planner.planning_horizon),
    )
    training = [e for e in trainer.episodes if e["phase"] != "eval"]
    plot_learning_curve(
        [e["real_steps_end"] for e in training],
        [e["return"] for e in training],
        run_dir / "learning_curve.png",
        warmup_steps=trainer.warmup_frames,
        baselines={name: b["return_mean"] for name, b in results["eval"].items()},
        title=f"{trainer.algorithm.upper()} on {cfg.env.name}, {cfg.warmup.name} warm-up",
        phases=[e["phase"] for e in training],
    )
    plot_return_histogram(phase_returns(results, "control"), run_dir / "return_histogram.png")
    if trainer.validation is not None:
        plot_multi_step_error(trainer.validation, run_dir / "multi_step_error.png")
    write_episodes_csv(trainer.episodes, run_dir / "episodes.csv")
    write_json(run_dir / "results.json", results)
    return results


def format_summary(results: dict[str, Any]) -> str:
    """The summary table printed at the end of a run (Markdown), and a one-line verdict.

    ``results``: :func:`write_outputs`'. The verdict compares the last iteration with the best
    measured controller of no skill (:data:`TRIVIAL_BASELINES`), and quotes the planner on the
    true dynamics when it was run.
    """
    baselines, details = results["eval"], results["details"]
    iterations, ms = details["iterations"], details["baseline_ms_per_step"]
    name = results["algorithm"].upper()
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

    def row(label: str, mean: float, std: str, n: Any, fwd: float, ms: float) -> str:
        cells = [label, f"{mean:.3f}", std, str(n)]
        if forward:
            cells.append("" if math.isnan(fwd) else f"{fwd:.3f}")
        cells.append("" if math.isnan(ms) else f"{ms:.1f}")
        return "| " + " | ".join(cells) + " |"

    lines = [
        f"{name} on {results['env']} with {details['warmup']} warm-up: "
        f"{results['real_steps']} real steps, {results['wall_s']:.0f} s, "
        f"{details['fallbacks']} planner fallbacks",
        head,
        rule,
    ]
    for baseline, b in baselines.items():
        n = b["episodes"]
        std = f"{b['return_std']:.3f}" if n > 1 else ""
        lines.append(
            row(
                f"{baseline} (baseline)",
                b["return_mean"],
                std,
                n,
                b["forward_m"],
                ms.get(baseline, math.nan),
            )
        )
    lines.append(row("warm-up, all episodes", details["warmup_return"], "", "", math.nan, math.nan))
    lines.append(
        row("warm-up, last episodes", details["warmup_return_last"], "", "", math.nan, math.nan)
    )
    for r in iterations:
        std = f"{r['return_std']:.3f}" if r["episodes"] > 1 else ""
        lines.append(
            row(
                f"{name} iteration {int(r['iteration'])}",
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
    """One line: the last iteration against the best trivial baseline (measured values)."""
    baselines, iterations = results["eval"], results["details"]["iterations"]
    name = results["algorithm"].upper()
    trivial = {n: b["return_mean"] for n, b in baselines.items() if n in TRIVIAL_BASELINES}
    last = iterations[-1]["return_mean"] if iterations else math.nan
    if not trivial:
        line = f"verdict: {name} (last iteration) {last:.1f}; no trivial baseline was measured"
    else:
        best = max(trivial, key=trivial.get)
        beats = "beats it" if last > trivial[best] else "does NOT beat it"
        line = (
            f"verdict: {name} (last iteration) vs best trivial controller ({best}): "
            f"{last:.1f} vs {trivial[best]:.1f} — {beats}"
        )
    if "oracle" in baselines:
        line += f"; planner on the true dynamics (oracle): {baselines['oracle']['return_mean']:.1f}"
    return line
