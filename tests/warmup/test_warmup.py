import io

import pytest
import torch
from torchrl.envs import GymEnv

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.trainers.protocols import WarmupAgentProtocol
from torchrl_ramco.warmup.base import WARMUP_AGENTS, WarmupAgent, make_warmup_agent

TINY = {
    "random": {"frames_per_batch": 40},
    "sac": {
        "hidden_sizes": [16],
        "batch_size": 16,
        "init_random_frames": 40,
        "frames_per_batch": 40,
        "utd_ratio": 0.25,
    },
    "ppo": {"hidden_sizes": [16], "frames_per_batch": 40, "num_epochs": 2, "minibatch_size": 20},
    "ddpg": {
        "hidden_sizes": [16],
        "batch_size": 16,
        "init_random_frames": 40,
        "frames_per_batch": 40,
        "utd_ratio": 0.25,
    },
}
KEYS = [
    "observation",
    "action",
    "done",
    "terminated",
    "truncated",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
]


def pendulum():
    return GymEnv("Pendulum-v1")


def eidos(batch_size=()):
    return EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, batch_size=batch_size)


def agent(name, env=None, seed=0, **overrides):
    return make_warmup_agent(name, env or pendulum(), seed=seed, **{**TINY[name], **overrides})


def params(a):
    return torch.cat([p.detach().flatten().clone() for p in a.loss_module.parameters()])


@pytest.mark.parametrize("name", ["random", "sac", "ppo", "ddpg"])
@pytest.mark.parametrize(
    "make_env", [pendulum, eidos, lambda: eidos((2,))], ids=["pend", "eidos", "eidos2"]
)
def test_collect_returns_every_transition(name, make_env):
    env = make_env()
    a = agent(name, env)
    data = a.collect(100, progress=False)  # 2 full batches of 40 and a remainder of 20
    assert data.batch_size == torch.Size([100])
    assert a.frames == 100
    for key in KEYS:
        assert key in data.keys(True, True), key
    assert not {"loc", "scale", "sample_log_prob", "action_log_prob", "collector"} & set(
        data.keys()
    )
    assert env.action_spec_unbatched.is_in(data["action"])
    assert torch.isfinite(data["next", "reward"]).all()
    # the shared env is still usable: the collector must not close it
    assert env.rollout(3).batch_size[-1] == 3


def test_episode_returns_match_rewards():
    a = agent("random", eidos((2,)))
    data = a.collect(400, progress=False)  # 2 envs x 200 steps: 4 episodes of 100 steps
    assert len(a.episode_returns) == 4
    # batches are (env, time) blocks of frames_per_batch frames; rebuild each env's reward stream
    reward = data["next", "reward"].reshape(-1, 2, 20)  # (batch, env, time)
    per_env = reward.permute(1, 0, 2).reshape(2, 200).double()
    expected = sorted(per_env.reshape(2, 2, 100).sum(-1).flatten().tolist())
    assert sorted(a.episode_returns) == pytest.approx(expected, rel=1e-9)


def test_episode_returns_with_remainder_collector():
    a = agent("random", eidos(), frames_per_batch=120)
    # 2 batches of 120 (episodes end at 100 and 200, 40 steps cut), then a new collector's
    # reset and a remainder of 110 frames (one full episode)
    reward = a.collect(350, progress=False)["next", "reward"].double().flatten()
    expected = [reward[:100].sum(), reward[100:200].sum(), reward[240:340].sum()]
    assert a.episode_returns == pytest.approx([float(r) for r in expected], rel=1e-9)


@pytest.mark.parametrize("name", ["sac", "ppo", "ddpg"])
def test_deterministic_policy_in_spec_and_repeatable(name):
    env = eidos()
    a = agent(name, env)
    a.collect(80, progress=False)
    from tensordict import TensorDict

    obs = 100 * torch.randn(5, 3, 4, generator=torch.Generator().manual_seed(0))
    td = TensorDict({"observation": obs}, [5, 3])
    first = a.policy(td.clone())["action"]
    assert first.shape == (5, 3, 2)
    assert env.action_spec_unbatched.is_in(first)
    torch.testing.assert_close(a.policy(td.clone())["action"], first, rtol=0, atol=0)
    assert not first.requires_grad
    assert a.has_policy


def test_random_policy_is_uniform_and_flagged():
    a = agent("random", eidos())
    assert not a.has_policy
    from tensordict import TensorDict

    actions = a.policy(TensorDict({"observation": torch.zeros(4000, 4)}, [4000]))["action"]
    assert actions.abs().max() <= 1
    assert actions.mean().abs() < 0.05 and (actions.var() - 1 / 3).abs() < 0.03  # U(-1, 1)
    assert a.update(None) == {"real_frames": 0.0}


@pytest.mark.parametrize("name", ["sac", "ppo", "ddpg"])
def test_losses_finite_and_parameters_updated(name):
    a = agent(name)
    before = params(a)
    policy_before = a.policy(pendulum().reset())["action"]
    a.collect(120, progress=False)
    assert a.last_losses and all(torch.isfinite(torch.tensor(v)) for v in a.last_losses.values())
    expected = {
        "sac": {"loss_actor", "loss_qvalue", "loss_alpha"},
        "ppo": {"loss_objective"},
        "ddpg": {"loss_actor", "loss_value"},
    }
    assert expected[name] <= set(a.last_losses)
    assert not torch.equal(params(a), before)
    assert a.num_updates > 0
    # the deterministic policy shares the trained actor's weights
    assert not torch.equal(a.policy(pendulum().reset())["action"], policy_before)


def test_sac_update_extends_buffer_and_trains():
    a = agent("sac")
    a.collect(80, progress=False)
    planner_data = agent("random", seed=1).collect(30, progress=False)
    before, n_updates = params(a), a.num_updates
    out = a.update(planner_data, num_updates=5, progress=False)
    assert len(a.replay_buffer) == 110
    assert a.num_updates == n_updates + 5 and out["num_updates"] == 5
    assert out["real_frames"] == 0 and a.last_update_transitions is None
    assert not torch.equal(params(a), before)
    assert a.update(planner_data, num_updates=0, progress=False)["num_updates"] == 0
    assert len(a.replay_buffer) == 140


def test_ppo_update_uses_own_rollouts_only_when_allowed():
    a = agent("ppo")
    a.collect(40, progress=False)
    planner_data = agent("random", seed=1).collect(30, progress=False)
    before = params(a)
    assert a.update(planner_data, progress=False) == {"real_frames": 0.0}
    assert torch.equal(params(a), before) and a.frames == 40
    b = agent("ppo", update_frames=40)
    b.collect(40, progress=False)
    assert b.update(planner_data, num_updates=0, progress=False) == {"real_frames": 0.0}
    out = b.update(planner_data, progress=False)
    assert out["real_frames"] == 40 and b.frames == 80
    assert b.last_update_transitions.batch_size == torch.Size([40])
    with pytest.raises(ValueError, match="num_updates"):
        b.update(planner_data, num_updates=3)


@pytest.mark.parametrize("name", ["random", "sac", "ppo", "ddpg"])
def test_state_dict_round_trip_continues_identically(name):
    a = agent(name, eidos())
    a.collect(80, progress=False)
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = agent(name, eidos(), seed=123)  # different seed: everything must come from the state
    b.load_state_dict(torch.load(buffer, weights_only=False))
    obs = torch.randn(7, 4, generator=torch.Generator().manual_seed(1))
    from tensordict import TensorDict

    if a.has_policy:
        td = TensorDict({"observation": obs}, [7])
        assert torch.equal(a.policy(td.clone())["action"], b.policy(td.clone())["action"])
    if name == "sac":
        assert len(b.replay_buffer) == len(a.replay_buffer) == 80
    assert (b.frames, b.episode_returns) == (a.frames, a.episode_returns)
    next_a, next_b = a.collect(80, progress=False), b.collect(80, progress=False)
    assert (next_a == next_b).all()
    if name != "random":
        assert torch.equal(params(a), params(b))


@pytest.mark.parametrize("name", ["random", "sac", "ppo", "ddpg"])
def test_same_seed_same_data_and_global_rng_untouched(name):
    env = eidos()  # (EidosEnv's constructor itself draws from the global RNG)
    state = torch.get_rng_state()
    a = agent(name, env, seed=7)
    first = a.collect(80, progress=False)
    a.update(first, progress=False)
    assert torch.equal(torch.get_rng_state(), state)
    torch.rand(3)  # moving the global RNG must not matter either
    second = agent(name, eidos(), seed=7).collect(80, progress=False)
    assert (first == second).all()
    other = agent(name, eidos(), seed=8).collect(80, progress=False)
    assert not torch.equal(first["action"], other["action"])


def test_unknown_and_invalid_hyperparameters():
    with pytest.raises(TypeError, match="learning_rate"):
        make_warmup_agent("sac", pendulum(), learning_rate=1e-3)
    with pytest.raises(TypeError, match="utd_ratio"):
        make_warmup_agent("ppo", pendulum(), utd_ratio=1.0)
    with pytest.raises(
        ValueError, match="unknown warm-up agent 'td3': valid choices are 'ddpg', 'ppo', "
    ):
        make_warmup_agent("td3", pendulum())
    with pytest.raises(ValueError, match="lr"):
        make_warmup_agent("sac", pendulum(), lr=-1.0)
    with pytest.raises(ValueError, match="gamma"):
        make_warmup_agent("ppo", pendulum(), gamma=1.5)
    with pytest.raises(ValueError, match="hidden_sizes"):
        make_warmup_agent("ppo", pendulum(), hidden_sizes=[])
    with pytest.raises(ValueError, match="frames_per_batch"):
        make_warmup_agent("random", eidos((2,)), frames_per_batch=3)
    with pytest.raises(ValueError, match="num_frames"):
        make_warmup_agent("random", eidos((2,)), frames_per_batch=4).collect(5)
    assert isinstance(make_warmup_agent("random", pendulum()), WarmupAgent)


@pytest.mark.slow
def test_sac_beats_random_on_pendulum():
    # Pendulum-v1 returns per 200-step episode: a uniform-random policy averages about -1200
    # (std about 250 over episodes); SAC typically reaches -150 to -400 within 5-10k steps.
    # Requiring the mean of the last 5 SAC episodes to exceed -800 is > 3 standard errors of
    # a 5-episode random mean above -1200, yet far below what a working SAC reaches.
    a = make_warmup_agent(
        "sac", pendulum(), seed=0, init_random_frames=1000, frames_per_batch=200, batch_size=128
    )
    a.collect(8000, progress=False)
    r = agent("random", pendulum(), frames_per_batch=1000)
    r.collect(2000, progress=False)
    sac_last = sum(a.episode_returns[-5:]) / 5
    random_mean = sum(r.episode_returns) / len(r.episode_returns)
    assert sac_last > -800 and sac_last > random_mean + 300, (sac_last, random_mean)


def _saved_bytes(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.tell()


def test_sac_checkpoint_scales_with_filled_rows_not_capacity():
    small = agent("sac", eidos(), buffer_size=200)
    huge = agent("sac", eidos(), buffer_size=200_000)
    for a in (small, huge):
        a.collect(80, progress=False)
    # A full-capacity storage of 200k rows would be ~100x the 80 filled rows.
    assert _saved_bytes(huge.state_dict()) < 1.2 * _saved_bytes(small.state_dict())
    fewer = agent("sac", eidos(), buffer_size=200_000)
    fewer.collect(40, progress=False)
    rows_40 = _saved_bytes(fewer.state_dict()["replay_buffer"])
    rows_80 = _saved_bytes(huge.state_dict()["replay_buffer"])
    # 40 more filled rows add their own bytes (and nothing else) to the file.
    forty_rows = huge.replay_buffer[:40].bytes()
    assert 0.9 * forty_rows < rows_80 - rows_40 < 1.2 * forty_rows
    # The restored buffer holds the same rows, cursor and capacity.
    restored = agent("sac", eidos(), seed=5, buffer_size=200_000)
    restored.load_state_dict(huge.state_dict())
    assert len(restored.replay_buffer) == 80
    assert (restored.replay_buffer[:80] == huge.replay_buffer[:80]).all()
    assert restored.replay_buffer._writer._cursor == huge.replay_buffer._writer._cursor
    assert restored.replay_buffer.storage.max_size == 200_000


def test_sac_wrapped_buffer_round_trip_keeps_storage_order():
    a = agent("sac", eidos(), buffer_size=60)
    a.collect(80, progress=False)  # wrapped: cursor 20 of 60
    b = agent("sac", eidos(), seed=9, buffer_size=60)
    b.load_state_dict(a.state_dict())
    assert len(b.replay_buffer) == 60
    assert (b.replay_buffer[:60] == a.replay_buffer[:60]).all()
    assert b.replay_buffer._writer._cursor == a.replay_buffer._writer._cursor == 20
    data = a.collect(20, progress=False)
    b.collect(20, progress=False)
    assert data.numel() == 20 and (b.replay_buffer[:60] == a.replay_buffer[:60]).all()


@pytest.mark.parametrize("name, ok, bad", [("ppo", [None, 0], [5, 1]), ("sac", [None, 0, 5], [-1])])
def test_check_num_updates_before_any_work(name, ok, bad):
    cls = WARMUP_AGENTS.get(name)
    for value in ok:
        cls.check_num_updates(value)
    for value in bad:
        with pytest.raises(ValueError, match="num_updates"):
            cls.check_num_updates(value)


def test_registry_holds_every_agent_and_the_base_imports_none():
    import ast
    import inspect

    from torchrl_ramco.warmup import DDPGWarmup, PPOWarmup, RandomWarmup, SACWarmup, base

    assert WARMUP_AGENTS.names() == ("ddpg", "ppo", "random", "sac")
    agents = [("ddpg", DDPGWarmup), ("ppo", PPOWarmup), ("random", RandomWarmup)]
    for name, cls in [*agents, ("sac", SACWarmup)]:
        assert WARMUP_AGENTS.get(name) is cls and WARMUP_AGENTS.name_of(cls) == name
    # Each agent module registers itself; the base module imports no subclass (docstring
    # examples aside), neither its module nor the package that imports them all.
    tree = ast.parse(inspect.getsource(base))
    imported = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    forbidden = {"torchrl_ramco.warmup"} | {
        c.__module__ for c in (DDPGWarmup, PPOWarmup, RandomWarmup, SACWarmup)
    }
    assert not [m for m in imported if m in forbidden], imported


@pytest.mark.parametrize("name", ["random", "sac", "ppo", "ddpg"])
def test_every_agent_implements_the_trainer_protocol(name):
    a = agent(name, eidos())
    assert isinstance(a, WarmupAgentProtocol)
    assert a.last_losses == {} and a.last_update_transitions is None


@pytest.mark.parametrize(
    "name, kwargs, match",
    [
        ("sac", {"tau": 1.5}, r"tau must be a float in \[0, 1\], got 1.5"),
        ("sac", {"init_random_frames": -1}, "init_random_frames must be an int >= 0"),
        ("sac", {"utd_ratio": 0}, r"utd_ratio must be a float > 0, got 0"),
        ("ppo", {"entropy_coeff": -0.1}, "entropy_coeff must be a float >= 0"),
        ("ppo", {"update_frames": 3}, r"update_frames \(3\) must be a multiple"),
        ("ppo", {"num_epochs": True}, "num_epochs must be an int >= 1, got True"),
        ("ppo", {"hidden_sizes": [16, 0]}, "hidden_sizes must be a sequence of ints >= 1"),
        ("random", {"device": "banana"}, "device 'banana' is not usable here"),
        ("ddpg", {"sigma_end": 0.5}, r"sigma_end must be a float in \[0, 0.1\], got 0.5"),
        ("ddpg", {"lr_critic": 0}, "lr_critic must be a float > 0, got 0"),
    ],
)
def test_invalid_hyperparameters_name_the_argument(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        agent(name, eidos((2,)), **kwargs)


@pytest.mark.parametrize("name", ["sac", "ppo", "ddpg"])
def test_streamed_steps_learn_as_collector_batches(name):
    """One step at a time (the model-free loop) learns on the schedule of whole batches.

    The agents count frames, not collector batches: streaming 80 single steps takes the same
    number of gradient steps as collecting 80 frames in batches of 40, and ends with as many
    frames still to learn from (none).
    """
    batched, streamed = agent(name, eidos()), agent(name, eidos())
    batched.collect(80, progress=False)
    streamed.stream(80)
    assert streamed.num_updates == batched.num_updates > 0
    streamed.stream(20)  # half a batch: kept, not learned from yet
    assert streamed.num_updates == batched.num_updates
    streamed.stream(20)
    assert streamed.num_updates > batched.num_updates
    streamed.close_stream()


def test_ppo_stream_cut_marks_the_last_kept_step_done():
    """A stream closed mid-episode ends PPO's pending batch there (GAE does not run on)."""
    a = agent("ppo", eidos())
    data = a.stream(10)
    a.close_stream()
    pending = a.state_dict()["pending"]
    assert pending.shape == (1, 10)
    assert bool(pending["next", "done"][0, -1]) and bool(pending["next", "truncated"][0, -1])
    assert not bool(pending["next", "done"][0, :-1].any())
    assert not bool(data["next", "done"].any())  # the caller's data are left as they were


# ------------------------------------------------------------------ one update, right way
SMALL_LR = {"sac": {"lr": 1e-4}, "ddpg": {"lr_actor": 1e-4, "lr_critic": 1e-4}}


def _total_loss(a, state, batch, generator_state, terms):
    """The optimised loss of ``a`` at parameters ``state`` on ``batch``, with fixed draws."""
    a.loss_module.load_state_dict(state)
    a.generator.set_state(generator_state)
    with torch.no_grad(), a.rng_scope():
        td = a.loss_module(batch)
    return float(sum(td[key] for key in terms))


@pytest.mark.parametrize("name", ["sac", "ddpg"])
def test_one_off_policy_update_lowers_its_loss_on_a_fixed_batch(name):
    """One gradient step of the agent's own update (``gradient_steps``) on one fixed batch.

    With a small step, the loss must fall: ``L(theta_1) < L(theta_0)`` on the same batch and
    the same draws (the agent's generator restored). A sign-flipped term, a maximising
    optimiser or a missing ``backward`` fails here; "parameters changed" does not catch them.
    """
    import copy

    a = agent(name, init_random_frames=1000, **SMALL_LR[name])  # no update while collecting
    a.collect(80, progress=False)
    assert a.num_updates == 0
    with a.rng_scope():
        batch = a.replay_buffer.sample()
    before = copy.deepcopy(a.loss_module.state_dict())
    draws = a.generator.get_state()
    a.gradient_steps(1, sample=lambda: batch)
    after = copy.deepcopy(a.loss_module.state_dict())
    terms = type(a).OPTIMISED_TERMS
    loss0 = _total_loss(a, before, batch, draws, terms)
    loss1 = _total_loss(a, after, batch, draws, terms)
    assert loss1 < loss0 - 1e-6 * abs(loss0), (name, loss0, loss1)


def test_one_ppo_update_lowers_its_loss_on_a_fixed_batch():
    """One PPO epoch of one minibatch (the whole on-policy batch): the clipped loss falls."""
    import copy

    from torchrl_ramco.warmup.ppo import _LOSS_KEYS

    a = agent("ppo", lr=1e-4, num_epochs=1, minibatch_size=40, frames_per_batch=40)
    seen = {}
    learn = a._learn_pending

    def spy():
        seen["batch"] = torch.cat(a._pending, dim=-1).clone()
        seen["before"] = copy.deepcopy(a.loss_module.state_dict())
        learn()

    a._learn_pending = spy
    a.collect(40, progress=False)
    assert a.num_updates == 1
    after = copy.deepcopy(a.loss_module.state_dict())
    a.loss_module.load_state_dict(seen["before"])
    with torch.no_grad():
        batch = a.advantage(seen["batch"]).reshape(-1)  # GAE with the critic the step used
    draws = a.generator.get_state()
    loss0 = _total_loss(a, seen["before"], batch, draws, _LOSS_KEYS)
    loss1 = _total_loss(a, after, batch, draws, _LOSS_KEYS)
    assert loss1 < loss0 - 1e-6 * abs(loss0), (loss0, loss1)
