"""Outputs of a run: ``results.json``, ``episodes.csv``, plots and the summary table.

Everything a run writes for people and for the figure code to read, from a finished trainer of
any algorithm: what is read is the one results format (``torchrl_ramco/results/rows.py``),
the trainer's ``summary()`` (``results_summary`` keys) and ``episodes`` (its rows), so RAMCO,
PETS and MBMF (``RAMCOTrainer``) and MBPO (``MBPOTrainer``) share every output; the RAMCO
loop's own details (iterations, planner timings, validation) add to them where present.
:mod:`utils` builds the run, this module reports it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from torchrl_ramco._io import write_json
from torchrl_ramco.objectives.risk import RISK_MEASURES
from torchrl_ramco.plots import plot_learning_curve, plot_multi_step_error, plot_return_histogram
from torchrl_ramco.results.rows import write_episodes_csv
from torchrl_ramco.results.summary import mean, phase_returns, std
from torchrl_ramco.trainers.ramco import RAMCOTrainer

#: The learning curve's file in a run folder (the recipes print its path last).
CURVE = "learning_curve.png"
#: Controllers of no skill: the verdict compares the algorithm with the best of them.
TRIVIAL_BASELINES = ("random", "zero", "greedy_h1")
#: How the summary table names a baseline controller (others: ``<name> (baseline)``).
BASELINE_LABELS = {"untrained": "planner on the untrained model (baseline)"}


def run_label(cfg: DictConfig) -> str:
    """A readable env label for titles and figure legends (``details["env_label"]``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> run_label(OmegaConf.create({"env": {"name": "eidos", "state_dim": 100}}))
        'Eidos-100'
        >>> run_label(OmegaConf.create({"env": {"name": "antx"}}))
        'AntX'
        >>> run_label(OmegaConf.create({"env": {"name": "gym", "id": "Hopper-v5"}}))
        'Hopper-v5'
    """
    env = cfg.env
    if env.name == "eidos":
        label = f"Eidos-{int(env.get('state_dim', 10))}"
        if env.get("hazard_penalty") and env.get("hazard_dims"):
            label += " hazard"
        return label
    return {"antx": "AntX"}.get(str(env.name), str(env.get("id") or env.name))


def warmup_steps(rows: Sequence[Mapping[str, Any]]) -> int | None:
    """Real steps at the end of the last training episode outside the loop's iterations.

    Those rows (``iteration`` -1) are the warm-up (RAMCO, PETS, MBMF) or MBPO's initial random
    exploration; ``None`` when there is none.

    Examples:
        >>> rows = [{"phase": "eval", "iteration": -1, "real_steps_end": 0},
        ...         {"phase": "train", "iteration": -1, "real_steps_end": 100},
        ...         {"phase": "train", "iteration": 0, "real_steps_end": 200}]
        >>> warmup_steps(rows), warmup_steps(rows[2:])
        (100, None)
    """
    ends = [r["real_steps_end"] for r in rows if r["phase"] != "eval" and r["iteration"] == -1]
    return max(ends) if ends else None


def evaluation_means(results: Mapping[str, Any]) -> dict[int, float]:
    """``{real steps: mean return}`` of the algorithm's own evaluations (``eval`` rows).

    Examples:
        >>> r = {"algorithm": "sac", "eval": {"random": {"returns": [0.0], "real_steps_end":
        ...      [0]}, "sac": {"returns": [1.0, 3.0, 5.0], "real_steps_end": [10, 10, 20]}}}
        >>> evaluation_means(r)
        {10: 2.0, 20: 5.0}
    """
    own = results["eval"].get(results["algorithm"])
    if own is None:
        return {}
    by_step: dict[int, list[float]] = {}
    for step, ret in zip(own["real_steps_end"], own["returns"]):
        by_step.setdefault(int(step), []).append(ret)
    return {step: mean(values) for step, values in by_step.items()}


def main_phase(phases: Sequence[str]) -> str | None:
    """The phase of the loop's own episodes: ``control`` (MPC) if any, else the last one's."""
    if "control" in phases:
        return "control"
    return phases[-1] if phases else None


def write_outputs(trainer: Any, cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Plots, ``episodes.csv`` and ``results.json`` in the run folder; returns the results.

    Args:
        trainer: a finished loop with ``summary()`` (the keys every algorithm shares, see
            ``docs/architecture.md``, "Results format") and ``episodes`` (its rows):
            ``RAMCOTrainer``, ``MBPOTrainer``.
        cfg: the run's config.
        run_dir: the run folder.

    ``results.json`` is ``trainer.summary()``; a ``RAMCOTrainer`` run's ``details`` gain the
    config of its controller: ``warmup`` (the warm-up agent's name), ``alpha`` and
    ``planning_horizon`` (the planner's). Plots: ``learning_curve.png`` (every training
    episode, the warm-up shaded, the baseline controllers' means), ``return_histogram.png``
    (the episodes of :func:`main_phase`) and, where the loop validated its model,
    ``multi_step_error.png``.
    """
    results = trainer.summary()
    details = results["details"]
    details["env_label"] = run_label(cfg)
    if isinstance(trainer, RAMCOTrainer):
        risk = cfg.planner.get("risk_measure") or {}
        target = str(risk.get("_target_", "")).rsplit(".", 1)[-1] if risk else ""
        # the measure's name in RISK_MEASURES (= its conf/planner/risk_measure/ option)
        names = [n for n in RISK_MEASURES.names() if RISK_MEASURES.get(n).__name__ == target]
        details.update(
            warmup=str(cfg.warmup.name),
            alpha=float(cfg.planner.alpha),
            planning_horizon=int(cfg.planner.planning_horizon),
            world_model=str(cfg.world_model.name),
            risk_measure=names[0] if names else target,
        )
    rows = list(trainer.episodes)
    training = [e for e in rows if e["phase"] != "eval"]
    own = results["algorithm"]
    title = f"{own.upper()} on {details['env_label']}"
    if "warmup" in details:
        title += f", {details['warmup']} warm-up, alpha {details['alpha']:g}"
    title += f", seed {cfg.seed}"
    plot_learning_curve(
        [e["real_steps_end"] for e in training],
        [e["return"] for e in training],
        run_dir / CURVE,
        warmup_steps=warmup_steps(rows),
        baselines={n: b["return_mean"] for n, b in results["eval"].items() if n != own},
        title=title,
        phases=[e["phase"] for e in training],
        evaluations=evaluation_means(results),
    )
    phase = main_phase(results["phases"])
    returns = phase_returns(results, phase) if phase is not None else []
    plot_return_histogram(returns, run_dir / "return_histogram.png")
    if getattr(trainer, "validation", None) is not None:
        plot_multi_step_error(
            trainer.validation,
            run_dir / "multi_step_error.png",
            # the last iteration's model, numbered as in the summary table (from 0)
            iteration=max(int(getattr(trainer, "iteration", 1)) - 1, 0),
            title=f"Multi-step model error\n{own.upper()} on {details['env_label']}, "
            f"seed {cfg.seed}",
        )
    write_episodes_csv(rows, run_dir / "episodes.csv")
    write_json(run_dir / "results.json", results)
    return results


def training_groups(
    rows: Sequence[Mapping[str, Any]],
) -> list[tuple[str, int, list[Mapping[str, Any]]]]:
    """The training rows in runs of equal ``(phase, iteration)``, in order.

    MBPO: its initial exploration (iteration -1), then one group per epoch; RAMCO: the warm-up,
    then each iteration's controlled (and update) episodes.

    Examples:
        >>> rows = [{"phase": p, "iteration": i} for p, i in
        ...         [("eval", -1), ("train", -1), ("train", 0), ("train", 0), ("train", 1)]]
        >>> [(p, i, len(g)) for p, i, g in training_groups(rows)]
        [('train', -1, 1), ('train', 0, 2), ('train', 1, 1)]
    """
    groups: list[tuple[str, int, list[Mapping[str, Any]]]] = []
    for row in rows:
        if row["phase"] == "eval":
            continue
        key = (row["phase"], int(row["iteration"]))
        if groups and groups[-1][:2] == key:
            groups[-1][2].append(row)
        else:
            groups.append((*key, [row]))
    return groups


def format_summary(
    results: Mapping[str, Any], rows: Sequence[Mapping[str, Any]] | None = None
) -> str:
    """The summary table printed at the end of a run (Markdown), and a one-line verdict.

    Args:
        results: :func:`write_outputs`' (any algorithm's ``results.json``).
        rows: the run's episode rows (``trainer.episodes``, ``read_episodes_csv``), for the
            per-iteration rows of a loop whose summary has none (MBPO: one per epoch,
            :func:`training_groups`); ``None``: one row per phase from ``results``.

    Rows: each baseline controller (``eval``); then the RAMCO loop's warm-up and iterations
    where ``details`` holds them (RAMCO, PETS, MBMF: with the planner's ms per action), else
    the training episodes by ``(phase, iteration)``; then the last ``last_k`` training
    episodes. The verdict compares the last iteration (or the last ``last_k`` episodes) with
    the best measured controller of no skill (:data:`TRIVIAL_BASELINES`), and quotes the
    planner on the true dynamics when it was run.
    """
    baselines, details = results["eval"], results["details"]
    iterations = details.get("iterations")
    ms = details.get("baseline_ms_per_step", {})
    name = results["algorithm"].upper()
    nan = math.nan
    # (label, mean, std or None, episodes or None, forward m, ms per action)
    table: list[tuple[str, float, float | None, int | None, float, float]] = []
    for baseline, b in baselines.items():
        if baseline == results["algorithm"]:
            continue  # the algorithm's own evaluations: after its training rows
        n = b["episodes"]
        table.append(
            (
                BASELINE_LABELS.get(baseline, f"{baseline} (baseline)"),
                b["return_mean"],
                b["return_std"] if n > 1 else None,
                n,
                b["forward_m"],
                ms.get(baseline, nan),
            )
        )
    if iterations is not None:  # the RAMCO loop's own rows
        table.append(("warm-up, all episodes", details["warmup_return"], None, None, nan, nan))
        table.append(
            ("warm-up, last episodes", details["warmup_return_last"], None, None, nan, nan)
        )
        for r in iterations:
            n = int(r["episodes"])
            table.append(
                (
                    f"{name} iteration {int(r['iteration'])}",
                    r["return_mean"],
                    r["return_std"] if n > 1 else None,
                    n,
                    r.get("forward_m", nan),
                    r["planner_ms_per_step"],
                )
            )
    else:
        if rows is not None:
            groups = [
                (phase, i, [r["return"] for r in g], [r["forward_m"] for r in g])
                for phase, i, g in training_groups(rows)
            ]
        else:
            phases = list(dict.fromkeys(results["phases"]))
            groups = [
                (phase, None,
                 [r for r, p in zip(results["returns"], results["phases"]) if p == phase], [])
                for phase in phases
            ]  # fmt: skip
        for label, returns, forward in _binned(name, groups):
            n = len(returns)
            table.append((label, mean(returns), std(returns) if n > 1 else None, n,
                          mean([f for f in forward if not math.isnan(f)]), nan))  # fmt: skip
        k = min(int(results["last_k"]), int(results["episodes"]))
        if k:
            table.append(
                (
                    f"{name} last {k} episodes",
                    results["return_mean_last"],
                    results["return_std_last"] if k > 1 else None,
                    k,
                    results["forward_m_last"],
                    nan,
                )
            )
    evaluations = evaluation_means(results)
    if evaluations:
        last = max(evaluations)
        own = baselines[results["algorithm"]]
        values = [r for r, s in zip(own["returns"], own["real_steps_end"]) if s == last]
        table.append((f"{name} evaluation at {last} steps (deterministic)", mean(values),
                      std(values) if len(values) > 1 else None, len(values), nan, nan))  # fmt: skip
    forward = any(not math.isnan(r[4]) for r in table)
    timed = any(not math.isnan(r[5]) for r in table)
    head, rule = "| controller | return mean | return std | episodes |", "|---|--:|--:|--:|"
    if forward:
        head, rule = head + " forward m |", rule + "--:|"
    if timed:
        head, rule = head + " ms per action |", rule + "--:|"

    def row(label: str, mean_: float, std_: float | None, n: int | None, fwd: float,
            ms_: float) -> str:  # fmt: skip
        cells = [label, f"{mean_:.3f}", "" if std_ is None else f"{std_:.3f}"]
        cells.append("" if n is None else str(n))
        if forward:
            cells.append("" if math.isnan(fwd) else f"{fwd:.3f}")
        if timed:
            cells.append("" if math.isnan(ms_) else f"{ms_:.1f}")
        return "| " + " | ".join(cells) + " |"

    first = f"{name} on {results['env']}"
    if "warmup" in details:
        first += f" with {details['warmup']} warm-up"
    first += f": {results['real_steps']} real steps, {results['wall_s']:.0f} s"
    if "fallbacks" in details:
        first += f", {details['fallbacks']} planner fallbacks"
    lines = [first, head, rule, *(row(*r) for r in table), verdict(results)]
    return "\n".join(lines)


#: Rows of training groups the summary table shows at most (longer runs: consecutive bins).
MAX_GROUP_ROWS = 12


def _binned(
    name: str, groups: Sequence[tuple[str, int | None, list[float], list[float]]]
) -> list[tuple[str, list[float], list[float]]]:
    """Labelled summary rows of ``(phase, iteration, returns, forward)`` training groups.

    At most :data:`MAX_GROUP_ROWS` rows per phase: a model-free run of 8e4 steps has 55
    batches of 1000 frames, which read better as 12 rows of about 5 consecutive batches
    (``SAC train, iterations 0-4``).
    """

    def label(phase: str, first: int | None, last: int | None) -> str:
        if first is None:
            return f"{name} {phase}"
        if first < 0:
            return f"{name} {phase} (before the loop)"
        its = f"iteration {first}" if first == last else f"iterations {first}-{last}"
        return f"{name} {phase}, {its}"

    out = []
    for phase in dict.fromkeys(g[0] for g in groups):
        mine = [g for g in groups if g[0] == phase]
        size = max(1, math.ceil(len(mine) / MAX_GROUP_ROWS))
        for k in range(0, len(mine), size):
            chunk = mine[k : k + size]
            returns = [r for g in chunk for r in g[2]]
            out.append((label(phase, chunk[0][1], chunk[-1][1]), returns,
                        [f for g in chunk for f in g[3]]))  # fmt: skip
    return out


def verdict(results: Mapping[str, Any]) -> str:
    """One line: the last iteration against the best trivial baseline (measured values).

    The last iteration's mean where ``details`` has the RAMCO loop's ``iterations``, else the
    mean of the last ``last_k`` training episodes (``return_mean_last``).
    """
    baselines, details = results["eval"], results["details"]
    name = results["algorithm"].upper()
    iterations = details.get("iterations")
    if iterations is not None:
        what = "last iteration"
        last = iterations[-1]["return_mean"] if iterations else math.nan
    else:
        what = f"last {min(int(results['last_k']), int(results['episodes']))} episodes"
        last = results["return_mean_last"]
    trivial = {n: b["return_mean"] for n, b in baselines.items() if n in TRIVIAL_BASELINES}
    if not trivial:
        line = f"verdict: {name} ({what}) {last:.1f}; no trivial baseline was measured"
    else:
        best = max(trivial, key=trivial.get)
        beats = "beats it" if last > trivial[best] else "does NOT beat it"
        line = (
            f"verdict: {name} ({what}) vs best trivial controller ({best}): "
            f"{last:.1f} vs {trivial[best]:.1f} — {beats}"
        )
    if "oracle" in baselines:
        line += f"; planner on the true dynamics (oracle): {baselines['oracle']['return_mean']:.1f}"
    if "untrained" in baselines:
        untrained = baselines["untrained"]["return_mean"]
        adds = "adds" if last > untrained else "adds NOTHING measurable"
        line += (
            f"; the same planner on the untrained model: {untrained:.1f}, so the learned model "
            f"{adds} ({last - untrained:+.1f})"
        )
    return line
