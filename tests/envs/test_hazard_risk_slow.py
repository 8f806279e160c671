"""The hazard Eidos at its defaults: the CVaR level changes what the true-dynamics planner does.

The planner on the true dynamics (``EidosOracleEnv`` drawing the env's process noise per
particle) plans over the same M noisy futures for every candidate; the mean objective
(alpha = 1) accepts plans whose noise may carry the state into the hazard, CVaR_0.05 refuses
them. Slow: two alphas x 20 parallel episodes of 100 steps at N = 100, G = 3, M = 10.
"""

import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.oracle import EidosOracleEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.objectives import GaussianCVaR
from torchrl_ramco.trainers.rollout import controlled_rollouts

CONF = Path(__file__).resolve().parents[2] / "conf" / "env" / "eidos_hazard.yaml"
EPISODES = 20


def _entered(alpha: float, seed: int = 1) -> tuple[int, float]:
    """Episodes (of ``EPISODES``) that enter the hazard at least once, and the mean return."""
    kwargs = {k: v for k, v in OmegaConf.to_container(OmegaConf.load(CONF)).items() if k != "name"}
    kwargs["batch_size"] = (EPISODES,)
    env = EidosEnv(**kwargs)
    env.set_seed(seed)
    oracle = EidosOracleEnv(
        EidosEnv(**{**kwargs, "batch_size": ()}),
        process_noise=True,
        generator=torch.Generator().manual_seed(seed + 1),
    )
    planner = CVaRPlanner(
        oracle, planning_horizon=5, optim_steps=3, num_candidates=100, num_particles=10,
        risk_measure=GaussianCVaR(alpha=alpha), discount=0.95,
        generator=torch.Generator().manual_seed(seed + 2),
    )  # fmt: skip
    rollouts, _ = controlled_rollouts(env, planner, EPISODES, max_steps=env.max_steps,
                                      progress=False)  # fmt: skip
    steps = env.hazard_steps(rollouts)
    returns = rollouts["next", "reward"].sum((-2, -1))
    return int((steps > 0).sum()), float(returns.mean())


def _one_sided_fisher(k1: int, k2: int, n: int) -> float:
    """P(at least ``k1`` of the ``k1 + k2`` entries in the first of two groups of ``n``)."""
    total = k1 + k2
    denom = math.comb(2 * n, total)
    return sum(math.comb(n, k) * math.comb(n, total - k) for k in range(k1, total + 1)) / denom


@pytest.mark.slow
def test_cvar_enters_the_hazard_less_often_than_the_mean_on_the_true_dynamics():
    mean_entered, mean_return = _entered(1.0)
    cvar_entered, cvar_return = _entered(0.05)
    print(f"alpha 1: {mean_entered}/{EPISODES} entered, return {mean_return:.2f}; "
          f"alpha 0.05: {cvar_entered}/{EPISODES}, return {cvar_return:.2f}")  # fmt: skip
    assert mean_entered >= 0.2 * EPISODES  # the mean objective is tempted, and enters
    assert cvar_entered <= mean_entered / 2
    assert _one_sided_fisher(mean_entered, cvar_entered, EPISODES) < 0.05  # beyond binomial noise
