import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_ramco.envs._antx_model import antx_model
from torchrl_ramco.envs.antx import (
    DT,
    AntXEnv,
    antx_flip_termination,
    antx_reward,
    gymnasium_antx,
    torso_up,
)


@pytest.fixture(scope="module")
def gym_env():
    # gymnasium's MuJoCo envs import imageio (the gymnasium[mujoco] extra)
    pytest.importorskip("imageio", reason="needs gymnasium[mujoco] for the Ant-v5 reference")
    env = gymnasium_antx()
    yield env
    env.close()


def _actions(seed, steps, shape=()):
    # beyond [-1, 1] on purpose: MuJoCo clamps the control, the cost sees the raw action
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.3, 1.3, size=(steps, *shape, 8)).astype(np.float32)


@pytest.mark.parametrize("batch_size", [(), (3,), (2, 2)])
def test_check_env_specs(batch_size):
    check_env_specs(AntXEnv(batch_size=batch_size, num_threads=1), seed=0)


def test_check_env_specs_float64_two_threads():
    check_env_specs(AntXEnv(batch_size=(4,), num_threads=2, dtype=torch.float64), seed=0)


def test_model_is_antx():
    m = antx_model()
    assert np.all(m.geom_friction == [1.0, 1.0, 0.5])
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and m.opt.timestep == 0.01
    assert np.all(m.actuator_gear[:, 0] == 150.0)
    env = AntXEnv()
    assert env.dt == pytest.approx(0.2) and env.mujoco_version


def test_rollout_truncates_never_terminates_no_implicit_frame_skip():
    env = AntXEnv(batch_size=(2,), max_steps=5)
    env.set_seed(0)
    td = env.rollout(12, break_when_any_done=False)
    truncated = td["next", "truncated"].squeeze(-1)
    # truncation exactly every 5 env steps shows TorchRL does not repeat steps
    expected = torch.tensor([False] * 4 + [True] + [False] * 4 + [True] + [False] * 2)
    assert (truncated == expected).all()
    assert (td["next", "done"] == td["next", "truncated"]).all()
    assert not td["next", "terminated"].any()


def test_partial_reset():
    env = AntXEnv(batch_size=(3,), num_threads=1, max_steps=5)
    env.set_seed(1)
    td = env.reset()
    for a in _actions(0, 4, (3,)):
        td = env.step(td.set("action", torch.from_numpy(a)))["next"].clone()
    before = td["observation"].clone()
    td.set("_reset", torch.tensor([[True], [False], [True]]))
    out = env.reset(td)
    assert torch.equal(out["observation"][1], before[1])
    assert not torch.equal(out["observation"][0], before[0])
    assert not out["done"].any()
    # the reset ones restart near the initial pose and their episode clock restarts
    qpos0 = torch.from_numpy(antx_model().qpos0).float()
    assert (out["observation"][[0, 2], :15] - qpos0).abs().max() <= 0.1 + 1e-6
    nxt = env.step(out.set("action", torch.zeros(3, 8)))["next"]
    assert nxt["truncated"].squeeze(-1).tolist() == [False, True, False]
    # the physics of the env that was not reset went on from where it was
    assert not torch.equal(nxt["observation"][1], before[1])


def test_first_partial_reset_initialises_every_sim_with_noise():
    partial = AntXEnv(batch_size=(3,), num_threads=1)
    full = AntXEnv(batch_size=(3,), num_threads=1)
    partial.set_seed(4)
    full.set_seed(4)
    td = TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, batch_size=[3])
    partial.reset(td)
    ref = full.reset()
    # every sim got the first reset's noise (the same draws as a full reset), none bare qpos0
    state = partial._observe()  # the hidden sims, not what TorchRL merged into the output
    assert torch.equal(state, ref["observation"])
    qpos0 = torch.from_numpy(antx_model().qpos0).float()
    assert ((state[:, :15] - qpos0).abs().amax(-1) > 0).all()
    zero = TensorDict({"action": torch.zeros(3, 8)}, batch_size=[3])
    nxt = partial.step(ref.clone().update(zero))["next", "observation"]
    expected = full.step(ref.clone().update(zero))["next", "observation"]
    assert torch.equal(nxt, expected)


def test_seeding_matches_gymnasium_reset(gym_env):
    env = AntXEnv(dtype=torch.float64)
    for seed in (0, 7):
        env.set_seed(seed)
        obs, _ = gym_env.reset(seed=seed)
        assert np.array_equal(env.reset()["observation"].numpy(), obs)
    env.set_seed(0)
    first = env.reset()["observation"]
    env.set_seed(1)
    assert not torch.equal(first, env.reset()["observation"])


def _gym_rollout(gym_env, qpos, qvel, actions):
    gym_env.reset(seed=0)
    gym_env.unwrapped.set_state(qpos, qvel)
    obs = [np.concatenate([qpos, qvel])]
    rewards, info = [], []
    for a in actions:
        o, r, term, trunc, i = gym_env.step(a.astype(np.float64))
        assert not term
        obs.append(o)
        rewards.append(r)
        info.append(i)
    return np.stack(obs), np.array(rewards), info


def test_bit_exact_against_gymnasium(gym_env):
    env = AntXEnv(dtype=torch.float64)
    env.set_seed(3)
    td = env.reset()
    start = td["observation"].numpy()
    actions = _actions(1, 20)
    ours_obs, ours_rew = [start], []
    for a in actions:
        td = env.step(td.set("action", torch.from_numpy(a)))["next"].clone()
        ours_obs.append(td["observation"].numpy())
        ours_rew.append(td["reward"].item())
    gym_obs, gym_rew, info = _gym_rollout(gym_env, start[:15], start[15:], actions)
    assert np.array_equal(np.stack(ours_obs), gym_obs)
    # reward: gymnasium's survive and control terms, forward term from qpos[0] (see AntXEnv)
    forward = (gym_obs[1:, 0] - gym_obs[:-1, 0]) / gym_env.unwrapped.dt
    survive_ctrl = np.array([i["reward_survive"] + i["reward_ctrl"] for i in info])
    np.testing.assert_allclose(ours_rew, forward + survive_ctrl, rtol=0, atol=1e-12)
    # gymnasium's own forward term uses the torso xpos at the last RK4 stage: close, not equal
    x_velocity = np.array([i["x_velocity"] for i in info])
    np.testing.assert_allclose(ours_rew, x_velocity + survive_ctrl, rtol=0, atol=0.05)
    np.testing.assert_allclose(gym_rew, x_velocity + survive_ctrl, rtol=0, atol=1e-12)


@pytest.mark.parametrize("num_threads", [1, 2])
def test_batch_equals_single_gymnasium_envs(gym_env, num_threads):
    env = AntXEnv(batch_size=(3,), num_threads=num_threads, dtype=torch.float64)
    env.set_seed(5)
    td = env.reset()
    start = td["observation"].numpy().copy()
    actions = _actions(2, 8, (3,))
    traj = [start]
    for a in actions:
        td = env.step(td.set("action", torch.from_numpy(a)))["next"].clone()
        traj.append(td["observation"].numpy())
    traj = np.stack(traj)
    for i in range(3):
        gym_obs, _, _ = _gym_rollout(gym_env, start[i, :15], start[i, 15:], actions[:, i])
        assert np.array_equal(traj[:, i], gym_obs)


def test_float32_is_cast_of_float64_physics():
    trajs = []
    for dtype in (torch.float32, torch.float64):
        env = AntXEnv(batch_size=(2,), dtype=dtype)
        env.set_seed(0)
        td = env.reset()
        for a in _actions(4, 5, (2,)):
            td = env.step(td.set("action", torch.from_numpy(a)))["next"].clone()
        trajs.append(td["observation"])
    assert trajs[0].dtype == torch.float32
    assert torch.equal(trajs[0], trajs[1].float())


def test_reward_fn_equals_env_reward_and_is_differentiable():
    env = AntXEnv(batch_size=(4,))
    env.set_seed(2)
    td = env.rollout(6)
    r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
    assert r.shape == (4, 6, 1)
    assert torch.equal(r, td["next", "reward"])
    obs = td["observation"].clone().requires_grad_()
    act = td["action"].clone().requires_grad_()
    nxt = td["next", "observation"].clone().requires_grad_()
    antx_reward(obs, act, nxt).sum().backward()
    assert torch.allclose(act.grad, -act.detach())
    assert torch.allclose(nxt.grad[..., 0], torch.full((4, 6), 1 / DT))
    assert torch.allclose(obs.grad[..., 0], torch.full((4, 6), -1 / DT))
    assert not nxt.grad[..., 1:].any()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"batch_size": (0,)}, "batch_size"),
        ({"batch_size": (-2,)}, "batch_size"),
        ({"num_threads": 0}, "num_threads"),
        ({"num_threads": 1.5}, "num_threads"),
        ({"num_threads": 2.0}, "num_threads"),
        ({"num_threads": True}, "num_threads"),
        ({"max_steps": 0}, "max_steps"),
        ({"reset_noise_scale": float("nan")}, "reset_noise_scale"),
        ({"dtype": torch.int64}, "dtype"),
        ({"device": "not_a_device"}, "device"),
        ({"batch_size": ("a",)}, "batch_size"),
    ],
)
def test_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AntXEnv(**kwargs)


def test_reward_fn_bad_shapes():
    with pytest.raises(ValueError, match="action"):
        antx_reward(torch.zeros(29), torch.zeros(7), torch.zeros(29))
    with pytest.raises(ValueError, match="observation"):
        antx_reward(torch.zeros(28), torch.zeros(8), torch.zeros(29))


def test_flip_steps_count_the_steps_with_the_torso_upside_down():
    env = AntXEnv(batch_size=(2,), num_threads=1)
    env.set_seed(0)
    episodes = env.rollout(4, break_when_any_done=False)
    assert env.flip_steps(episodes).tolist() == [0.0, 0.0]  # a few random steps from rest
    flipped = episodes["next", "observation"].clone()
    flipped[1, 2:, 3:7] = torch.tensor([0.0, 0.6, 0.8, 0.0])  # 180 degrees about (0.6, 0.8, 0)
    flipped[0, 3, 3:7] = torch.tensor([0.8, 0.6, 0.0, 0.0])  # tilted 74 degrees: not flipped
    episodes["next", "observation"] = flipped
    assert env.flip_steps(episodes).tolist() == [0.0, 2.0]
    assert torso_up(flipped[0, 3]).item() == pytest.approx(0.28)
    # the same rule as an imagined termination (a planning prior, world_model.model_env)
    ended = antx_flip_termination(None, None, flipped)
    assert ended.shape == (2, 4, 1) and ended.squeeze(-1).sum(-1).tolist() == [0, 2]
