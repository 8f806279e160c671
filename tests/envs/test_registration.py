import importlib.util
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

from torchrl_ramco.envs import registration
from torchrl_ramco.envs.eidos import EidosEnv

SMALL = {"state_dim": 5, "action_dim": 3, "hidden_dim": 16}
HAS_ANTX = importlib.util.find_spec("torchrl_ramco.envs.antx") is not None


def test_ids_are_registered_once():
    assert registration.EIDOS_ID in gymnasium.registry
    assert registration.ANTX_ID in gymnasium.registry
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # re-registering would warn "Overriding environment"
        registration.register_gymnasium_envs()


def test_gymnasium_make_passes_env_checker():
    env = gymnasium.make(registration.EIDOS_ID, **SMALL, observation_dim=4)
    assert env.observation_space.shape == (4,) and env.action_space.shape == (3,)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the Box(-inf, inf) observation space warns
        check_env(env.unwrapped, skip_render_check=True)


def test_gymnasium_env_has_the_same_dynamics_as_eidos_env():
    genv = gymnasium.make(registration.EIDOS_ID, **SMALL, max_steps=6)
    tenv = EidosEnv(**SMALL, max_steps=6)
    obs, _ = genv.reset(seed=7)
    tenv.set_seed(7)
    td = tenv.reset()
    np.testing.assert_array_equal(obs, td["observation"].numpy())
    rng = np.random.default_rng(0)
    for t in range(6):
        action = rng.uniform(-1, 1, size=3).astype(np.float32)
        obs, reward, terminated, truncated, _ = genv.step(action)
        nxt = tenv.step(td.set("action", torch.from_numpy(action)))["next"]
        np.testing.assert_array_equal(obs, nxt["observation"].numpy())
        assert reward == nxt["reward"].item() and not terminated
        assert truncated == (t == 5)
        td = nxt.exclude("reward")


@pytest.mark.parametrize(
    "env_name",
    [registration.EIDOS_ID, f"{registration.__name__}:{registration.EIDOS_ID}"],
    ids=["registered", "module-prefix"],
)
def test_torchrl_gym_env_reaches_eidos(env_name):
    env = GymEnv(env_name, **SMALL)
    check_env_specs(env, seed=0)
    td = env.rollout(100)
    assert td["next", "truncated"][-1].item() and not td["next", "done"][:-1].any()
    assert td["next", "observation"].shape == (100, 5)


def test_wrapper_rejects_batched_envs():
    with pytest.raises(ValueError, match="unbatched"):
        registration.TorchRLGymnasiumEnv(EidosEnv(**SMALL, batch_size=(2,)))


@pytest.mark.skipif(not HAS_ANTX, reason="torchrl_ramco.envs.antx not written yet")
def test_gymnasium_make_reaches_antx():
    env = gymnasium.make(registration.ANTX_ID)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (29,) and env.action_space.shape == (8,)
    obs, reward, terminated, truncated, _ = env.step(np.zeros(8, dtype=np.float32))
    assert obs.shape == (29,) and np.isfinite(reward) and not terminated and not truncated
