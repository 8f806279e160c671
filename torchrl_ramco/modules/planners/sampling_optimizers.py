"""Batched cross-entropy method and random shooting (pure torch), CMA-ES's ask/tell interface.

These are the baselines of the planner: :class:`CEM` is the authors' default "simplified
CMA-ES" (a diagonal cross-entropy method, PETS-style) and :class:`RandomShooting` the
MBMF-style random-shooting MPC of Nagabandi et al. (2018).
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor

from torchrl_ramco.modules.planners._optimizer_base import OptimizerState, _BaseOptimizer

__all__ = ["CEM", "CEMState", "RandomShooting"]


@dataclasses.dataclass
class CEMState(OptimizerState):
    """Evolving state of :class:`CEM` and :class:`RandomShooting`.

    Attributes:
        std: per-coordinate standard deviation, ``(*batch, dim)``.
    """

    std: Tensor


def _positive(value: Tensor | float, like: Tensor, name: str) -> Tensor:
    value = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if not bool((value > 0).all()):
        raise ValueError(f"{name} must be positive")
    try:
        return torch.broadcast_to(value, like.shape).clone()
    except RuntimeError as err:
        raise ValueError(f"{name} does not broadcast to {tuple(like.shape)}") from err


class CEM(_BaseOptimizer):
    """Batched diagonal-Gaussian cross-entropy method with smoothing (the original's default).

    Each generation samples ``x ~ N(m, diag(std^2))`` truncated to the box (exactly, by
    inverse-CDF sampling; PETS instead truncates at two standard deviations and shrinks the
    variance near the bounds), keeps the ``ceil(elite_fraction * population)`` lowest losses
    (non-finite losses never count as elites) and smooths
    ``m <- smoothing * m + (1 - smoothing) * mean(elites)`` and likewise the variance,
    with ``std >= min_std``. A problem without any finite elite keeps its distribution.

    Args:
        dim: search-space dimension.
        population_size: candidates per generation.
        mean: initial mean ``(*batch, dim)``.
        std: initial standard deviation, float or broadcastable to ``(*batch, dim)``.
        lower: lower box bound or ``None``.
        upper: upper box bound or ``None``.
        elite_fraction: fraction of the population used as elites (the original: 0.1).
        smoothing: weight of the old mean / variance (the original: 0.1).
        min_std: lower limit on the standard deviation.
        generator: random generator.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = CEM(3, 100, mean=torch.zeros(3), std=0.5, lower=-1, upper=1, generator=g)
        >>> target = torch.tensor([0.5, -0.2, 1.0])
        >>> for _ in range(20):
        ...     x = opt.ask()
        ...     opt.tell(x, ((x - target) ** 2).sum(-1))
        >>> bool(((opt.mean - target).abs() < 0.05).all()), bool((x.abs() <= 1).all())
        (True, True)
    """

    state: CEMState

    def __init__(
        self,
        dim: int,
        population_size: int,
        *,
        mean: Tensor,
        std: Tensor | float = 0.5,
        lower: Tensor | float | None = None,
        upper: Tensor | float | None = None,
        elite_fraction: float = 0.1,
        smoothing: float = 0.1,
        min_std: float = 1e-3,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(
            dim, population_size, mean=mean, lower=lower, upper=upper, generator=generator
        )
        if not 0.0 < elite_fraction <= 1.0:
            raise ValueError(f"elite_fraction must be in (0, 1], got {elite_fraction}")
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
        if min_std < 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        self.num_elites = max(1, math.ceil(round(elite_fraction * population_size, 9)))
        self.smoothing = smoothing
        self.min_std = min_std
        std = _positive(std, self._init_common["mean"], "std")
        self.state = CEMState(**self._init_common, std=std)

    def ask(self) -> Tensor:
        """Sample ``(*batch, population, dim)`` candidates from the box-truncated Gaussian."""
        s = self.state
        shape = (*self.batch_shape, self.population_size, self.dim)
        m, std = s.mean.unsqueeze(-2), s.std.unsqueeze(-2)
        if not self.bounded:
            return m + std * self._randn(shape)
        # Inverse-CDF truncation: u ~ U(Phi(a), Phi(b)), x = m + std Phi^-1(u).
        lo = -math.inf if self.lower is None else (self.lower.unsqueeze(-2) - m) / std
        hi = math.inf if self.upper is None else (self.upper.unsqueeze(-2) - m) / std
        cdf_lo = torch.special.ndtr(torch.as_tensor(lo, dtype=m.dtype, device=m.device))
        cdf_hi = torch.special.ndtr(torch.as_tensor(hi, dtype=m.dtype, device=m.device))
        u = cdf_lo + (cdf_hi - cdf_lo) * self._rand(shape)
        eps = torch.finfo(m.dtype).eps
        x = m + std * torch.special.ndtri(u.clamp(eps, 1 - eps))
        # Clipping only matters where both CDF values round to the same float (mean far
        # outside the box, in the tail).
        return self.project(x)

    def tell(self, x: Tensor, losses: Tensor) -> None:
        """Refit the Gaussian to the elites, smoothed (minimisation).

        Args:
            x: candidates ``(*batch, population, dim)``.
            losses: ``(*batch, population)``.
        """
        x, losses = self._check_tell(x, losses)
        s = self.state
        self._update_best(x, losses)
        elite_loss, idx = torch.topk(losses, self.num_elites, dim=-1, largest=False, sorted=False)
        elites = torch.take_along_dim(x, idx.unsqueeze(-1), dim=-2)
        w = torch.isfinite(elite_loss).to(x.dtype).unsqueeze(-1)  # (*batch, elites, 1)
        count = w.sum(-2)
        valid = count > 0
        count = count.clamp_min(1)
        elite_mean = (w * elites).sum(-2) / count
        elite_var = (w * (elites - elite_mean.unsqueeze(-2)) ** 2).sum(-2) / count
        a = self.smoothing
        mean = a * s.mean + (1 - a) * elite_mean
        std = (a * s.std**2 + (1 - a) * elite_var).sqrt().clamp_min(self.min_std)
        s.mean = torch.where(valid, mean, s.mean)
        s.std = torch.where(valid, std, s.std)


class RandomShooting(_BaseOptimizer):
    """Random shooting: sample, keep the best; the distribution never moves.

    Samples uniformly in the box when both bounds are set, else ``N(mean, std^2)`` clipped to
    whatever bound is set. :attr:`best_solution` is the answer.

    Args:
        dim: search-space dimension.
        population_size: candidates per generation.
        mean: centre of the Gaussian when not fully bounded, ``(*batch, dim)``.
        lower: lower box bound or ``None``.
        upper: upper box bound or ``None``.
        std: standard deviation of the Gaussian (unbounded case).
        generator: random generator.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = RandomShooting(2, 500, mean=torch.zeros(2), lower=-1, upper=1, generator=g)
        >>> x = opt.ask()
        >>> opt.tell(x, (x**2).sum(-1))
        >>> bool(opt.best_loss < 1e-2), bool((x.abs() <= 1).all())
        (True, True)
    """

    state: CEMState

    def __init__(
        self,
        dim: int,
        population_size: int,
        *,
        mean: Tensor,
        lower: Tensor | float | None = None,
        upper: Tensor | float | None = None,
        std: Tensor | float = 1.0,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(
            dim, population_size, mean=mean, lower=lower, upper=upper, generator=generator
        )
        std = _positive(std, self._init_common["mean"], "std")
        self.state = CEMState(**self._init_common, std=std)

    def ask(self) -> Tensor:
        """Sample ``(*batch, population, dim)`` candidates."""
        s = self.state
        shape = (*self.batch_shape, self.population_size, self.dim)
        if self.lower is not None and self.upper is not None:
            lo, hi = self.lower.unsqueeze(-2), self.upper.unsqueeze(-2)
            return lo + (hi - lo) * self._rand(shape)
        return self.project(s.mean.unsqueeze(-2) + s.std.unsqueeze(-2) * self._randn(shape))

    def tell(self, x: Tensor, losses: Tensor) -> None:
        """Record the best candidate (minimisation).

        Args:
            x: candidates ``(*batch, population, dim)``.
            losses: ``(*batch, population)``.
        """
        x, losses = self._check_tell(x, losses)
        self._update_best(x, losses)
