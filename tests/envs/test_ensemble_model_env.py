"""EnsembleModelEnv: PETS' propagation modes, the fast particle path and the planners on it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import check_env_specs
from torchrl.modules.planners import CEMPlanner

from torchrl_ramco.envs import EnsembleModelEnv
from torchrl_ramco.envs._ensemble_particles import balanced_members
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.planners import CVaRPlanner
from torchrl_ramco.modules.planners.imagination import ExpectedStepEnv, ParticleEnv
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives.risk import GaussianCVaR, Mean
from torchrl_ramco.optimizers import CEM

OBS, ACT, E = 3, 2, 4
PROPAGATIONS = ("tsinf", "ts1", "expectation")


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def reward_fn(obs, act, next_obs):
    return -next_obs.pow(2).sum(-1, keepdim=True) - 0.1 * act.pow(2).sum(-1, keepdim=True)


def ended(obs, act, next_obs):
    return next_obs[..., :1] > 0.5


def make_model(reward_head=False, num_elites=None, seed=0):
    with torch.random.fork_rng():
        torch.manual_seed(seed)  # weight init, without leaking the global seed
        model = GaussianEnsembleWorldModel(
            OBS, ACT, ensemble_size=E, hidden_sizes=(16, 16), reward_head=reward_head,
            num_elites=num_elites,
        )  # fmt: skip
    g = gen(seed + 100)
    obs, act = torch.randn(64, OBS, generator=g), torch.rand(64, ACT, generator=g) * 2 - 1
    next_obs = obs + 0.3 * torch.randn(64, OBS, generator=g)
    reward = torch.randn(64, 1, generator=g) if reward_head else None
    model.fit_normalizer(obs, act, next_obs, reward)
    return model


def make_env(propagation="tsinf", model=None, seed=0, reward_head=False, **kwargs):
    model = make_model(reward_head) if model is None else model
    kwargs.setdefault("reward_fn", None if model.reward_head else reward_fn)
    return EnsembleModelEnv(
        model, action_spec=Bounded(-1, 1, (ACT,)), observation_spec=Unbounded((OBS,)),
        propagation=propagation, generator=gen(seed), **kwargs,
    )  # fmt: skip


def identifiable_model(num_elites=None):
    """Member ``e`` predicts the normalised delta ``e`` exactly (zero output weights)."""
    model = GaussianEnsembleWorldModel(OBS, ACT, ensemble_size=E, hidden_sizes=(8,),
                                       num_elites=num_elites)  # fmt: skip
    with torch.no_grad():
        model.weights[-1].zero_()
        model.biases[-1].zero_()
        model.biases[-1][:, 0, :OBS] = torch.arange(E, dtype=torch.float32)[:, None]
        model.biases[-1][:, 0, OBS:] = -20.0  # log-variance at its lower bound
    return model


def start(*batch, seed=1):
    return TensorDict(observation=torch.randn(*batch, OBS, generator=gen(seed)), batch_size=batch)


def constant_policy(value=0.5):
    return lambda td: td.set("action", torch.full((*td.batch_size, ACT), value))


# -- TorchRL env contract ------------------------------------------------------------------------
@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("termination", [False, True])
def test_check_env_specs(propagation, termination):
    env = make_env(propagation, termination_fn=ended if termination else None)
    assert not env.batch_locked and env.batch_size == ()
    assert isinstance(env, ParticleEnv) and isinstance(env, ExpectedStepEnv)
    check_env_specs(env, tensordict=env.reset(start(4)))
    check_env_specs(env, tensordict=start(2, 3))  # no reset: the first step fills the state
    keys = set(env.state_spec.keys())
    assert (env.member_key in keys) == (propagation == "tsinf")
    assert (env.alive_key in keys) == termination


def test_reset_needs_an_observation():
    env = make_env()
    with pytest.raises(ValueError, match="observation"):
        env.reset(TensorDict(batch_size=[2]))


def test_never_done_and_no_reset_mid_horizon():
    env = make_env(termination_fn=ended)
    roll = env.rollout(6, constant_policy(1.0), auto_reset=False, tensordict=env.reset(start(5)))
    assert roll.shape == (5, 6) and not roll["next", "done"].any()


# -- propagation ---------------------------------------------------------------------------------
def test_tsinf_keeps_each_particles_member_for_the_whole_rollout():
    env = make_env("tsinf", model=identifiable_model(), sample=False)
    td = env.reset(start(40))
    members = td[env.member_key]
    assert members.dtype == torch.long and members.unique().numel() == E  # rows differ
    roll = env.rollout(5, constant_policy(), auto_reset=False, tensordict=td)
    assert torch.equal(roll[env.member_key], members[:, None].expand(40, 5))
    # the member is the one that stepped: member e adds e to every coordinate
    delta = roll["next", "observation"] - roll["observation"]
    torch.testing.assert_close(delta, members[:, None, None].float().expand(40, 5, OBS))


def test_tsinf_reset_keeps_planted_members_and_first_step_draws_missing_ones():
    env = make_env("tsinf")
    planted = start(6).set(env.member_key, torch.tensor([3, 3, 0, 1, 2, 0]))
    assert torch.equal(env.reset(planted)[env.member_key], planted[env.member_key])
    td = start(6).set("action", torch.zeros(6, ACT))
    env.step(td)  # no reset, as TorchRL's planners: the step draws and writes the members
    assert td[env.member_key].shape == (6,) and td[env.member_key].dtype == torch.long
    first = td[env.member_key].clone()
    env.step(td)
    assert torch.equal(td[env.member_key], first)


def test_ts1_changes_members_over_steps_and_draws_only_elites():
    model = identifiable_model(num_elites=3)
    model.set_elites(torch.tensor([0.1, 5.0, 0.2, 0.3]))  # member 1 is not an elite
    env = make_env("ts1", model=model, sample=False)
    roll = env.rollout(8, constant_policy(), auto_reset=False, tensordict=env.reset(start(30)))
    assert env.member_key not in roll.keys()
    members = (roll["next", "observation"] - roll["observation"])[..., 0].round().long()
    assert set(members.unique().tolist()) == {0, 2, 3}
    changed = (members != members[:, :1]).any(-1)
    assert changed.float().mean() > 0.9  # (1/3)^7 of the rows keep one member by chance


def test_tsinf_draws_only_elites():
    model = identifiable_model(num_elites=2)
    model.set_elites(torch.tensor([3.0, 0.1, 5.0, 0.2]))
    env = make_env("tsinf", model=model)
    assert set(env.reset(start(50))[env.member_key].unique().tolist()) == {1, 3}
    state = env.particle_rollout(start(4), 5, generator=gen(3)).state
    assert set(state[env.member_key].unique().tolist()) == {1, 3}


def test_expectation_is_deterministic_and_the_mean_of_the_elites_means():
    model = make_model(num_elites=3)
    model.set_elites(torch.tensor([0.3, 0.1, 9.0, 0.2]))
    env = make_env("expectation", model=model)

    def run(seed):
        env.generator.manual_seed(seed)
        roll = env.rollout(4, constant_policy(), auto_reset=False, tensordict=env.reset(start(5)))
        return roll

    roll = run(0)
    torch.testing.assert_close(roll["next", "observation"], run(1)["next", "observation"],
                               rtol=0, atol=0)  # fmt: skip
    obs, act = roll["observation"][:, 0], roll["action"][:, 0]
    mean, _ = model.all_members(obs, act)
    d_mean = mean[[0, 1, 3]].mean(0) * model.normalizer.delta_std + model.normalizer.delta_mean
    torch.testing.assert_close(roll["next", "observation"][:, 0], obs + d_mean)
    torch.testing.assert_close(env.expected_step(obs, act), obs + d_mean)


def test_sample_false_is_the_members_mean_and_sample_true_adds_noise():
    model = make_model()
    td = start(8).set(EnsembleModelEnv.member_key, torch.arange(8) % E)
    td.set("action", torch.full((8, ACT), 0.3))
    mean_env, noisy_env = make_env(model=model, sample=False), make_env(model=model)
    nxt_mean = mean_env.step(td.clone())["next", "observation"]
    expected, _ = model(td["observation"], td["action"], members=td[mean_env.member_key],
                        sample=False)  # fmt: skip
    torch.testing.assert_close(nxt_mean, expected)
    nxt = noisy_env.step(td.clone())["next", "observation"]
    assert not torch.allclose(nxt, nxt_mean)
    # the draw is mean + eps * std with eps from the env's generator, in row order
    m, logvar = model.member_output(td["observation"], td["action"], td[mean_env.member_key])
    eps = torch.randn(m.shape, generator=gen(0))
    torch.testing.assert_close(
        nxt, model.denormalize(td["observation"], m + eps * (0.5 * logvar).exp())[0]
    )


def test_same_seed_same_rollout():
    model = make_model()

    def run(seed, propagation):
        env = make_env(propagation, model=model, seed=seed)
        roll = env.rollout(4, constant_policy(), auto_reset=False, tensordict=env.reset(start(6)))
        return roll["next", "observation"]

    for propagation in ("tsinf", "ts1"):
        torch.testing.assert_close(run(3, propagation), run(3, propagation), rtol=0, atol=0)
        assert not torch.equal(run(3, propagation), run(4, propagation))


# -- rewards -------------------------------------------------------------------------------------
def test_reward_head_gives_the_members_reward():
    model = make_model(reward_head=True)
    env = make_env("tsinf", model=model, sample=False)
    td = env.reset(start(5))
    roll = env.rollout(3, constant_policy(), auto_reset=False, tensordict=td)
    obs, act = roll["observation"][:, 1], roll["action"][:, 1]
    _, reward = model(obs, act, members=td[env.member_key], sample=False)
    torch.testing.assert_close(roll["next", "reward"][:, 1], reward)


def test_termination_zeroes_the_rewards_after_the_ending_step():
    # Member e adds e per step from 0: member 0 never crosses 1.5, member 1 crosses at step 2
    # (its reward kept), members 2-3 at step 1. Reward 1 per step.
    env = make_env("tsinf", model=identifiable_model(), sample=False,
                   reward_fn=lambda s, a, s2: torch.ones(*s.shape[:-1], 1),
                   termination_fn=lambda s, a, s2: s2[..., :1] > 1.5)  # fmt: skip
    members = torch.arange(E)
    td = TensorDict(observation=torch.zeros(E, OBS), batch_size=[E])
    td.set(env.member_key, members)
    roll = env.rollout(4, constant_policy(), auto_reset=False, tensordict=env.reset(td))
    expected = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]])
    torch.testing.assert_close(roll["next", "reward"].squeeze(-1), expected.float())
    alive = torch.tensor([[1, 1, 1, 1], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]).bool()
    assert torch.equal(roll["next", env.alive_key].squeeze(-1), alive)
    # the fast path: the same rule on every particle of every candidate
    particles = env.particle_rollout(TensorDict(observation=torch.zeros(1, OBS), batch_size=[1]),
                                     8, generator=gen(2))  # fmt: skip
    returns = particles.returns(torch.zeros(1, 3, 4, ACT), 1.0)
    members = particles.state[env.member_key]
    assert torch.equal(
        returns, torch.tensor([4.0, 2.0, 1.0, 1.0])[members][:, None].expand(1, 3, 8)
    )


def test_termination_fn_must_return_bool():
    env = make_env(termination_fn=lambda s, a, s2: s2[..., :1])
    with pytest.raises(ValueError, match="termination_fn must return a bool"):
        env.rollout(2, constant_policy(), auto_reset=False, tensordict=env.reset(start(2)))


# -- the fast particle path ----------------------------------------------------------------------
def test_balanced_members_split_the_particles_evenly_over_the_elites():
    elites = torch.tensor([0, 2, 3])
    members = balanced_members(elites, 50, 7, gen(0))  # 7 = 2 * 3 + 1
    counts = torch.stack([(members == e).sum(-1) for e in elites.tolist()], -1)
    assert set(counts.flatten().tolist()) == {2, 3} and counts.sum(-1).eq(7).all()
    assert not (members[:, :1] == members).all(-1).any()
    few = balanced_members(elites, 50, 2, gen(1))  # M < elites: distinct members
    assert (few[:, 0] != few[:, 1]).all() and set(few.unique().tolist()) == {0, 2, 3}
    # each particle's member is uniform among the elites (and the order is shuffled)
    many = balanced_members(elites, 3000, 4, gen(2))
    share = torch.stack([(many[:, 0] == e).float().mean() for e in elites.tolist()])
    torch.testing.assert_close(share, torch.full((3,), 1 / 3), atol=0.03, rtol=0)


def test_particle_rollout_state_and_returns_shapes():
    env = make_env("tsinf")
    roll = env.particle_rollout(start(2, 3), 5, generator=gen(2))
    state = roll.state
    assert state.batch_size == (2, 3, 5) and set(state.keys()) == {env.member_key}
    drawn = balanced_members(env.world_model.elite_indices, 6, 5, gen(2))  # from the generator
    assert torch.equal(state[env.member_key], drawn.reshape(2, 3, 5))
    actions = torch.rand(2, 3, 4, 6, ACT, generator=gen(3)) * 2 - 1
    returns = roll.returns(actions, 0.9)
    assert returns.shape == (2, 3, 4, 5) and torch.isfinite(returns).all()
    assert returns.std(-1).gt(0).all()  # the particles' members and noise disagree
    with pytest.raises(ValueError, match="actions must have shape"):
        roll.returns(actions[0], 0.9)
    with pytest.raises(ValueError, match="num_particles"):
        env.particle_rollout(start(2), 0)
    for propagation in ("ts1", "expectation"):
        assert make_env(propagation).particle_rollout(start(2), 3).state.batch_size == (2, 3)


def test_tsinf_fast_path_keeps_each_particles_member():
    env = make_env("tsinf", model=identifiable_model(), sample=False,
                   reward_fn=lambda s, a, s2: s2[..., :1] - s[..., :1])  # fmt: skip
    roll = env.particle_rollout(start(3), 6, generator=gen(4))
    returns = roll.returns(torch.zeros(3, 2, 5, ACT), 1.0)  # reward = the member's delta
    members = roll.state[env.member_key]
    torch.testing.assert_close(returns, 5.0 * members[:, None, :].float().expand(3, 2, 6))


def rollout_returns(env, state, actions, discount):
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
    "propagation, sample, reward_head, termination, num_elites",
    [("tsinf", True, False, False, None), ("tsinf", False, False, False, None),
     ("tsinf", True, True, True, None), ("tsinf", True, False, False, 3),
     ("ts1", True, False, False, None), ("ts1", True, True, True, 3),
     ("expectation", True, False, False, None), ("expectation", True, True, True, 3)],
)  # fmt: skip
def test_particle_rollout_equals_env_rollout_from_its_state(
    propagation, sample, reward_head, termination, num_elites
):
    model = make_model(reward_head, num_elites=num_elites)
    if num_elites is not None:
        model.set_elites(torch.tensor([0.2, 0.1, 7.0, 0.3]))  # U = 3 of 4 members in use
    env = make_env(propagation, model=model, sample=sample, seed=5,
                   termination_fn=ended if termination else None)  # fmt: skip
    td = start(3)
    roll = env.particle_rollout(td, 5, generator=gen(6))  # 5 over 4 or 3 elites: uneven groups
    actions = torch.rand(3, 4, 6, ACT, generator=gen(7)) * 2 - 1
    # The per-step randomness (ts1 members, Gaussian noise) comes from the env's generator on
    # both paths, in the same order: the same returns, not only the same distribution.
    rng = env.generator.get_state()
    fast = roll.returns(actions, 0.9)
    env.generator.set_state(rng)
    state = td.unsqueeze(-1).expand(3, 5).to_tensordict().update(roll.state)
    generic = rollout_returns(env, state, actions, 0.9)
    torch.testing.assert_close(fast, generic)
    if propagation == "expectation":
        assert torch.equal(fast, fast[..., :1].expand_as(fast))
    else:
        assert fast.std(-1).gt(0).all()
    if termination:  # the rule is in play: without it the same particles earn more
        free = make_env(propagation, model=model, sample=sample, seed=5)
        free_returns = free.particle_rollout(td, 5, generator=gen(6)).returns(actions, 0.9)
        assert not torch.equal(fast, free_returns)


def test_particle_rollout_checks_the_observation():
    env = make_env()
    bad = start(2).set("observation", torch.zeros(2, OBS, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"observation 'observation'.*dtype torch.float32"):
        env.particle_rollout(bad, 4)
    with pytest.raises(ValueError, match="observation"):
        env.particle_rollout(TensorDict(batch_size=[2]), 4)


# -- planners ------------------------------------------------------------------------------------
def small_planner(env, fast_path=None, seed=0, **kwargs):
    kwargs = {"optimizer": CEM(), "risk_measure": Mean(), **kwargs}
    return CVaRPlanner(
        env, planning_horizon=3, optim_steps=2, num_candidates=16, num_particles=6,
        discount=0.9, generator=gen(seed), fast_path=fast_path, **kwargs,
    )  # fmt: skip


@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("termination", [False, True])
def test_planner_fast_path_equals_generic_path(propagation, termination):
    env = make_env(propagation, termination_fn=ended if termination else None)
    td = start(2)

    def plan(fast):
        env.generator.manual_seed(7)
        planner = small_planner(env, fast_path=fast)
        return planner(td.clone())["action"], planner.last_info

    (a_fast, info_fast), (a_slow, info_slow) = plan(True), plan(False)
    torch.testing.assert_close(a_fast, a_slow)
    torch.testing.assert_close(info_fast["risk"], info_slow["risk"])
    if propagation != "expectation":
        assert info_fast["return_std"].gt(0).all()


def test_pets_and_ramco_on_an_ensemble_plan():
    # PETS (Chua et al. 2018): TS-inf particles, CEM, the mean return; "RAMCO on an ensemble"
    # swaps the risk measure only.
    env = make_env("tsinf")
    for measure in (Mean(), GaussianCVaR(alpha=0.1)):
        planner = small_planner(env, risk_measure=measure)
        assert planner.fast_path and planner.risk_measure is measure
        action = planner(start(3))["action"]
        assert action.shape == (3, ACT) and env.action_spec.is_in(action)
        info = planner.last_info
        assert torch.isfinite(info["risk"]).all() and info["return_std"].gt(0).all()
    torch.testing.assert_close(
        info["risk"],
        GaussianCVaR(alpha=0.1)(
            torch.stack(
                [
                    info["return_mean"] - info["return_std"],
                    info["return_mean"] + info["return_std"],
                ],
                -1,
            )
        ),
    )


def test_warm_start_rolls_through_the_expectation_step():
    env = make_env("tsinf")
    planner = small_planner(env, warm_start_policy=lambda o: torch.tanh(o[..., :ACT]))
    obs = start(2)["observation"]
    seq = planner._warm_start(TensorDict(observation=obs, batch_size=[2]))
    s, expected = obs, []
    for _ in range(3):
        expected.append(torch.tanh(s[..., :ACT]))
        s = env.world_model(s, expected[-1])[0]
    torch.testing.assert_close(seq, torch.stack(expected, -2))


@pytest.mark.parametrize("propagation", PROPAGATIONS)
def test_torchrl_cem_planner_runs(propagation):
    env = make_env(propagation, termination_fn=ended)
    planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
    action = planner(start(3))["action"]
    assert action.shape == (3, ACT) and env.action_spec.is_in(action)
    assert torch.isfinite(action).all()


# -- construction and bad input ------------------------------------------------------------------
def test_from_env_uses_the_real_specs_reward_and_termination():
    real = EidosEnv(state_dim=OBS, action_dim=ACT, hidden_dim=8, batch_size=(2,))
    env = EnsembleModelEnv.from_env(real, make_model(), propagation="ts1")
    assert env.reward_fn == real.reward_fn and env.termination_fn is None
    assert env.action_spec.shape == (ACT,) and env.propagation == "ts1"
    check_env_specs(env, tensordict=env.reset(start(3)))
    real.termination_fn = ended  # what GymTaskEnv sets for an env that terminates
    env = EnsembleModelEnv.from_env(real, make_model())
    assert env.termination_fn is ended and env.alive_key in env.state_spec.keys()

    def unknown(s, a, s2):
        raise NotImplementedError("no termination rule")

    real.termination_fn = unknown
    assert EnsembleModelEnv.from_env(real, make_model()).termination_fn is None
    own = EnsembleModelEnv.from_env(real, make_model(), termination_fn=ended)
    assert own.termination_fn is ended


def bad_member(dtype=torch.long, value=0):
    return start(3).set(EnsembleModelEnv.member_key, torch.full((3,), value, dtype=dtype))


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: make_env("ts2"), "propagation"),
        (lambda: make_env(sample="yes"), "sample"),
        (lambda: make_env(reward_fn=None), "reward_fn is None and the world model has no reward"),
        (lambda: make_env(termination_fn=3), "termination_fn must be callable"),
        (lambda: EnsembleModelEnv(DropoutWorldModel(OBS, ACT), action_spec=Bounded(-1, 1, (ACT,)),
                                  observation_spec=Unbounded((OBS,)), reward_fn=reward_fn),
         "world_model must be a GaussianEnsembleWorldModel"),
        (lambda: EnsembleModelEnv(make_model(), action_spec=Bounded(-1, 1, (ACT + 1,)),
                                  observation_spec=Unbounded((OBS,)), reward_fn=reward_fn),
         "action_spec"),
        (lambda: make_env().reset(bad_member(torch.float32)), "'ensemble_member' must be a long"),
        (lambda: make_env().reset(bad_member(torch.int32)), "'ensemble_member' must be a long"),
        (lambda: make_env().reset(bad_member(value=E)), r"ensemble indices in \[0, 4\)"),
        (lambda: make_env().reset(bad_member(value=-1)), r"ensemble indices in \[0, 4\)"),
        (lambda: make_env().reset(bad_member().set(EnsembleModelEnv.member_key,
                                                   torch.zeros(3, 1).long())),
         r"shape \(\*batch,\)"),
        (lambda: make_env(termination_fn=ended).reset(start(3).set("alive", torch.ones(3, 1))),
         "'alive' must be a bool"),
    ],
)  # fmt: skip
def test_bad_input(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_a_bad_member_in_a_step_is_an_error():
    env = make_env()
    td = bad_member(value=E).set("action", torch.zeros(3, ACT))
    with pytest.raises(ValueError, match="ensemble indices"):
        env.step(td)
