"""Does the headline command walk? ``recipes/ramco.py env=antx warmup=W`` on several seeds.

Runs ``python recipes/ramco.py env=antx warmup=W seed=S`` (the ``env=antx`` defaults of
``conf/ramco_env/antx.yaml``, plus any ``--override``) for each seed, ``--jobs`` at a time,
each at ``num_threads=1`` in its own run folder under ``--root``; a folder that already holds a
finished run is read, an unfinished one continued (``resume=<folder>``). Then it reads each
run's ``results.json`` and reports, per seed: the last iteration's mean return and forward
metres of its controlled episodes, the zero action's return in the same run, the wall time and
the real steps, and whether the run meets the bar (150 per episode and 10 m forward by
default, docs/antx.md). Writes ``benchmarks/results/antx_learning.json`` (merged per warm-up)
and prints a markdown table.

It is a benchmark, not a test: one run costs tens of minutes on a 2-core CPU (docs/antx.md).

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/antx_learning.py --warmup sac \\
        --seeds 0 1 2 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = Path(__file__).parent / "results" / "antx_learning.json"


def run_folder(root: Path, warmup: str, seed: int, overrides: list[str]) -> Path:
    # no "=" or "," in the folder name: Hydra's override grammar reads them in hydra.run.dir
    safe = "".join(c if c.isalnum() or c in "._-" else "-" for c in "_".join(overrides))
    return root / (f"{warmup}_seed{seed}" + (f"_{safe}" if safe else ""))


def launch(folder: Path, warmup: str, seed: int, overrides: list[str]) -> int:
    """Runs (or continues) one seed; returns its exit code."""
    if (folder / "results.json").exists():
        return 0
    cmd = [sys.executable, str(ROOT / "recipes" / "ramco.py"), "env=antx", f"warmup={warmup}",
           f"seed={seed}", "progress=false", *overrides]  # fmt: skip
    if (folder / "checkpoint.pt").exists():
        cmd.append(f"resume={folder}")
    else:
        cmd.append(f"hydra.run.dir={folder}")
    folder.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    with (folder.parent / f"{folder.name}.log").open("a") as log:
        return subprocess.run(cmd, cwd=ROOT, env=env, stdout=log, stderr=log).returncode


def summarise(folder: Path, min_return: float, min_forward: float) -> dict:
    res = json.loads((folder / "results.json").read_text())
    last = res["details"]["iterations"][-1]
    row = {
        "folder": str(folder),
        "seed": res["seed"],
        "real_steps": res["real_steps"],
        "wall_s": res["wall_s"],
        "last_iteration": int(last["iteration"]),
        "last_return": last["return_mean"],
        "last_forward_m": last["forward_m"],
        "iteration_returns": [it["return_mean"] for it in res["details"]["iterations"]],
        "iteration_forward_m": [it["forward_m"] for it in res["details"]["iterations"]],
        "zero_return": res["eval"]["zero"]["return_mean"],
        "random_return": res["eval"]["random"]["return_mean"],
        "versions": res.get("versions"),
    }
    row["walks"] = row["last_return"] >= min_return and row["last_forward_m"] >= min_forward
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--warmup", default="sac", choices=["random", "sac", "ppo"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--root", type=Path, default=ROOT / "outputs" / "antx_learning")
    p.add_argument("--override", nargs="*", default=[], help="extra Hydra overrides")
    p.add_argument("--min-return", type=float, default=150.0)
    p.add_argument("--min-forward", type=float, default=10.0)
    args = p.parse_args()
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    folders = {s: run_folder(args.root, args.warmup, s, args.override) for s in args.seeds}
    with ThreadPoolExecutor(args.jobs) as pool:
        codes = dict(zip(folders, pool.map(
            lambda s: launch(folders[s], args.warmup, s, args.override), folders
        )))  # fmt: skip
    failed = {s: c for s, c in codes.items() if c != 0}
    if failed:
        sys.exit(f"runs failed (seed: exit code) {failed}; logs beside {args.root}")
    rows = [summarise(folders[s], args.min_return, args.min_forward) for s in args.seeds]
    key = args.warmup + ("," + ",".join(args.override) if args.override else "")
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    kept = {r["seed"]: r for r in results.get(key, {}).get("runs", [])}  # other seeds' rows stay
    kept.update({r["seed"]: r for r in rows})
    results[key] = {"bar": {"return": args.min_return, "forward_m": args.min_forward},
                    "runs": [kept[s] for s in sorted(kept)]}  # fmt: skip
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=1) + "\n")
    print("| warm-up | seed | real steps | wall min | zero action | last iteration | m | walks |")
    print("|---|--:|--:|--:|--:|--:|--:|---|")
    for r in rows:
        print(f"| {key} | {r['seed']} | {r['real_steps']} | {r['wall_s'] / 60:.1f} | "
              f"{r['zero_return']:.1f} | {r['last_return']:.1f} | {r['last_forward_m']:.1f} | "
              f"{'yes' if r['walks'] else 'no'} |")  # fmt: skip


if __name__ == "__main__":
    main()
