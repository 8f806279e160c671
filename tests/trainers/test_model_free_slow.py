"""Learning checks of the model-free baselines: SAC and DDPG on Pendulum-v1, PPO on Eidos-10.

Each runs the recipe as a user would (``python recipes/baselines.py algo=... env=gym
env.id=Pendulum-v1``) with TorchRL's SOTA defaults (``conf/algo/<algo>.yaml``); the only
override is a random warm-up of 1000 steps for SAC and DDPG (their 25000 exceed the budget).
Each test states its budget and threshold (``docs/baselines.md`` quotes them) and prints its
wall time (about 15 minutes on 2 CPU cores at most; no test asserts a time). Pendulum-v1's
episodes are 200 steps; random actions score about -1370 and zero actions -1130 here, a
swung-up and balanced pendulum about -150.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from support.recipe_runs import episodes, results, run_recipe

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "baselines.py"
PENDULUM = ["env=gym", "env.id=Pendulum-v1", "logger=none", "progress=false"]
#: Issue 11: SAC and DDPG must average at least this over their last 5 episodes ...
MIN_RETURN_LAST_5 = -400.0
#: ... and PPO (on Eidos-10) must beat the best trivial controller by this much (last 3 episodes).
PPO_MIN_GAIN = 6.0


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
def test_ppo_beats_the_trivial_controllers_on_eidos(tmp_path):
    """PPO at ``experiment=quick`` on Eidos-10 (10,000 real steps): last 3 episodes beat the
    better of the zero action and random actions (both measured in the run) by 6.

    On Pendulum PPO does not beat the zero action within 5e4 steps (last 10 episodes -1165
    against about -1130, measured twice): a bar there cannot tell a learner from a policy that
    outputs zero, so PPO is checked where it learns within a test's budget. Measured (seeds
    0-2): last 3 episodes 13.1, 12.9, 12.1 against the best trivial controller's 0.2, -0.1,
    -0.1 (3 episodes each), 37-58 s per run.
    """
    run_recipe(RECIPE, ["algo=ppo", "experiment=quick", "logger=none", "hydra.run.dir=run"],
               tmp_path, timeout=900)  # fmt: skip
    res = results(tmp_path / "run")
    trivial = max(res["eval"][name]["return_mean"] for name in ("random", "zero"))
    print(f"ppo: last 3 {res['return_mean_last']:.1f}, best trivial {trivial:.1f}")
    assert res["last_k"] == 3
    assert res["return_mean_last"] >= trivial + PPO_MIN_GAIN, (res["return_mean_last"], trivial)
