"""Tests of CVaRPlanner: contract, behaviour, determinism, equivalence, validation."""

from __future__ import annotations

import pytest
import torch
from support.toy_envs import DoneTrapEnv, PointMassModelEnv, TwoArmedRiskEnv
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Categorical, Unbounded
from torchrl.testing.mocking_classes import MockBatchedLockedEnv, MockBatchedUnLockedEnv

from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.objectives.risk import GaussianCVaR, Mean, MeanStd
from torchrl_ramco.optimizers import CEM, CMAES, make_optimizer


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _small(env, **kw):
    kw = {
        "planning_horizon": 3,
        "optim_steps": 3,
        "num_candidates": 32,
        "num_particles": 4,
        "generator": _gen(0),
        **kw,
    }
    return CVaRPlanner(env, **kw)


# -- behaviour -----------------------------------------------------------------------------------
@pytest.mark.parametrize("alpha, safe", [(0.05, True), (1.0, False)])
def test_two_armed_risk_toy(alpha, safe):
    # Safe arm (a < 0): mean 0, std 0.01. Risky arm (a >= 0): mean 1, std 2 across particles.
    # CVaR_0.05 of the risky arm's loss is about 2.06 * 2 - 1 = 3.1 > 0 (safe); alpha = 1 is
    # risk-neutral and prefers the higher mean.
    env = TwoArmedRiskEnv(seed=1)
    planner = _small(env, planning_horizon=1, num_particles=16, risk_measure=GaussianCVaR(alpha))
    action = planner(env.reset())["action"]
    assert bool((action < 0).item()) is safe
    info = planner.last_info
    assert set(info) >= {"return_mean", "return_std", "risk", "planning_ms", "fallback"}
    if safe:
        assert info["return_std"].item() < 0.1
    else:
        assert info["return_mean"].item() > 0.5


@pytest.mark.parametrize("num_particles", [4, 16])
def test_risk_neutral_avoids_worse_noisy_arm(num_particles):
    # Risky arm strictly worse (mean -1 vs 0, std 2), fresh noise per evaluation: alpha = 1 must
    # pick safe. The best *evaluated* candidate is a lucky draw (winner's curse); the
    # optimiser's mean (the default solution) is not.
    picks = {}
    for solution in ("mean", "best"):
        picks[solution] = []
        for seed in range(4):
            env = TwoArmedRiskEnv(risky_mean=-1.0, seed=seed)
            planner = _small(
                env,
                planning_horizon=1,
                optim_steps=5,
                num_candidates=64,
                num_particles=num_particles,
                risk_measure=GaussianCVaR(1.0),
                optimizer=CMAES(solution=solution),
                generator=_gen(seed),
            )
            picks[solution].append(planner(env.reset())["action"].item())
    assert all(a < 0 for a in picks["mean"]), picks
    assert any(a >= 0 for a in picks["best"]), picks  # the failure mode the default avoids


def test_mean_solution_is_rescored():
    # last_info describes the returned plan: the safe arm's tiny spread, not a lucky draw.
    env = TwoArmedRiskEnv(risky_mean=-1.0, seed=0)
    planner = _small(
        env, planning_horizon=1, num_candidates=64, optim_steps=5, risk_measure=GaussianCVaR(1.0)
    )
    assert planner.optimizer.solution == "mean"
    assert planner(env.reset())["action"].item() < 0
    assert planner.last_info["return_std"].item() < 0.1
    assert _small(env, optimizer="random_shooting").optimizer.solution == "best"


def test_point_mass_reaches_goal():
    env = PointMassModelEnv()
    planner = _small(env, num_particles=1, num_candidates=48)
    td = env.reset()
    start = td["observation"].norm().item()
    for _ in range(10):
        td = env.step(planner(td))
        td = td["next"].exclude("reward")
    assert start > 1.4
    assert td["observation"].norm().item() < 0.1


def test_rewards_after_done_are_masked():
    # a >= 0 pays 2 then ends (the env keeps emitting a bogus 10); a < 0 pays 1 per step.
    # Over H = 3 the best masked plan is (1, 1, trap) = 4; unmasked, trapping at once pays 22.
    env = DoneTrapEnv()
    planner = _small(env, num_particles=1, risk_measure=GaussianCVaR(1.0))
    assert planner(env.reset())["action"].item() < 0
    assert planner.last_info["return_mean"].item() == pytest.approx(4.0)


def test_nonfinite_candidates_never_win():
    env = TwoArmedRiskEnv(risky_mean=float("nan"))
    planner = _small(env, planning_horizon=1, risk_measure=GaussianCVaR(1.0))
    assert planner(env.reset())["action"].item() < 0
    assert planner.last_info["num_nonfinite"] > 0
    assert planner.num_fallbacks == 0


@pytest.mark.parametrize("policy", [None, "callable", "module"])
def test_all_nonfinite_falls_back(policy):
    env = TwoArmedRiskEnv(safe_mean=float("nan"), risky_mean=float("nan"))
    expected = 0.0
    if policy == "callable":
        policy, expected = (lambda obs: torch.full((*obs.shape[:-1], 1), 0.3)), 0.3
    elif policy == "module":
        policy = TensorDictModule(
            lambda obs: torch.full((*obs.shape[:-1], 1), -0.4), ["observation"], ["action"]
        )
        expected = -0.4
    planner = _small(env, planning_horizon=2, warm_start_policy=policy)
    td = env.reset().expand(2).clone()
    with pytest.warns(RuntimeWarning, match="no candidate scored a finite risk"):
        action = planner(td)["action"]
    assert torch.allclose(action, torch.full((2, 1), expected))
    assert planner.num_fallbacks == 2
    assert bool(planner.last_info["fallback"].all())
    planner(env.reset())
    assert planner.num_fallbacks == 3


def test_all_nonfinite_without_policy_uses_shifted_plan():
    env = TwoArmedRiskEnv(seed=2)
    planner = _small(env, planning_horizon=3)
    planner(env.reset())
    prev = planner._prev[1]
    env.safe_mean = env.risky_mean = float("nan")
    with pytest.warns(RuntimeWarning, match="fallback plan"):
        action = planner(env.reset())["action"]
    assert bool(planner.last_info["fallback"].all())
    torch.testing.assert_close(action, planner._to_action(prev[0, 1]))


def test_warm_start_actions_are_projected_before_stepping():
    env = _dropout_env()
    policy = lambda obs: 4.0 * obs[..., :2]  # noqa: E731 -- leaves the box [-1, 1]
    planner = _small(env, warm_start_policy=policy, generator=_gen(5))
    obs = torch.tensor([[0.5, -0.9, 0.2]])
    got = planner._warm_start(TensorDict({"observation": obs}, [1]))
    g, s, expected = _gen(5), obs, []
    for _ in range(3):
        a = policy(s).clamp(-1.0, 1.0)
        expected.append(a)
        s = env.world_model.moment_matched_step(s, a, 5, generator=g)
    torch.testing.assert_close(got, torch.stack(expected, dim=-2))
    assert (got.abs() == 1).any()
    # The generic path clips the policy's action before env.step as well.
    env = PointMassModelEnv()
    planner = _small(env, warm_start_policy=lambda obs: 9.0 * torch.ones_like(obs))
    td = env.reset()
    torch.testing.assert_close(planner._warm_start(td.reshape(1)), torch.ones(1, 3, 2))


def test_risk_measure_parameters_reach_the_planner():
    # The measure carries its parameters: the planner scores with exactly the object given; a
    # name builds the registered class with its defaults.
    env = TwoArmedRiskEnv()
    returns = torch.randn(5, 7, generator=_gen(0))
    for k in (0.5, 3.0):
        measure = MeanStd(k=k)
        planner = _small(env, risk_measure=measure)
        assert planner.risk_measure is measure
        torch.testing.assert_close(planner.risk_measure(returns), MeanStd(k=k)(returns))
    assert _small(env, risk_measure="mean_std").risk_measure == MeanStd()
    assert _small(env).risk_measure == GaussianCVaR(alpha=0.05)  # the paper's default
    assert _small(env, risk_measure=GaussianCVaR(0.2)).risk_measure.alpha == 0.2


def test_huge_finite_bounds_do_not_overflow():
    env = PointMassModelEnv()
    env.action_spec = Bounded(-3e38, 3e38, shape=(2,))
    planner = _small(env, num_particles=1)
    assert torch.isfinite(planner._half).all() and planner._half[0].item() == pytest.approx(3e38)
    assert torch.isfinite(planner(env.reset())["action"]).all()


def test_positional_order_matches_the_issue():
    env, policy, gen = PointMassModelEnv(), (lambda obs: obs), _gen(0)
    optimizer, measure = CEM(), Mean()
    args = (3, 2, 16, 2, optimizer, measure, 0.9, policy, False, gen)
    planner = CVaRPlanner(env, *args)
    assert (planner.planning_horizon, planner.optim_steps, planner.num_candidates) == (3, 2, 16)
    assert planner.num_particles == 2 and planner.optimizer is optimizer
    assert planner.risk_measure is measure and planner.discount == 0.9
    assert planner.warm_start_policy is policy and planner.shift_warm_start is False
    assert planner.generator is gen
    with pytest.raises(TypeError):
        CVaRPlanner(env, *args, "action")  # the rest is keyword-only


# -- contract ------------------------------------------------------------------------------------
def test_mock_batched_unlocked_env_unbounded_spec():
    env = MockBatchedUnLockedEnv()
    planner = _small(env)
    assert not planner.bounded
    out = planner(env.reset())
    # Unbounded: the optimiser searches R^(H*A) with no box, so its default spread is 1.
    opt = planner.optimizer
    assert opt.lower is None and opt.upper is None
    assert bool((opt.default_spread() == 1.0).all())
    assert out["action"].shape == env.action_spec.shape
    assert torch.isfinite(out["action"]).all()


def test_action_within_asymmetric_box():
    env = PointMassModelEnv(start=(3.0, -3.0))
    env.action_spec = Bounded(torch.tensor([0.0, -0.5]), torch.tensor([0.2, 2.0]), shape=(2,))
    planner = _small(env, num_particles=1)
    torch.testing.assert_close(planner._centre, torch.tensor([0.1, 0.75]))
    td = env.reset()
    for _ in range(3):
        action = planner(td)["action"]
        assert env.action_spec.is_in(action)
        td = env.step(td.set("action", action))["next"].exclude("reward")
    # The goal is at -x, +y: push x as little as the box allows, y up to the model's clamp at 1.
    assert action[0].item() < 0.05 and action[1].item() > 0.9


@pytest.mark.parametrize("optimizer", ["cmaes", "sep_cmaes"])
def test_squash_box_handling_reaches_the_bounds_project_stays_inside(optimizer):
    # Far from the goal the best plan is the corner a = (-1, +1) at every step (a linear
    # objective). Searching unbounded and scoring the clip lets the mean leave the box, so the
    # executed action is exactly the corner; projected samples average to a point inside.
    env = PointMassModelEnv(start=(30.0, -30.0))
    actions = {}
    for mode in ("squash", "project"):
        planner = _small(
            env,
            num_particles=1,
            optim_steps=10,
            optimizer=make_optimizer(optimizer, box_handling=mode),
        )
        assert planner.optimizer.box_handling == mode
        actions[mode] = planner(env.reset())["action"]
        assert env.action_spec.is_in(actions[mode])
        assert planner.last_info["return_mean"].item() < 0
    torch.testing.assert_close(actions["squash"], torch.tensor([-1.0, 1.0]))
    assert (actions["project"].abs() < 1.0).all()


def test_input_tensordict_not_mutated():
    env = PointMassModelEnv()
    td = env.reset().expand(2).clone()
    td["extra"] = torch.arange(2.0)
    before = td.clone()
    planner = _small(env)
    planner.planning(td)
    assert (td == before).all()
    out = planner(td)
    assert set(out.keys(True)) == set(before.keys(True)) | {"action"}
    assert (out.exclude("action") == before).all()


def test_same_seed_same_action_and_different_seed_differs():
    env = PointMassModelEnv()
    td = env.reset()
    a1 = _small(env, generator=_gen(3))(td.clone())["action"]
    a2 = _small(env, generator=_gen(3))(td.clone())["action"]
    a3 = _small(env, generator=_gen(4))(td.clone())["action"]
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    assert not torch.equal(a1, a3)


def test_batched_planning_matches_single_calls():
    env = PointMassModelEnv()
    starts = torch.tensor([[1.0, -1.0], [-0.5, 0.8], [0.9, 0.7]])
    td = TensorDict({"observation": starts}, batch_size=[3])
    # Reference optimum from a large budget; no plan beats the speed limit of 0.2 * sqrt(2).
    # Deterministic scores (M = 1, no noise): the best evaluated candidate is the right output.
    ref = _small(
        env,
        num_particles=1,
        num_candidates=400,
        optim_steps=10,
        optimizer=CMAES(solution="best"),
    )
    ref(td.clone())
    best = ref.last_info["risk"]
    step = 0.2 * 2**0.5
    bound = [sum(max(s.norm().item() - step * t, 0.0) for t in (1, 2, 3)) for s in starts]
    assert all(best[i].item() >= bound[i] - 1e-5 for i in range(3))
    kw = {"num_particles": 1, "num_candidates": 64, "optim_steps": 5}
    planner = _small(env, optimizer=CMAES(solution="best"), **kw)
    action = planner(td.clone())["action"]
    risk = planner.last_info["risk"]
    assert action.shape == (3, 2) and risk.shape == (3,)
    for i in range(3):
        single = _small(env, generator=_gen(i + 1), optimizer=CMAES(solution="best"), **kw)
        a_i = single(td[i].clone())["action"]
        assert a_i.shape == (2,)
        # Independent problems: a batched row is as good as its own single call, both close
        # to the optimum, and both move towards the goal.
        assert abs(risk[i].item() - best[i].item()) < 0.05
        assert abs(single.last_info["risk"].item() - best[i].item()) < 0.05
        assert torch.dot(action[i], -starts[i]) > 0 and torch.dot(a_i, -starts[i]) > 0


@pytest.mark.parametrize("optimizer", ["cmaes", "sep_cmaes", "cem", "random_shooting"])
def test_optimizers_by_name(optimizer):
    env = PointMassModelEnv()
    planner = _small(env, optimizer=optimizer, num_particles=1)
    action = planner(env.reset())["action"]
    assert torch.dot(action, torch.tensor([-1.0, 1.0])) > 0.5


def test_custom_risk_measure_callable():
    # A "worst particle" measure: the risky arm's worst of 16 draws is far below 0.
    env = TwoArmedRiskEnv(seed=2)
    planner = _small(env, planning_horizon=1, num_particles=16, risk_measure=lambda r: -r.amin(-1))
    assert planner(env.reset())["action"].item() < 0


# -- warm start ----------------------------------------------------------------------------------
@pytest.mark.parametrize("advance", [True, False])
def test_env_warm_start_follows_policy_through_env(advance):
    # pi(p) = -p on p' = p + 0.2 a: advancing gives a_i = -(0.8^i) p0 (Eq. 12).
    env = PointMassModelEnv()
    planner = _small(env, warm_start_policy=lambda obs: -obs, warm_start_advance_state=advance)
    td = TensorDict({"observation": torch.tensor([[0.5, -0.25]])}, batch_size=[1])
    seq = planner._warm_start(td)
    decay = 0.8 ** torch.arange(3.0) if advance else torch.ones(3)
    torch.testing.assert_close(seq[0], -decay[:, None] * td["observation"])


def test_shift_warm_start_bookkeeping():
    env = PointMassModelEnv()
    planner = _small(env, warm_start_policy=lambda obs: 0.5 * torch.ones_like(obs))
    td = TensorDict({"observation": torch.tensor([[0.5, -0.5], [1.0, 1.0]])}, batch_size=[2])
    planner(td.clone())
    key, prev = planner._prev
    mean, fallback = planner._initial_mean(td, td["observation"], key)
    torch.testing.assert_close(mean[:, :-1], prev[:, 1:])
    torch.testing.assert_close(mean[:, -1], torch.full((2, 2), 0.5))
    # With a policy the all-non-finite fallback is the policy's own plan, not the shifted one.
    torch.testing.assert_close(fallback, torch.full((2, 3, 2), 0.5))
    # A row flagged "is_init" starts fresh from the policy.
    td["is_init"] = torch.tensor([[True], [False]])
    mean, _ = planner._initial_mean(td, td["observation"], key)
    torch.testing.assert_close(mean[0], torch.full((3, 2), 0.5))
    torch.testing.assert_close(mean[1, :-1], prev[1, 1:])
    # Another batch shape, or reset(), forgets the stored plan.
    fresh, _ = planner._initial_mean(td[:1], td["observation"][:1], ((1,),) + key[1:])
    torch.testing.assert_close(fresh, torch.full((1, 3, 2), 0.5))
    planner(td[0].clone())
    assert planner._prev[0][0] == ()
    planner.reset()
    assert planner._prev is None


# -- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"planning_horizon": 0}, "planning_horizon"),
        ({"num_candidates": 0}, "num_candidates"),
        ({"num_particles": 0}, "num_particles"),
        ({"optim_steps": 0}, "optim_steps"),
        ({"discount": 0.0}, "discount"),
        ({"fast_path": True}, "fast_path"),
        ({"fast_path": 1}, "fast_path"),
        ({"shift_warm_start": "no"}, "shift_warm_start"),
        ({"optimizer": 3}, "optimizer"),
        # Unknown names list the registered ones.
        (
            {"optimizer": "adam"},
            r"unknown optimizer 'adam': valid choices are (?=.*'cmaes')(?=.*'sep_cmaes')"
            r"(?=.*'cem')(?=.*'random_shooting')",
        ),
        ({"risk_measure": 3}, "risk_measure"),
        (
            {"risk_measure": "median"},
            r"unknown risk measure 'median': valid choices are (?=.*'gaussian_cvar')"
            r"(?=.*'empirical_cvar')(?=.*'mean')(?=.*'mean_std')(?=.*'worst_case')",
        ),
    ],
)
def test_invalid_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CVaRPlanner(PointMassModelEnv(), **kwargs)


# The settings that left the planner (alpha, solution, box_handling) are checked where they now
# live, at construction, before any planner exists.
@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: GaussianCVaR(alpha=0.0), "alpha"),
        (lambda: GaussianCVaR(alpha=1.5), "alpha"),
        (lambda: CMAES(solution="median"), "solution"),
        (lambda: make_optimizer("cem", solution="median"), "solution"),
        (lambda: CMAES(box_handling="reflect"), "box_handling"),
        (lambda: make_optimizer("sep_cmaes", box_handling="reflect"), "box_handling"),
    ],
)
def test_invalid_settings_of_the_planner_parts(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_invalid_envs():
    with pytest.raises(ValueError, match="batch-unlocked"):
        CVaRPlanner(MockBatchedLockedEnv())
    env = PointMassModelEnv()
    env.action_spec = Categorical(3, shape=(1,))
    with pytest.raises(ValueError, match="continuous"):
        CVaRPlanner(env)
    env = PointMassModelEnv()
    env.action_spec = Bounded(-1.0, 1.0, shape=(2, 2))
    with pytest.raises(ValueError, match="1-D"):
        CVaRPlanner(env)


# -- DropoutModelEnv: fast path vs generic path --------------------------------------------------
def _dropout_env(num_samples: int = 1, reward_head: bool = False, mode: str = "fixed", **kwargs):
    from torchrl_ramco.envs.model_based import DropoutModelEnv
    from torchrl_ramco.modules.world_model import DropoutWorldModel

    with torch.random.fork_rng():
        torch.manual_seed(0)  # weight init of the toy model, without leaking the global seed
        model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16), reward_head=reward_head)
    reward_fn = None if reward_head else (lambda s, a, s2: -s2.pow(2).sum(-1, keepdim=True))
    return DropoutModelEnv(
        model,
        action_spec=Bounded(-1.0, 1.0, shape=(2,)),
        observation_spec=Unbounded((3,)),
        reward_fn=reward_fn,
        mode=mode,
        num_samples=num_samples,
        generator=_gen(7),
        **kwargs,
    )


def _plan_dropout(env, fast: bool, td, **kw):
    env.generator.manual_seed(7)
    planner = _small(env, fast_path=fast, discount=0.9, **kw)
    out = planner(td.clone())["action"]
    return out, planner.last_info


@pytest.mark.parametrize(
    "num_samples, reward_head, mode",
    [(1, False, "fixed"), (2, False, "fixed"), (1, True, "fixed"), (1, False, "fresh")],
)
def test_fast_path_equals_generic_path(num_samples, reward_head, mode):
    env = _dropout_env(num_samples, reward_head, mode)
    td = TensorDict({"observation": torch.randn(2, 3, generator=_gen(1))}, batch_size=[2])
    fast, info_fast = _plan_dropout(env, True, td)
    slow, info_slow = _plan_dropout(env, False, td)
    torch.testing.assert_close(fast, slow)
    torch.testing.assert_close(info_fast["risk"], info_slow["risk"])
    assert info_fast["return_std"].gt(0).all()  # particles disagree: dropout is on


def test_fast_path_is_default_and_deterministic():
    env = _dropout_env()
    planner = _small(env)
    assert planner.fast_path
    td = env.reset(TensorDict({"observation": torch.zeros(3)}, batch_size=[]))
    a1, _ = _plan_dropout(env, True, td)
    a2, _ = _plan_dropout(env, True, td)
    torch.testing.assert_close(a1, a2, rtol=0, atol=0)
    assert env.action_spec.is_in(a1)


@pytest.mark.parametrize("expected_num_samples", [5, 3])
def test_model_warm_start_advances_state_with_moment_matching(expected_num_samples):
    # The samples of the warm start's moment-matched step (Eq. 9, 12) belong to the model env.
    env = _dropout_env(expected_num_samples=expected_num_samples)
    obs = torch.randn(2, 3, generator=_gen(2))

    def policy(o):
        return torch.tanh(o[..., :2])

    planner = _small(env, warm_start_policy=policy)
    td = TensorDict({"observation": obs}, batch_size=[2])
    planner.generator = _gen(5)
    seq = planner._warm_start(td)
    g, s, expected = _gen(5), obs, []
    for _ in range(3):
        expected.append(policy(s))
        s = env.world_model.moment_matched_step(s, policy(s), expected_num_samples, generator=g)
    torch.testing.assert_close(seq, torch.stack(expected, 1))
    repeat = _small(env, warm_start_policy=policy, warm_start_advance_state=False)
    torch.testing.assert_close(repeat._warm_start(td), policy(obs)[:, None].expand(2, 3, 2))


@pytest.mark.parametrize("fast", [True, False])
def test_diverging_model_scores_inf_instead_of_raising(fast):
    env = _dropout_env()
    model = env.world_model
    model.layers[-1].bias.data.fill_(float("nan"))
    # Record every assignment to the model's check_finite flag while planning: the planner
    # must never touch it (the model env asks for unchecked steps instead).
    writes = []

    class _Spy(type(model)):
        def __setattr__(self, name, value):
            if name == "check_finite":
                writes.append(value)
            super().__setattr__(name, value)

    model.__class__ = _Spy
    planner = _small(env, fast_path=fast)
    td = env.reset(TensorDict({"observation": torch.zeros(3)}, batch_size=[]))
    with pytest.warns(RuntimeWarning, match="no candidate scored a finite risk"):
        action = planner(td)["action"]
    assert writes == [] and model.check_finite is True
    assert torch.equal(action, torch.zeros(2)) and planner.num_fallbacks == 1
    info = planner.last_info
    assert bool(info["fallback"]) and info["risk"].item() == float("inf")
    assert info["num_nonfinite"] == 3 * 32  # every candidate of every generation: +inf


# -- docs ----------------------------------------------------------------------------------------
def test_docs_example_runs():
    import re
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "planner.md").read_text()
    section = text.split("## Use `CVaRPlanner` in your own TorchRL pipeline", 1)[1]
    section = section.split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1 and "CVaRPlanner(" in blocks[0]
    namespace: dict = {}
    exec(compile(blocks[0], "docs/planner.md", "exec"), namespace)
    assert torch.isfinite(namespace["info"]["risk"]).all()
