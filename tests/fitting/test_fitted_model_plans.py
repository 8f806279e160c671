"""A fitted world model plans better than the same model untrained (fast)."""

from __future__ import annotations

import pytest
import torch

from torchrl_ramco import CVaRPlanner, DropoutModelEnv, DropoutWorldModel, EidosEnv, GaussianCVaR
from torchrl_ramco.envs.oracle import EidosOracleEnv
from torchrl_ramco.fitting.fit import fit_world_model

#: A small Eidos: 20-dim state, 4-dim action, 64 hidden units, 20-step episodes.
EIDOS = {"state_dim": 20, "action_dim": 4, "hidden_dim": 64, "max_steps": 20}
SEEDS = (0, 1, 2)


def _planned_return(model_env, seed, horizon=5, episodes=3):
    """Mean return of ``episodes`` parallel real episodes of the planner on ``model_env``."""
    env = EidosEnv(**EIDOS, batch_size=(episodes,))
    env.set_seed(seed)
    planner = CVaRPlanner(
        model_env, planning_horizon=horizon, optim_steps=3, num_candidates=64, num_particles=5,
        risk_measure=GaussianCVaR(alpha=1.0), generator=torch.Generator().manual_seed(seed),
    )  # fmt: skip
    rollout = env.rollout(EIDOS["max_steps"], planner, break_when_any_done=False)
    return rollout["next", "reward"].sum(-2).mean().item()


@pytest.fixture(scope="module")
def random_data():
    env = EidosEnv(**EIDOS, batch_size=(50,))
    env.set_seed(0)
    return env.rollout(EIDOS["max_steps"], break_when_any_done=False).reshape(-1)  # 1000 rows


def test_fitted_model_plans_better_than_the_untrained_one(random_data):
    """Same planner, same start states, the model fitted on 1000 random steps or not at all.

    The planner is given Eidos' reward; only the model's next states differ. Measured
    (3 seeds): untrained 13.0, 3.9, 13.6; fitted 15.0, 15.2, 14.6; the planner on the true
    dynamics 15.1, 15.1, 14.6. The bar: the fitted model beats the untrained one on every
    seed, by 2 on average over the seeds, and reaches 95 % of the true dynamics. A fit that
    does not learn (a flipped sign, a frozen optimiser, a normaliser never fitted) stays at
    the untrained level.
    """
    ref = EidosEnv(**EIDOS)
    fitted, untrained, oracle = [], [], []
    for seed in SEEDS:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            model = DropoutWorldModel(20, 4, hidden_sizes=(64, 64))
            blank = DropoutWorldModel(20, 4, hidden_sizes=(64, 64))
        blank.load_state_dict(model.state_dict())  # the same initial weights, never fitted
        fit_world_model(model, random_data, epochs=20, batch_size=64, lr=3e-3, progress=False,
                        generator=torch.Generator().manual_seed(seed))  # fmt: skip
        fitted.append(_planned_return(DropoutModelEnv.from_env(ref, model), 10 + seed))
        untrained.append(_planned_return(DropoutModelEnv.from_env(ref, blank), 10 + seed))
        oracle.append(_planned_return(EidosOracleEnv(ref), 10 + seed))
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    assert all(f > u for f, u in zip(fitted, untrained)), (fitted, untrained)
    assert mean(fitted) >= mean(untrained) + 2.0, (fitted, untrained)
    assert mean(fitted) >= 0.95 * mean(oracle), (fitted, oracle)
