"""Tests of the batched ask/tell optimisers in ``torchrl_ramco/optimizers/``.

Evaluations to reach f < 1e-8, median of seeds 0-2 (pycma: seed + 1), float64, x0 = 0.5
(sphere, ellipsoid with condition 1e6) or 0 (Rosenbrock), sigma0 = 0.5, default population
4 + floor(3 ln n). "pycma" is pycma 4.6 with ``CMA_active=False``, the same (non-active)
algorithm as ours, and is what the tests compare with; pycma's default, active CMA (negative
weights), is shown for reference. Measured on this machine:

| problem               | ours   | pycma  | pycma default (active) |
|-----------------------|--------|--------|------------------------|
| sphere 10             |  1,270 |  1,160 |  1,280                 |
| ellipsoid 10          |  5,540 |  5,510 |  3,840                 |
| Rosenbrock 10         |  5,870 |  6,040 |  4,660                 |
| sphere 40             |  4,440 |  4,650 |  4,515                 |
| ellipsoid 40          | 66,915 | 65,595 | 47,610                 |
| Rosenbrock 40         | 78,870 | 78,060 | 59,760                 |
| sep: sphere 10        |  1,060 |  1,080 |  1,040                 |
| sep: ellipsoid 10     |  2,270 |  2,890 |  2,030                 |

The tests assert ours <= 1.5 x pycma's median, both run in the test with the same settings
(two seeds in the fast suite, three in the slow one; the 40-D runs and sep-ellipsoid are slow).
"""

import math
import re
import statistics

import numpy as np
import pytest
import torch
from torch import Tensor

from torchrl_ramco._checks import check_float
from torchrl_ramco.optimizers import (
    CEM,
    CMAES,
    OPTIMIZERS,
    Optimizer,
    RandomShooting,
    SepCMAES,
    make_optimizer,
)

try:  # pycma is a hard requirement of the dev extra: its comparisons never become skips
    import cma
except ImportError as err:  # the message is the point
    raise ImportError(
        "tests/optimizers/test_optimizers.py compares with pycma: pip install '.[dev]'"
    ) from err

SEEDS = (0, 1, 2)
TARGET = 1e-8
NAMES = ("cmaes", "sep_cmaes", "cem", "random_shooting")


def sphere(x):
    return (x**2).sum(-1)


def ellipsoid(x):
    # Condition number 1e6, axis-parallel (so also separable).
    n = x.shape[-1]
    if isinstance(x, torch.Tensor):
        scale = 1e6 ** (torch.arange(n, dtype=x.dtype) / (n - 1))
    else:
        scale = 1e6 ** (np.arange(n) / (n - 1))
    return (scale * x**2).sum(-1)


def rosenbrock(x):
    return (100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2).sum(-1)


PROBLEMS = {"sphere": sphere, "ellipsoid": ellipsoid, "rosenbrock": rosenbrock}


def _x0(name, dim):
    return 0.0 if name == "rosenbrock" else 0.5


def _ours(name, dim, seed, covariance="full", max_evals=200_000):
    f = PROBLEMS[name]
    mean = torch.full((dim,), _x0(name, dim), dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    opt = CMAES(sigma=0.5, covariance=covariance).reset(mean, generator=g)
    while opt.num_evaluations < max_evals:
        x = opt.ask()
        opt.tell(x, f(x))
        if opt.best_loss.item() < TARGET:
            return opt.num_evaluations
    return math.inf


def _pycma(name, dim, seed, diagonal=False, max_evals=200_000):
    f = PROBLEMS[name]
    opts = {
        "seed": seed + 1,
        "verbose": -9,
        "ftarget": TARGET,
        "maxfevals": max_evals,
        "CMA_active": False,
        "CMA_diagonal": diagonal,
    }
    es = cma.CMAEvolutionStrategy([_x0(name, dim)] * dim, 0.5, opts)
    while not es.stop():
        xs = es.ask()
        es.tell(xs, [float(f(np.asarray(x))) for x in xs])
    return es.result.evaluations if es.result.fbest < TARGET else math.inf


def _compare(name, dim, covariance="full", seeds=SEEDS):
    ours = [_ours(name, dim, s, covariance) for s in seeds]
    theirs = [_pycma(name, dim, s, diagonal=covariance == "diagonal") for s in seeds]
    print(f"{name}-{dim} {covariance}: ours {ours}, pycma {theirs}")
    assert all(math.isfinite(e) for e in ours), f"ours did not reach {TARGET}: {ours}"
    assert statistics.median(ours) <= 1.5 * statistics.median(theirs), (ours, theirs)


# ---------------------------------------------------------------------- optimiser quality


@pytest.mark.parametrize(
    "name, dim",
    [
        ("sphere", 10),
        ("ellipsoid", 10),
        ("rosenbrock", 10),
        pytest.param("sphere", 40, marks=pytest.mark.slow),
        pytest.param("ellipsoid", 40, marks=pytest.mark.slow),
        pytest.param("rosenbrock", 40, marks=pytest.mark.slow),
    ],
)
def test_cmaes_evaluations_close_to_pycma(name, dim, request):
    # Two seeds in the fast suite (pycma dominates its run time), three in the slow one.
    slow = request.node.get_closest_marker("slow") is not None
    _compare(name, dim, seeds=SEEDS if slow else SEEDS[:2])


@pytest.mark.parametrize("name", ["sphere", pytest.param("ellipsoid", marks=pytest.mark.slow)])
def test_sep_cmaes_evaluations_close_to_pycma(name):
    # pycma's CMA_diagonal=True is sep-CMA-ES throughout.
    _compare(name, 10, covariance="diagonal", seeds=SEEDS[:2])


def test_default_parameters_follow_hansens_tutorial():
    opt = CMAES().reset(torch.zeros(10))
    p = opt.params
    assert opt.population_size == 4 + math.floor(3 * math.log(10)) == 10
    assert p.mu == 5
    w = torch.log(torch.tensor(5.5)) - torch.log(torch.arange(1.0, 6.0))
    torch.testing.assert_close(p.weights, w / w.sum())
    mu_eff = 1 / (p.weights.double() ** 2).sum().item()
    assert p.mu_eff == pytest.approx(mu_eff)
    assert p.c_sigma == pytest.approx((mu_eff + 2) / (10 + mu_eff + 5))
    assert p.c_1 == pytest.approx(2 / (11.3**2 + mu_eff))
    for sep in (CMAES(covariance="diagonal"), SepCMAES()):
        q = sep.reset(torch.zeros(10)).params
        assert q.c_1 == pytest.approx(p.c_1 * 12 / 3)
        assert q.c_mu == pytest.approx(p.c_mu * 12 / 3)


# ---------------------------------------------------------------------- equivalence


def _run_batched(covariance, noise_seed, means, sigmas, offsets, generations):
    batched = CMAES(sigma=sigmas, covariance=covariance, population_size=8)
    batched.reset(means, generator=torch.Generator().manual_seed(noise_seed))
    for _ in range(generations):
        x = batched.ask()
        batched.tell(x, sphere(x - offsets[:, None]))
    return batched


@pytest.mark.parametrize("covariance", ["full", "diagonal"])
def test_batched_equals_independent_runs(covariance):
    """B problems in one optimiser == B optimisers fed the same per-problem draws.

    ``ask`` makes one ``randn((*batch, population, dim))`` call per generation, so problem b
    sees ``z[b]`` of that draw; replaying the stream and passing ``noise=z[b]`` to a
    single-problem optimiser must reproduce problem b.
    """
    b, dim, gens = 3, 5, 40
    g = torch.Generator().manual_seed(7)
    means = torch.randn(b, dim, generator=g, dtype=torch.float64)
    sigmas = torch.tensor([0.3, 0.5, 1.0], dtype=torch.float64)
    offsets = torch.randn(b, dim, generator=g, dtype=torch.float64)
    batched = _run_batched(covariance, 11, means, sigmas, offsets, gens)

    singles = [
        CMAES(sigma=sigmas[i].item(), covariance=covariance, population_size=8).reset(means[i])
        for i in range(b)
    ]
    replay = torch.Generator().manual_seed(11)
    for _ in range(gens):
        z = torch.randn(b, 8, dim, generator=replay, dtype=torch.float64)
        for i, opt in enumerate(singles):
            x = opt.ask(noise=z[i])
            opt.tell(x, sphere(x - offsets[i]))
    for i, opt in enumerate(singles):
        torch.testing.assert_close(batched.mean[i], opt.mean)
        torch.testing.assert_close(batched.state.sigma[i], opt.state.sigma)
        torch.testing.assert_close(batched.state.cov[i], opt.state.cov)
        torch.testing.assert_close(batched.best_loss[i], opt.best_loss)
    assert batched.generation == gens and batched.num_evaluations == 8 * gens
    # The problems did progress (else equality would be trivial).
    assert (batched.best_loss < sphere(means - offsets) * 1e-2).all()


# ---------------------------------------------------------------------- determinism


@pytest.mark.parametrize("box_handling", ["squash", "project"])
@pytest.mark.parametrize("name", NAMES)
def test_determinism_with_seeded_generator(name, box_handling):
    def run(seed):
        g = torch.Generator().manual_seed(seed)
        opt = make_optimizer(name, population_size=12, box_handling=box_handling)
        opt.reset(torch.ones(2, 6), lower=-2, upper=2, generator=g)
        for _ in range(10):
            x = opt.ask()
            opt.tell(x, rosenbrock(x))
        return opt.mean, opt.best_solution

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[1], c[1])


def test_reset_reuses_the_object_and_restarts_the_stream():
    # One optimiser object serves every planner call: reset with a generator in the same state
    # gives the same run as a fresh object.
    opt = CMAES(sigma=0.3, population_size=6)
    first = []
    for _ in range(2):
        assert opt.reset(torch.zeros(2, 4), generator=torch.Generator().manual_seed(5)) is opt
        assert opt.generation == 0 and opt.num_evaluations == 0
        assert torch.isinf(opt.best_loss).all()
        for _ in range(3):
            x = opt.ask()
            opt.tell(x, sphere(x - 1.0))
        first.append(opt.mean.clone())
    assert torch.equal(first[0], first[1])


# ---------------------------------------------------------------------- bounds


@pytest.mark.parametrize("name", NAMES)
def test_bounds_respected(name):
    lower = torch.tensor([-1.0, -1.0, 0.0, -2.0])
    upper = torch.tensor([1.0, 0.5, 1.0, 2.0])
    g = torch.Generator().manual_seed(0)
    # The unconstrained optimum (3, ...) lies outside the box in every coordinate.
    target = torch.full((4,), 3.0)
    # (std=0.5 as the default before the per-coordinate 0.25 (upper - lower).)
    kwargs = {"sigma": 2.0} if "cmaes" in name else {"std": 0.5}
    opt = make_optimizer(name, population_size=100, box_handling="project", **kwargs)
    opt.reset(torch.zeros(2, 4), lower=lower, upper=upper, generator=g)
    for _ in range(60):
        x = opt.ask()
        assert x.shape == (2, 100, 4)
        assert (x >= lower).all() and (x <= upper).all()
        opt.tell(x, sphere(x - target))
    for t in (opt.mean, opt.best_solution, opt.recommend()):
        assert (t >= lower).all() and (t <= upper).all()
    if name != "random_shooting":
        # The distribution contracts onto the box corner closest to the optimum.
        torch.testing.assert_close(opt.best_solution, upper.expand(2, 4), atol=1e-2, rtol=0)


def test_bounded_cmaes_converges_on_face():
    # Optimum (2, 0, ..., 0) projected onto [-1, 1]^n is (1, 0, ..., 0).
    dim = 6
    g = torch.Generator().manual_seed(1)
    opt = CMAES(sigma=0.5, box_handling="project")
    opt.reset(torch.zeros(dim, dtype=torch.float64), lower=-1, upper=1, generator=g)
    target = torch.zeros(dim, dtype=torch.float64)
    target[0] = 2.0
    for _ in range(300):
        x = opt.ask()
        opt.tell(x, sphere(x - target))
    expected = target.clone()
    expected[0] = 1.0
    torch.testing.assert_close(opt.mean, expected, atol=1e-6, rtol=0)
    assert opt.best_loss.item() == pytest.approx(1.0, abs=1e-10)


@pytest.mark.parametrize("name", NAMES)
def test_squash_samples_outside_the_box(name):
    # "squash": the box only sets the default spread; the search itself is unbounded (the
    # caller scores candidates at their clip), so samples and the initial mean may leave it.
    g = torch.Generator().manual_seed(0)
    opt = make_optimizer(name, population_size=500, box_handling="squash")
    mean = torch.tensor([0.9, -0.9, 2.0])
    opt.reset(mean, lower=-1, upper=1, generator=g)
    assert torch.equal(opt.mean, mean)
    x = opt.ask()
    assert (x.abs() > 1).any(-2).all()
    torch.testing.assert_close(opt.project(x), x.clamp(-1, 1))
    # "project": every sample, and the initial mean, is clipped onto the box.
    opt = make_optimizer(name, population_size=500, box_handling="project")
    opt.reset(mean, lower=-1, upper=1, generator=g)
    torch.testing.assert_close(opt.mean, torch.tensor([0.9, -0.9, 1.0]))
    assert (opt.ask().abs() <= 1).all()


def test_squash_with_bounds_draws_as_unbounded():
    # The planner's default: a "squash" optimiser on the [-1, 1] box makes the same draws and
    # updates as an unbounded one with spread 0.5 (the planner's previous setting).
    for name, spread in (("cmaes", "sigma"), ("sep_cmaes", "sigma"), ("cem", "std")):
        runs = []
        for kwargs, box in (({}, dict(lower=-1.0, upper=1.0)), ({spread: 0.5}, {})):
            opt = make_optimizer(name, population_size=10, **kwargs)
            opt.reset(torch.full((2, 4), 0.7), generator=torch.Generator().manual_seed(2), **box)
            for _ in range(5):
                x = opt.ask()
                opt.tell(x, sphere(x.clamp(-1, 1) - 0.9))
            runs.append((x, opt.mean))
        assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1]), name


# ---------------------------------------------------------------------- non-finite losses


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_losses_never_become_best(name):
    g = torch.Generator().manual_seed(0)
    opt = make_optimizer(name, population_size=12).reset(torch.zeros(2, 3), generator=g)
    for gen in range(15):
        x = opt.ask()
        losses = sphere(x)
        # Poison the best half of problem 0 and, every other generation, all of problem 1.
        best_half = losses[0].argsort()[:6]
        losses[0, best_half] = torch.tensor([float("nan"), float("inf"), -float("inf")] * 2)
        if gen % 2 == 0:
            losses[1] = float("nan")
        opt.tell(x, losses)
        assert torch.isfinite(opt.best_loss[0])
        assert torch.isfinite(opt.best_loss[1]) == (gen > 0)
        assert torch.isfinite(opt.mean).all()
    # The recorded best of problem 0 is never one of the poisoned candidates' values.
    assert opt.best_loss[0] > 0


@pytest.mark.parametrize("name", ["cmaes", "sep_cmaes", "cem"])
def test_all_non_finite_keeps_distribution(name):
    opt = make_optimizer(name, population_size=8).reset(torch.ones(3), generator=torch.Generator())
    before = {k: v.clone() for k, v in vars(opt.state).items() if isinstance(v, torch.Tensor)}
    x = opt.ask()
    opt.tell(x, torch.full((8,), float("nan")))
    assert opt.best_loss.item() == float("inf")
    assert torch.equal(opt.best_solution, torch.ones(3))
    for key, value in before.items():
        assert torch.equal(getattr(opt.state, key), value), key
    assert opt.generation == 1


# ---------------------------------------------------------------------- CEM, random shooting


@pytest.mark.parametrize("cls", [CEM, RandomShooting])
def test_cem_and_random_shooting_improve_on_sphere(cls):
    g = torch.Generator().manual_seed(0)
    start = torch.full((4, 5), 0.8)
    opt = cls(population_size=100, box_handling="project")
    opt.reset(start, lower=-1.0, upper=1.0, generator=g)
    for _ in range(20):
        x = opt.ask()
        opt.tell(x, sphere(x - 0.3))
    initial = sphere(start - 0.3)  # 1.25
    factor = 1e-4 if cls is CEM else 0.2
    assert (opt.best_loss < factor * initial).all(), opt.best_loss
    if cls is CEM:
        torch.testing.assert_close(opt.mean, torch.full((4, 5), 0.3), atol=0.02, rtol=0)


def test_cem_unbounded_and_min_std():
    g = torch.Generator().manual_seed(0)
    opt = CEM(std=1.0, min_std=0.05, population_size=100).reset(torch.zeros(2), generator=g)
    for _ in range(30):
        x = opt.ask()
        opt.tell(x, sphere(x - 3.0))
    torch.testing.assert_close(opt.mean, torch.full((2,), 3.0), atol=0.02, rtol=0)
    assert (opt.state.std >= 0.05).all()


def test_random_shooting_unbounded_is_gaussian_around_mean():
    g = torch.Generator().manual_seed(0)
    opt = RandomShooting(std=0.5, population_size=20_000)
    x = opt.reset(torch.full((3,), 2.0), generator=g).ask()
    torch.testing.assert_close(x.mean(0), torch.full((3,), 2.0), atol=0.02, rtol=0)
    torch.testing.assert_close(x.std(0), torch.full((3,), 0.5), atol=0.02, rtol=0)


# ---------------------------------------------------------------------- spreads


def test_default_spreads():
    dtype = torch.float64
    # Both bounds: 0.25 * (upper - lower) per coordinate; CMA-ES averages it over coordinates.
    lower = torch.tensor([0.0, -2.0], dtype=dtype)
    upper = torch.tensor([1.0, 2.0], dtype=dtype)
    mean = torch.zeros(3, 2, dtype=dtype)
    for cls in (CEM, RandomShooting):
        opt = cls(population_size=4).reset(mean, lower=lower, upper=upper)
        torch.testing.assert_close(opt.state.std, torch.tensor([[0.25, 1.0]] * 3, dtype=dtype))
    for cls in (CMAES, SepCMAES):
        opt = cls().reset(mean, lower=lower, upper=upper)
        torch.testing.assert_close(opt.state.sigma, torch.full((3,), 0.625, dtype=dtype))
    # The planner's [-1, 1] box: 0.5, as its previous initial_spread.
    assert (CMAES().reset(mean, lower=-1, upper=1).state.sigma == 0.5).all()
    assert (CEM(population_size=4).reset(mean, lower=-1, upper=1).state.std == 0.5).all()
    # Not both bounds: 1.
    for box in ({}, {"lower": -1.0}, {"upper": 1.0}):
        assert (CMAES().reset(mean, **box).state.sigma == 1.0).all()
        assert (CEM(population_size=4).reset(mean, **box).state.std == 1.0).all()
        assert (RandomShooting(population_size=4).reset(mean, **box).state.std == 1.0).all()
    # An explicit spread wins over the box.
    assert (CMAES(sigma=0.1).reset(mean, lower=-1, upper=1).state.sigma == 0.1).all()
    with pytest.raises(ValueError, match="finite box"):
        CEM(population_size=4).reset(mean, lower=-math.inf, upper=1.0)


def test_initial_distribution_scale():
    # First-generation samples follow N(mean, sigma^2 diag(stds^2)).
    stds = torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
    for covariance in ("full", "diagonal"):
        opt = CMAES(sigma=0.3, stds=stds, covariance=covariance, population_size=20_000)
        opt.reset(
            torch.full((3,), 1.0, dtype=torch.float64), generator=torch.Generator().manual_seed(0)
        )
        x = opt.ask()
        torch.testing.assert_close(x.mean(0), torch.ones(3, dtype=torch.float64), atol=0.02, rtol=0)
        torch.testing.assert_close(x.std(0), 0.3 * stds, atol=0, rtol=0.03)


# ---------------------------------------------------------------------- shift, recommend


@pytest.mark.parametrize("box_handling", ["squash", "project"])
@pytest.mark.parametrize("name", NAMES)
def test_shift_equals_reset_on_the_shifted_mean(name, box_handling):
    lower, upper = torch.tensor(-1.0), torch.tensor([1.0, 1.0, 2.0, 2.0, 3.0, 3.0])
    opt = make_optimizer(name, population_size=10, box_handling=box_handling)
    opt.reset(torch.zeros(2, 6), lower=lower, upper=upper, generator=torch.Generator())
    for _ in range(3):
        x = opt.ask()
        opt.tell(x, sphere(x - 0.5))
    mean, best = opt.mean.clone(), opt.best_solution.clone()
    fill = torch.tensor([0.25, -0.75])
    state = opt.generator.get_state()
    opt.shift(2, fill=fill)
    shifted_x = opt.ask()

    expected_mean = torch.cat([mean[:, 2:], fill.expand(2, 2)], -1)
    fresh = make_optimizer(name, population_size=10, box_handling=box_handling)
    generator = torch.Generator()
    generator.set_state(state)
    fresh.reset(expected_mean, lower=lower, upper=upper, generator=generator)
    assert torch.equal(shifted_x, fresh.ask())
    assert opt.generation == 0 and opt.num_evaluations == 0 and torch.isinf(opt.best_loss).all()
    torch.testing.assert_close(opt.mean, fresh.mean)
    # best_solution moves with the centre (a fallback plan until a finite loss is told).
    torch.testing.assert_close(
        opt.best_solution, opt.constrain(torch.cat([best[:, 2:], fill.expand(2, 2)], -1))
    )


def test_shift_repeats_the_last_coordinates_without_fill():
    opt = CEM(population_size=4).reset(torch.arange(6.0).reshape(1, 6))
    opt.shift(2)
    assert opt.mean.tolist() == [[2.0, 3.0, 4.0, 5.0, 4.0, 5.0]]
    assert opt.best_solution.tolist() == [[2.0, 3.0, 4.0, 5.0, 4.0, 5.0]]
    opt.shift(0)
    assert opt.mean.tolist() == [[2.0, 3.0, 4.0, 5.0, 4.0, 5.0]]
    opt.shift(1, fill=torch.tensor([[9.0]]))
    assert opt.mean.tolist() == [[3.0, 4.0, 5.0, 4.0, 5.0, 9.0]]
    # The population given to reset, not the constructor's, survives a shift.
    opt.reset(torch.zeros(3), population_size=7)
    opt.shift(1)
    assert opt.population_size == 7 and opt.ask().shape == (7, 3)
    with pytest.raises(ValueError, match="steps"):
        opt.shift(4)
    with pytest.raises(ValueError, match="steps"):
        opt.shift(-1)
    with pytest.raises(ValueError, match="fill"):
        opt.shift(1, fill=torch.zeros(2))


@pytest.mark.parametrize("name", NAMES)
def test_recommend_is_mean_or_best(name):
    g = torch.Generator().manual_seed(0)
    results = {}
    for solution in ("mean", "best"):
        opt = make_optimizer(name, population_size=20, solution=solution)
        opt.reset(torch.zeros(2, 3), lower=-1, upper=1, generator=g)
        assert torch.equal(opt.recommend(), opt.mean)  # nothing told yet
        for _ in range(3):
            x = opt.ask()
            opt.tell(x, sphere(x - 0.2))
        expected = opt.mean if solution == "mean" else opt.best_solution
        assert torch.equal(opt.recommend(), expected)
        results[solution] = opt
    assert results["mean"].solution == "mean" and results["best"].solution == "best"
    default = "best" if name == "random_shooting" else "mean"
    assert make_optimizer(name).solution == default


# ---------------------------------------------------------------------- registry, interface


def test_registry_names_and_unknown_name():
    assert set(OPTIMIZERS.names()) == set(NAMES)
    assert OPTIMIZERS.get("cmaes") is CMAES and OPTIMIZERS.get("sep_cmaes") is SepCMAES
    assert OPTIMIZERS.get("cem") is CEM and OPTIMIZERS.get("random_shooting") is RandomShooting
    assert isinstance(make_optimizer("sep_cmaes"), CMAES)
    assert make_optimizer("sep_cmaes").covariance == "diagonal"
    assert make_optimizer("cmaes").covariance == "full"
    assert OPTIMIZERS.name_of(make_optimizer("cem", std=0.2)) == "cem"
    with pytest.raises(ValueError, match="unknown optimizer 'pso': valid choices are .*'cmaes'"):
        make_optimizer("pso")
    with pytest.raises(TypeError, match="sigma"):
        make_optimizer("cem", sigma=0.5)  # a typo in a config fails at once


def test_shapes_dtype_and_interface():
    mean = torch.zeros(2, 3, 7, dtype=torch.float64)
    for name in NAMES:
        opt = make_optimizer(name, population_size=9).reset(mean)
        x = opt.ask()
        assert x.shape == (2, 3, 9, 7) and x.dtype == torch.float64
        assert opt.batch_shape == (2, 3) and opt.dim == 7 and opt.sample_shape == (2, 3, 9, 7)
        assert not opt.bounded
        opt.tell(x, sphere(x))
        assert opt.mean.shape == (2, 3, 7) and opt.best_solution.shape == (2, 3, 7)
        assert opt.recommend().shape == (2, 3, 7) and opt.best_loss.shape == (2, 3)
        assert opt.generation == 1 and opt.num_evaluations == 9
    cma_opt = CMAES(sigma=torch.full((2, 3), 0.2, dtype=torch.float64)).reset(mean, upper=1.0)
    assert cma_opt.population_size == 4 + math.floor(3 * math.log(7))
    assert cma_opt.state.sigma.shape == (2, 3) and cma_opt.bounded


def test_population_size_resolution():
    # reset's population overrides the constructor's; CMA-ES alone has a default.
    assert CMAES().population_size is None
    assert CMAES().reset(torch.zeros(4)).population_size == 4 + math.floor(3 * math.log(4))
    assert CMAES(population_size=12).population_size == 12
    opt = CMAES(population_size=12).reset(torch.zeros(4), population_size=6)
    assert opt.population_size == 6 and opt.ask().shape == (6, 4)
    assert CEM(population_size=5).reset(torch.zeros(4)).ask().shape == (5, 4)
    for cls in (CEM, RandomShooting):
        assert cls().reset(torch.zeros(4), population_size=3).ask().shape == (3, 4)
        with pytest.raises(ValueError, match="population_size is required for"):
            cls().reset(torch.zeros(4))
    with pytest.raises(ValueError, match="population_size must be an int >= 2 for CMAES"):
        CMAES().reset(torch.zeros(4), population_size=1)


def test_check_population_size():
    assert CMAES().check_population_size(2) == 2
    assert CEM().check_population_size(1, "num_candidates") == 1
    message = "num_candidates must be an int >= 2 for CMAES (its minimum population), got 1"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        CMAES().check_population_size(1, "num_candidates")
    for bad in (0, 2.0, True, "4", None):
        with pytest.raises(ValueError, match=r"population_size must be an int >= 1 for CEM"):
            CEM().check_population_size(bad)
    with pytest.raises(ValueError, match="for SepCMAES"):
        SepCMAES().check_population_size(1)


def test_repr_shows_the_settings():
    assert repr(CMAES()) == (
        "CMAES(sigma=None, stds=None, covariance='full', eigen_interval=None, "
        "population_size=None, box_handling='squash', solution='mean')"
    )
    opt = CEM(std=0.2, population_size=50, box_handling="project")
    assert repr(opt) == (
        "CEM(std=0.2, elite_fraction=0.1, smoothing=0.1, min_std=0.001, population_size=50, "
        "box_handling='project', solution='mean')"
    )
    # The constructor's population, not reset's; the repr does not change with the state.
    opt.reset(torch.zeros(3), population_size=10)
    assert "population_size=50" in repr(opt)
    assert repr(RandomShooting(std=torch.tensor([0.1, 0.2]))) == (
        "RandomShooting(std=tensor([0.10000000149011612, 0.20000000298023224]), "
        "population_size=None, box_handling='project', solution='best')"
    )


@pytest.mark.parametrize("name", NAMES)
def test_ask_and_tell_before_reset_raise(name):
    opt = make_optimizer(name, population_size=4)
    calls = {
        "ask": opt.ask,
        "tell": lambda: opt.tell(torch.zeros(4, 2), torch.zeros(4)),
        "recommend": opt.recommend,
        "shift": lambda: opt.shift(1),
        "state": lambda: opt.state,
        "dim": lambda: opt.dim,
    }
    for key, call in calls.items():
        with pytest.raises(RuntimeError, match=r"call reset\(mean\) first"):
            call()
            pytest.fail(key)


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: CMAES(sigma=-1.0), "sigma must be a float > 0"),
        (lambda: CMAES(sigma=0.0), "sigma"),
        (lambda: CMAES(sigma="0.5"), "sigma"),
        (lambda: CMAES(sigma=torch.tensor([0.5, -0.1])), "sigma"),
        (lambda: CMAES(sigma=torch.tensor([0.5, math.nan])), "sigma"),
        (lambda: CMAES(stds=torch.tensor([1.0, 0.0])), "stds"),
        (lambda: CMAES(covariance="low_rank"), "covariance must be one of 'full', 'diagonal'"),
        (lambda: CMAES(eigen_interval=0), "eigen_interval"),
        (lambda: CMAES(population_size=1), "population_size must be an int >= 2 for CMAES"),
        (lambda: CMAES(population_size=4.0), "population_size"),
        (lambda: CMAES(box_handling="clip"), "box_handling must be one of 'squash', 'project'"),
        (lambda: CMAES(solution="last"), "solution must be one of 'mean', 'best'"),
        (lambda: CEM(std=0.0), "std"),
        (lambda: CEM(elite_fraction=0.0), "elite_fraction"),
        (lambda: CEM(elite_fraction=1.5), "elite_fraction"),
        (lambda: CEM(smoothing=1.0), "smoothing"),
        (lambda: CEM(min_std=-1.0), "min_std"),
        (lambda: CEM(population_size=0), "population_size"),
        (lambda: RandomShooting(std=-2.0), "std"),
        (lambda: RandomShooting(solution=None), "solution"),
    ],
)
def test_bad_settings_fail_at_construction(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_bad_problems_fail_at_reset_and_tell():
    with pytest.raises(ValueError, match="mean"):
        CMAES().reset(torch.zeros(0))
    with pytest.raises(ValueError, match="mean"):
        CMAES().reset(torch.tensor(1.0))
    with pytest.raises(ValueError, match="mean"):
        CMAES().reset([0.0, 1.0])
    with pytest.raises(ValueError, match="floating point"):
        CMAES().reset(torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="lower"):
        CMAES().reset(torch.zeros(3), lower=1.0, upper=0.0)
    with pytest.raises(ValueError, match="lower"):
        CMAES().reset(torch.zeros(3), lower=torch.tensor([0.0, math.nan, 0.0]))
    with pytest.raises(ValueError, match="upper"):
        CEM(population_size=10).reset(torch.zeros(3), upper=torch.ones(4))
    with pytest.raises(ValueError, match="sigma"):
        CMAES(sigma=torch.ones(4) * 0.5).reset(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="stds"):
        CMAES(stds=torch.ones(4)).reset(torch.zeros(3))
    with pytest.raises(ValueError, match="std"):
        CEM(std=torch.ones(4), population_size=10).reset(torch.zeros(3))
    opt = CMAES(population_size=6).reset(torch.zeros(3))
    with pytest.raises(ValueError, match="losses"):
        opt.tell(opt.ask(), torch.zeros(5))
    with pytest.raises(ValueError, match="x must"):
        opt.tell(torch.zeros(6, 2), torch.zeros(6))
    with pytest.raises(ValueError, match="noise"):
        opt.ask(noise=torch.zeros(5, 3))
    # A failed reset leaves no half-updated problem behind.
    with pytest.raises(ValueError, match="sigma"):
        CMAES(sigma=torch.ones(4) * 0.5).reset(torch.zeros(3, 2))
    failed = CMAES(sigma=torch.ones(4) * 0.5)
    with pytest.raises(ValueError):
        failed.reset(torch.zeros(3, 2))
    with pytest.raises(RuntimeError, match="reset"):
        failed.ask()


# ---------------------------------------------------------------------- extension point


def test_a_new_optimizer_is_one_small_class(monkeypatch):
    # The example of docs/planner.md, "Writing an optimiser"; registered in a copy of the
    # registry so that other tests see the built-in names only.
    monkeypatch.setattr(OPTIMIZERS, "_entries", dict(OPTIMIZERS._entries))

    @OPTIMIZERS.register("gaussian_search")
    class GaussianSearch(Optimizer):
        """Fixed-spread Gaussian search that moves its mean to the best candidate so far."""

        def __init__(self, *, std: float = 0.3, **kwargs):
            super().__init__(**kwargs)
            self.std = check_float("std", std, 0.0, low_open=True)

        def ask(self) -> Tensor:
            return self.constrain(self.mean.unsqueeze(-2) + self.std * self.randn())

        def tell(self, x: Tensor, losses: Tensor) -> None:
            self.record(x, losses)
            self.state.mean = self.best_solution.clone()

    opt = make_optimizer("gaussian_search", std=0.1, population_size=16)
    assert isinstance(opt, GaussianSearch) and OPTIMIZERS.name_of(opt) == "gaussian_search"
    assert repr(opt) == (
        "GaussianSearch(std=0.1, population_size=16, box_handling='squash', solution='mean')"
    )
    target = torch.tensor([0.5, -0.3, 0.2])
    opt.reset(torch.zeros(2, 3), generator=torch.Generator().manual_seed(0))
    for _ in range(40):
        x = opt.ask()
        opt.tell(x, sphere(x - target))
    assert (sphere(opt.recommend() - target) < 1e-2).all(), opt.best_loss
    assert opt.num_evaluations == 16 * 40
    # Inherited: shift, bounds with "project", population checks, settings validated at once.
    opt.shift(1, fill=0.0)
    assert opt.mean.shape == (2, 3) and opt.generation == 0
    with pytest.raises(ValueError, match="std"):
        make_optimizer("gaussian_search", std=-1.0)
    with pytest.raises(ValueError, match="population_size is required for GaussianSearch"):
        make_optimizer("gaussian_search").reset(torch.zeros(3))
