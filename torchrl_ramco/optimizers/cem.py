"""Batched cross-entropy method (pure torch), the authors' default "simplified CMA-ES".

:class:`CEM` is the planner baseline that the original RAMCO code calls a simplified CMA-ES: a
diagonal-Gaussian cross-entropy method with smoothing, PETS-style (Chua et al. 2018).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import torch
from torch import Tensor

from torchrl_ramco._checks import check_float
from torchrl_ramco.optimizers.base import Optimizer
from torchrl_ramco.optimizers.registry import OPTIMIZERS
from torchrl_ramco.optimizers.state import OptimizerState, broadcast_value, check_spread

__all__ = ["CEM", "CEMState"]


@dataclasses.dataclass
class CEMState(OptimizerState):
    """Evolving state of :class:`CEM` and :class:`~torchrl_ramco.optimizers.RandomShooting`.

    Attributes:
        std: per-coordinate standard deviation, ``(*batch, dim)``.
    """

    std: Tensor


@OPTIMIZERS.register("cem")
class CEM(Optimizer):
    """Batched diagonal-Gaussian cross-entropy method with smoothing (the original's default).

    Each generation samples ``x ~ N(m, diag(std^2))`` (under ``box_handling="project"``
    truncated to the box, exactly, by inverse-CDF sampling; PETS instead truncates at two
    standard deviations and shrinks the variance near the bounds), keeps the
    ``ceil(elite_fraction * population)`` lowest losses (non-finite losses never count as
    elites) and smooths ``m <- smoothing * m + (1 - smoothing) * mean(elites)`` and likewise the
    variance, with ``std >= min_std``. A problem without any finite elite keeps its
    distribution.

    Args:
        std: initial standard deviation, float or broadcastable to ``(*batch, dim)``; default
            ``0.25 * (upper - lower)`` when both bounds are given to :meth:`reset` (0.5 on
            ``[-1, 1]``), else 1.
        elite_fraction: fraction of the population used as elites (the original: 0.1).
        smoothing: weight of the old mean / variance (the original: 0.1).
        min_std: lower limit on the standard deviation.
        population_size: candidates per generation (no default: here or at :meth:`reset`).
        box_handling: ``"squash"`` or ``"project"`` (see
            :class:`~torchrl_ramco.optimizers.Optimizer`).
        solution: :meth:`recommend` returns the ``"mean"`` or the ``"best"`` candidate.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = CEM(std=0.5, population_size=100, box_handling="project")
        >>> _ = opt.reset(torch.zeros(3), lower=-1, upper=1, generator=g)
        >>> target = torch.tensor([0.5, -0.2, 1.0])
        >>> for _ in range(20):
        ...     x = opt.ask()
        ...     opt.tell(x, ((x - target) ** 2).sum(-1))
        >>> bool(((opt.recommend() - target).abs() < 0.05).all()), bool((x.abs() <= 1).all())
        (True, True)
    """

    state: CEMState

    def __init__(
        self,
        *,
        std: Tensor | float | None = None,
        elite_fraction: float = 0.1,
        smoothing: float = 0.1,
        min_std: float = 1e-3,
        population_size: int | None = None,
        box_handling: Literal["squash", "project"] = "squash",
        solution: Literal["mean", "best"] = "mean",
    ) -> None:
        super().__init__(
            population_size=population_size, box_handling=box_handling, solution=solution
        )
        self.std = check_spread("std", std)
        self.elite_fraction = check_float("elite_fraction", elite_fraction, 0.0, 1.0, low_open=True)
        self.smoothing = check_float("smoothing", smoothing, 0.0, 1.0, high_open=True)
        self.min_std = check_float("min_std", min_std, 0.0)

    @property
    def num_elites(self) -> int:
        """``max(1, ceil(elite_fraction * population_size))``."""
        if self.population_size is None:
            self._no_problem()
        return max(1, math.ceil(round(self.elite_fraction * self.population_size, 9)))

    def initial_state(self, common: dict[str, Any]) -> CEMState:
        """The common state plus ``std`` (:attr:`std`, or the default spread)."""
        m = common["mean"]
        std = self.default_spread() if self.std is None else self.std
        return CEMState(**common, std=broadcast_value(std, m.shape, m, "std"))

    def ask(self) -> Tensor:
        """Sample ``(*batch, population, dim)`` candidates (box-truncated under ``"project"``)."""
        s = self.state
        m, std = s.mean.unsqueeze(-2), s.std.unsqueeze(-2)
        if not self.bounded or self.box_handling == "squash":
            return m + std * self.randn()
        # Inverse-CDF truncation: u ~ U(Phi(a), Phi(b)), x = m + std Phi^-1(u).
        lo = -math.inf if self.lower is None else (self.lower.unsqueeze(-2) - m) / std
        hi = math.inf if self.upper is None else (self.upper.unsqueeze(-2) - m) / std
        cdf_lo = torch.special.ndtr(torch.as_tensor(lo, dtype=m.dtype, device=m.device))
        cdf_hi = torch.special.ndtr(torch.as_tensor(hi, dtype=m.dtype, device=m.device))
        u = cdf_lo + (cdf_hi - cdf_lo) * self.rand()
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
        x, losses = self.record(x, losses)
        s = self.state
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
