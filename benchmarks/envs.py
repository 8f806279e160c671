"""Env-steps per second of AntXEnv and EidosEnv against their unbatched baselines.

AntX: AntXEnv at batch 1, 16, 64 on 1 and 2 MuJoCo threads (a TorchRL ``rollout`` with random
actions, resets included) against gymnasium ``Ant-v5`` configured as AntX, stepped singly.
Eidos: EidosEnv at batch 1 and 256 for d = 10, 100, 1000 (one torch thread) against a Python
loop over 256 unbatched EidosEnv instances. Each rate is the best of ``--repeats`` timings
(the machine is shared; the best is the least disturbed).

    python benchmarks/envs.py            # full setting, writes benchmarks/results/envs.json
    python benchmarks/envs.py --quick    # a few seconds, to check the script
    python benchmarks/envs.py --only antx  # re-measure one half, keep the other in the JSON
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from mujoco.batch import Batch

from torchrl_ramco._io import write_json
from torchrl_ramco.envs._antx_model import NUM_SUBSTEPS, antx_model
from torchrl_ramco.envs.antx import AntXEnv, gymnasium_antx
from torchrl_ramco.envs.eidos import EidosEnv

RESULTS = Path(__file__).parent / "results" / "envs.json"


def _best_rate(run, env_steps: int, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best CPU-time env-steps/s of ``run()`` over repeats.

    ``run()`` performs ``env_steps`` env steps. The CPU-time rate (process time, summed over
    threads) is per-core efficiency, robust to a loaded machine; the wall-clock one is speed.
    """
    wall = cpu = 0.0
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        run()
        wall = max(wall, env_steps / (time.perf_counter() - start))
        cpu = max(cpu, env_steps / max(time.process_time() - start_cpu, 1e-9))
    return wall, cpu


def _rollout_rate(envs, steps: int, repeats: int) -> tuple[float, float]:
    """Env-steps/s of ``env.rollout(steps)`` over every env of ``envs`` in a Python loop."""
    for env in envs:
        env.set_seed(0)
        env.rollout(2)  # warm-up: first-call allocations
    env_steps = steps * sum(env.batch_size.numel() for env in envs)

    def run():
        for env in envs:
            env.rollout(steps, break_when_any_done=False)

    return _best_rate(run, env_steps, repeats)


def _row(env: str, batch: int, threads: int, rates: tuple[float, float]) -> dict:
    return {"env": env, "batch": batch, "threads": threads, "rate": rates[0], "cpu_rate": rates[1]}


def _timed(run, env_steps: int) -> tuple[float, float]:
    start, start_cpu = time.perf_counter(), time.process_time()
    run()
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return env_steps / wall, env_steps / max(cpu, 1e-9)


def _antx_runner(batch: int, threads: int, steps: int):
    env = AntXEnv(batch_size=(batch,), num_threads=threads)
    env.set_seed(0)
    env.rollout(2)  # warm-up: first-call allocations
    return lambda: env.rollout(steps, break_when_any_done=False)


def _batch_runner(threads: int, steps: int):
    # the same physics without TorchRL: what the env's own overhead costs
    batch = Batch(antx_model(), 64, nthread=threads)
    batch.reset()
    ctrl = batch.bind("ctrl")
    controls = np.random.default_rng(0).uniform(-1, 1, (steps, 64, 8))

    def run():
        for u in controls:
            ctrl[:] = u
            batch.step(nstep=NUM_SUBSTEPS)

    return run


def bench_antx(quick: bool, repeats: int) -> list[dict]:
    gym = gymnasium_antx()
    gym.reset(seed=0)
    for _ in range(5):  # warm-up, as the AntX runners get
        gym.step(gym.action_space.sample())
    gym_steps = 30 if quick else 300
    actions = np.random.default_rng(0).uniform(-1, 1, (gym_steps, 8))

    def run_gym():
        for i, a in enumerate(actions):
            if i % 100 == 0:
                gym.reset()
            gym.step(a)

    # (name, batch, threads, run, env steps per run)
    cases = [("gymnasium Ant-v5 (AntX settings)", 1, 1, run_gym, gym_steps)]
    for threads in (1, 2):
        for batch in (1, 16, 64):
            steps = {1: 30, 16: 10, 64: 10}[batch] if quick else {1: 300, 16: 40, 64: 20}[batch]
            run = _antx_runner(batch, threads, steps)
            cases.append(("AntXEnv", batch, threads, run, batch * steps))
        steps = 10 if quick else 20
        run = _batch_runner(threads, steps)
        cases.append(("mujoco.batch.Batch (no TorchRL)", 64, threads, run, 64 * steps))
    # rounds over all cases, best of the rounds per case: the machine's load drifts, and
    # interleaving gives gymnasium and AntX the same chances
    best = [(0.0, 0.0)] * len(cases)
    for _ in range(repeats):
        for i, (*_, run, env_steps) in enumerate(cases):
            best[i] = tuple(max(a, b) for a, b in zip(best[i], _timed(run, env_steps)))
    gym.close()
    rows = [_row(name, b, t, rates) for (name, b, t, *_), rates in zip(cases, best)]
    for r in rows[1:]:
        r["vs_gymnasium"] = r["rate"] / rows[0]["rate"]
    return rows


def bench_eidos(quick: bool, repeats: int) -> list[dict]:
    rows = []
    for d in (10, 100) if quick else (10, 100, 1000):
        loop_envs = [EidosEnv(state_dim=d) for _ in range(256)]
        loop = _row(
            "256 x EidosEnv(), Python loop",
            256,
            1,
            _rollout_rate(loop_envs, 2 if quick else 10, repeats),
        )
        del loop_envs
        loop["d"] = d
        for batch in (1, 256):
            steps = (5 if quick else 50) if batch > 1 else (20 if quick else 200)
            env = EidosEnv(state_dim=d, batch_size=(batch,))
            row = _row("EidosEnv", batch, 1, _rollout_rate([env], steps, repeats))
            row["d"] = d
            row["vs_loop"] = row["rate"] / loop["rate"]
            rows.append(row)
        rows.append(loop)
    return rows


def _table(rows: list[dict], ratio_key: str) -> str:
    lines = [
        "| env | d | batch | threads | env-steps/s | env-steps/CPU-s | ratio |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ratio = f"{r[ratio_key]:.2f}x" if ratio_key in r else ""
        lines.append(
            f"| {r['env']} | {r.get('d', '')} | {r['batch']} | {r['threads']} | "
            f"{r['rate']:.0f} | {r['cpu_rate']:.0f} | {ratio} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny setting to check the script")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--only", choices=["antx", "eidos"], default=None)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    repeats = 1 if args.quick else args.repeats

    results = {
        "machine": {
            "platform": platform.platform(),
            "cpus": len(os.sched_getaffinity(0)),
            "load_average_1min": os.getloadavg()[0],
            "torch": torch.__version__,
            "mujoco": mujoco.__version__,
            "torch_threads": torch.get_num_threads(),
        },
        "quick": args.quick,
        "repeats": repeats,
    }
    if args.only in (None, "antx"):
        results["antx"] = bench_antx(args.quick, repeats)
        print("AntX (ratio: vs gymnasium Ant-v5 stepped singly)")
        print(_table(results["antx"], "vs_gymnasium"))
    if args.only in (None, "eidos"):
        results["eidos"] = bench_eidos(args.quick, repeats)
        print("Eidos (state_dim d, action_dim 10; ratio: vs the loop over 256 unbatched envs)")
        print(_table(results["eidos"], "vs_loop"))
    results["machine"]["load_average_1min_end"] = os.getloadavg()[0]
    if args.only is not None and args.out.exists():
        # one half re-measured: keep the other half's earlier numbers, with their own machine info
        previous = json.loads(args.out.read_text())
        other = "eidos" if args.only == "antx" else "antx"
        if other in previous:
            results[other] = previous[other]
            results[f"{other}_machine"] = previous.get(f"{other}_machine", previous["machine"])
    write_json(args.out, results)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
