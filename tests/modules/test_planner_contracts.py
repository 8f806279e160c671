"""Package contracts: composition, extension points, bad input, keys, imports.

* Composition with no new planner code: PETS-shaped (CEM + mean), MBMF-shaped (random shooting,
  one particle, mean) and a user-written model env that implements the fast interface.
* A new risk measure and a new optimiser are each a single small class.
* Bad input fails early with a ``ValueError`` that says what was expected.
* Observation keys come from the env's specs.
* The package has no import cycle between its subpackages, ``modules`` never imports
  ``envs``, and nothing imports Hydra.
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import pytest
import torch
from support.toy_envs import PointMassModelEnv, TwoArmedRiskEnv
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.envs.utils import check_env_specs

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.planners import CVaRPlanner, ParticleEnv
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives.risk import (
    EmpiricalCVaR,
    GaussianCVaR,
    Mean,
    RiskMeasure,
    make_risk_measure,
)
from torchrl_ramco.optimizers import CEM, CMAES, Optimizer, RandomShooting, SepCMAES

OBS, ACT = 3, 2
PACKAGE = Path(__file__).parents[2] / "torchrl_ramco"


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _reward(obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
    return -next_obs.pow(2).sum(-1, keepdim=True)


def _dropout_env(**kwargs) -> DropoutModelEnv:
    with torch.random.fork_rng():
        torch.manual_seed(0)  # weight init of the toy model, without leaking the global seed
        model = DropoutWorldModel(OBS, ACT, hidden_sizes=(16, 16))
    kwargs = {"reward_fn": _reward, "generator": _gen(7), **kwargs}
    return DropoutModelEnv(
        model, action_spec=Bounded(-1.0, 1.0, (ACT,)), observation_spec=Unbounded((OBS,)), **kwargs
    )


def _start(*batch: int, key: str = "observation", seed: int = 1) -> TensorDict:
    return TensorDict({key: torch.randn(*batch, OBS, generator=_gen(seed))}, batch_size=batch)


# -- composition with no new planner code --------------------------------------------------------
def test_pets_shaped_planner_composes():
    # PETS (Chua et al. 2018): CEM over action sequences, the mean of the particle returns.
    env = _dropout_env()
    optimizer, measure = CEM(), Mean()
    planner = CVaRPlanner(
        env, planning_horizon=4, optim_steps=3, num_candidates=40, num_particles=5,
        optimizer=optimizer, risk_measure=measure, discount=0.9, generator=_gen(0),
    )  # fmt: skip
    assert planner.optimizer is optimizer and planner.risk_measure is measure
    assert (planner.planning_horizon, planner.optim_steps) == (4, 3)
    assert (planner.num_candidates, planner.num_particles, planner.discount) == (40, 5, 0.9)
    assert planner.fast_path
    action = planner(_start(3))["action"]
    assert action.shape == (3, ACT) and torch.isfinite(action).all()
    assert env.action_spec.is_in(action)
    # The object given is the one that searched: 3 problems, population N, G generations.
    assert optimizer.batch_shape == (3,) and optimizer.population_size == 40
    assert optimizer.num_evaluations == 3 * 40
    info = planner.last_info
    torch.testing.assert_close(info["risk"], -info["return_mean"])  # Mean: loss = -mean
    assert info["return_std"].gt(0).all()  # five sampled dropout models disagree


def test_mbmf_shaped_planner_composes():
    # MBMF (Nagabandi et al. 2018): a deterministic model, random shooting, one trajectory.
    env = _dropout_env(mode="mean")
    optimizer, measure = RandomShooting(), Mean()
    planner = CVaRPlanner(
        env, planning_horizon=3, optim_steps=1, num_candidates=256, num_particles=1,
        optimizer=optimizer, risk_measure=measure, generator=_gen(0),
    )  # fmt: skip
    assert planner.optimizer is optimizer and planner.risk_measure is measure
    assert planner.num_particles == 1 and planner.num_candidates == 256
    assert optimizer.solution == "best" and optimizer.box_handling == "project"
    action = planner(_start(2))["action"]
    assert action.shape == (2, ACT) and torch.isfinite(action).all()
    assert env.action_spec.is_in(action)
    info = planner.last_info
    assert torch.equal(info["return_std"], torch.zeros(2))
    torch.testing.assert_close(info["risk"], -info["return_mean"])
    torch.testing.assert_close(info["risk"], optimizer.best_loss)  # the best sample is the plan


def _ended(obs: Tensor, act: Tensor, next_obs: Tensor) -> Tensor:
    return next_obs[..., :1] > 0.3


@pytest.mark.parametrize("mode", ["fixed", "mean"])  # RAMCO's particles, MBMF's mean model
def test_dropout_termination_fast_path_equals_generic_path(mode):
    # A terminated particle earns nothing afterwards on both paths, so they plan alike; the
    # rule changes the plan's scores (here it ends most particles within the horizon).
    def plan(fast, termination_fn):
        env = _dropout_env(mode=mode, termination_fn=termination_fn)
        planner = CVaRPlanner(
            env, planning_horizon=4, optim_steps=2, num_candidates=16,
            num_particles=1 if mode == "mean" else 3, optimizer=CEM(), risk_measure=Mean(),
            discount=0.9, generator=_gen(0), fast_path=fast,
        )  # fmt: skip
        return planner(_start(2))["action"], planner.last_info["risk"]

    (a_fast, r_fast), (a_slow, r_slow) = plan(True, _ended), plan(False, _ended)
    torch.testing.assert_close(a_fast, a_slow)
    torch.testing.assert_close(r_fast, r_slow)
    _, r_free = plan(True, None)
    assert not torch.allclose(r_fast, r_free)


# -- a user-written model env with the fast interface --------------------------------------------
class _LinearModel(nn.Module):
    def __init__(self, a: Tensor, b: Tensor) -> None:
        super().__init__()
        self.register_buffer("a", a)
        self.register_buffer("b", b)

    def forward(self, obs: Tensor, action: Tensor, noise: Tensor) -> Tensor:
        return obs @ self.a.T + action @ self.b.T + noise


class _LinearParticles:
    """``ParticleRollout``: particle ``m`` adds its own noise ``w_m`` at every step."""

    def __init__(self, env: LinearParticleEnv, obs: Tensor, noise: Tensor) -> None:
        self.env, self.obs, self.noise = env, obs, noise

    @property
    def state(self) -> TensorDictBase:
        return TensorDict(noise=self.noise, batch_size=self.noise.shape[:-1])

    def returns(self, actions: Tensor, discount: float) -> Tensor:
        self.env.fast_calls += 1
        obs, noise, out = self.obs[..., None, None, :], self.noise.unsqueeze(-3), 0.0
        for t in range(actions.shape[-2]):  # obs (*B, N, M, d) after the first step
            obs = self.env.world_model(obs, actions[..., t, None, :], noise)
            out = out - discount**t * obs.pow(2).sum(-1)
        return out


class LinearParticleEnv(ModelBasedEnvBase):
    """``s' = A s + B a + w_m``, reward ``-|s'|^2``, never done; ``w_m`` one draw per particle."""

    def __init__(self, a: Tensor, b: Tensor, noise_std: float = 0.1) -> None:
        super().__init__(_LinearModel(a, b), batch_size=torch.Size(()))
        self.noise_std, self.steps, self.fast_calls = noise_std, 0, 0
        self.observation_spec = Composite(observation=Unbounded((b.shape[0],)))
        self.state_spec = Composite(noise=Unbounded((b.shape[0],)))  # carried by env.rollout
        self.action_spec = Bounded(-1.0, 1.0, shape=(b.shape[1],))
        self.reward_spec = Unbounded((1,))

    def _flags(self, td: TensorDictBase) -> dict[str, Tensor]:
        done = torch.zeros(*td.batch_size, 1, dtype=torch.bool)
        return {"done": done, "terminated": done.clone()}

    def _reset(self, tensordict: TensorDictBase, **kwargs) -> TensorDictBase:
        obs = tensordict.get("observation")
        noise = tensordict.get("noise", torch.zeros_like(obs))
        return TensorDict(
            observation=obs.clone(), noise=noise, **self._flags(tensordict),
            batch_size=tensordict.batch_size,
        )  # fmt: skip

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.steps += 1
        obs, act = tensordict.get("observation"), tensordict.get("action")
        nxt = self.world_model(obs, act, tensordict.get("noise"))
        reward = -nxt.pow(2).sum(-1, keepdim=True)
        return TensorDict(
            observation=nxt, reward=reward, **self._flags(tensordict),
            batch_size=tensordict.batch_size,
        )  # fmt: skip

    def particle_rollout(self, tensordict, num_particles, *, generator=None) -> _LinearParticles:
        obs = tensordict.get("observation")
        shape = (*tensordict.batch_size, num_particles, obs.shape[-1])
        noise = self.noise_std * torch.randn(shape, generator=generator)
        return _LinearParticles(self, obs, noise)

    def _set_seed(self, seed: int | None) -> None:
        pass


def _linear_env() -> LinearParticleEnv:
    # Unstable (eigenvalue 1.1): doing nothing drifts away from the origin.
    return LinearParticleEnv(torch.tensor([[1.1, 0.2], [0.0, 0.9]]), 0.5 * torch.eye(2))


LINEAR_START = torch.tensor([[1.0, -1.0], [0.5, 2.0], [-1.5, 0.3]])


def _linear_planner(env, fast_path=None, seed=0):
    return CVaRPlanner(
        env, planning_horizon=3, optim_steps=4, num_candidates=32, num_particles=6,
        risk_measure=Mean(), discount=0.9, generator=_gen(seed), fast_path=fast_path,
    )  # fmt: skip


def test_user_env_is_a_particle_env_and_the_fast_path_is_the_default():
    env = _linear_env()
    td = TensorDict(observation=LINEAR_START, batch_size=[3])
    assert isinstance(env, ParticleEnv) and not env.batch_locked
    check_env_specs(env, tensordict=env.reset(td))
    env.steps = 0
    planner = _linear_planner(env)
    assert planner.fast_path
    planner(td.clone())
    # one returns() per generation, plus the re-scored mean; env.step never runs
    assert (env.fast_calls, env.steps) == (4 + 1, 0)
    generic = _linear_planner(env, fast_path=False)
    assert not generic.fast_path
    env.fast_calls = 0
    generic(td.clone())
    assert env.fast_calls == 0 and env.steps == (4 + 1) * 3


def test_user_env_fast_path_equals_generic_path():
    env = _linear_env()
    td = TensorDict(observation=LINEAR_START, batch_size=[3])
    fast = _linear_planner(env, seed=3)
    generic = _linear_planner(env, fast_path=False, seed=3)
    a_fast, a_generic = fast(td.clone())["action"], generic(td.clone())["action"]
    torch.testing.assert_close(a_fast, a_generic)
    torch.testing.assert_close(fast.last_info["risk"], generic.last_info["risk"])
    assert fast.last_info["return_std"].gt(0).all()  # the particles' noise is in play


def test_user_env_planner_beats_the_zero_action():
    # Closed loop on the true system (fresh noise per step, the same for both controllers):
    # the summed reward of MPC must beat doing nothing. A margin is easy here: with |a| <= 1
    # and B = 0.5 I the planner can pull every start towards the origin, while the unstable
    # mode of A drives the zero-action state away.
    env, g = _linear_env(), _gen(11)
    planner = _linear_planner(env)
    noise = 0.1 * torch.randn(8, *LINEAR_START.shape, generator=g)
    obs_mpc = obs_zero = LINEAR_START
    ret_mpc = ret_zero = torch.zeros(3)
    for w in noise:
        action = planner(TensorDict(observation=obs_mpc, batch_size=[3]))["action"]
        assert env.action_spec.is_in(action)
        obs_mpc = env.world_model(obs_mpc, action, w)
        obs_zero = env.world_model(obs_zero, torch.zeros_like(action), w)
        ret_mpc, ret_zero = ret_mpc - obs_mpc.pow(2).sum(-1), ret_zero - obs_zero.pow(2).sum(-1)
    assert (ret_mpc > ret_zero + 1.0).all(), (ret_mpc, ret_zero)
    assert (obs_mpc.norm(dim=-1) < 0.5 * LINEAR_START.norm(dim=-1)).all()


# -- extension points: one class each ------------------------------------------------------------
class Quantile(RiskMeasure):
    """Loss ``-q``-quantile of the returns (a VaR): a whole new risk measure."""

    def __init__(self, q: float = 0.5) -> None:
        self.q = q

    def forward(self, returns: Tensor) -> Tensor:
        return -returns.quantile(self.q, dim=-1)


@pytest.mark.parametrize("q, safe", [(0.05, True), (0.5, False)])
def test_a_new_risk_measure_is_one_class(q, safe):
    # Risky arm: mean 1, std 2 per particle. Its 5 % quantile is about -2.3 (below the safe
    # arm's 0), its median about 1 (above).
    measure = Quantile(q)
    assert repr(measure) == f"Quantile(q={q})" and measure == Quantile(q)
    assert measure(torch.tensor([1.0, float("nan")])).item() == float("inf")  # rule inherited
    env = TwoArmedRiskEnv(seed=1)
    planner = CVaRPlanner(
        env, planning_horizon=1, optim_steps=3, num_candidates=32, num_particles=32,
        risk_measure=measure, generator=_gen(0),
    )  # fmt: skip
    assert planner.risk_measure is measure
    assert bool((planner(env.reset())["action"] < 0).item()) is safe


class BestGaussian(Optimizer):
    """Fixed-spread Gaussian search that re-centres on the best candidate so far."""

    min_population_size = 2

    def ask(self) -> Tensor:
        return self.constrain(self.mean.unsqueeze(-2) + 0.3 * self.randn())

    def tell(self, x: Tensor, losses: Tensor) -> None:
        self.record(x, losses)
        self.state.mean = self.best_solution.clone()


def test_a_new_optimizer_is_one_class():
    env = PointMassModelEnv()  # goal at the origin from (1, -1): push towards (-1, +1)
    optimizer = BestGaussian(solution="best")
    planner = CVaRPlanner(
        env, planning_horizon=3, optim_steps=4, num_candidates=32, num_particles=1,
        optimizer=optimizer, generator=_gen(0),
    )  # fmt: skip
    assert planner.optimizer is optimizer
    action = planner(env.reset())["action"]
    assert env.action_spec.is_in(action)
    assert torch.dot(action, torch.tensor([-1.0, 1.0])) > 0.5
    assert optimizer.num_evaluations == 4 * 32
    with pytest.raises(ValueError, match="num_candidates must be an int >= 2 for BestGaussian"):
        CVaRPlanner(env, num_candidates=1, optimizer=BestGaussian())


# -- bad input -----------------------------------------------------------------------------------
_EXPECTED = r"observation 'observation'.*shape \(\*batch, 3\) and dtype torch\.float32"


def _planner(env, fast_path=None, **kwargs):
    kwargs = {"planning_horizon": 2, "optim_steps": 2, "num_candidates": 8, "num_particles": 2,
              "generator": _gen(0), **kwargs}  # fmt: skip
    return CVaRPlanner(env, fast_path=fast_path, **kwargs)


@pytest.mark.parametrize("fast", [True, False], ids=["fast_path", "generic_path"])
def test_observation_of_the_wrong_size_is_named(fast):
    planner = _planner(_dropout_env(), fast_path=fast)
    td = TensorDict(observation=torch.zeros(2, OBS + 1), batch_size=[2])
    with pytest.raises(ValueError, match=_EXPECTED + r", got shape \(2, 4\)"):
        planner(td)


@pytest.mark.parametrize("fast", [True, False], ids=["fast_path", "generic_path"])
def test_missing_observation_key_is_named(fast):
    planner = _planner(_dropout_env(), fast_path=fast)
    td = TensorDict(obs=torch.zeros(2, OBS), batch_size=[2])
    with pytest.raises(ValueError, match=_EXPECTED + r"; the tensordict has keys \['obs'\]"):
        planner(td)


@pytest.mark.parametrize("fast", [True, False], ids=["fast_path", "generic_path"])
def test_float64_observation_for_a_float32_spec_is_named(fast):
    planner = _planner(_dropout_env(), fast_path=fast)
    td = TensorDict(observation=torch.zeros(2, OBS, dtype=torch.float64), batch_size=[2])
    with pytest.raises(ValueError, match=_EXPECTED + r", got .*torch\.float64"):
        planner(td)


@pytest.mark.parametrize("optimizer", ["cmaes", "sep_cmaes", CMAES(), SepCMAES()], ids=str)
def test_too_few_candidates_for_cmaes_name_num_candidates(optimizer):
    with pytest.raises(ValueError, match=r"num_candidates must be an int >= 2 .*got 1"):
        CVaRPlanner(PointMassModelEnv(), num_candidates=1, optimizer=optimizer)
    # one candidate is enough for an optimiser that needs no more
    CVaRPlanner(PointMassModelEnv(), num_candidates=1, optimizer="random_shooting")


@pytest.mark.parametrize(
    "build",
    [
        lambda: GaussianCVaR(alpha="0.5"),
        lambda: EmpiricalCVaR(alpha="0.5"),
        lambda: make_risk_measure("gaussian_cvar", alpha="0.5"),
    ],
)
def test_alpha_as_a_string_is_rejected(build):
    with pytest.raises(ValueError, match=r"alpha must be a float in \(0, 1\], got '0.5'"):
        build()


def test_all_candidates_diverging_warns_once_and_counts():
    env = _dropout_env()
    env.world_model.layers[-1].bias.data.fill_(float("nan"))
    planner = _planner(env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # "once" must be the planner's doing
        first = planner(_start(2))["action"]
        second = planner(_start(2, seed=2))["action"]
    runtime = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(runtime) == 1, [str(w.message) for w in caught]
    assert "no candidate scored a finite risk" in str(runtime[0].message)
    assert planner.num_fallbacks == 4  # 2 problems per call, both calls
    assert bool(planner.last_info["fallback"].all())
    assert torch.isfinite(first).all() and torch.isfinite(second).all()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_missing_device_gives_the_envs_error():
    small = {"state_dim": 4, "action_dim": 2, "hidden_dim": 8}
    with pytest.raises(ValueError) as reference:
        EidosEnv(**small, device="cuda")
    message = str(reference.value)
    assert "cuda" in message
    model = DropoutWorldModel(4, 2, hidden_sizes=(8, 8))
    with pytest.raises(ValueError) as from_env:
        DropoutModelEnv.from_env(EidosEnv(**small), model, device="cuda")
    assert str(from_env.value) == message
    planner = _planner(DropoutModelEnv.from_env(EidosEnv(**small), model))
    with pytest.raises(ValueError) as to:
        planner.to("cuda")
    assert str(to.value) == message
    planner.to("cpu")  # a device that exists is fine


# -- keys from specs -----------------------------------------------------------------------------
def test_observation_key_comes_from_the_spec():
    env = _dropout_env(observation_key="state")
    assert env.observation_keys == ["state"]
    td = _start(2, key="state")
    actions = {}
    for fast in (True, False):
        planner = _planner(env, fast_path=fast, num_particles=3)
        assert planner.observation_keys == ["state"]
        out = planner(td.clone())
        assert "observation" not in out.keys()
        actions[fast] = out["action"]
        assert env.action_spec.is_in(actions[fast])
    torch.testing.assert_close(actions[True], actions[False])
    # warm starts read the same key (a TensorDictModule, or a plain callable on the tensor)
    module = TensorDictModule(lambda s: torch.tanh(s[..., :ACT]), ["state"], ["action"])
    for policy in (module, lambda s: torch.tanh(s[..., :ACT])):
        assert torch.isfinite(_planner(env, warm_start_policy=policy)(td.clone())["action"]).all()
    with pytest.raises(ValueError, match=r"observation 'state'"):
        _planner(env)(_start(2))


def test_action_key_comes_from_the_env():
    env = _dropout_env(observation_key="state", action_key="act")
    assert env.action_key == "act" and env.full_action_spec["act"].shape == (ACT,)
    td = _start(2, key="state")
    actions = {}
    for fast in (True, False):
        planner = _planner(env, fast_path=fast, num_particles=3)
        assert planner.action_key == "act" and planner.action_spec.shape == (ACT,)
        out = planner(td.clone())
        assert "action" not in out.keys()
        actions[fast] = out["act"]
    torch.testing.assert_close(actions[True], actions[False])
    module = TensorDictModule(lambda s: torch.tanh(s[..., :ACT]), ["state"], ["act"])
    assert torch.isfinite(_planner(env, warm_start_policy=module)(td.clone())["act"]).all()
    # from_env takes the real env's action key
    real = EidosEnv(state_dim=OBS, action_dim=ACT, hidden_dim=8)
    assert (
        DropoutModelEnv.from_env(real, DropoutWorldModel(OBS, ACT, (8, 8))).action_key == "action"
    )


# -- imports -------------------------------------------------------------------------------------
def _node(dotted: str, subpackages: set[str], top_modules: set[str]) -> str:
    """The graph node of an import inside the package: its subpackage or top-level module."""
    parts = dotted.split(".")
    if len(parts) > 1 and (parts[1] in subpackages or parts[1] in top_modules):
        return parts[1]
    return "torchrl_ramco"  # the package's own __init__


def _imports(path: Path) -> list[tuple[str, int]]:
    """Every module imported anywhere in ``path`` (any scope), absolute, with its line."""
    # the package a relative import starts from (for pkg/__init__.py and pkg/mod.py: pkg)
    package = path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module
            if name == "torchrl_ramco":  # from torchrl_ramco import envs, ...
                found += [(f"{name}.{alias.name}", node.lineno) for alias in node.names]
            else:
                found.append((name, node.lineno))
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", None))
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append((node.args[0].value, node.lineno))
    return found


def _import_graph() -> dict[str, dict[str, list[str]]]:
    """``graph[a][b]``: the ``file:line`` sites where node ``a`` imports node ``b``."""
    subpackages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    top_modules = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, dict[str, list[str]]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent)
        src = _node(".".join(rel.with_suffix("").parts), subpackages, top_modules)
        graph.setdefault(src, {})
        for name, line in _imports(path):
            if name == "torchrl_ramco" or name.startswith("torchrl_ramco."):
                dst = _node(name, subpackages, top_modules)
                if dst != src:
                    graph[src].setdefault(dst, []).append(f"{rel}:{line}")
    return graph


def _find_cycle(graph: dict[str, dict[str, list[str]]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, {})):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_import_graph_sees_every_kind_of_import():
    graph = _import_graph()
    assert {"envs", "modules", "objectives", "optimizers", "trainers", "warmup"} <= set(graph)
    assert {"_checks", "_registry"} <= set(graph)
    # a module-level and a TYPE_CHECKING import of envs -> modules are both seen
    sites = graph["envs"]["modules"]
    assert any("model_based.py" in s for s in sites)
    assert any("_dropout_particles.py" in s for s in sites)
    cycle = _find_cycle({"a": {"b": []}, "b": {"c": []}, "c": {"a": []}})
    assert cycle == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b": []}, "b": {}}) is None


def test_no_import_cycle_between_subpackages():
    graph = _import_graph()
    cycle = _find_cycle(graph)
    if cycle:
        hops = [f"{a} -> {b} ({', '.join(graph[a][b])})" for a, b in zip(cycle, cycle[1:])]
        pytest.fail("import cycle " + " -> ".join(cycle) + ":\n" + "\n".join(hops))


def test_modules_never_import_envs():
    sites = _import_graph().get("modules", {}).get("envs", [])
    assert not sites, f"torchrl_ramco.modules imports torchrl_ramco.envs at {sites}"


def test_the_library_never_imports_hydra():
    offending = [
        f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for name, line in _imports(path)
        if name.split(".")[0] in ("hydra", "omegaconf")
    ]
    assert not offending, offending


@pytest.mark.parametrize("heading", ["## Writing an optimiser", "## Writing a risk measure"])
def test_docs_extension_examples_run(heading, monkeypatch):
    import re

    from torchrl_ramco.optimizers import OPTIMIZERS

    monkeypatch.setattr(OPTIMIZERS, "_entries", dict(OPTIMIZERS._entries))  # keep names clean
    text = (Path(__file__).parents[2] / "docs" / "planner.md").read_text()
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, f"docs/planner.md lost the example of {heading!r}"
    namespace: dict = {}
    exec(compile(blocks[0], "docs/planner.md", "exec"), namespace)
    if "planner" in namespace:
        measure = namespace["planner"].risk_measure
        assert repr(measure) == "Quantile(q=0.1)"
        assert measure(torch.tensor([[1.0, float("nan")]])).isinf().all()
    else:
        torch.testing.assert_close(
            namespace["opt"].recommend(), namespace["target"].expand(2, 3), atol=0.1, rtol=0
        )
