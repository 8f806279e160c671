"""Risk measures over sampled returns, as losses to minimise (paper Eq. 2 and 10).

A risk measure is a callable object that carries its parameters, e.g.
``GaussianCVaR(alpha=0.05)``. It maps returns ``(..., N, M)`` (``M`` sampled returns of each
of ``N`` candidates, along the **last** dim) to a loss ``(..., N)``; **higher returns give
lower losses**. CVaR is the CVaR of the loss ``-return`` at level ``alpha``: the expected loss
in the worst ``alpha`` fraction of outcomes. ``alpha = 1`` is risk-neutral (``-mean``),
``alpha -> 0`` approaches the worst case.

A sample set containing a non-finite return (a diverged imagined rollout) gets loss ``+inf``,
so it never wins a minimisation. Gradients flow to the returns of finite sample sets.
:class:`RiskMeasure` applies this rule once; a subclass only writes :meth:`RiskMeasure.forward`
on finite returns::

    class Median(RiskMeasure):
        def forward(self, returns):
            return -returns.median(dim=-1).values

Standard deviations are the moment-matched (maximum-likelihood, biased, ``1/M``) ones: Eq. 10
matches a Gaussian to the empirical distribution of the ``M`` returns, whose second central
moment is the biased variance. It is also defined for ``M = 1`` (``sigma = 0``). Pass
``unbiased=True`` for the ``1/(M-1)`` estimator.

Configs name measures by string: :data:`RISK_MEASURES` maps the names to the classes and
:func:`make_risk_measure` builds one.
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Callable
from statistics import NormalDist
from typing import Any

import torch
from torch import Tensor

from torchrl_ramco._checks import check_bool, check_float
from torchrl_ramco._registry import Registry

__all__ = [
    "RISK_MEASURES",
    "EmpiricalCVaR",
    "GaussianCVaR",
    "Mean",
    "MeanStd",
    "RiskMeasure",
    "WorstCase",
    "cvar_factor",
    "make_risk_measure",
]

RISK_MEASURES: Registry[type[RiskMeasure]] = Registry("risk measure")


def _check_alpha(alpha: Any) -> float:
    return check_float("alpha", alpha, 0.0, 1.0, low_open=True)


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


def _std(returns: Tensor, unbiased: bool) -> Tensor:
    if unbiased and returns.shape[-1] < 2:
        raise ValueError("unbiased=True needs at least 2 returns along the last dim")
    return returns.std(dim=-1, correction=1 if unbiased else 0)


class RiskMeasure(abc.ABC):
    """A loss of sampled returns, reducing their last dim: ``(..., N, M) -> (..., N)``.

    Calling a measure applies the non-finite rule (``+inf`` for any sample set with a
    non-finite return, with finite gradients elsewhere) around :meth:`forward`, which
    subclasses implement on finite returns only. Parameters are the public attributes set in
    ``__init__``; they make the ``repr`` and equality (same type, same parameters).

    Examples:
        >>> class Median(RiskMeasure):
        ...     def forward(self, returns):
        ...         return -returns.median(dim=-1).values
        >>> Median()(torch.tensor([[1.0, 5.0, 2.0], [0.0, float("nan"), 1.0]]))
        tensor([-2., inf])
    """

    @abc.abstractmethod
    def forward(self, returns: Tensor) -> Tensor:
        """The loss of finite ``returns`` ``(..., M)``, shape ``(...)``; lower is better."""

    def __call__(self, returns: Tensor) -> Tensor:
        """The loss of ``returns`` ``(..., M)``: shape ``(...)``, ``+inf`` where non-finite."""
        if not isinstance(returns, Tensor) or returns.dim() < 1:
            raise ValueError(
                f"{type(self).__name__} takes a tensor of returns with at least one dim, "
                f"got {returns!r}"
            )
        finite = torch.isfinite(returns)
        clean = torch.where(finite, returns, torch.zeros_like(returns))
        loss = self.forward(clean)
        return torch.where(finite.all(-1), loss, torch.full_like(loss, float("inf")))

    def _params(self) -> dict[str, Any]:
        return {k: v for k, v in vars(self).items() if not k.startswith("_")}

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self._params().items())
        return f"{type(self).__name__}({params})"

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self._params() == other._params()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), tuple(self._params().items())))


@RISK_MEASURES.register("gaussian_cvar")
class GaussianCVaR(RiskMeasure):
    """CVaR of the loss ``-return`` under the moment-matched Gaussian (Eq. 2 and 10).

    ``CVaR_alpha = alpha^-1 phi(Phi^-1(alpha)) sigma - mu`` with ``mu, sigma`` the mean and
    standard deviation of the returns along the last dim. Eq. 10 as printed multiplies
    ``-mu`` by the factor too; Eq. 2 (which it rewrites) does not, and neither do we.

    Args:
        alpha: tail probability in ``(0, 1]``; 1 is risk-neutral (:class:`Mean`).
        unbiased: use the ``1/(M-1)`` standard deviation instead of the moment-matched one.

    Raises:
        ValueError: for an ``alpha`` outside ``(0, 1]`` or not a number, a non-bool
            ``unbiased``; at call time, ``unbiased=True`` with a single return.

    Examples:
        >>> r = torch.tensor([[1.0, 3.0], [2.0, 2.0]])
        >>> GaussianCVaR(alpha=1.0)(r)
        tensor([-2., -2.])
        >>> GaussianCVaR(alpha=0.05)(r)  # the spread costs the first row 2.06 * sigma
        tensor([ 0.0627, -2.0000])
        >>> GaussianCVaR(alpha=0.0)
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: alpha must be a float in (0, 1], got 0.0
    """

    def __init__(self, alpha: float = 0.05, unbiased: bool = False) -> None:
        self.alpha = _check_alpha(alpha)
        self.unbiased = check_bool("unbiased", unbiased)

    def forward(self, returns: Tensor) -> Tensor:
        """``cvar_factor(alpha) * sigma - mu`` of finite returns ``(..., M)``."""
        return cvar_factor(self.alpha) * _std(returns, self.unbiased) - returns.mean(dim=-1)


@RISK_MEASURES.register("empirical_cvar")
class EmpiricalCVaR(RiskMeasure):
    """CVaR of ``-return`` from the samples: minus the mean of the worst ``ceil(alpha M)``.

    Args:
        alpha: tail probability in ``(0, 1]``.

    Examples:
        >>> EmpiricalCVaR(alpha=0.5)(torch.tensor([4.0, 1.0, 3.0, 2.0]))
        tensor(-1.5000)
    """

    def __init__(self, alpha: float = 0.05) -> None:
        self.alpha = _check_alpha(alpha)

    def forward(self, returns: Tensor) -> Tensor:
        """Minus the mean of the ``ceil(alpha M)`` lowest finite returns."""
        # round() keeps e.g. 0.3 * 10 = 3.0000000000000004 from selecting 4 samples.
        k = max(1, math.ceil(round(self.alpha * returns.shape[-1], 9)))
        return -torch.topk(returns, k, dim=-1, largest=False).values.mean(dim=-1)


@RISK_MEASURES.register("mean")
class Mean(RiskMeasure):
    """Risk-neutral loss ``-mean(returns)`` (equals ``GaussianCVaR(alpha=1)``).

    Examples:
        >>> Mean()(torch.tensor([1.0, 2.0, 6.0]))
        tensor(-3.)
    """

    def forward(self, returns: Tensor) -> Tensor:
        """``-mu`` of finite returns ``(..., M)``."""
        return -returns.mean(dim=-1)


@RISK_MEASURES.register("mean_std")
class MeanStd(RiskMeasure):
    """Mean-deviation loss ``-(mu - k sigma)``; ``k > 0`` is risk-averse, ``k < 0`` seeking.

    Args:
        k: weight of the standard deviation (finite).
        unbiased: use the ``1/(M-1)`` standard deviation.

    Examples:
        >>> MeanStd(k=2.0)(torch.tensor([1.0, 3.0]))
        tensor(0.)
    """

    def __init__(self, k: float = 1.0, unbiased: bool = False) -> None:
        self.k = check_float("k", k)
        self.unbiased = check_bool("unbiased", unbiased)

    def forward(self, returns: Tensor) -> Tensor:
        """``k * sigma - mu`` of finite returns ``(..., M)``."""
        return self.k * _std(returns, self.unbiased) - returns.mean(dim=-1)


@RISK_MEASURES.register("worst_case")
class WorstCase(RiskMeasure):
    """Worst-case loss ``-min(returns)`` (the ``alpha -> 0`` limit of :class:`EmpiricalCVaR`).

    Examples:
        >>> WorstCase()(torch.tensor([1.0, -2.0, 6.0]))
        tensor(2.)
    """

    def forward(self, returns: Tensor) -> Tensor:
        """``-min`` of finite returns ``(..., M)``."""
        return -returns.amin(dim=-1)


def make_risk_measure(
    spec: str | type[RiskMeasure] | Callable[[Tensor], Tensor], **kwargs: Any
) -> Callable[[Tensor], Tensor]:
    """The risk measure ``spec`` names or is, its parameters validated now.

    Args:
        spec: a name in :data:`RISK_MEASURES` or a :class:`RiskMeasure` subclass (built with
            ``kwargs``), or a :class:`RiskMeasure` instance or any callable
            ``returns (..., M) -> loss (...)``, returned as it is.
        **kwargs: parameters of the measure a name or class builds, e.g. ``alpha`` or ``k``.

    Returns:
        A callable reducing the last dim of returns.

    Raises:
        ValueError: for an unknown name (the message lists the valid ones), parameters the
            measure does not take or rejects, or ``kwargs`` given with a ready measure.

    Examples:
        >>> make_risk_measure("gaussian_cvar", alpha=0.1)
        GaussianCVaR(alpha=0.1, unbiased=False)
        >>> make_risk_measure("var")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: unknown risk measure 'var': valid choices are 'gaussian_cvar', ...
        >>> make_risk_measure("mean", alpha=0.1)
        Traceback (most recent call last):
        ...
        ValueError: invalid parameters ['alpha'] for risk measure Mean (it takes no parameters)
    """
    if isinstance(spec, str):
        cls = RISK_MEASURES.get(spec)
    elif isinstance(spec, type) and issubclass(spec, RiskMeasure):
        cls = spec
    elif callable(spec):
        if kwargs:
            raise ValueError(
                f"risk measure parameters {sorted(kwargs)} were given with a ready measure "
                f"{spec!r}: set them on the measure itself"
            )
        return spec
    else:
        raise ValueError(
            "risk_measure must be a RiskMeasure, a callable or one of "
            f"{RISK_MEASURES.choices_text()}, got {spec!r}"
        )
    params = inspect.signature(cls).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(kwargs) - set(params))
        if unknown:
            takes = ", ".join(params) or "no parameters"
            raise ValueError(
                f"invalid parameters {unknown} for risk measure {cls.__name__} (it takes {takes})"
            )
    return cls(**kwargs)
