import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import check_env_specs
from torchrl.modules import ValueOperator
from torchrl.modules.planners import CEMPlanner, MPPIPlanner
from torchrl.objectives.value import TDLambdaEstimator

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.planners.imagination import ExpectedStepEnv, ParticleEnv
from torchrl_ramco.modules.world_model import DropoutWorldModel

OBS, ACT = 3, 2


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def reward_fn(obs, act, next_obs):
    return -next_obs.pow(2).sum(-1, keepdim=True) - 0.1 * act.pow(2).sum(-1, keepdim=True)


def ended(obs, act, next_obs):
    return next_obs[..., :1] > 0.5


def make_env(mode="fixed", num_samples=1, seed=0, reward_head=False, model=None, **kwargs):
    if model is None:
        model = DropoutWorldModel(OBS, ACT, hidden_sizes=(16, 16), reward_head=reward_head)
    return DropoutModelEnv(
        model,
        action_spec=Bounded(-1, 1, (ACT,)),
        observation_spec=Unbounded((OBS,)),
        reward_fn=None if reward_head else reward_fn,
        mode=mode,
        num_samples=num_samples,
        generator=gen(seed),
        **kwargs,
    )


def start(*batch, seed=1):
    obs = torch.randn(*batch, OBS, generator=gen(seed))
    return TensorDict(observation=obs, batch_size=batch)


@pytest.mark.parametrize(
    "mode,num_samples", [("fixed", 1), ("fixed", 3), ("fresh", 1), ("fresh", 3), ("mean", 1)]
)
@pytest.mark.parametrize("termination", [False, True])
def test_check_env_specs(mode, num_samples, termination):
    env = make_env(mode, num_samples, termination_fn=ended if termination else None)
    assert not env.batch_locked and env.batch_size == ()
    check_env_specs(env, tensordict=env.reset(start(4)))
    check_env_specs(env, tensordict=start(2, 3))  # no reset: the first step fills the state
    assert (env.alive_key in env.state_spec.keys()) == termination


def test_termination_zeroes_the_rewards_after_the_ending_step():
    env = make_env("mean", termination_fn=ended)
    free = make_env("mean", model=env.world_model)
    td = env.reset(start(64))
    assert td[env.alive_key].all()
    policy = lambda td: td.set("action", torch.full((*td.batch_size, ACT), 0.7))  # noqa: E731
    roll = env.rollout(6, policy, auto_reset=False, tensordict=td.clone())
    base = free.rollout(6, policy, auto_reset=False, tensordict=free.reset(start(64)))
    assert not roll["next", "done"].any()  # the env itself never ends
    torch.testing.assert_close(roll["next", "observation"], base["next", "observation"])
    hit = ended(None, None, base["next", "observation"])  # (64, 6, 1)
    alive_after = ~hit.cumsum(1).bool()  # alive after step t: no end up to t
    alive_before = torch.cat([torch.ones_like(hit[:, :1]), alive_after[:, :-1]], 1)
    assert hit.any() and alive_after.any() and (~alive_after).any()
    torch.testing.assert_close(roll["next", "alive"], alive_after)
    torch.testing.assert_close(roll["alive"], alive_after)  # step_mdp carries the input's flag
    want = torch.where(alive_before, base["next", "reward"], torch.zeros(()))
    torch.testing.assert_close(roll["next", "reward"], want)
    with pytest.raises(ValueError, match="'alive' must be a bool"):
        env.reset(start(3).set("alive", torch.ones(3, 1)))
    with pytest.raises(ValueError, match="termination_fn must be callable"):
        make_env(termination_fn=3)
    bad = make_env(termination_fn=lambda s, a, s2: s2[..., :1])
    with pytest.raises(ValueError, match="termination_fn must return a bool"):
        bad.step(bad.reset(start(2)).set("action", torch.zeros(2, ACT)))


def test_reward_head_env_specs_and_reward():
    env = make_env(reward_head=True)
    roll = env.rollout(3, auto_reset=False, tensordict=env.reset(start(5)))
    assert roll["next", "reward"].shape == (5, 3, 1)
    check_env_specs(env, tensordict=env.reset(start(2)))


def test_reset_needs_an_observation():
    env = make_env()
    with pytest.raises(ValueError, match="observation"):
        env.reset()
    with pytest.raises(ValueError, match="observation"):
        env.reset(TensorDict(batch_size=[3]))


def test_fixed_masks_stay_fixed_and_differ_across_particles():
    env = make_env("fixed")
    roll = env.rollout(6, auto_reset=False, tensordict=env.reset(start(8)))
    for key in env.mask_keys:
        masks = roll[key]  # (particles, time, f)
        assert torch.equal(masks, masks[:, :1].expand_as(masks))
    per_particle = torch.cat([roll[key][:, 0] for key in env.mask_keys], -1)
    assert len({tuple(m.tolist()) for m in per_particle}) == 8


def test_planted_masks_are_kept_and_shared_across_candidates():
    """Per-particle masks planted and expanded over candidates: common random numbers."""
    env = make_env("fixed")
    n, m = 5, 4
    masks = env.world_model.sample_masks((m,), generator=gen(3))
    td = start(1, m).expand(n, m).clone()
    for key, mk in zip(env.mask_keys, masks):
        td.set(key, mk.expand(n, m, mk.shape[-1]))
    td = env.reset(td)
    for key, mk in zip(env.mask_keys, masks):
        assert torch.equal(td[key], mk.expand(n, m, mk.shape[-1]))
    actions = torch.rand(1, m, ACT, generator=gen(4)).expand(n, m, ACT)
    td.set("action", actions)
    out = env.step(td)["next", "observation"]
    assert torch.equal(out, out[:1].expand_as(out))  # same actions -> same result per particle
    expected = env.world_model(td["observation"], actions, mode="fixed", masks=masks)
    torch.testing.assert_close(out, expected)


def test_partial_masks_are_an_error():
    env = make_env("fixed")
    td = start(3)
    td.set(env.mask_keys[0], torch.ones(3, OBS + ACT))
    with pytest.raises(ValueError, match="some of the dropout masks"):
        env.reset(td)


def test_no_done_and_no_reset_mid_horizon():
    env = make_env("fresh")
    td = env.reset(start(4))
    roll = env.rollout(20, auto_reset=False, tensordict=td, break_when_any_done=True)
    assert roll.shape == (4, 20)
    for key in ("done", "terminated", "truncated"):
        assert not roll["next", key].any()
    # the imagined trajectory is continuous: each step starts where the previous one ended
    torch.testing.assert_close(roll["observation"][:, 1:], roll["next", "observation"][:, :-1])
    assert env.any_done(roll[:, -1]) is False


def test_moment_matched_env_step_matches_model():
    env = make_env("fixed", num_samples=4, seed=5)
    td = env.reset(start(6))
    masks = tuple(td[key] for key in env.mask_keys)
    assert masks[0].shape == (6, 4, OBS + ACT)
    td.set("action", torch.rand(6, ACT, generator=gen(2)))
    state = env.generator.get_state()
    out = env.step(td.clone())
    g = torch.Generator()
    g.set_state(state)
    expected = env.world_model.moment_matched_step(
        td["observation"], td["action"], 4, masks=masks, generator=g
    )
    torch.testing.assert_close(out["next", "observation"], expected)
    torch.testing.assert_close(
        out["next", "reward"], reward_fn(td["observation"], td["action"], expected)
    )


def test_determinism_with_seeded_generator():
    model = make_env().world_model

    def run(seed):
        env = make_env("fixed", seed=seed, model=model)
        policy = lambda td: td.set("action", torch.full((4, ACT), 0.5))  # noqa: E731
        roll = env.rollout(5, policy, auto_reset=False, tensordict=env.reset(start(4)))
        return roll["next", "observation"]

    torch.testing.assert_close(run(3), run(3), rtol=0, atol=0)
    assert not torch.equal(run(3), run(4))


def test_cem_planner_runs_within_spec():
    env = make_env("fixed")
    planner = CEMPlanner(env, planning_horizon=4, optim_steps=3, num_candidates=16, top_k=4)
    td = planner(start(3))
    action = td["action"]
    assert action.shape == (3, ACT)
    assert env.action_spec.is_in(action)
    assert (action.abs() <= 1).all()


def test_mppi_planner_runs_within_spec():
    env = make_env("fresh")
    value_net = ValueOperator(torch.nn.Linear(OBS, 1), in_keys=["observation"])
    advantage = TDLambdaEstimator(gamma=0.99, lmbda=0.95, value_network=value_net)
    planner = MPPIPlanner(
        env,
        advantage_module=advantage,
        temperature=1.0,
        planning_horizon=3,
        optim_steps=2,
        num_candidates=16,
        top_k=4,
    )
    action = planner(start(2))["action"]
    assert action.shape == (2, ACT) and (action.abs() <= 1).all()


def test_from_env_uses_real_specs_and_reward_fn():
    real = EidosEnv(state_dim=4, action_dim=3, hidden_dim=16, batch_size=(2,))
    model = DropoutWorldModel(4, 3, hidden_sizes=(16, 16))
    env = DropoutModelEnv.from_env(real, model, generator=gen())
    assert env.action_spec.shape == (3,)
    assert env.observation_spec["observation"].shape == (4,)
    assert env.reward_fn == real.reward_fn
    obs = real.reset()["observation"]
    td = env.reset(TensorDict(observation=obs, batch_size=[2]))
    td.set("action", torch.rand(2, 3, generator=gen()) * 2 - 1)
    nxt = env.step(td)["next"]
    torch.testing.assert_close(nxt["reward"], real.reward_fn(obs, td["action"], nxt["observation"]))
    check_env_specs(env, tensordict=env.reset(TensorDict(observation=obs, batch_size=[2])))
    assert env.termination_fn is None  # Eidos is only truncated


def test_from_env_takes_the_real_termination_fn():
    real = EidosEnv(state_dim=OBS, action_dim=ACT, hidden_dim=8)
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8))
    real.termination_fn = ended  # what GymTaskEnv has for an env that terminates
    env = DropoutModelEnv.from_env(real, model, generator=gen())
    assert env.termination_fn is ended and env.alive_key in env.state_spec.keys()

    def unknown(s, a, s2):
        raise NotImplementedError("no termination rule")

    real.termination_fn = unknown
    assert DropoutModelEnv.from_env(real, model).termination_fn is None
    assert DropoutModelEnv.from_env(real, model, termination_fn=ended).termination_fn is ended


def test_bad_arguments():
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8))
    specs = {"action_spec": Bounded(-1, 1, (ACT,)), "observation_spec": Unbounded((OBS,))}
    with pytest.raises(ValueError, match="reward head"):
        DropoutModelEnv(model, **specs)
    with pytest.raises(ValueError, match="mode"):
        DropoutModelEnv(model, reward_fn=reward_fn, mode="sample", **specs)
    with pytest.raises(ValueError, match="num_samples"):
        DropoutModelEnv(model, reward_fn=reward_fn, num_samples=0, **specs)
    with pytest.raises(ValueError, match="expected_num_samples"):
        DropoutModelEnv(model, reward_fn=reward_fn, expected_num_samples=0, **specs)
    with pytest.raises(ValueError, match="observation_spec"):
        DropoutModelEnv(
            model,
            reward_fn=reward_fn,
            action_spec=specs["action_spec"],
            observation_spec=Unbounded((OBS + 1,)),
        )


def test_from_env_falls_back_to_the_reward_head_for_a_pomdp():
    real = EidosEnv(state_dim=4, action_dim=3, observation_dim=2, hidden_dim=16)
    with pytest.raises(ValueError, match="reward head"):
        DropoutModelEnv.from_env(real, DropoutWorldModel(2, 3, hidden_sizes=(8, 8)))
    model = DropoutWorldModel(2, 3, hidden_sizes=(8, 8), reward_head=True)
    env = DropoutModelEnv.from_env(real, model, mode="fresh", generator=gen())
    assert env.reward_fn is None
    td = env.reset(TensorDict(observation=real.reset()["observation"], batch_size=[]))
    td.set("action", torch.zeros(3))
    nxt = env.step(td)["next"]
    _, expected = model.step_with_reward(td["observation"], td["action"], generator=gen())
    torch.testing.assert_close(nxt["reward"], expected)


class _RecordingEnv(DropoutModelEnv):
    """Records the masks of the last layer that each step runs with."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen = []

    def _step(self, tensordict):
        out = super()._step(tensordict)
        self.seen.append(tensordict.get(self.mask_keys[-1]).clone())
        return out


def make_recording_env(num_samples=1):
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(16, 16))
    return _RecordingEnv(
        model,
        action_spec=Bounded(-1, 1, (ACT,)),
        observation_spec=Unbounded((OBS,)),
        reward_fn=reward_fn,
        num_samples=num_samples,
        generator=gen(0),
    )


def _cem(env, horizon=3, iters=2, candidates=8):
    return CEMPlanner(
        env, planning_horizon=horizon, optim_steps=iters, num_candidates=candidates, top_k=2
    )


def test_cem_default_draws_masks_per_candidate_and_per_iteration():
    """The documented default: no common random numbers under TorchRL's CEMPlanner."""
    env = make_recording_env()
    _cem(env)(start(2))
    assert len(env.seen) == 6 and env.seen[0].shape == (2, 8, 16)
    first, second = env.seen[0], env.seen[3]  # first step of iteration 1 and of iteration 2
    assert torch.equal(env.seen[1], first)  # held over the horizon
    assert len({tuple(m.tolist()) for m in first.reshape(16, 16)}) > 1  # differ across rows
    assert not torch.equal(first, second)  # redrawn per iteration


def test_freeze_masks_shares_one_model_across_cem_candidates_and_iterations():
    env = make_recording_env()
    frozen = env.freeze_masks()
    assert env.masks_frozen and [tuple(m.shape) for m in frozen] == [(OBS + ACT,), (16,), (16,)]
    _cem(env)(start(2))
    assert len(env.seen) == 6
    for masks in env.seen:
        assert torch.equal(masks, frozen[-1].expand(2, 8, 16))
    # the planner's result is the CEM of the one frozen model, deterministic given its noise
    torch.manual_seed(0)
    a1 = _cem(env)(start(2))["action"]
    torch.manual_seed(0)
    a2 = _cem(env)(start(2))["action"]
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    env.unfreeze_masks()
    assert not env.masks_frozen
    env.seen.clear()
    _cem(env)(start(2))
    assert not torch.equal(env.seen[0], frozen[-1].expand(2, 8, 16))


def test_freeze_masks_per_real_row_and_with_moment_matching():
    env = make_recording_env()
    frozen = env.freeze_masks((2, 1))  # one model per real row, shared by its candidates
    _cem(env, iters=1)(start(2))
    assert torch.equal(env.seen[0], frozen[-1].expand(2, 8, 16))
    assert not torch.equal(frozen[-1][0], frozen[-1][1])
    with pytest.raises(ValueError, match="do not broadcast"):
        env.reset(start(3, 8))
    env = make_recording_env(num_samples=3)
    frozen = env.freeze_masks()
    assert frozen[-1].shape == (3, 16)
    roll = env.rollout(2, auto_reset=False, tensordict=env.reset(start(4)))
    assert torch.equal(roll[env.mask_keys[-1]], frozen[-1].expand(4, 2, 3, 16))


def test_freeze_masks_needs_fixed_mode():
    with pytest.raises(ValueError, match="mode='fixed'"):
        make_env("fresh").freeze_masks()


@pytest.mark.parametrize("num_samples", [1, 4])
def test_planted_masks_are_checked_against_the_state_spec(num_samples):
    env = make_env("fixed", num_samples=num_samples)
    model = env.world_model
    good = model.sample_masks((num_samples,) if num_samples > 1 else (), generator=gen(1))
    wrong = model.sample_masks((2,), generator=gen(1))  # a K axis of the wrong size / extra
    for bad in (wrong, tuple(m.double() for m in good)):
        td = start(3)
        for key, mk in zip(env.mask_keys, bad):
            td.set(key, mk.expand(3, *mk.shape))
        with pytest.raises(ValueError, match="state spec"):
            env.reset(td)
        td.set("action", torch.zeros(3, ACT))
        with pytest.raises(ValueError, match="state spec"):
            env.step(td)
    td = start(3)
    for key, mk in zip(env.mask_keys, good):
        td.set(key, mk.expand(3, *mk.shape))
    assert torch.equal(env.reset(td)[env.mask_keys[-1]], good[-1].expand(3, *good[-1].shape))


# -- the planners' fast interface: particle_rollout / expected_step ------------------------------
def test_implements_the_fast_interface():
    env = make_env()
    assert isinstance(env, ParticleEnv) and isinstance(env, ExpectedStepEnv)


@pytest.mark.parametrize("num_samples", [1, 3])
def test_particle_rollout_state_and_returns_shapes(num_samples):
    env = make_env("fixed", num_samples=num_samples)
    td = start(2, 3)
    roll = env.particle_rollout(td, 4, generator=gen(2))
    state = roll.state
    assert state.batch_size == (2, 3, 4) and set(state.keys(True, True)) == set(env.mask_keys)
    k = (num_samples,) if num_samples > 1 else ()
    for key, f in zip(env.mask_keys, env.world_model.in_features):
        assert state[key].shape == (2, 3, 4, *k, f)
    # the particles are the model's own draws: sample_masks((b, M[, K])) from the generator
    expected = env.world_model.sample_masks((6, 4, *k), generator=gen(2))
    for key, mk in zip(env.mask_keys, expected):
        assert torch.equal(state[key], mk.reshape(2, 3, 4, *k, mk.shape[-1]))
    actions = torch.rand(2, 3, 5, 2, ACT, generator=gen(3)) * 2 - 1
    returns = roll.returns(actions, 0.9)
    assert returns.shape == (2, 3, 5, 4) and torch.isfinite(returns).all()
    if num_samples == 1:
        # fixed per call: the same particles give the same returns on every later call (with
        # K > 1 the masks stay, but each step's moment-matched draw is new, as in env.step)
        torch.testing.assert_close(roll.returns(actions, 0.9), returns, rtol=0, atol=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        roll.returns(actions[0], 0.9)
    with pytest.raises(ValueError, match="num_particles"):
        env.particle_rollout(td, 0)


def _rollout_returns(env, state, actions, discount):
    """Returns ``(b, N, M)`` through ``env.rollout`` from the particles' state (generic path)."""
    b, n, horizon, _ = actions.shape
    m = state.batch_size[-1]
    base = state.unsqueeze(1).expand(b, n, m).to_tensordict()
    step = iter(range(horizon))

    def policy(td):
        return td.set("action", actions[:, :, None, next(step)].expand(b, n, m, ACT))

    roll = env.rollout(horizon, policy, auto_reset=False, tensordict=base)
    weights = discount ** torch.arange(horizon, dtype=actions.dtype)
    return (roll["next", "reward"].squeeze(-1) * weights).sum(-1)


@pytest.mark.parametrize(
    "mode, num_samples, reward_head, termination",
    [("fixed", 1, False, False), ("fixed", 1, True, False), ("fixed", 3, False, False),
     ("fresh", 1, False, False), ("fresh", 2, True, False), ("mean", 1, False, False),
     ("fixed", 1, False, True), ("fixed", 1, True, True), ("fixed", 3, False, True),
     ("fresh", 2, True, True), ("mean", 1, False, True)],
)  # fmt: skip
def test_particle_rollout_equals_env_rollout_from_its_state(
    mode, num_samples, reward_head, termination
):
    env = make_env(mode, num_samples=num_samples, reward_head=reward_head, seed=5,
                   termination_fn=ended if termination else None)  # fmt: skip
    td = start(2)
    roll = env.particle_rollout(td, 3, generator=gen(6))
    actions = torch.rand(2, 4, 3, ACT, generator=gen(7)) * 2 - 1
    # Per-step randomness (fresh masks, moment-matched draws) comes from the env's generator
    # on both paths, in the same order.
    rng = env.generator.get_state()
    fast = roll.returns(actions, 0.9)
    env.generator.set_state(rng)
    state = td.unsqueeze(-1).expand(2, 3).to_tensordict().update(roll.state)
    generic = _rollout_returns(env, state, actions, 0.9)
    torch.testing.assert_close(fast, generic)
    if mode != "mean":
        assert fast.std(-1).gt(0).all()  # particles disagree: dropout is on
    if termination:  # the rule is in play: without it the same particles earn otherwise
        assert env.alive_key in roll.state.keys() and roll.state[env.alive_key].all()
        free = make_env(
            mode, num_samples=num_samples, reward_head=reward_head, seed=5, model=env.world_model
        )
        env.generator.set_state(rng)
        free.generator.set_state(rng)
        free_returns = free.particle_rollout(td, 3, generator=gen(6)).returns(actions, 0.9)
        assert not torch.equal(fast, free_returns)


@pytest.mark.parametrize(
    "make_bad",
    [
        lambda td: td.set("observation", torch.zeros(2, OBS + 1)),  # wrong size
        lambda td: td.exclude("observation"),  # missing
        lambda td: td.set("observation", td["observation"].double()),  # float64
    ],
    ids=["wrong_size", "missing", "float64"],
)
def test_particle_rollout_checks_the_observation(make_bad):
    env = make_env()
    with pytest.raises(ValueError, match=r"observation 'observation'.*\(\*batch, 3\) and dtype "
                       r"torch.float32"):  # fmt: skip
        env.particle_rollout(make_bad(start(2)), 4)


@pytest.mark.parametrize("expected_num_samples", [5, 2])
def test_expected_step_is_the_moment_matched_step(expected_num_samples):
    env = make_env(seed=0)
    env = DropoutModelEnv(
        env.world_model,
        action_spec=env.action_spec,
        observation_spec=Unbounded((OBS,)),
        reward_fn=reward_fn,
        expected_num_samples=expected_num_samples,
    )
    obs, act = torch.randn(4, OBS, generator=gen(1)), torch.rand(4, ACT, generator=gen(2))
    got = env.expected_step(obs, act, generator=gen(3))
    expected = env.world_model.moment_matched_step(obs, act, expected_num_samples, generator=gen(3))
    torch.testing.assert_close(got, expected)
    assert got.shape == (4, OBS) and got.dtype == obs.dtype


# -- the world model's fixed-mask network and chunked particle rollouts --------------------------
@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("reward_head", [False, True])
def test_fixed_mask_network_equals_world_model_forward(reward_head, fused):
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(16, 16), reward_head=reward_head)
    g = gen(3)
    obs, act = torch.randn(2, 4, 5, OBS, generator=g), torch.rand(2, 4, 5, ACT, generator=g)
    masks = model.sample_masks((2, 4), generator=g)  # (b=2, M=4, f), shared by N=5 rows
    with torch.no_grad():  # folded normalisation: non-trivial statistics
        for name, buf in model.normalizer.named_buffers():
            if name.endswith(("_mean", "_std")):
                buf.copy_(torch.rand(buf.shape, generator=g) + 0.5)
        fixed = {"mode": "fixed", "masks": tuple(mk.unsqueeze(2) for mk in masks)}
        if reward_head:
            expected = model.step_with_reward(obs, act, **fixed)
        else:
            expected = (model(obs, act, **fixed), None)
        net = model.fixed_mask_network(masks, fused=fused)
        assert net.fused is fused
        # particle-major rows (b * M, N, .)
        got = net(obs.reshape(8, 5, OBS), act.reshape(8, 5, ACT))
        part = net(obs.reshape(8, 5, OBS)[2:5], act.reshape(8, 5, ACT)[2:5], slice(2, 5))
    torch.testing.assert_close(got[0], expected[0].reshape(8, 5, OBS))
    torch.testing.assert_close(part[0], got[0][2:5])
    if reward_head:
        torch.testing.assert_close(got[1], expected[1].reshape(8, 5, 1))
        torch.testing.assert_close(part[1], got[1][2:5])
    else:
        assert got[1] is None


def test_fixed_mask_network_rejects_other_masks():
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(16, 16))
    with pytest.raises(ValueError, match="masks"):
        model.fixed_mask_network(model.sample_masks((4,), generator=gen()))


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("reward_head", [False, True])
def test_chunked_particle_rollout_equals_one_block_and_the_model(monkeypatch, reward_head, fused):
    from torchrl_ramco.envs import _dropout_particles
    from torchrl_ramco.modules import _particle_network

    # Force the network layout: every weight copy fits (fused) or none does (shared).
    monkeypatch.setattr(_particle_network, "MAX_FUSED_WEIGHTS", 2**62 if fused else 0)
    env = make_env(reward_head=reward_head)
    model = env.world_model
    td = start(2, seed=4)
    actions = torch.rand(2, 5, 3, ACT, generator=gen(5)) * 2 - 1
    whole = env.particle_rollout(td, 4, generator=gen(6)).returns(actions, 0.9)
    # 3 particles of N = 5 rows per chunk: chunks of 3, 3, 2 particles, across problems.
    monkeypatch.setattr(_dropout_particles, "_CHUNK_ROWS", 15)
    roll = env.particle_rollout(td, 4, generator=gen(6))
    chunked = roll.returns(actions, 0.9)
    torch.testing.assert_close(chunked, whole)
    masks = model.sample_masks((2, 4), generator=gen(6))  # the rollout's own draws
    assert model.fixed_mask_network(masks).fused is fused
    # and both equal the world model itself (particle m of problem i under masks[:, i, m])
    fixed = tuple(mk.unsqueeze(1) for mk in masks)
    s, ref = td["observation"][:, None, None].expand(2, 5, 4, OBS), torch.zeros(2, 5, 4)
    for t in range(3):
        a = actions[:, :, None, t].expand(2, 5, 4, ACT)
        if reward_head:
            s2, r = model.step_with_reward(s, a, mode="fixed", masks=fixed)
        else:
            s2 = model(s, a, mode="fixed", masks=fixed)
            r = reward_fn(s, a, s2)
        ref += 0.9**t * r.squeeze(-1)
        s = s2
    torch.testing.assert_close(chunked, ref)


def test_chunked_particle_rollout_with_termination_equals_env_rollout(monkeypatch):
    from torchrl_ramco.envs import _dropout_particles

    env = make_env(termination_fn=ended, seed=3)
    td = start(2, seed=4)
    actions = torch.rand(2, 5, 3, ACT, generator=gen(5)) * 2 - 1
    whole = env.particle_rollout(td, 4, generator=gen(6)).returns(actions, 0.9)
    monkeypatch.setattr(_dropout_particles, "_CHUNK_ROWS", 15)  # chunks across problems
    roll = env.particle_rollout(td, 4, generator=gen(6))
    chunked = roll.returns(actions, 0.9)
    torch.testing.assert_close(chunked, whole)
    state = td.unsqueeze(-1).expand(2, 4).to_tensordict().update(roll.state)
    torch.testing.assert_close(chunked, _rollout_returns(env, state, actions, 0.9))
