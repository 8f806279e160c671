"""Risk measures over sampled returns, as losses to minimise (paper Eq. 2 and 10).

Every measure maps returns ``(..., M, ...)`` (``M`` samples along ``dim``) to a loss of the
remaining shape; **higher returns give lower losses**. CVaR is the CVaR of the loss ``-return``
at level ``alpha``: the expected loss in the worst ``alpha`` fraction of outcomes. ``alpha = 1``
is risk-neutral (``-mean``), ``alpha -> 0`` approaches the worst case.

A sample set containing a non-finite return (a diverged imagined rollout) gets loss ``+inf``,
so it never wins a minimisation. Gradients flow to the returns of finite sample sets.

Standard deviations are the moment-matched (maximum-likelihood, biased, ``1/M``) ones: Eq. 10
matches a Gaussian to the empirical distribution of the ``M`` returns, whose second central
moment is the biased variance. It is also defined for ``M = 1`` (``sigma = 0``). Pass
``unbiased=True`` for the ``1/(M-1)`` estimator.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from statistics import NormalDist

import torch
from torch import Tensor

__all__ = [
    "RISK_MEASURES",
    "cvar_factor",
    "empirical_cvar",
    "gaussian_cvar",
    "get_risk_measure",
    "mean",
    "mean_std",
    "worst_case",
]


def _check_alpha(alpha: float) -> float:
    if isinstance(alpha, Tensor):
        alpha = float(alpha)
    if not isinstance(alpha, (int, float)) or not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be a float in (0, 1], got {alpha!r}")
    return float(alpha)


def _finite_or_inf(returns: Tensor, dim: int, fn: Callable[[Tensor], Tensor]) -> Tensor:
    """Apply ``fn`` to returns with non-finite entries zeroed; +inf where any was non-finite."""
    finite = torch.isfinite(returns)
    clean = torch.where(finite, returns, torch.zeros_like(returns))
    loss = fn(clean)
    return torch.where(finite.all(dim), loss, torch.full_like(loss, float("inf")))


def cvar_factor(alpha: float) -> float:
    """Return ``alpha^-1 phi(Phi^-1(alpha))``, the standard-normal upper-tail CVaR.

    Zero at ``alpha = 1`` (exactly, where ``Phi^-1(1) = inf``); about 2.0627 at 0.05.

    Args:
        alpha: tail probability in ``(0, 1]``.

    Returns:
        The factor multiplying ``sigma`` in Eq. 2.

    Examples:
        >>> round(cvar_factor(0.05), 4), cvar_factor(1.0)
        (2.0627, 0.0)
    """
    alpha = _check_alpha(alpha)
    if alpha == 1.0:
        return 0.0
    nd = NormalDist()
    return nd.pdf(nd.inv_cdf(alpha)) / alpha


def _std(returns: Tensor, dim: int, unbiased: bool) -> Tensor:
    if unbiased and returns.shape[dim] < 2:
        raise ValueError("unbiased=True needs at least 2 returns along dim")
    return returns.std(dim=dim, correction=1 if unbiased else 0)


def gaussian_cvar(
    returns: Tensor, alpha: float = 0.05, dim: int = -1, *, unbiased: bool = False
) -> Tensor:
    """CVaR of the loss ``-return`` under the moment-matched Gaussian (Eq. 2 and 10).

    ``CVaR_alpha = alpha^-1 phi(Phi^-1(alpha)) sigma - mu`` with ``mu, sigma`` the mean and
    standard deviation of ``returns`` along ``dim``. Eq. 10 as printed multiplies ``-mu`` by
    the factor too; Eq. 2 (which it rewrites) does not, and neither do we.

    Args:
        returns: sampled returns, ``(..., M, ...)``.
        alpha: tail probability in ``(0, 1]``.
        dim: sample dimension to reduce.
        unbiased: use the ``1/(M-1)`` standard deviation instead of the moment-matched one.

    Returns:
        Loss with ``dim`` removed; ``+inf`` where any return is non-finite.

    Examples:
        >>> r = torch.tensor([[1.0, 3.0], [2.0, 2.0]])
        >>> gaussian_cvar(r, alpha=1.0)
        tensor([-2., -2.])
        >>> gaussian_cvar(r, alpha=0.05)  # the spread costs the first row 2.06 * sigma
        tensor([ 0.0627, -2.0000])
    """
    factor = cvar_factor(alpha)
    return _finite_or_inf(returns, dim, lambda r: factor * _std(r, dim, unbiased) - r.mean(dim=dim))


def empirical_cvar(returns: Tensor, alpha: float = 0.05, dim: int = -1) -> Tensor:
    """CVaR of ``-return`` from the samples: minus the mean of the worst ``ceil(alpha M)``.

    Args:
        returns: sampled returns, ``(..., M, ...)``.
        alpha: tail probability in ``(0, 1]``.
        dim: sample dimension to reduce.

    Returns:
        Loss with ``dim`` removed; ``+inf`` where any return is non-finite.

    Examples:
        >>> empirical_cvar(torch.tensor([4.0, 1.0, 3.0, 2.0]), alpha=0.5)
        tensor(-1.5000)
    """
    alpha = _check_alpha(alpha)
    # round() keeps e.g. 0.3 * 10 = 3.0000000000000004 from selecting 4 samples.
    k = max(1, math.ceil(round(alpha * returns.shape[dim], 9)))
    return _finite_or_inf(
        returns, dim, lambda r: -torch.topk(r, k, dim=dim, largest=False).values.mean(dim=dim)
    )


def mean(returns: Tensor, dim: int = -1) -> Tensor:
    """Risk-neutral loss ``-mean(returns)`` (equals ``gaussian_cvar`` at ``alpha = 1``).

    Args:
        returns: sampled returns, ``(..., M, ...)``.
        dim: sample dimension to reduce.

    Returns:
        Loss with ``dim`` removed; ``+inf`` where any return is non-finite.

    Examples:
        >>> mean(torch.tensor([1.0, 2.0, 6.0]))
        tensor(-3.)
    """
    return _finite_or_inf(returns, dim, lambda r: -r.mean(dim=dim))


def mean_std(returns: Tensor, k: float = 1.0, dim: int = -1, *, unbiased: bool = False) -> Tensor:
    """Mean-deviation loss ``-(mu - k sigma)``; ``k > 0`` is risk-averse.

    Args:
        returns: sampled returns, ``(..., M, ...)``.
        k: weight of the standard deviation.
        dim: sample dimension to reduce.
        unbiased: use the ``1/(M-1)`` standard deviation.

    Returns:
        Loss with ``dim`` removed; ``+inf`` where any return is non-finite.

    Examples:
        >>> mean_std(torch.tensor([1.0, 3.0]), k=2.0)
        tensor(0.)
    """
    if isinstance(k, bool) or not isinstance(k, (int, float)) or not math.isfinite(k):
        raise ValueError(f"k must be a finite float, got {k!r}")
    return _finite_or_inf(returns, dim, lambda r: k * _std(r, dim, unbiased) - r.mean(dim=dim))


def worst_case(returns: Tensor, dim: int = -1) -> Tensor:
    """Worst-case loss ``-min(returns)`` (the ``alpha -> 0`` limit of the empirical CVaR).

    Args:
        returns: sampled returns, ``(..., M, ...)``.
        dim: sample dimension to reduce.

    Returns:
        Loss with ``dim`` removed; ``+inf`` where any return is non-finite.

    Examples:
        >>> worst_case(torch.tensor([1.0, -2.0, 6.0]))
        tensor(2.)
    """
    return _finite_or_inf(returns, dim, lambda r: -r.amin(dim=dim))


RISK_MEASURES: dict[str, Callable[..., Tensor]] = {
    "gaussian_cvar": gaussian_cvar,
    "empirical_cvar": empirical_cvar,
    "mean": mean,
    "mean_std": mean_std,
    "worst_case": worst_case,
}


def get_risk_measure(
    name_or_callable: str | Callable[..., Tensor], **kwargs: object
) -> Callable[[Tensor], Tensor]:
    """Return a risk measure reducing the last dim of returns, its parameters bound.

    Parameters are validated here, so a bad ``alpha`` fails at construction, not at the first
    planning step.

    Args:
        name_or_callable: a key of :data:`RISK_MEASURES` or a callable ``returns -> loss``
            (to which ``kwargs``, if any, are bound).
        **kwargs: parameters of the measure, e.g. ``alpha`` or ``k``.

    Returns:
        ``fn(returns (..., M)) -> loss (...)``.

    Examples:
        >>> fn = get_risk_measure("gaussian_cvar", alpha=1.0)
        >>> fn(torch.tensor([[1.0, 3.0]]))
        tensor([-2.])
        >>> get_risk_measure("gaussian_cvar", alpha=0.0)
        Traceback (most recent call last):
        ...
        ValueError: alpha must be a float in (0, 1], got 0.0
    """
    if callable(name_or_callable):
        return functools.partial(name_or_callable, **kwargs) if kwargs else name_or_callable
    if name_or_callable not in RISK_MEASURES:
        raise ValueError(
            f"risk_measure must be a callable or one of {sorted(RISK_MEASURES)}, "
            f"got {name_or_callable!r}"
        )
    if "dim" in kwargs:
        raise ValueError("risk measures from get_risk_measure reduce the last dim; drop dim")
    if "alpha" in kwargs:
        kwargs["alpha"] = _check_alpha(kwargs["alpha"])  # type: ignore[arg-type]
    fn = functools.partial(RISK_MEASURES[name_or_callable], dim=-1, **kwargs)
    try:
        fn(torch.zeros(2))  # fails now on unknown or invalid parameters
    except TypeError as err:
        raise ValueError(f"invalid parameters {kwargs} for {name_or_callable!r}: {err}") from err
    return fn
