"""Learning checks of the model-free baselines on gymnasium Pendulum-v1 (issue 11, slow).

Each runs the recipe as a user would (``python recipes/baselines.py algo=... env=gym
env.id=Pendulum-v1``) with TorchRL's SOTA defaults (``conf/algo/<algo>.yaml``); the only
override is a random warm-up of 1000 steps for SAC and DDPG (their 25000 exceed the budget).
Each test states its budget and threshold (``docs/baselines.md`` quotes them); each must finish
within 15 minutes on 2 CPU cores. Pendulum-v1's episodes are 200 steps; random actions score
about -1370 and zero actions -1130 here, a swung-up and balanced pendulum about -150.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from recipe_runs import episodes, results, run_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "baselines.py"
PENDULUM = ["env=gym", "env.id=Pendulum-v1", "logger=none", "progress=false"]
#: Issue 11: SAC and DDPG must average at least this over their last 5 episodes ...
MIN_RETURN_LAST_5 = -400.0
#: ... and PPO must improve its mean return by at least this (last 10 vs first 10 episodes).
PPO_MIN_IMPROVEMENT = 300.0


def _train_returns(tmp_path, args, budget):
    start = time.monotonic()
    run_recipe(RECIPE, [*args, *PENDULUM, f"total_frames={budget}", "hydra.run.dir=run"],
               tmp_path, timeout=900)  # fmt: skip
    folder = tmp_path / "run"
    assert results(folder)["real_steps"] == budget
    returns = [float(r["return"]) for r in episodes(folder) if r["phase"] != "eval"]
    assert len(returns) == budget // 200
    return returns, time.monotonic() - start


@pytest.mark.slow
@pytest.mark.parametrize("algo, budget", [("sac", 10_000), ("ddpg", 15_000)])
def test_off_policy_learner_balances_pendulum(tmp_path, algo, budget):
    """SAC within 10,000 real steps, DDPG within 15,000: last 5 episodes >= -400.

    Measured (seed 0, 2 idle cores): SAC last 5 -76 after 10,000 steps (190 s), DDPG -103
    after 15,000 (276 s).
    """
    returns, seconds = _train_returns(tmp_path, [f"algo={algo}", "algo.init_random_frames=1000"],
                                      budget)  # fmt: skip
    last = sum(returns[-5:]) / 5
    print(f"{algo}: last 5 episodes {last:.0f} after {budget} steps, {seconds:.0f} s")
    assert last >= MIN_RETURN_LAST_5, (algo, last, returns)


@pytest.mark.slow
def test_ppo_improves_on_pendulum(tmp_path):
    """PPO within 50,000 real steps: last 10 episodes >= first 10 + 300.

    TorchRL's ppo_mujoco.py settings unchanged (batches of 2048, 10 epochs of 64, lr 3e-4
    annealed, gamma 0.99, no observation normalisation). Measured (seed 0): first 10
    -1572, last 10 -1164 (+408), 137 s; PPO is far from solving Pendulum at this budget (its
    best batches average about -1020), as the paper's PPO is far from solving AntX and Eidos
    at 8e4 steps.
    """
    returns, seconds = _train_returns(tmp_path, ["algo=ppo"], 50_000)
    first, last = sum(returns[:10]) / 10, sum(returns[-10:]) / 10
    print(f"ppo: first 10 {first:.0f}, last 10 {last:.0f}, {seconds:.0f} s")
    assert last - first >= PPO_MIN_IMPROVEMENT, (first, last)
