import doctest
import math

import pytest
import torch
from torchrl.envs.utils import check_env_specs

import torchrl_ramco.envs._eidos_world as eidos_world_module
import torchrl_ramco.envs.eidos as eidos_module
from torchrl_ramco.envs.eidos import EidosEnv

SMALL = {"state_dim": 6, "action_dim": 3, "hidden_dim": 32}


def _random_actions(env: EidosEnv, generator: torch.Generator) -> torch.Tensor:
    shape = (*env.batch_size, env.action_dim)
    return torch.rand(shape, generator=generator) * 2 - 1


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"batch_size": (4,)},
        {"batch_size": (2, 3)},
        {"batch_size": (4,), "observation_dim": 2},
        {"batch_size": (4,), "state_snr_db": 30.0, "observation_snr_db": 20.0, "reward_snr_db": 10},
        {"observation_snr_db": None},
    ],
    ids=["unbatched", "batched", "batched-2d", "pomdp", "noisy", "noise-free"],
)
def test_check_env_specs(kwargs):
    env = EidosEnv(**SMALL, **kwargs)
    check_env_specs(env, seed=0)
    td = env.rollout(5)
    assert td["next", "observation"].shape == (*env.batch_size, 5, env.observation_dim)
    assert td["action"].abs().max() <= 1


def test_default_world_is_the_original_size():
    env = EidosEnv()
    w = env.world
    assert (env.state_dim, env.action_dim, env.observation_dim) == (10, 10, 10)
    assert w.dynamics_w1.shape == (20, 512) and w.dynamics_w2.shape == (512, 512)
    assert w.dynamics_w3.shape == (512, 10) and w.reward_w1.shape == (20, 512)
    assert w.reward_w2.shape == (512, 1) and w.dynamics_w1.dtype == torch.float32
    # Glorot-uniform: bounded by sqrt(6 / (fan_in + fan_out)), variance limit^2 / 3.
    limit = math.sqrt(6 / (512 + 512))
    assert w.dynamics_w2.abs().max() <= limit
    assert w.dynamics_w2.var().item() == pytest.approx(limit**2 / 3, rel=0.02)
    assert sorted(w.obs_index.tolist()) == list(range(10))  # a permutation of all dims


def test_truncated_after_max_steps_never_terminated():
    env = EidosEnv(**SMALL, max_steps=7, batch_size=(3,))
    td = env.rollout(20, break_when_any_done=False)
    truncated = td["next", "truncated"].squeeze(-1)
    assert truncated[:, [6, 13]].all() and truncated.sum() == 3 * 2
    assert not td["next", "terminated"].any()
    assert torch.equal(td["next", "done"], td["next", "truncated"])


def test_partial_reset_only_touches_masked_episodes():
    env = EidosEnv(**SMALL, max_steps=5, batch_size=(4,))
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", _random_actions(env, g)))["next"]
    before = env.true_state
    mask = torch.tensor([[True], [False], [True], [False]])
    td = env.reset(td.set("_reset", mask))
    after = env.true_state
    assert torch.equal(after[1::2], before[1::2])
    assert not torch.equal(after[0::2], before[0::2])
    assert after.abs().max() <= 1
    truncated = []
    for _ in range(2):
        td = env.step(td.set("action", _random_actions(env, g)))["next"]
        truncated.append(td["truncated"].squeeze(-1))
    # The two untouched episodes reach max_steps = 5 two steps after the reset; the others do not.
    assert truncated[-1].tolist() == [False, True, False, True]
    assert not truncated[0].any()


def test_partial_step_mask_freezes_unstepped_episodes():
    env = EidosEnv(**SMALL, batch_size=(3,))
    td = env.reset()
    before = env.true_state
    td.set("action", torch.zeros(3, SMALL["action_dim"]))
    td.set("_step", torch.tensor([True, False, True]))
    env.step(td)
    after = env.true_state
    assert torch.equal(after[1], before[1]) and not torch.equal(after[0], before[0])


def _world_tensors(env):
    return {k: v.clone() for k, v in env.world.state_dict().items()}


def test_world_seed_names_one_world():
    a = _world_tensors(EidosEnv(**SMALL, world_seed=3))
    torch.manual_seed(123)  # the world must not read the global RNG
    b = _world_tensors(EidosEnv(**SMALL, world_seed=3, batch_size=(5,)))
    c = _world_tensors(EidosEnv(**SMALL, world_seed=4))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert all(not torch.equal(a[k], c[k]) for k in a if k.endswith(("w1", "w2", "w3")))


def test_episode_seed_is_separate_from_world_and_repeatable():
    def run(seed):
        env = EidosEnv(**SMALL, batch_size=(2,), state_snr_db=20.0)
        env.set_seed(seed)
        g = torch.Generator().manual_seed(0)
        td, obs = env.reset(), []
        for _ in range(5):
            td = env.step(td.set("action", _random_actions(env, g)))["next"]
            obs.append(td["observation"])
        return torch.stack(obs)

    assert torch.equal(run(1), run(1))
    assert not torch.equal(run(1), run(2))


def _mean_snr_db(signal, noise):
    # Noise power is scaled per vector, so the mean per-vector ratio is 10^(-SNR/10).
    ratio = noise.pow(2).mean(-1) / signal.pow(2).mean(-1)
    return -10 * math.log10(ratio.mean().item())


def _noisy_transitions(steps=20, batch=256, **noise):
    env = EidosEnv(state_dim=10, action_dim=10, hidden_dim=64, batch_size=(batch,), **noise)
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    rows = []
    for _ in range(steps):
        state = env.true_state
        action = _random_actions(env, g)
        td = env.step(td.set("action", action))["next"]
        clean_next, clean_reward = env.world.step(state, action)
        rows.append((clean_next, env.true_state, clean_reward, td["reward"], td["observation"]))
    return env, [torch.cat(x) for x in zip(*rows)]


def test_measured_snr_matches_requested():
    # Tolerances are ~3.5 standard errors of the mean of 5120 chi2_k / k ratios (k = 10 or 1).
    env, (clean_next, next_state, clean_r, r, obs) = _noisy_transitions(
        state_snr_db=25.0, observation_snr_db=15.0, reward_snr_db=20.0
    )
    assert _mean_snr_db(clean_next, next_state - clean_next) == pytest.approx(25.0, abs=0.1)
    observed = env.world.observe(next_state)
    assert _mean_snr_db(observed, obs - observed) == pytest.approx(15.0, abs=0.1)
    assert _mean_snr_db(clean_r, r - clean_r) == pytest.approx(20.0, abs=0.3)
    # Per vector, not per batch: small and large signals see the same SNR.
    small = observed.pow(2).mean(-1) < observed.pow(2).mean(-1).median()
    for part in (small, ~small):
        assert _mean_snr_db(observed[part], (obs - observed)[part]) == pytest.approx(15.0, abs=0.15)


def test_no_noise_means_exact_transitions():
    _, (clean_next, next_state, clean_r, r, _) = _noisy_transitions(
        steps=3, batch=8, observation_snr_db=None
    )
    assert torch.equal(clean_next, next_state) and torch.equal(clean_r, r)


@pytest.mark.parametrize("state_dim", [10, 100, 1000])
def test_trajectories_neither_explode_nor_collapse(state_dim):
    """Per-dim spread over 64 episodes after 25 random-action steps.

    Explosion is impossible: the output layer reads tanh units in [-1, 1], so
    |s'_i| <= ||W3[:, i]||_1 for every state. Collapse: linearising tanh, a Glorot layer
    (fan_in -> fan_out) scales the variance of i.i.d. inputs by 2 fan_in / (fan_in + fan_out),
    so the per-dim state variance follows v' = c3 (c1 v + c1a) with c1 = 2d / (d + a + h),
    c1a = (a / 3) 2 / (d + a + h) (uniform actions, variance 1/3), c3 = 2h / (h + d) and a gain 1
    for the h -> h layer. Since c1 c3 = 4dh / ((d + a + h)(h + d)) < 1 (AM-GM), v converges to
    v* = c3 c1a / (1 - c1 c3) > 0: the random actions keep the state alive and the contraction
    keeps it bounded. tanh only shrinks (|tanh x| <= |x|), so the spread sits a bit below
    sqrt(v*); the original code's 0.12-0.19 fits this.
    """
    d, a, h = state_dim, 10, 512
    env = EidosEnv(state_dim=d, observation_snr_db=None, batch_size=(64,))
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(25):
        td = env.step(td.set("action", _random_actions(env, g)))["next"]
    state = env.true_state
    assert torch.isfinite(state).all()
    assert (state.abs() <= env.world.dynamics_w3.abs().sum(0)).all()
    c1, c1a, c3 = 2 * d / (d + a + h), (a / 3) * 2 / (d + a + h), 2 * h / (h + d)
    predicted_std = math.sqrt(c3 * c1a / (1 - c1 * c3))
    spread = state.std(0)
    assert 0.4 * predicted_std < spread.mean() < 1.5 * predicted_std
    assert spread.min() > 0.1 * predicted_std
    # It forgets s0 (the spread of s0 = clip(N(0, 1), -1, 1) is ~0.8, larger than predicted_std).
    assert spread.mean() < 0.5


def test_reward_fn_reproduces_env_reward():
    env = EidosEnv(**SMALL, batch_size=(5,), observation_snr_db=None, state_snr_db=30.0)
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    steps = []
    for _ in range(4):
        td.set("action", _random_actions(env, g))
        out = env.step(td)
        # Same-shaped inputs run the same GEMMs, so the reward is reproduced bit for bit.
        r = env.reward_fn(out["observation"], out["action"], out["next", "observation"])
        assert torch.equal(r, out["next", "reward"])
        steps.append(out.clone())
        td = out["next"].exclude("reward")
    traj = torch.stack(steps, dim=1)
    r = env.reward_fn(traj["observation"], traj["action"], traj["next", "observation"])
    assert r.shape == (5, 4, 1)
    torch.testing.assert_close(r, traj["next", "reward"])
    # Pure and differentiable: no env state is read, gradients reach the inputs.
    obs = traj["observation"].clone().requires_grad_()
    env.reward_fn(obs, traj["action"], traj["next", "observation"]).sum().backward()
    assert torch.isfinite(obs.grad).all() and obs.grad.abs().sum() > 0
    # The permutation matters: the unpermuted observation is not the state.
    assert not torch.equal(env.world.obs_index, torch.arange(env.state_dim))


def test_reward_fn_refuses_where_not_computable():
    pomdp = EidosEnv(**SMALL, observation_dim=4)
    td = pomdp.rollout(2)
    with pytest.raises(NotImplementedError, match="observes 4 of 6"):
        pomdp.reward_fn(td["observation"], td["action"], td["next", "observation"])
    noisy = EidosEnv(**SMALL, reward_snr_db=30.0)
    td = noisy.rollout(2)
    with pytest.raises(NotImplementedError, match="reward_snr_db"):
        noisy.reward_fn(td["observation"], td["action"], td["next", "observation"])


@pytest.mark.parametrize(
    ("kwargs", "exact"),
    [
        ({"observation_snr_db": None}, True),
        ({"observation_snr_db": None, "state_snr_db": 30.0}, True),  # process noise: still exact
        ({}, False),  # the default 60 dB observation noise: an approximation
        ({"observation_snr_db": None, "reward_snr_db": 30.0}, False),
        ({"observation_snr_db": None, "observation_dim": 4}, False),
    ],
    ids=["noise-free", "state-noise", "default-obs-noise", "reward-noise", "pomdp"],
)
def test_reward_fn_is_exact_flag_matches_behaviour(kwargs, exact):
    env = EidosEnv(**SMALL, batch_size=(5,), **kwargs)
    assert env.reward_fn_is_exact is exact
    env.set_seed(1)
    td = env.rollout(3)
    try:
        r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
    except NotImplementedError:
        assert not exact
        return
    if exact:
        torch.testing.assert_close(r, td["next", "reward"])
    else:
        # 60 dB: the reward of the noisy observation, close to the env's but not equal to it
        assert not torch.equal(r, td["next", "reward"])
        torch.testing.assert_close(r, td["next", "reward"], rtol=0, atol=0.05)


def test_reward_fn_checks_shapes_naming_the_argument():
    env = EidosEnv(**SMALL, observation_snr_db=None)
    obs, act = torch.zeros(2, 6), torch.zeros(2, 3)
    with pytest.raises(ValueError, match="observation must have shape"):
        env.reward_fn(torch.zeros(2, 5), act, obs)
    with pytest.raises(ValueError, match="action must have shape"):
        env.reward_fn(obs, torch.zeros(2, 4), obs)
    with pytest.raises(ValueError, match="next_observation must have shape"):
        env.reward_fn(obs, act, torch.zeros(2, 7))
    with pytest.raises(ValueError, match="observation must have shape"):
        env.reward_fn(torch.tensor(0.0), act, obs)


def test_actions_are_clipped_to_the_box():
    env = EidosEnv(**SMALL, batch_size=(4,), observation_snr_db=None)
    g = torch.Generator().manual_seed(0)
    big = (torch.rand(4, 3, generator=g) * 2 - 1) * 5  # mostly out of [-1, 1]
    outs = []
    for action in (big, big.clamp(-1, 1)):
        env.set_seed(0)
        td = env.reset()
        state = env.true_state
        td.set("action", action)
        outs.append(env.step(td))
        expected_state, expected_r = env.world.step(state, big.clamp(-1, 1))
        torch.testing.assert_close(env.true_state, expected_state)
        torch.testing.assert_close(outs[-1]["next", "reward"], expected_r)
    assert torch.equal(outs[0]["next", "observation"], outs[1]["next", "observation"])
    assert torch.equal(outs[0]["next", "reward"], outs[1]["next", "reward"])
    assert torch.equal(outs[0]["action"], big)  # the tensordict keeps the action as given
    r = env.reward_fn(outs[0]["observation"], big, outs[0]["next", "observation"])
    torch.testing.assert_close(r, outs[0]["next", "reward"])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"state_dim": 0}, "state_dim"),
        ({"action_dim": -1}, "action_dim"),
        ({"hidden_dim": 0}, "hidden_dim"),
        ({"observation_dim": 0}, "observation_dim"),
        ({"observation_dim": 11}, "observation_dim"),
        ({"max_steps": 0}, "max_steps"),
        ({"batch_size": (-1,)}, "batch_size"),
        ({"batch_size": (4, 0)}, "batch_size"),
        ({"device": "no_such_device"}, "device"),
        ({"state_snr_db": float("inf")}, "state_snr_db"),
        ({"observation_snr_db": float("nan")}, "observation_snr_db"),
        ({"reward_snr_db": "high"}, "reward_snr_db"),
        ({"world_seed": 1.5}, "world_seed"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, name):
    with pytest.raises(ValueError, match=name):
        EidosEnv(**kwargs)


def test_to_keeps_hidden_state_and_specs():
    env = EidosEnv(**SMALL, batch_size=(2,))
    env.reset()
    state = env.true_state
    assert env.to("cpu") is env and torch.equal(env.true_state, state)
    check_env_specs(env, seed=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_world_matches_cpu_world():
    cpu, cuda = EidosEnv(**SMALL), EidosEnv(**SMALL, device="cuda", batch_size=(8,))
    for k, v in _world_tensors(cpu).items():
        assert torch.equal(v, _world_tensors(cuda)[k].cpu())
    check_env_specs(cuda, seed=0)
    assert cuda.rollout(3)["next", "observation"].device.type == "cuda"


@pytest.mark.parametrize("module", [eidos_module, eidos_world_module])
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
