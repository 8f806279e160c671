"""Bad input to the package's envs and planners gets a ValueError naming it."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.envs.oracle import EidosOracleEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner


def _envs():
    return {
        "EidosEnv": lambda: EidosEnv(state_dim=4, action_dim=10, hidden_dim=8, batch_size=(2,)),
        "AntXEnv": lambda: AntXEnv(batch_size=(2,), num_threads=1),
        "GymTaskEnv": lambda: GymTaskEnv("Pendulum-v1", max_steps=5),
    }


def _bad_actions(shape: torch.Size) -> dict[str, tuple[torch.Tensor, str]]:
    nan = torch.zeros(shape)
    nan.view(-1)[0] = math.nan
    inf = torch.zeros(shape)
    inf.view(-1)[-1] = math.inf
    return {
        "wrong action_dim": (torch.zeros(*shape[:-1], 3), "must have shape"),
        "integer dtype": (torch.zeros(shape, dtype=torch.long), "floating-point"),
        "NaN": (nan, "non-finite"),
        "infinity": (inf, "non-finite"),
    }


@pytest.mark.parametrize("name", sorted(_envs()))
@pytest.mark.parametrize("case", ["wrong action_dim", "integer dtype", "NaN", "infinity"])
def test_step_rejects_a_bad_action_naming_it(name, case):
    env = _envs()[name]()
    td = env.reset()
    shape = env.action_spec.shape
    action, words = _bad_actions(shape)[case]
    td["action"] = action
    with pytest.raises(ValueError, match=rf"step: the action .*{words}") as info:
        env.step(td)
    assert str(tuple(shape)) in str(info.value)


@pytest.mark.parametrize("name", sorted(_envs()))
def test_step_accepts_a_good_action(name):
    env = _envs()[name]()
    td = env.reset()
    td["action"] = env.action_spec.zero()
    out = env.step(td)["next"]
    assert torch.isfinite(out["observation"]).all()


def test_antx_nan_action_never_reaches_mujoco():
    env = AntXEnv(num_threads=1)
    td = env.reset()
    before = env._ctrl.copy()
    td["action"] = torch.full((8,), math.nan)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(td)
    assert (env._ctrl == before).all()


def test_antx_step_before_reset_is_refused():
    env = AntXEnv(num_threads=1)
    td = TensorDict({"action": torch.zeros(8)}, batch_size=())
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(td)


def test_eidos_nan_action_leaves_the_hidden_state_alone():
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=8)
    td = env.reset()
    state = env._true_state.clone()
    td["action"] = torch.tensor([0.0, math.nan])
    with pytest.raises(ValueError, match="non-finite"):
        env.step(td)
    assert torch.equal(env._true_state, state)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_planner_rejects_a_non_finite_observation_naming_it(bad):
    env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8)
    planner = CVaRPlanner(
        EidosOracleEnv(env), planning_horizon=2, optim_steps=1, num_candidates=4,
        num_particles=1, generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    td = env.reset()
    td["observation"][1] = bad
    with pytest.raises(ValueError, match=r"observation 'observation' has 1 non-finite"):
        planner(td)
    assert planner.num_fallbacks == 0
