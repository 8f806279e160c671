"""Batched random shooting (pure torch): the MBMF-style MPC of Nagabandi et al. (2018)."""

from __future__ import annotations

from typing import Literal

from torch import Tensor

from torchrl_ramco.optimizers.base import Optimizer
from torchrl_ramco.optimizers.cem import CEM, CEMState
from torchrl_ramco.optimizers.registry import OPTIMIZERS
from torchrl_ramco.optimizers.state import check_spread

__all__ = ["RandomShooting"]


@OPTIMIZERS.register("random_shooting")
class RandomShooting(Optimizer):
    """Random shooting: sample, keep the best; the distribution never moves.

    Under ``box_handling="project"`` (the default) it samples uniformly in the box when both
    bounds are set, else ``N(mean, std^2)`` clipped to whatever bound is set; under
    ``"squash"`` always ``N(mean, std^2)``, unclipped. :attr:`best_solution` is the answer
    (``solution="best"``).

    Args:
        std: standard deviation of the Gaussian, float or broadcastable to ``(*batch, dim)``;
            default ``0.25 * (upper - lower)`` when both bounds are given to :meth:`reset`,
            else 1.
        population_size: candidates per generation (no default: here or at :meth:`reset`).
        box_handling: ``"project"`` or ``"squash"`` (see
            :class:`~torchrl_ramco.optimizers.Optimizer`).
        solution: :meth:`recommend` returns the ``"best"`` candidate or the (fixed) ``"mean"``.

    Examples:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> opt = RandomShooting(population_size=500)
        >>> x = opt.reset(torch.zeros(2), lower=-1, upper=1, generator=g).ask()
        >>> opt.tell(x, (x**2).sum(-1))
        >>> bool(opt.best_loss < 1e-2), bool((x.abs() <= 1).all()), opt.recommend().shape
        (True, True, torch.Size([2]))
    """

    state: CEMState

    def __init__(
        self,
        *,
        std: Tensor | float | None = None,
        population_size: int | None = None,
        box_handling: Literal["squash", "project"] = "project",
        solution: Literal["mean", "best"] = "best",
    ) -> None:
        super().__init__(
            population_size=population_size, box_handling=box_handling, solution=solution
        )
        self.std = check_spread("std", std)

    initial_state = CEM.initial_state  # the common state plus ``std`` (as CEM's)

    def ask(self) -> Tensor:
        """Sample ``(*batch, population, dim)`` candidates."""
        s = self.state
        project = self.box_handling == "project"
        if project and self.lower is not None and self.upper is not None:
            lo, hi = self.lower.unsqueeze(-2), self.upper.unsqueeze(-2)
            return lo + (hi - lo) * self.rand()
        return self.constrain(s.mean.unsqueeze(-2) + s.std.unsqueeze(-2) * self.randn())

    def tell(self, x: Tensor, losses: Tensor) -> None:
        """Record the best candidate (minimisation).

        Args:
            x: candidates ``(*batch, population, dim)``.
            losses: ``(*batch, population)``.
        """
        self.record(x, losses)
