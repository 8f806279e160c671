"""Oracle model envs: specs, batch-unlocked steps, equality with the real env, planner smoke."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_ramco.envs import AntXEnv, AntXOracleEnv, EidosEnv, EidosOracleEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.objectives import GaussianCVaR

KINDS = ("eidos", "antx")


def make_real(kind, batch_size=(), dtype=torch.float32):
    if kind == "eidos":
        return EidosEnv(
            state_dim=4, action_dim=3, hidden_dim=16, observation_snr_db=None, batch_size=batch_size
        )
    return AntXEnv(batch_size=batch_size, num_threads=1, dtype=dtype)


def make_oracle(real):
    if isinstance(real, EidosEnv):
        return EidosOracleEnv(real)
    return AntXOracleEnv(real, num_threads=1)


def real_start(real, seed=0):
    real.set_seed(seed)
    return real.reset()


def start_rows(kind, shape, seed=0):
    """Observations of ``prod(shape)`` real resets, as a ``shape`` tensordict."""
    real = make_real(kind, batch_size=(int(torch.Size(shape).numel()),))
    obs = real_start(real, seed)["observation"]
    return TensorDict(observation=obs.reshape(*shape, -1), batch_size=shape)


def random_action(oracle, shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    dim = oracle.action_spec.shape[-1]
    return (2 * torch.rand(*shape, dim, generator=g) - 1).to(oracle.action_spec.dtype)


@pytest.mark.parametrize("kind", KINDS)
def test_check_env_specs(kind):
    oracle = make_oracle(make_real(kind))
    # reset needs an observation: check_env_specs rolls out from the given tensordict instead
    check_env_specs(oracle, tensordict=oracle.reset(start_rows(kind, (2,))))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("shape", [(3,), (2, 4)])
def test_batch_unlocked_step(kind, shape):
    oracle = make_oracle(make_real(kind))
    assert not oracle.batch_locked and oracle.batch_size == torch.Size(())
    td = oracle.reset(start_rows(kind, shape))
    obs_dim = oracle.observation_spec["observation"].shape[-1]
    nxt = oracle.step(td.set("action", random_action(oracle, shape)))["next"]
    assert nxt.batch_size == torch.Size(shape)
    assert nxt["observation"].shape == (*shape, obs_dim)
    assert nxt["reward"].shape == (*shape, 1)
    assert nxt["observation"].dtype == oracle.observation_spec["observation"].dtype
    assert nxt["reward"].dtype == oracle.reward_spec.dtype
    assert oracle.observation_spec["observation"].is_in(nxt["observation"])
    assert oracle.reward_spec.is_in(nxt["reward"])
    for key in ("done", "terminated", "truncated"):
        assert nxt[key].shape == (*shape, 1) and not nxt[key].any()


@pytest.mark.parametrize("kind", KINDS)
def test_rollout_never_resets(kind):
    oracle = make_oracle(make_real(kind))
    start = oracle.reset(start_rows(kind, (3,)))
    roll = oracle.rollout(5, auto_reset=False, tensordict=start)
    assert roll.batch_size == (3, 5)
    assert not roll["next", "done"].any() and not roll["done"].any()
    # each step continues from the previous one's next observation: no reset in between
    torch.testing.assert_close(
        roll["observation"][:, 1:], roll["next", "observation"][:, :-1], rtol=0, atol=0
    )
    torch.testing.assert_close(roll["observation"][:, 0], start["observation"], rtol=0, atol=0)


def assert_steps_match(real, num_steps, **tolerance):
    """From the real env's states, ``num_steps`` oracle steps equal the real env's steps."""
    oracle = make_oracle(real)
    td = real_start(real)
    for t in range(num_steps):
        action = random_action(oracle, (4,), seed=t)
        nxt = real.step(td.clone().set("action", action))["next"]
        imagined = oracle.step(oracle.reset(td).set("action", action))["next"]
        torch.testing.assert_close(imagined["observation"], nxt["observation"], **tolerance)
        torch.testing.assert_close(imagined["reward"], nxt["reward"], **tolerance)
        td = nxt.exclude("reward")


def test_eidos_step_matches_real_env():
    assert_steps_match(make_real("eidos", batch_size=(4,)), 3)


def test_antx_step_from_reset_matches_real_env():
    for dtype in (torch.float64, torch.float32):
        real = make_real("antx", batch_size=(4,), dtype=dtype)
        oracle = make_oracle(real)
        td = real_start(real)
        action = 1.5 * random_action(oracle, (4,))  # outside the box: MuJoCo clamps the control
        nxt = real.step(td.clone().set("action", action))["next"]
        imagined = oracle.step(oracle.reset(td).set("action", action))["next"]
        if dtype == torch.float64:
            assert torch.equal(imagined["observation"], nxt["observation"])
            assert torch.equal(imagined["reward"], nxt["reward"])
        else:  # the oracle starts from the float32-rounded state, the real env from float64
            torch.testing.assert_close(
                imagined["observation"], nxt["observation"], rtol=0, atol=1e-4
            )
            torch.testing.assert_close(imagined["reward"], nxt["reward"], rtol=0, atol=1e-4)


def test_antx_step_mid_episode_matches_real_env():
    # qacc_warmstart is not in the observation: later steps agree to the solver's tolerance
    assert_steps_match(
        make_real("antx", batch_size=(4,), dtype=torch.float64), 5, rtol=0, atol=1e-9
    )


def test_antx_batch_prefix_matches_fresh_batch():
    real = make_real("antx")
    cached, fresh = make_oracle(real), make_oracle(real)
    big = cached.reset(start_rows("antx", (6,)))
    cached.step(big.set("action", random_action(cached, (6,), seed=1)))
    small = cached.reset(start_rows("antx", (2,), seed=3))
    small.set("action", random_action(cached, (2,), seed=2))
    got = cached.step(small.clone())["next", "observation"]
    assert cached._batch.nsim == 6  # the 6-row batch served the 2-row call
    torch.testing.assert_close(
        got, fresh.step(small.clone())["next", "observation"], rtol=0, atol=0
    )


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="every state dim observed"):
        EidosOracleEnv(EidosEnv(state_dim=4, action_dim=2, observation_dim=3, hidden_dim=8))
    antx, eidos = make_real("antx"), make_real("eidos")
    with pytest.raises(ValueError, match="must be an EidosEnv"):
        EidosOracleEnv(antx)
    with pytest.raises(ValueError, match="must be an AntXEnv"):
        AntXOracleEnv(eidos)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="num_threads"):
            AntXOracleEnv(antx, num_threads=bad)
    for oracle in (make_oracle(antx), make_oracle(eidos)):
        with pytest.raises(ValueError, match="needs a tensordict with the observation entries"):
            oracle.reset()
        with pytest.raises(ValueError, match="needs a tensordict with the observation entries"):
            oracle.reset(TensorDict(other=torch.zeros(2, 1), batch_size=(2,)))


@pytest.mark.parametrize("kind", KINDS)
def test_cvar_planner_runs_on_oracle(kind):
    real = make_real(kind)
    oracle = make_oracle(real)
    planner = CVaRPlanner(
        oracle,
        planning_horizon=2,
        optim_steps=2,
        num_candidates=6,
        num_particles=2,
        risk_measure=GaussianCVaR(alpha=0.5),
        generator=torch.Generator().manual_seed(0),
    )
    action = planner(real_start(real))["action"]
    assert action.shape == real.action_spec.shape
    assert oracle.action_spec.is_in(action) and real.action_spec.is_in(action)
    assert torch.isfinite(planner.last_info["return_mean"]).all()


def test_eidos_oracle_draws_the_envs_process_noise_per_row():
    """``process_noise=True``: each row draws EidosEnv's state noise (RMS = signal RMS / SNR)."""
    env = EidosEnv(state_dim=8, action_dim=2, hidden_dim=16, state_snr_db=20.0,
                   observation_snr_db=None)  # fmt: skip
    quiet = EidosOracleEnv(env)
    noisy = EidosOracleEnv(env, process_noise=True, generator=torch.Generator().manual_seed(0))
    start = env.reset().select("observation").expand(4000).clone()
    action = torch.full((4000, 2), 0.3)
    exact = quiet.step(quiet.reset(start).set("action", action))["next", "observation"]
    drawn = noisy.step(noisy.reset(start).set("action", action))["next", "observation"]
    assert torch.equal(exact[0], exact[-1])  # deterministic without the option
    noise = drawn - exact
    assert not torch.equal(drawn[0], drawn[1])  # every row its own draw
    rms = float(exact[0].pow(2).mean().sqrt())
    # 20 dB: noise RMS = signal RMS / 10
    assert float(noise.pow(2).mean().sqrt()) == pytest.approx(0.1 * rms, rel=0.03)
    assert float(noise.mean(0).abs().max()) < 0.01 * rms  # zero mean (4000 rows)
    again = EidosOracleEnv(env, process_noise=True, generator=torch.Generator().manual_seed(0))
    same = again.step(again.reset(start).set("action", action))["next", "observation"]
    assert torch.equal(same, drawn)  # the generator decides the draws


def test_eidos_oracle_process_noise_needs_state_noise_to_matter():
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=8, observation_snr_db=None)
    oracle = EidosOracleEnv(env, process_noise=True)
    assert oracle.noise_factor is None  # no state noise in this env: nothing to draw
    with pytest.raises(ValueError, match="generator must be None or a torch.Generator"):
        EidosOracleEnv(env, process_noise=True, generator=0)
    with pytest.raises(ValueError, match="process_noise"):
        EidosOracleEnv(env, process_noise="yes")
