"""Calibrate the hazard Eidos on the true dynamics: how often does each alpha enter the hazard?

For each process-noise level (``state_snr_db``) and boundary offset, ``--episodes`` parallel
episodes of the CVaR planner on the true dynamics (``EidosOracleEnv`` drawing the env's state
noise per particle, ``process_noise=True``) in the hazard Eidos (Eidos-10, ``env=eidos_hazard``
otherwise), at each alpha. Per row: the fraction of episodes that enter the hazard at least
once (with its Wilson 95 % interval), the hazard steps per episode, the mean return and its
standard error. The same start states and noise seeds for every alpha. Writes
``benchmarks/results/hazard_calibration.json`` (each row appended as it is measured) and prints
a table.

The planner is ``conf/planner/cvar.yaml``'s (N = 200, G = 5, H = 5, M = 10, discount 0.95,
CMA-ES) unless ``--candidates`` / ``--optim-steps`` / ``--particles`` say otherwise (the alpha
study's quick scale plans with N = 100, G = 3).

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/hazard_calibration.py \\
        --snr-db 20 15 10 --alphas 1.0 0.05 --episodes 20
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402

from torchrl_ramco.envs.eidos import EidosEnv  # noqa: E402
from torchrl_ramco.envs.oracle import EidosOracleEnv  # noqa: E402
from torchrl_ramco.modules.planners.cvar import CVaRPlanner  # noqa: E402
from torchrl_ramco.objectives import GaussianCVaR  # noqa: E402

OUT = Path(__file__).parent / "results" / "hazard_calibration.json"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def run(snr_db, offset, penalty, alpha, args) -> dict:
    kwargs = dict(state_dim=10, action_dim=10, hidden_dim=512, state_snr_db=snr_db,
                  observation_snr_db=None, hazard_dims=3, hazard_offset=offset,
                  hazard_penalty=penalty)  # fmt: skip
    env = EidosEnv(**kwargs, batch_size=(args.episodes,))
    env.set_seed(args.seed)
    oracle = EidosOracleEnv(
        EidosEnv(**kwargs), process_noise=True,
        generator=torch.Generator().manual_seed(args.seed + 1),
    )  # fmt: skip
    planner = CVaRPlanner(
        oracle, planning_horizon=5, optim_steps=args.optim_steps, num_candidates=args.candidates,
        num_particles=args.particles, risk_measure=GaussianCVaR(alpha=alpha), discount=0.95,
        generator=torch.Generator().manual_seed(args.seed + 2),
    )  # fmt: skip
    td = env.reset()
    ret = torch.zeros(args.episodes)
    hazard_steps = torch.zeros(args.episodes)
    t0 = time.perf_counter()
    for _ in range(100):
        td = planner(td)
        out = env.step(td)["next"]
        ret += out["reward"].squeeze(-1)
        hazard_steps += env.hazard.contains(env.true_state).float()
        td = out.select("observation")
    entered = int((hazard_steps > 0).sum())
    low, high = wilson(entered, args.episodes)
    return {
        "state_snr_db": snr_db, "hazard_offset": offset, "hazard_penalty": penalty,
        "alpha": alpha, "episodes": args.episodes, "seed": args.seed,
        "candidates": args.candidates, "optim_steps": args.optim_steps,
        "particles": args.particles,
        "entered": entered, "entered_fraction": entered / args.episodes,
        "entered_ci": [low, high], "hazard_steps_mean": float(hazard_steps.mean()),
        "return_mean": float(ret.mean()),
        "return_se": float(ret.std() / math.sqrt(args.episodes)),
        "s_per_step": (time.perf_counter() - t0) / 100,
    }  # fmt: skip


def _save(row: dict) -> None:
    old = json.loads(OUT.read_text()) if OUT.is_file() else []
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps([*old, row], indent=1) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--snr-db", type=float, nargs="+", default=[20.0])
    p.add_argument("--offsets", type=float, nargs="+", default=[0.7])
    p.add_argument("--penalty", type=float, default=10.0)
    p.add_argument("--alphas", type=float, nargs="+", default=[1.0, 0.05])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--candidates", type=int, default=200)
    p.add_argument("--optim-steps", type=int, default=5, help="CMA-ES generations G")
    p.add_argument("--particles", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    print("| SNR dB | offset | alpha | entered (95 % CI) | hazard steps | return ± se | s/step |")
    print("|--:|--:|--:|--:|--:|--:|--:|")
    for snr_db in args.snr_db:
        for offset in args.offsets:
            for alpha in args.alphas:
                row = run(snr_db, offset, args.penalty, alpha, args)
                rows.append(row)
                _save(row)  # each row as it comes: a long calibration can be stopped
                lo, hi = row["entered_ci"]
                print(f"| {snr_db:g} | {offset:g} | {alpha:g} | {row['entered']}/{row['episodes']} "
                      f"({lo:.2f}-{hi:.2f}) | {row['hazard_steps_mean']:.2f} | "
                      f"{row['return_mean']:.2f} ± {row['return_se']:.2f} | "
                      f"{row['s_per_step']:.2f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
