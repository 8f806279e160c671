import math
from statistics import NormalDist

import pytest
import torch

from torchrl_ramco.objectives import risk
from torchrl_ramco.objectives.risk import (
    RISK_MEASURES,
    cvar_factor,
    empirical_cvar,
    gaussian_cvar,
    get_risk_measure,
    mean,
    mean_std,
    worst_case,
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
    torch.testing.assert_close(gaussian_cvar(returns, alpha), factor * sigma - mu)
    assert cvar_factor(alpha) == pytest.approx(factor)


def test_cvar_factor_paper_value():
    # The reference notes alpha = 0.05 gives a factor of 2.0627.
    assert cvar_factor(0.05) == pytest.approx(2.0627, abs=1e-4)


def test_gaussian_cvar_unbiased_option():
    returns = torch.tensor([[1.0, 2.0, 4.0, 7.0]], dtype=torch.float64)
    biased = gaussian_cvar(returns, 0.1)
    unbiased = gaussian_cvar(returns, 0.1, unbiased=True)
    s0, s1 = returns.std(-1, correction=0), returns.std(-1, correction=1)
    torch.testing.assert_close(unbiased - biased, cvar_factor(0.1) * (s1 - s0))
    with pytest.raises(ValueError, match="unbiased"):
        gaussian_cvar(torch.ones(3, 1), 0.1, unbiased=True)
    # M = 1 is fine with the moment-matched std.
    torch.testing.assert_close(gaussian_cvar(torch.ones(3, 1), 0.1), -torch.ones(3))


def test_gaussian_cvar_alpha_one_is_neutral_and_differentiable():
    returns = torch.randn(4, 6, generator=_gen(1), dtype=torch.float64, requires_grad=True)
    loss = gaussian_cvar(returns, 1.0)
    assert torch.equal(loss, -returns.mean(-1))
    loss.sum().backward()
    assert torch.isfinite(returns.grad).all()
    torch.testing.assert_close(returns.grad, torch.full_like(returns, -1 / 6))


def test_gaussian_cvar_monotone_in_alpha():
    returns = torch.randn(5, 20, generator=_gen(2))
    alphas = [0.01, 0.05, 0.2, 0.5, 1.0]
    losses = torch.stack([gaussian_cvar(returns, a) for a in alphas])
    assert (losses[:-1] >= losses[1:]).all()


@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.7])
def test_gaussian_cvar_matches_monte_carlo(alpha):
    """Closed form vs the empirical CVaR of many Gaussian returns, within 4 standard errors."""
    mu, sd = 1.5, 2.0
    batches, per_batch = 20, 10_000
    returns = mu + sd * torch.randn(batches, per_batch, generator=_gen(3), dtype=torch.float64)
    closed = cvar_factor(alpha) * sd - mu
    mc = empirical_cvar(returns, alpha)  # one estimate per batch
    stderr = mc.std() / math.sqrt(batches)
    assert abs(mc.mean().item() - closed) < 4 * stderr.item()
    # The moment-matched estimate of the same samples agrees too.
    mm = gaussian_cvar(returns, alpha)
    assert abs(mm.mean().item() - closed) < 4 * (mm.std() / math.sqrt(batches)).item()


def _naive_empirical_cvar(values: list[float], alpha: float) -> float:
    k = max(1, math.ceil(round(alpha * len(values), 9)))
    worst = sorted(values)[:k]
    return -sum(worst) / k


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.3, 0.55, 1.0])
@pytest.mark.parametrize("m", [1, 7, 10, 33])
def test_empirical_cvar_equals_naive_loop(alpha, m):
    returns = torch.randn(3, 4, m, generator=_gen(m), dtype=torch.float64)
    out = empirical_cvar(returns, alpha)
    assert out.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            expected = _naive_empirical_cvar(returns[i, j].tolist(), alpha)
            assert out[i, j].item() == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # Along another dim.
    moved = empirical_cvar(returns.movedim(-1, 0), alpha, dim=0)
    torch.testing.assert_close(moved, out)


def test_empirical_cvar_k_rounding():
    # ceil(0.3 * 10) must be 3, not 4 from 3.0000000000000004.
    returns = torch.arange(10.0)
    assert empirical_cvar(returns, 0.3).item() == pytest.approx(-1.0)


def test_simple_measures():
    r = torch.tensor([[1.0, -2.0, 4.0], [3.0, 3.0, 3.0]])
    torch.testing.assert_close(mean(r), torch.tensor([-1.0, -3.0]))
    torch.testing.assert_close(worst_case(r), torch.tensor([2.0, -3.0]))
    sd = r.std(-1, correction=0)
    torch.testing.assert_close(mean_std(r, k=0.5), -(r.mean(-1) - 0.5 * sd))
    torch.testing.assert_close(mean_std(r, k=0.0), mean(r))
    # Small alpha: empirical CVaR is the worst case.
    torch.testing.assert_close(empirical_cvar(r, 1e-3), worst_case(r))
    torch.testing.assert_close(empirical_cvar(r, 1.0), mean(r))


@pytest.mark.parametrize("name", sorted(RISK_MEASURES))
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_returns_give_inf_loss(name, bad):
    fn = get_risk_measure(name)
    r = torch.tensor([[1.0, 2.0, 3.0], [1.0, bad, 3.0]], requires_grad=True)
    loss = fn(r)
    assert torch.isfinite(loss[0])
    assert loss[1].item() == float("inf")
    # Gradients of the finite row stay finite (where() does not leak NaN).
    loss[0].backward()
    assert torch.isfinite(r.grad).all()


@pytest.mark.parametrize("alpha", [0.0, -0.1, 1.5, float("nan"), "0.5"])
def test_alpha_validation(alpha):
    with pytest.raises(ValueError, match="alpha"):
        get_risk_measure("gaussian_cvar", alpha=alpha)
    with pytest.raises(ValueError, match="alpha"):
        gaussian_cvar(torch.zeros(3), alpha)
    with pytest.raises(ValueError, match="alpha"):
        empirical_cvar(torch.zeros(3), alpha)


def test_get_risk_measure():
    r = torch.randn(4, 10, generator=_gen(5))
    torch.testing.assert_close(
        get_risk_measure("gaussian_cvar", alpha=0.2)(r), gaussian_cvar(r, 0.2)
    )
    torch.testing.assert_close(get_risk_measure("mean_std", k=2.0)(r), mean_std(r, 2.0))
    torch.testing.assert_close(get_risk_measure("worst_case")(r), worst_case(r))

    def custom(returns, scale=1.0):
        return -scale * returns.median(-1).values

    assert get_risk_measure(custom) is custom
    torch.testing.assert_close(get_risk_measure(custom, scale=2.0)(r), custom(r, 2.0))
    with pytest.raises(ValueError, match="risk_measure"):
        get_risk_measure("var")
    with pytest.raises(ValueError, match="invalid parameters"):
        get_risk_measure("mean", alpha_typo=0.1)
    with pytest.raises(ValueError, match="k must be"):
        get_risk_measure("mean_std", k=float("nan"))


def test_module_exports():
    assert set(risk.__all__) >= set(RISK_MEASURES)
