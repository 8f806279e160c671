import math
from statistics import NormalDist

import pytest
import torch

from torchrl_ramco.objectives import risk
from torchrl_ramco.objectives.risk import (
    RISK_MEASURES,
    EmpiricalCVaR,
    GaussianCVaR,
    Mean,
    MeanStd,
    RiskMeasure,
    WorstCase,
    cvar_factor,
    make_risk_measure,
)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("alpha", [0.01, 0.05, 0.25, 0.5, 0.9])
def test_gaussian_cvar_closed_form(alpha):
    returns = torch.randn(7, 10, generator=_gen(), dtype=torch.float64) * 3 + 1
    mu = returns.mean(-1)
    # Moment-matched (biased, 1/M) standard deviation, computed by hand.
    sigma = ((returns - mu[:, None]) ** 2).mean(-1).sqrt()
    nd = NormalDist()
    factor = nd.pdf(nd.inv_cdf(alpha)) / alpha
    torch.testing.assert_close(GaussianCVaR(alpha)(returns), factor * sigma - mu)
    assert cvar_factor(alpha) == pytest.approx(factor)


def test_cvar_factor_paper_value():
    # The reference notes alpha = 0.05 gives a factor of 2.0627.
    assert cvar_factor(0.05) == pytest.approx(2.0627, abs=1e-4)


def test_gaussian_cvar_unbiased_option():
    returns = torch.tensor([[1.0, 2.0, 4.0, 7.0]], dtype=torch.float64)
    biased = GaussianCVaR(0.1)(returns)
    unbiased = GaussianCVaR(0.1, unbiased=True)(returns)
    s0, s1 = returns.std(-1, correction=0), returns.std(-1, correction=1)
    torch.testing.assert_close(unbiased - biased, cvar_factor(0.1) * (s1 - s0))
    with pytest.raises(ValueError, match="unbiased"):
        GaussianCVaR(0.1, unbiased=True)(torch.ones(3, 1))
    # M = 1 is fine with the moment-matched std.
    torch.testing.assert_close(GaussianCVaR(0.1)(torch.ones(3, 1)), -torch.ones(3))


def test_gaussian_cvar_alpha_one_is_neutral_and_differentiable():
    returns = torch.randn(4, 6, generator=_gen(1), dtype=torch.float64, requires_grad=True)
    loss = GaussianCVaR(1.0)(returns)
    assert torch.equal(loss, -returns.mean(-1))
    assert torch.equal(loss, Mean()(returns))
    loss.sum().backward()
    assert torch.isfinite(returns.grad).all()
    torch.testing.assert_close(returns.grad, torch.full_like(returns, -1 / 6))


def test_gaussian_cvar_monotone_in_alpha():
    returns = torch.randn(5, 20, generator=_gen(2))
    alphas = [0.01, 0.05, 0.2, 0.5, 1.0]
    losses = torch.stack([GaussianCVaR(a)(returns) for a in alphas])
    assert (losses[:-1] >= losses[1:]).all()


@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.7])
def test_gaussian_cvar_matches_monte_carlo(alpha):
    """Closed form vs the empirical CVaR of many Gaussian returns, within 4 standard errors."""
    mu, sd = 1.5, 2.0
    batches, per_batch = 20, 10_000
    returns = mu + sd * torch.randn(batches, per_batch, generator=_gen(3), dtype=torch.float64)
    closed = cvar_factor(alpha) * sd - mu
    mc = EmpiricalCVaR(alpha)(returns)  # one estimate per batch
    stderr = mc.std() / math.sqrt(batches)
    assert abs(mc.mean().item() - closed) < 4 * stderr.item()
    # The moment-matched estimate of the same samples agrees too.
    mm = GaussianCVaR(alpha)(returns)
    assert abs(mm.mean().item() - closed) < 4 * (mm.std() / math.sqrt(batches)).item()


def _naive_empirical_cvar(values: list[float], alpha: float) -> float:
    k = max(1, math.ceil(round(alpha * len(values), 9)))
    worst = sorted(values)[:k]
    return -sum(worst) / k


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.3, 0.55, 1.0])
@pytest.mark.parametrize("m", [1, 7, 10, 33])
def test_empirical_cvar_equals_naive_loop(alpha, m):
    returns = torch.randn(3, 4, m, generator=_gen(m), dtype=torch.float64)
    out = EmpiricalCVaR(alpha)(returns)
    assert out.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            expected = _naive_empirical_cvar(returns[i, j].tolist(), alpha)
            assert out[i, j].item() == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_empirical_cvar_k_rounding():
    # ceil(0.3 * 10) must be 3, not 4 from 3.0000000000000004.
    returns = torch.arange(10.0)
    assert EmpiricalCVaR(0.3)(returns).item() == pytest.approx(-1.0)


def test_simple_measures():
    r = torch.tensor([[1.0, -2.0, 4.0], [3.0, 3.0, 3.0]])
    torch.testing.assert_close(Mean()(r), torch.tensor([-1.0, -3.0]))
    torch.testing.assert_close(WorstCase()(r), torch.tensor([2.0, -3.0]))
    sd = r.std(-1, correction=0)
    torch.testing.assert_close(MeanStd(k=0.5)(r), -(r.mean(-1) - 0.5 * sd))
    torch.testing.assert_close(MeanStd(k=0.0)(r), Mean()(r))
    sd1 = r.std(-1, correction=1)
    torch.testing.assert_close(MeanStd(k=0.5, unbiased=True)(r), -(r.mean(-1) - 0.5 * sd1))
    # Small alpha: empirical CVaR is the worst case.
    torch.testing.assert_close(EmpiricalCVaR(1e-3)(r), WorstCase()(r))
    torch.testing.assert_close(EmpiricalCVaR(1.0)(r), Mean()(r))


@pytest.mark.parametrize("name", RISK_MEASURES.names())
def test_reduces_last_dim_of_any_batch(name):
    """(..., N, M) -> (..., N), the same as reducing each candidate's M returns alone."""
    measure = make_risk_measure(name)
    returns = torch.randn(2, 3, 5, 8, generator=_gen(4), dtype=torch.float64)
    out = measure(returns)
    assert out.shape == (2, 3, 5)
    torch.testing.assert_close(out[1, 2, 4], measure(returns[1, 2, 4]))


@pytest.mark.parametrize("name", RISK_MEASURES.names())
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_returns_give_inf_loss(name, bad):
    fn = make_risk_measure(name)
    r = torch.tensor([[1.0, 2.0, 3.0], [1.0, bad, 3.0]], requires_grad=True)
    loss = fn(r)
    assert torch.isfinite(loss[0])
    assert loss[1].item() == float("inf")
    # Gradients of the finite row stay finite (where() does not leak NaN).
    loss[0].backward()
    assert torch.isfinite(r.grad).all()


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5, float("nan"), "0.5", True, None])
def test_alpha_validation(alpha):
    with pytest.raises(ValueError, match="alpha"):
        GaussianCVaR(alpha=alpha)
    with pytest.raises(ValueError, match="alpha"):
        EmpiricalCVaR(alpha)
    with pytest.raises(ValueError, match="alpha"):
        make_risk_measure("gaussian_cvar", alpha=alpha)
    with pytest.raises(ValueError, match="alpha"):
        cvar_factor(alpha)


def test_alpha_accepts_int_and_one_element_tensor():
    assert GaussianCVaR(alpha=1).alpha == 1.0
    assert isinstance(GaussianCVaR(alpha=1).alpha, float)
    assert EmpiricalCVaR(torch.tensor(0.25)).alpha == 0.25


@pytest.mark.parametrize("k", [True, "1", float("nan"), float("inf"), None])
def test_k_validation(k):
    with pytest.raises(ValueError, match="k must be"):
        MeanStd(k=k)


@pytest.mark.parametrize("cls", [GaussianCVaR, MeanStd])
@pytest.mark.parametrize("unbiased", [0, 1, "false", None])
def test_unbiased_validation(cls, unbiased):
    with pytest.raises(ValueError, match="unbiased must be a bool"):
        cls(unbiased=unbiased)


def test_parameters_repr_and_eq():
    m = GaussianCVaR(alpha=0.1)
    assert (m.alpha, m.unbiased) == (0.1, False)
    assert MeanStd(k=2).k == 2.0
    assert repr(m) == "GaussianCVaR(alpha=0.1, unbiased=False)"
    assert repr(MeanStd(k=2.0, unbiased=True)) == "MeanStd(k=2.0, unbiased=True)"
    assert repr(Mean()) == "Mean()"
    assert m == GaussianCVaR(0.1) and hash(m) == hash(GaussianCVaR(0.1))
    assert m != GaussianCVaR(0.2)
    assert m != GaussianCVaR(0.1, unbiased=True)
    assert EmpiricalCVaR(0.1) != GaussianCVaR(0.1)  # same parameters, other measure
    assert Mean() == Mean() and Mean() != WorstCase()
    assert eval(repr(m), vars(risk)) == m


def test_registry_maps_names_to_classes():
    assert RISK_MEASURES.names() == (
        "gaussian_cvar",
        "empirical_cvar",
        "mean",
        "mean_std",
        "worst_case",
    )
    assert RISK_MEASURES.get("gaussian_cvar") is GaussianCVaR
    assert RISK_MEASURES.name_of(MeanStd(k=3.0)) == "mean_std"
    for name in RISK_MEASURES:
        assert issubclass(RISK_MEASURES.get(name), RiskMeasure)


def test_make_risk_measure():
    r = torch.randn(4, 10, generator=_gen(5))
    assert make_risk_measure("gaussian_cvar", alpha=0.2) == GaussianCVaR(0.2)
    assert make_risk_measure("gaussian_cvar") == GaussianCVaR(alpha=0.05)
    assert make_risk_measure("mean_std", k=2.0) == MeanStd(2.0)
    assert make_risk_measure(EmpiricalCVaR, alpha=0.5) == EmpiricalCVaR(0.5)
    torch.testing.assert_close(make_risk_measure("worst_case")(r), WorstCase()(r))
    # Ready measures and plain callables come back as they are.
    measure = MeanStd(k=0.5)
    assert make_risk_measure(measure) is measure

    def custom(returns):
        return -returns.median(-1).values

    assert make_risk_measure(custom) is custom
    with pytest.raises(ValueError, match="set them on the measure"):
        make_risk_measure(measure, k=1.0)
    with pytest.raises(ValueError, match="set them on the measure"):
        make_risk_measure(custom, scale=2.0)


def test_make_risk_measure_errors():
    with pytest.raises(ValueError, match="unknown risk measure 'var': valid choices are "):
        make_risk_measure("var")
    with pytest.raises(ValueError, match=r"invalid parameters \['alpha_typo'\] .* GaussianCVaR"):
        make_risk_measure("gaussian_cvar", alpha=0.1, alpha_typo=0.1)
    with pytest.raises(ValueError, match=r"invalid parameters \['alpha'\]"):
        make_risk_measure("mean", alpha=0.1)
    with pytest.raises(ValueError, match="k must be"):
        make_risk_measure("mean_std", k=float("nan"))
    with pytest.raises(ValueError, match="risk_measure must be"):
        make_risk_measure(0.05)


def test_returns_must_be_a_tensor_with_a_sample_dim():
    with pytest.raises(ValueError, match="at least one dim"):
        Mean()(torch.tensor(1.0))
    with pytest.raises(ValueError, match="tensor of returns"):
        Mean()([1.0, 2.0])


def test_risk_measure_is_abstract():
    with pytest.raises(TypeError):
        RiskMeasure()


def test_user_measure_is_one_small_class():
    class Quantile(RiskMeasure):
        def __init__(self, q=0.5):
            self.q = q

        def forward(self, returns):
            return -returns.quantile(self.q, dim=-1)

    r = torch.tensor([[1.0, 5.0, 2.0], [0.0, float("nan"), 1.0]], requires_grad=True)
    loss = make_risk_measure(Quantile, q=0.5)(r)
    # The base's non-finite rule applies to a user's measure too.
    torch.testing.assert_close(loss, torch.tensor([-2.0, float("inf")]))
    loss[0].backward()
    assert torch.isfinite(r.grad).all()
    assert repr(Quantile(0.25)) == "Quantile(q=0.25)" and Quantile(0.25) == Quantile(0.25)


def test_module_exports():
    assert {"RiskMeasure", "make_risk_measure", "RISK_MEASURES", "cvar_factor"} <= set(risk.__all__)
    for name in RISK_MEASURES:
        assert RISK_MEASURES.get(name).__name__ in risk.__all__
