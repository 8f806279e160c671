"""Same seed, same run: record a fixed set of recipe runs, or compare two recordings.

A refactor that must not change behaviour is checked by recording these runs before and after
it and comparing: every ``results.json`` value (wall times and paths excepted) and every row of
``episodes.csv`` must be equal, floats to 1e-9 relative.

Usage::

    .venv/bin/python benchmarks/same_behaviour.py record /tmp/before
    # ... change the code ...
    .venv/bin/python benchmarks/same_behaviour.py record /tmp/after
    .venv/bin/python benchmarks/same_behaviour.py compare /tmp/before /tmp/after

``record --only demo pets`` runs a subset. Each run is one thread (``num_threads=1``,
``OPENBLAS_NUM_THREADS=1``), so the recordings do not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> (recipe, overrides). The demo, one PETS, one MBPO and one SAC smoke run, and the
#: AntX smoke runs of the RAMCO loop with the SAC and PPO warm-ups.
RUNS: dict[str, tuple[str, list[str]]] = {
    "demo": ("ramco.py", ["experiment=demo"]),
    "ramco_antx_sac": ("ramco.py", ["experiment=smoke", "env=antx", "warmup=sac"]),
    "ramco_ppo": ("ramco.py", ["experiment=smoke", "warmup=ppo"]),
    "pets": ("baselines.py", ["algo=pets", "experiment=smoke"]),
    "mbmf": ("baselines.py", ["algo=mbmf", "experiment=smoke"]),
    "mbpo": ("baselines.py", ["algo=mbpo", "experiment=smoke"]),
    "sac": ("baselines.py", ["algo=sac", "experiment=smoke"]),
}

#: results.json keys whose values are measured times or machine facts, not behaviour.
IGNORED = {"wall_s", "versions", "output_dir", "folder", "started", "finished", "command"}
#: key endings of measured speeds and times.
TIMED = ("_wall_s", "seconds", "per_second", "ms_per_step")


def record(root: Path, only: list[str]) -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "WANDB_MODE": "offline"}  # fmt: skip
    for name in only:
        recipe, overrides = RUNS[name]
        folder = root / name
        cmd = [sys.executable, str(ROOT / "recipes" / recipe), *overrides, "logger=none",
               "progress=false", "num_threads=1", f"hydra.run.dir={folder}"]  # fmt: skip
        start = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        print(f"{name}: exit {proc.returncode} in {time.perf_counter() - start:.0f} s")
        if proc.returncode != 0:
            sys.exit(proc.stderr[-3000:])


def _differences(a, b, path: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key in IGNORED or key.endswith(TIMED):
                continue
            if key not in a or key not in b:
                out.append(f"{path}.{key}: only in {'after' if key in b else 'before'}")
            else:
                out += _differences(a[key], b[key], f"{path}.{key}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b):
            return []
        return [] if math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _episodes(folder: Path) -> list[dict]:
    path = folder / "episodes.csv"
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key in [k for k in row if "wall" in k]:
            del row[key]
    return rows


def compare(before: Path, after: Path) -> int:
    failed = 0
    for folder in sorted(p for p in before.iterdir() if p.is_dir()):
        other = after / folder.name
        if not (other / "results.json").exists():
            print(f"{folder.name}: no results.json in {other}")
            failed += 1
            continue
        a = json.loads((folder / "results.json").read_text())
        b = json.loads((other / "results.json").read_text())
        diffs = _differences(a, b, "results")
        diffs += _differences(_episodes(folder), _episodes(other), "episodes.csv")
        print(f"{folder.name}: {'same' if not diffs else f'{len(diffs)} differences'}")
        for d in diffs[:20]:
            print("   ", d)
        failed += bool(diffs)
    return failed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("record")
    r.add_argument("root", type=Path)
    r.add_argument("--only", nargs="+", choices=list(RUNS), default=list(RUNS))
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    args = p.parse_args()
    if args.verb == "record":
        record(args.root, args.only)
    else:
        sys.exit(1 if compare(args.before, args.after) else 0)


if __name__ == "__main__":
    main()
