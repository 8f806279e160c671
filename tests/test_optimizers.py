"""Tests of the batched optimisers in ``torchrl_ramco/modules/planners/cmaes.py``.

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
import statistics

import numpy as np
import pytest
import torch

from torchrl_ramco.modules.planners.cmaes import CMAES, make_optimizer
from torchrl_ramco.modules.planners.sampling_optimizers import CEM, RandomShooting

SEEDS = (0, 1, 2)
TARGET = 1e-8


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
    opt = CMAES(dim, mean=mean, sigma=0.5, covariance=covariance, generator=g)
    while opt.num_evaluations < max_evals:
        x = opt.ask()
        opt.tell(x, f(x))
        if opt.best_loss.item() < TARGET:
            return opt.num_evaluations
    return math.inf


def _pycma(name, dim, seed, diagonal=False, max_evals=200_000):
    cma = pytest.importorskip("cma")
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
    opt = CMAES(10, mean=torch.zeros(10))
    assert opt.population_size == 4 + math.floor(3 * math.log(10)) == 10
    assert opt.mu == 5
    w = torch.log(torch.tensor(5.5)) - torch.log(torch.arange(1.0, 6.0))
    torch.testing.assert_close(opt.weights, w / w.sum())
    mu_eff = 1 / (opt.weights.double() ** 2).sum().item()
    assert opt.mu_eff == pytest.approx(mu_eff)
    assert opt.c_sigma == pytest.approx((mu_eff + 2) / (10 + mu_eff + 5))
    assert opt.c_1 == pytest.approx(2 / (11.3**2 + mu_eff))
    sep = CMAES(10, mean=torch.zeros(10), covariance="diagonal")
    assert sep.c_1 == pytest.approx(opt.c_1 * 12 / 3)
    assert sep.c_mu == pytest.approx(opt.c_mu * 12 / 3)


def _run_batched(covariance, noise_seed, means, sigmas, offsets, generations):
    batched = CMAES(
        means.shape[-1],
        8,
        mean=means,
        sigma=sigmas,
        covariance=covariance,
        generator=torch.Generator().manual_seed(noise_seed),
    )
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
        CMAES(dim, 8, mean=means[i], sigma=sigmas[i].item(), covariance=covariance)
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
        torch.testing.assert_close(batched.sigma[i], opt.sigma)
        torch.testing.assert_close(batched.state.cov[i], opt.state.cov)
        torch.testing.assert_close(batched.best_loss[i], opt.best_loss)
    assert batched.generation == gens and batched.num_evaluations == 8 * gens
    # The problems did progress (else equality would be trivial).
    assert (batched.best_loss < sphere(means - offsets) * 1e-2).all()


@pytest.mark.parametrize("name", ["cmaes", "sep_cmaes", "cem", "random_shooting"])
def test_determinism_with_seeded_generator(name):
    def run(seed):
        g = torch.Generator().manual_seed(seed)
        opt = make_optimizer(name, 6, 12, mean=torch.ones(2, 6), lower=-2, upper=2, generator=g)
        for _ in range(10):
            x = opt.ask()
            opt.tell(x, rosenbrock(x))
        return opt.mean, opt.best_solution

    a, b, c = run(3), run(3), run(4)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[1], c[1])


@pytest.mark.parametrize("name", ["cmaes", "sep_cmaes", "cem", "random_shooting"])
def test_bounds_respected(name):
    lower = torch.tensor([-1.0, -1.0, 0.0, -2.0])
    upper = torch.tensor([1.0, 0.5, 1.0, 2.0])
    g = torch.Generator().manual_seed(0)
    # The unconstrained optimum (3, ...) lies outside the box in every coordinate.
    target = torch.full((4,), 3.0)
    kwargs = {"sigma": 2.0} if "cmaes" in name else {}
    opt = make_optimizer(
        name, 4, 100, mean=torch.zeros(2, 4), lower=lower, upper=upper, generator=g, **kwargs
    )
    for _ in range(60):
        x = opt.ask()
        assert x.shape == (2, 100, 4)
        assert (x >= lower).all() and (x <= upper).all()
        opt.tell(x, sphere(x - target))
    for t in (opt.mean, opt.best_solution):
        assert (t >= lower).all() and (t <= upper).all()
    if name != "random_shooting":
        # The distribution contracts onto the box corner closest to the optimum.
        torch.testing.assert_close(opt.best_solution, upper.expand(2, 4), atol=1e-2, rtol=0)


def test_bounded_cmaes_converges_on_face():
    # Optimum (2, 0, ..., 0) projected onto [-1, 1]^n is (1, 0, ..., 0).
    dim = 6
    g = torch.Generator().manual_seed(1)
    opt = CMAES(dim, mean=torch.zeros(dim, dtype=torch.float64), lower=-1, upper=1, generator=g)
    target = torch.zeros(dim, dtype=torch.float64)
    target[0] = 2.0
    for _ in range(300):
        x = opt.ask()
        opt.tell(x, sphere(x - target))
    expected = target.clone()
    expected[0] = 1.0
    torch.testing.assert_close(opt.mean, expected, atol=1e-6, rtol=0)
    assert opt.best_loss.item() == pytest.approx(1.0, abs=1e-10)


@pytest.mark.parametrize("name", ["cmaes", "sep_cmaes", "cem", "random_shooting"])
def test_non_finite_losses_never_become_best(name):
    g = torch.Generator().manual_seed(0)
    opt = make_optimizer(name, 3, 12, mean=torch.zeros(2, 3), generator=g)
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
    opt = make_optimizer(name, 3, 8, mean=torch.ones(3), generator=torch.Generator())
    before = {k: v.clone() for k, v in vars(opt.state).items() if isinstance(v, torch.Tensor)}
    x = opt.ask()
    opt.tell(x, torch.full((8,), float("nan")))
    assert opt.best_loss.item() == float("inf")
    assert torch.equal(opt.best_solution, torch.ones(3))
    for key, value in before.items():
        assert torch.equal(getattr(opt.state, key), value), key
    assert opt.generation == 1


@pytest.mark.parametrize("cls", [CEM, RandomShooting])
def test_cem_and_random_shooting_improve_on_sphere(cls):
    g = torch.Generator().manual_seed(0)
    start = torch.full((4, 5), 0.8)
    opt = cls(5, 100, mean=start, lower=-1.0, upper=1.0, generator=g)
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
    opt = CEM(2, 100, mean=torch.zeros(2), std=1.0, min_std=0.05, generator=g)
    for _ in range(30):
        x = opt.ask()
        opt.tell(x, sphere(x - 3.0))
    torch.testing.assert_close(opt.mean, torch.full((2,), 3.0), atol=0.02, rtol=0)
    assert (opt.state.std >= 0.05).all()


def test_random_shooting_unbounded_is_gaussian_around_mean():
    g = torch.Generator().manual_seed(0)
    opt = RandomShooting(3, 20_000, mean=torch.full((3,), 2.0), std=0.5, generator=g)
    x = opt.ask()
    torch.testing.assert_close(x.mean(0), torch.full((3,), 2.0), atol=0.02, rtol=0)
    torch.testing.assert_close(x.std(0), torch.full((3,), 0.5), atol=0.02, rtol=0)


def test_shapes_dtype_and_interface():
    mean = torch.zeros(2, 3, 7, dtype=torch.float64)
    for name in ("cmaes", "sep_cmaes", "cem", "random_shooting"):
        opt = make_optimizer(name, 7, 9, mean=mean)
        x = opt.ask()
        assert x.shape == (2, 3, 9, 7) and x.dtype == torch.float64
        opt.tell(x, sphere(x))
        assert opt.mean.shape == (2, 3, 7) and opt.best_solution.shape == (2, 3, 7)
        assert opt.best_loss.shape == (2, 3)
        assert opt.generation == 1 and opt.num_evaluations == 9
    cma_opt = CMAES(7, mean=mean, sigma=torch.full((2, 3), 0.2, dtype=torch.float64))
    assert cma_opt.population_size == 4 + math.floor(3 * math.log(7))
    assert cma_opt.sigma.shape == (2, 3)


def test_validation():
    with pytest.raises(ValueError, match="mean"):
        CMAES(3, mean=torch.zeros(4))
    with pytest.raises(ValueError, match="dim"):
        CMAES(0, 4, mean=torch.zeros(0))
    with pytest.raises(ValueError, match="population_size"):
        CMAES(3, 1, mean=torch.zeros(3))
    with pytest.raises(ValueError, match="sigma"):
        CMAES(3, mean=torch.zeros(3), sigma=-1.0)
    with pytest.raises(ValueError, match="covariance"):
        CMAES(3, mean=torch.zeros(3), covariance="low_rank")
    with pytest.raises(ValueError, match="lower"):
        CMAES(3, mean=torch.zeros(3), lower=1.0, upper=0.0)
    with pytest.raises(ValueError, match="upper"):
        CEM(3, 10, mean=torch.zeros(3), upper=torch.ones(4))
    with pytest.raises(ValueError, match="elite_fraction"):
        CEM(3, 10, mean=torch.zeros(3), elite_fraction=0.0)
    with pytest.raises(ValueError, match="smoothing"):
        CEM(3, 10, mean=torch.zeros(3), smoothing=1.0)
    with pytest.raises(ValueError, match="optimizer name"):
        make_optimizer("pso", 3, 10, mean=torch.zeros(3))
    with pytest.raises(ValueError, match="population_size"):
        make_optimizer("cem", 3, None, mean=torch.zeros(3))
    opt = CMAES(3, 6, mean=torch.zeros(3))
    with pytest.raises(ValueError, match="losses"):
        opt.tell(opt.ask(), torch.zeros(5))
    with pytest.raises(ValueError, match="x must"):
        opt.tell(torch.zeros(6, 2), torch.zeros(6))
    with pytest.raises(ValueError, match="noise"):
        opt.ask(noise=torch.zeros(5, 3))


def test_initial_distribution_scale():
    # First-generation samples follow N(mean, sigma^2 diag(stds^2)).
    stds = torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
    for covariance in ("full", "diagonal"):
        opt = CMAES(
            3,
            20_000,
            mean=torch.full((3,), 1.0, dtype=torch.float64),
            sigma=0.3,
            stds=stds,
            covariance=covariance,
            generator=torch.Generator().manual_seed(0),
        )
        x = opt.ask()
        torch.testing.assert_close(x.mean(0), torch.ones(3, dtype=torch.float64), atol=0.02, rtol=0)
        torch.testing.assert_close(x.std(0), 0.3 * stds, atol=0, rtol=0.03)
