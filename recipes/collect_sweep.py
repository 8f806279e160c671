"""Collect a RAMCO multirun into one table and one plot: return mean and variance vs alpha, H.

    python recipes/ramco.py -m planner.alpha=0.05,0.25,1.0 planner.planning_horizon=5,10
    python recipes/collect_sweep.py multirun/2026-01-01_12-00-00

Reads every ``results.json`` under the sweep folder (one per job), groups the controlled-rollout
returns (phase ``control``; alpha and H from its ``details``) by ``(alpha, planning_horizon)``
and every other override of the job (its
``.hydra/overrides.yaml``: ``env=...``, ``warmup=...``, ...) except ``seed`` (all seeds and
iterations of a group together, unlike runs never merged), and writes ``sweep_results.md``,
``sweep_results.json`` and ``sweep_results.png`` into the folder.
The variance is the spread of the real returns after the warm-up, the quantity a risk-averse
alpha should shrink (paper Fig. 9).

Superseded by ``python recipes/figures.py <sweep folder> --figure alpha --out DIR``
(:func:`torchrl_ramco.figures.risk.draw_alpha_study`): this table pools the episodes of every
seed into one population, so its variance mixes the spread between seeds with the spread
within a run and a single lucky seed reads as low variance, and it gives no interval. The
alpha study reports the mean, the std over seeds of the per-seed means, CVaR_0.1 and the
fraction of catastrophic episodes, each with a two-stage (seeds, then episodes) bootstrap 95 %
CI. This collector stays for its quick look at any sweep's overrides.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_ramco.plots import save_figure
from torchrl_ramco.results.summary import phase_returns

# Overrides that do not split groups: seeds are pooled; alpha and H are the table's own columns.
_POOLED = ("seed", "planner.alpha", "planner.planning_horizon", "resume", "overwrite", "progress")


def group_of(job_dir: Path) -> str:
    """The job's overrides other than seed / alpha / H / hydra.*, as ``k=v,k=v`` (sorted)."""
    path = job_dir / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return ""
    kept = []
    for override in OmegaConf.to_container(OmegaConf.load(path)):
        key = str(override).split("=", 1)[0].lstrip("+~")
        if key not in _POOLED and not key.startswith("hydra"):
            kept.append(str(override))
    return ",".join(sorted(kept))


def collect(sweep_dir: Path) -> list[dict]:
    """One row per (other overrides, alpha, H): runs, episodes, return mean / variance / min."""
    groups: dict[tuple[str, float, int], list[float]] = defaultdict(list)
    runs: dict[tuple[str, float, int], int] = defaultdict(int)
    for path in sorted(sweep_dir.glob("**/results.json")):
        result = json.loads(path.read_text())
        details = result["details"]
        key = (group_of(path.parent), float(details["alpha"]), int(details["planning_horizon"]))
        groups[key].extend(phase_returns(result, "control"))
        runs[key] += 1
    rows = []
    for (group, alpha, horizon), returns in sorted(groups.items()):
        rows.append(
            {
                "alpha": alpha,
                "planning_horizon": horizon,
                "group": group,
                "runs": runs[(group, alpha, horizon)],
                "episodes": len(returns),
                "return_mean": statistics.fmean(returns),
                "return_variance": statistics.pvariance(returns),
                "return_min": min(returns),
            }
        )
    return rows


def to_markdown(rows: list[dict]) -> str:
    lines = [
        "| alpha | H | runs | episodes | return mean | return variance | worst return | "
        "other overrides |",
        "|--:|--:|--:|--:|--:|--:|--:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['alpha']:g} | {r['planning_horizon']} | {r['runs']} | {r['episodes']} | "
            f"{r['return_mean']:.3f} | {r['return_variance']:.3f} | {r['return_min']:.3f} | "
            f"{r['group']} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> Path:
    # A bare Figure (no pyplot, no backend switch), written like every plot of the package.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    ax_mean, ax_var = fig.subplots(1, 2)
    groups = sorted({r["group"] for r in rows})
    for group, horizon in sorted({(r["group"], r["planning_horizon"]) for r in rows}):
        sub = sorted(
            (r for r in rows if (r["group"], r["planning_horizon"]) == (group, horizon)),
            key=lambda r: r["alpha"],
        )
        alphas = [r["alpha"] for r in sub]
        label = f"H = {horizon}" + (f", {group}" if len(groups) > 1 else "")
        ax_mean.plot(alphas, [r["return_mean"] for r in sub], marker="o", label=label)
        ax_var.plot(alphas, [r["return_variance"] for r in sub], marker="o", label=label)
    for ax, label in ((ax_mean, "return mean"), (ax_var, "return variance")):
        ax.set_xlabel("CVaR alpha (1 = risk-neutral)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("RAMCO sweep: real returns after warm-up")
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="a multirun folder (hydra.sweep.dir)")
    args = parser.parse_args(argv)
    rows = collect(args.sweep_dir)
    if not rows:
        print(f"error: no results.json under {args.sweep_dir}", file=sys.stderr)
        return 1
    table = to_markdown(rows)
    (args.sweep_dir / "sweep_results.md").write_text(table + "\n")
    (args.sweep_dir / "sweep_results.json").write_text(json.dumps(rows, indent=2))
    plot(rows, args.sweep_dir / "sweep_results.png")
    print(table)
    print(f"written: {args.sweep_dir / 'sweep_results.md'}, .json, .png")
    print("seeds pooled; for the std over seeds, CVaR and bootstrap CIs: "
          f"python recipes/figures.py {args.sweep_dir} --figure alpha --out <dir>")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
