"""Planner quality on the true dynamics: how far from the optimum does CVaRPlanner stop?

The planner rolls out on an oracle model env (the real env's own dynamics, deterministic, one
particle, alpha = 1), so its objective is the true discounted H-step return and every shortfall
is the optimiser's. Two measures, at the same compute per action (N x G candidate evaluations):

* ``objective``: from 16 fixed start states (4 random-action Eidos-10 trajectories at t = 0, 5,
  20, 39), the true H-step return of the returned plan, averaged over the states, and its
  fraction of a long-optimisation reference (per state the best of CMA-ES N=200, G=100 with
  either box handling).
* ``episode``: the realised return of 100-step MPC episodes of the real env (2 seeds), read
  against greedy planning (H = 1, the known reward alone) and the reference planner.

Rows vary the optimiser (``cmaes``, ``sep_cmaes``, ``cem``, ``random_shooting``), the split of
the budget (N x G: the paper's 500 x 5, the demo's 200 x 5, 100 x 10, 50 x 20), the box
handling (``project``: samples clipped onto the box; ``squash``: unbounded search scored at the
clip), the returned solution (final ``mean`` or ``best`` candidate) and the warm-start shift.
An ablation plays the demo's planner on an untrained world model (what Eidos' known reward
is worth without any model). ``--antx`` adds the objective on AntX through ``AntXOracleEnv``
at fewer rows (MuJoCo steps cost ~1 ms each here) and from 8 states, so differences below ~1
are noise there;
``--antx-episodes`` one 100-step AntX episode per box handling.

Usage::

    python benchmarks/planner_quality.py [--quick] [--antx] [--antx-episodes]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_ramco._io import write_json  # noqa: E402
from torchrl_ramco.envs.eidos import EidosEnv  # noqa: E402
from torchrl_ramco.envs.oracle import EidosOracleEnv  # noqa: E402
from torchrl_ramco.modules.planners.cvar import CVaRPlanner  # noqa: E402
from torchrl_ramco.objectives import GaussianCVaR  # noqa: E402
from torchrl_ramco.optimizers import make_optimizer  # noqa: E402

HORIZON, DISCOUNT = 5, 0.95
BUDGETS = [(500, 5), (200, 5), (100, 10), (50, 20)]
REFERENCE = (200, 100)


def make_planner(
    oracle, n: int, g: int, seed: int = 0, horizon: int = HORIZON, optimizer="cmaes", **settings
):
    """The planner on ``oracle``; ``settings`` (box_handling, solution) are the optimiser's."""
    return CVaRPlanner(
        oracle,
        planning_horizon=horizon,
        optim_steps=g,
        num_candidates=n,
        num_particles=1,
        optimizer=make_optimizer(optimizer, **settings),
        risk_measure=GaussianCVaR(alpha=1.0),
        discount=DISCOUNT,
        generator=torch.Generator().manual_seed(seed),
    )


def start_states(env, num_trajectories: int = 4, times=(0, 5, 20, 39)) -> torch.Tensor:
    """Observations of random-action trajectories of ``env``'s class at fixed times."""
    env.set_seed(123)
    td, out, g = env.reset(), [], torch.Generator().manual_seed(1)
    shape = (num_trajectories, env.action_spec.shape[-1])
    for t in range(max(times) + 1):
        if t in times:
            out.append(td["observation"].clone())
        td = env.step(td.set("action", 2 * torch.rand(shape, generator=g) - 1))["next"]
    return torch.cat(out)


def objective(oracle, obs: torch.Tensor, n: int, g: int, **kw) -> tuple[torch.Tensor, float]:
    """True H-step return of the returned plan per start state, and seconds per state."""
    planner = make_planner(oracle, n, g, **kw)
    t0 = time.perf_counter()
    planner(TensorDict(observation=obs, batch_size=[obs.shape[0]]))
    return planner.last_info["return_mean"].double(), (time.perf_counter() - t0) / obs.shape[0]


def episode(env_fn, oracle, n: int, g: int, seed: int, horizon: int = HORIZON, **kw) -> dict:
    """Return (and AntX forward metres) of one MPC episode of the real env."""
    env = env_fn()
    env.set_seed(seed)
    planner = make_planner(oracle, n, g, seed=seed, horizon=horizon, **kw)
    td, total = env.reset(), 0.0
    x0 = float(td["observation"][..., 0])
    t0 = time.perf_counter()
    for _ in range(100):
        td = env.step(td.set("action", planner(td.clone())["action"]))
        total += float(td["next", "reward"])
        td = td["next"]
    sec = (time.perf_counter() - t0) / 100
    return {"return": total, "forward_m": float(td["observation"][..., 0]) - x0, "s_per_step": sec}


def eidos_rows(quick: bool) -> list[tuple[str, dict]]:
    rows = []
    budgets = BUDGETS[1:2] + BUDGETS[3:] if quick else BUDGETS
    for n, g in budgets:
        for opt in ("cmaes", "sep_cmaes", "cem"):
            for box in ("project", "squash"):
                for sol in ("mean", "best"):
                    kw = dict(optimizer=opt, box_handling=box, solution=sol)
                    rows.append((f"{opt} {n}x{g} {box} {sol}", dict(n=n, g=g, **kw)))
    for n in (1000, 2500):
        for box in ("project", "squash"):
            name, kw = f"random_shooting {n}x1 {box}", dict(box_handling=box)
            rows.append((name, dict(n=n, g=1, optimizer="random_shooting", **kw)))
    return rows


EPISODE_ROWS = [
    ("greedy H=1, cmaes 200x5 project", dict(n=200, g=5, horizon=1, box_handling="project")),
    ("greedy H=1, cmaes 200x5 squash", dict(n=200, g=5, horizon=1)),
    ("cmaes 200x5 project (before)", dict(n=200, g=5, box_handling="project")),
    ("cmaes 500x5 project (before)", dict(n=500, g=5, box_handling="project")),
    ("cmaes 200x5 squash", dict(n=200, g=5)),
    ("cmaes 200x5 squash, no shift", dict(n=200, g=5, shift_warm_start=False)),
    ("cmaes 500x5 squash", dict(n=500, g=5)),
    ("cmaes 100x10 squash", dict(n=100, g=10)),
    ("cmaes 50x20 squash", dict(n=50, g=20)),
    ("sep_cmaes 200x5 squash", dict(n=200, g=5, optimizer="sep_cmaes")),
    ("cem 200x5 project", dict(n=200, g=5, optimizer="cem", box_handling="project")),
    ("cem 200x5 squash", dict(n=200, g=5, optimizer="cem")),
    ("reference cmaes 200x100 squash", dict(n=200, g=100)),
]


def run_eidos(quick: bool) -> dict:
    oracle = EidosOracleEnv(EidosEnv())
    obs = start_states(EidosEnv(batch_size=(4,)))
    ref = torch.stack(
        [objective(oracle, obs, *REFERENCE, box_handling=b)[0] for b in ("project", "squash")]
    ).amax(0)
    ref_mean = float(ref.mean())
    print(f"\n## Eidos-10, true dynamics: objective from {obs.shape[0]} fixed states, H={HORIZON}")
    print(f"reference (best of CMA-ES {REFERENCE[0]}x{REFERENCE[1]}, both box handlings): "
          f"{ref_mean:.3f}\n")  # fmt: skip
    print("| planner | N x G | objective | fraction of reference | ms per state |")
    print("|---|--:|--:|--:|--:|")
    table = []
    for name, kw in eidos_rows(quick):
        value, sec = objective(oracle, obs, kw.pop("n"), kw.pop("g"), **kw)
        frac = float((value / ref).mean())
        table.append({"planner": name, "objective": float(value.mean()), "fraction": frac})
        budget = name.split()[1]
        print(f"| {name} | {budget} | {float(value.mean()):.3f} | {frac:.3f} | {1e3 * sec:.0f} |")

    print("\n## Eidos-10, true dynamics: 100-step MPC episodes (seeds 0, 1)\n")
    print("| planner | return seed 0 | return seed 1 | mean | s per step |")
    print("|---|--:|--:|--:|--:|")
    episodes = []
    rows = EPISODE_ROWS if not quick else EPISODE_ROWS[1:5]
    for name, kw in rows:
        seeds = (0,) if name.startswith("reference") else (0, 1)
        res = [episode(EidosEnv, oracle, seed=s, **dict(kw)) for s in seeds]
        mean = sum(r["return"] for r in res) / len(res)
        sec = sum(r["s_per_step"] for r in res) / len(res)
        cells = [f"{r['return']:.1f}" for r in res] + ([""] if len(res) == 1 else [])
        print(f"| {name} | {' | '.join(cells)} | {mean:.1f} | {sec:.3f} |")
        episodes.append({"planner": name, "returns": [r["return"] for r in res], "mean": mean})
    untrained = untrained_model_episodes() if not quick else []
    return {
        "reference_objective": ref_mean,
        "objective": table,
        "episodes": episodes,
        "untrained_model_episodes": untrained,
    }


def untrained_model_episodes() -> list[float]:
    """Ablation: the demo's planner (H=5, 200x5, M=10, alpha=0.05) on an *untrained* model.

    Eidos' planner knows the true reward, so part of any RAMCO return needs no model at all;
    this is that part at H = 5 (read it against greedy H = 1 and the fitted model's return).
    """
    from torchrl_ramco.envs.model_based import DropoutModelEnv
    from torchrl_ramco.modules.world_model import DropoutWorldModel

    returns = []
    for seed in (0, 1):
        torch.manual_seed(seed)  # the untrained weights
        model_env = DropoutModelEnv.from_env(
            EidosEnv(),
            DropoutWorldModel(10, 10, hidden_sizes=(200, 200)),
            generator=torch.Generator().manual_seed(seed),
        )
        kw = dict(num_particles=10, risk_measure=GaussianCVaR(alpha=0.05))
        planner_kw = dict(planning_horizon=HORIZON, optim_steps=5, num_candidates=200)
        planner = CVaRPlanner(
            model_env, discount=DISCOUNT, generator=torch.Generator().manual_seed(seed),
            **planner_kw, **kw,
        )  # fmt: skip
        env = EidosEnv()
        env.set_seed(seed)
        td, total = env.reset(), 0.0
        for _ in range(100):
            td = env.step(td.set("action", planner(td.clone())["action"]))
            total += float(td["next", "reward"])
            td = td["next"]
        returns.append(total)
    print(f"\nuntrained model, H={HORIZON}, 200x5, M=10, alpha=0.05 (seeds 0, 1): "
          f"{returns[0]:.1f}, {returns[1]:.1f}")  # fmt: skip
    return returns


def run_antx(episodes: bool) -> dict:
    from torchrl_ramco.envs.antx import AntXEnv
    from torchrl_ramco.envs.oracle import AntXOracleEnv

    oracle = AntXOracleEnv(AntXEnv())
    obs = start_states(AntXEnv(batch_size=(4,), num_threads=1), times=(0, 10))
    print(f"\n## AntX, true dynamics: objective from {obs.shape[0]} fixed states, H={HORIZON}\n")
    print("| planner | N x G | objective | ms per state |")
    print("|---|--:|--:|--:|")
    table = []
    rows = [
        ("cmaes 200x5 project", dict(n=200, g=5, box_handling="project")),
        ("cmaes 200x5 squash", dict(n=200, g=5)),
        ("cmaes 50x20 squash", dict(n=50, g=20)),
        ("long cmaes 200x30 project", dict(n=200, g=30, box_handling="project")),
        ("long cmaes 200x30 squash", dict(n=200, g=30)),
        ("long cmaes 200x30 squash best", dict(n=200, g=30, solution="best")),
    ]
    for name, kw in rows:
        n, g = kw.pop("n"), kw.pop("g")
        value, sec = objective(oracle, obs, n, g, **kw)
        table.append({"planner": name, "objective": float(value.mean())})
        print(f"| {name} | {n}x{g} | {float(value.mean()):.3f} | {1e3 * sec:.0f} |")
    out = {"objective": table}
    if episodes:
        print("\n## AntX, true dynamics: one 100-step MPC episode (seed 0)\n")
        print("| planner | return | forward m | s per step |")
        print("|---|--:|--:|--:|")
        out["episodes"] = []
        for box in ("project", "squash"):
            r = episode(AntXEnv, oracle, 200, 5, seed=0, box_handling=box)
            print(f"| cmaes 200x5 {box} | {r['return']:.1f} | {r['forward_m']:.1f} | "
                  f"{r['s_per_step']:.2f} |")  # fmt: skip
            out["episodes"].append({"planner": f"cmaes 200x5 {box}", **r})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer rows (a smoke run)")
    parser.add_argument("--antx", action="store_true", help="add the AntX objective rows")
    parser.add_argument("--antx-episodes", action="store_true", help="and AntX episodes")
    parser.add_argument("--threads", type=int, default=1)
    default_out = Path(__file__).parent / "results" / "planner_quality.json"
    parser.add_argument("--out", default=str(default_out))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "threads": args.threads,
        "eidos10": run_eidos(args.quick),
    }
    if args.antx or args.antx_episodes:
        results["antx"] = run_antx(args.antx_episodes)
    if not args.quick:
        write_json(args.out, results)
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
