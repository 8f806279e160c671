"""Shared machinery of the batched ask/tell optimisers (pure torch, no TorchRL import).

Every optimiser in :mod:`torchrl_ramco.modules.planners.cmaes` and
:mod:`torchrl_ramco.modules.planners.sampling_optimizers` keeps its static parameters (sizes,
learning rates, bounds) on the instance and its evolving quantities in a dataclass of tensors
(``opt.state``), one independent problem per element of the batch shape inferred from ``mean``.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor


@dataclasses.dataclass
class OptimizerState:
    """Evolving state common to all optimisers.

    Attributes:
        mean: centre of the search distribution, ``(*batch, dim)``.
        best_solution: best candidate told so far, ``(*batch, dim)`` (the initial mean until a
            finite loss has been told).
        best_loss: its loss, ``(*batch,)`` (``+inf`` until a finite loss has been told).
        generation: number of ``tell`` calls.
        num_evaluations: number of candidates told per problem.
    """

    mean: Tensor
    best_solution: Tensor
    best_loss: Tensor
    generation: int
    num_evaluations: int


def _as_bound(bound: Tensor | float | None, like: Tensor, name: str) -> Tensor | None:
    if bound is None:
        return None
    bound = torch.as_tensor(bound, dtype=like.dtype, device=like.device)
    try:
        bound = torch.broadcast_to(bound, like.shape).clone()
    except RuntimeError as err:
        raise ValueError(
            f"{name} of shape {tuple(bound.shape)} does not broadcast to mean's shape "
            f"{tuple(like.shape)}"
        ) from err
    if torch.isnan(bound).any():
        raise ValueError(f"{name} contains NaN")
    return bound


class _BaseOptimizer:
    """Batch shape, bounds, loss sanitising and best-so-far tracking shared by all optimisers.

    Args:
        dim: search-space dimension ``n``.
        population_size: candidates per generation.
        mean: initial mean ``(*batch, dim)``; fixes batch shape, dtype and device.
        lower: lower box bound, broadcastable to ``(*batch, dim)``, or ``None``.
        upper: upper box bound, broadcastable to ``(*batch, dim)``, or ``None``.
        generator: random generator for all draws (``None``: torch's default generator).
    """

    state: OptimizerState

    def __init__(
        self,
        dim: int,
        population_size: int,
        *,
        mean: Tensor,
        lower: Tensor | float | None,
        upper: Tensor | float | None,
        generator: torch.Generator | None,
    ) -> None:
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim must be a positive int, got {dim!r}")
        if not isinstance(population_size, int) or population_size < 1:
            raise ValueError(f"population_size must be a positive int, got {population_size!r}")
        if not isinstance(mean, Tensor) or mean.ndim < 1 or mean.shape[-1] != dim:
            shape = tuple(mean.shape) if isinstance(mean, Tensor) else type(mean).__name__
            raise ValueError(f"mean must be a Tensor of shape (*batch, {dim}), got {shape}")
        if not mean.is_floating_point():
            raise ValueError(f"mean must be floating point, got {mean.dtype}")
        self.dim = dim
        self.population_size = population_size
        self.batch_shape = mean.shape[:-1]
        self.generator = generator
        self.lower = _as_bound(lower, mean, "lower")
        self.upper = _as_bound(upper, mean, "upper")
        if self.lower is not None and self.upper is not None and (self.lower >= self.upper).any():
            raise ValueError("lower must be strictly smaller than upper in every coordinate")
        mean = self.project(mean.detach().clone())
        self._init_common = dict(
            mean=mean,
            best_solution=mean.clone(),
            best_loss=mean.new_full(self.batch_shape, float("inf")),
            generation=0,
            num_evaluations=0,
        )

    @property
    def bounded(self) -> bool:
        """Whether a lower or an upper bound is set."""
        return self.lower is not None or self.upper is not None

    def project(self, x: Tensor) -> Tensor:
        """Clip ``x`` (``(*batch, [population,] dim)``) onto the box; identity when unbounded."""
        lower, upper = self.lower, self.upper
        if x.ndim == len(self.batch_shape) + 2:
            lower = None if lower is None else lower.unsqueeze(-2)
            upper = None if upper is None else upper.unsqueeze(-2)
        if lower is None and upper is None:
            return x
        return torch.clamp(x, min=lower, max=upper)

    def _check_tell(self, x: Tensor, losses: Tensor) -> tuple[Tensor, Tensor]:
        """Validate shapes; return ``x`` detached and losses with non-finite values set to +inf."""
        expected = (*self.batch_shape, self.population_size, self.dim)
        if tuple(x.shape) != expected:
            raise ValueError(f"x must have shape {expected}, got {tuple(x.shape)}")
        if tuple(losses.shape) != expected[:-1]:
            raise ValueError(f"losses must have shape {expected[:-1]}, got {tuple(losses.shape)}")
        losses = losses.detach().to(x.dtype)
        losses = torch.where(torch.isfinite(losses), losses, torch.full_like(losses, float("inf")))
        return x.detach(), losses

    def _update_best(self, x: Tensor, losses: Tensor) -> None:
        """Track the best candidate; a +inf loss never replaces anything (strict ``<``)."""
        s = self.state
        loss, idx = losses.min(dim=-1)
        cand = torch.take_along_dim(x, idx[..., None, None], dim=-2).squeeze(-2)
        better = loss < s.best_loss
        s.best_loss = torch.where(better, loss, s.best_loss)
        s.best_solution = torch.where(better[..., None], cand, s.best_solution)
        s.generation += 1
        s.num_evaluations += self.population_size

    @property
    def mean(self) -> Tensor:
        """Centre of the search distribution, ``(*batch, dim)``."""
        return self.state.mean

    @property
    def best_solution(self) -> Tensor:
        """Best candidate told so far, ``(*batch, dim)``."""
        return self.state.best_solution

    @property
    def best_loss(self) -> Tensor:
        """Loss of :attr:`best_solution`, ``(*batch,)``; ``+inf`` before any finite loss."""
        return self.state.best_loss

    @property
    def generation(self) -> int:
        """Number of completed ``tell`` calls."""
        return self.state.generation

    @property
    def num_evaluations(self) -> int:
        """Candidates evaluated per problem (``population_size * generation``)."""
        return self.state.num_evaluations

    def _randn(self, shape: tuple[int, ...]) -> Tensor:
        m = self.state.mean
        return torch.randn(shape, generator=self.generator, dtype=m.dtype, device=m.device)

    def _rand(self, shape: tuple[int, ...]) -> Tensor:
        m = self.state.mean
        return torch.rand(shape, generator=self.generator, dtype=m.dtype, device=m.device)
