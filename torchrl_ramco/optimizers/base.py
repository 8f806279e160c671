"""The ask/tell interface of the batched optimisers (pure torch, no TorchRL import).

An :class:`Optimizer` keeps its settings (spread, learning rates, box handling) on the
instance, fixed at construction, and its evolving quantities in a dataclass of tensors
(``opt.state``). :meth:`Optimizer.reset` starts fresh problems around a mean: one independent
problem per element of the batch shape of ``mean`` ``(*batch, dim)``, so one optimiser object
serves every call of a planner (``reset`` per call, or :meth:`Optimizer.shift` for an MPC warm
start). Names in configs resolve through :data:`~torchrl_ramco.optimizers.registry.OPTIMIZERS`.

Box handling (``lower``/``upper`` given to ``reset``):

* ``"project"``: :meth:`~Optimizer.ask` clips its samples onto the box and
  :meth:`~Optimizer.tell` updates with the clipped ones, so the distribution stays feasible.
* ``"squash"``: the search is unbounded; the caller scores each candidate at its clip onto the
  box (:meth:`~Optimizer.project`), and the box only sets the default initial spread.
"""

from __future__ import annotations

import abc
import inspect
from typing import Any, ClassVar, Literal

import torch
from torch import Tensor

from torchrl_ramco._checks import ArgumentError, check_choice, check_int
from torchrl_ramco.optimizers.state import OptimizerState, as_bound, broadcast_value

__all__ = ["Optimizer"]


class Optimizer(abc.ABC):
    """A batched black-box minimiser speaking ask/tell; subclass it to write a new one.

    Settings are fixed at construction (and validated there); :meth:`reset` starts fresh
    problems around ``mean`` ``(*batch, dim)``; then each generation is ``x = opt.ask()``
    (``(*batch, population, dim)``) and ``opt.tell(x, losses)`` (``(*batch, population)``,
    minimised; non-finite losses never win). :meth:`recommend` is the answer.

    A subclass implements :meth:`ask` and :meth:`tell` and, when it needs more state than
    :class:`OptimizerState`, :meth:`initial_state`. It draws with :meth:`randn` / :meth:`rand`
    (from the generator given to ``reset``), returns ``self.constrain(x)`` from ``ask`` and
    starts ``tell`` with ``x, losses = self.record(x, losses)``. See "Writing an optimiser" in
    ``docs/planner.md`` for a ten-line example.

    Args:
        population_size: candidates per generation; ``None``: given to :meth:`reset`, or the
            optimiser's default (:meth:`default_population_size`).
        box_handling: ``"project"``: samples are clipped onto the box given to :meth:`reset`
            and the update uses the clipped ones; ``"squash"``: the search ignores the box
            (the caller scores each candidate at its clip onto it), which then only sets the
            default spread.
        solution: what :meth:`recommend` returns: the distribution's ``"mean"`` or the
            ``"best"`` candidate told.

    Raises:
        ValueError: for an invalid setting (in ``__init__``, not at the first ``ask``).
    """

    min_population_size: ClassVar[int] = 1
    """Smallest population the update works with."""

    def __init__(
        self,
        *,
        population_size: int | None = None,
        box_handling: Literal["squash", "project"] = "squash",
        solution: Literal["mean", "best"] = "mean",
    ) -> None:
        if population_size is not None:
            population_size = self.check_population_size(population_size)
        self._population_setting = population_size
        self.box_handling = check_choice("box_handling", box_handling, ("squash", "project"))
        self.solution = check_choice("solution", solution, ("mean", "best"))
        self.lower: Tensor | None = None
        self.upper: Tensor | None = None
        self.generator: torch.Generator | None = None
        self._state: OptimizerState | None = None
        self._population: int | None = None
        self._batch_shape: torch.Size | None = None
        self._dim = 0

    # ----------------------------------------------------------------------- settings
    def check_population_size(self, value: int, name: str = "population_size") -> int:
        """``value`` as an int, or a ``ValueError`` naming ``name`` below the minimum.

        Examples:
            >>> from torchrl_ramco.optimizers import CMAES
            >>> CMAES().check_population_size(1, "num_candidates")
            Traceback (most recent call last):
            ...
            ValueError: num_candidates must be an int >= 2 for CMAES (its minimum population), got 1
        """
        minimum = self.min_population_size
        try:
            return check_int(name, value, minimum=minimum)
        except ValueError:
            raise ValueError(
                f"{name} must be an int >= {minimum} for {type(self).__name__} "
                f"(its minimum population), got {value!r}"
            ) from None

    def default_population_size(self, dim: int) -> int | None:
        """Population used when neither the constructor nor :meth:`reset` gives one.

        ``None`` (the default) makes :meth:`reset` require a population size.
        """
        return None

    # ----------------------------------------------------------------------- problems
    def reset(
        self,
        mean: Tensor,
        *,
        population_size: int | None = None,
        lower: Tensor | float | None = None,
        upper: Tensor | float | None = None,
        generator: torch.Generator | None = None,
    ) -> Optimizer:
        """Start fresh problems around ``mean``; returns ``self`` for chaining.

        Args:
            mean: initial mean ``(*batch, dim)``, floating point; fixes batch shape, dtype and
                device. Under ``box_handling="project"`` it is clipped onto the box.
            population_size: overrides the constructor's; when both are ``None``, the
                optimiser's default (CMA-ES: ``4 + floor(3 ln dim)``), else a ``ValueError``.
            lower: lower box bound, broadcastable to ``(*batch, dim)``, or ``None``.
            upper: upper box bound, broadcastable to ``(*batch, dim)``, or ``None``.
            generator: random generator for all draws (``None``: torch's default generator).

        Returns:
            ``self``.
        """
        if not isinstance(mean, Tensor) or mean.ndim < 1 or mean.shape[-1] < 1:
            shape = tuple(mean.shape) if isinstance(mean, Tensor) else type(mean).__name__
            raise ValueError(f"mean must be a Tensor of shape (*batch, dim >= 1), got {shape}")
        if not mean.is_floating_point():
            raise ValueError(f"mean must be floating point, got {mean.dtype}")
        dim = mean.shape[-1]
        if population_size is None:
            population_size = self._population_setting
        if population_size is None:
            population_size = self.default_population_size(dim)
        if population_size is None:
            raise ArgumentError(
                "population_size",
                f" is required for {type(self).__name__} (it has no default): "
                "pass it to the constructor or to reset()",
            )
        population_size = self.check_population_size(population_size)
        lower, upper = as_bound(lower, mean, "lower"), as_bound(upper, mean, "upper")
        if lower is not None and upper is not None and (lower >= upper).any():
            raise ValueError("lower must be strictly smaller than upper in every coordinate")
        # A reset that fails below leaves no problem rather than a half-updated one.
        self._state = None
        self.lower, self.upper, self.generator = lower, upper, generator
        self._population = population_size
        self._batch_shape, self._dim = mean.shape[:-1], dim
        self._dtype, self._device = mean.dtype, mean.device
        mean = self.constrain(mean.detach().clone())
        common = dict(
            mean=mean,
            best_solution=mean.clone(),
            best_loss=mean.new_full(self._batch_shape, float("inf")),
            generation=0,
            num_evaluations=0,
        )
        self._state = self.initial_state(common)
        return self

    def initial_state(self, common: dict[str, Any]) -> OptimizerState:
        """The state :meth:`reset` starts from; override to add fields.

        Args:
            common: the fields of :class:`OptimizerState` for the new problems (the bounds,
                generator, population, batch shape and dim are already set on ``self``).
        """
        return OptimizerState(**common)

    def shift(self, steps: int, fill: Tensor | float | None = None) -> None:
        """MPC warm start: shift the centre ``steps`` coordinates toward the front, restart.

        The mean and :attr:`best_solution` drop their first ``steps`` coordinates and get
        ``fill`` (broadcast to ``(*batch, steps)``) appended, or their last ``steps``
        coordinates repeated when ``fill`` is ``None``. The search then restarts around the
        shifted mean exactly as ``reset(shifted_mean)`` with the same population, bounds and
        generator, except that :attr:`best_solution` is the shifted previous one (its loss is
        ``+inf``: losses told before belong to another problem).

        Examples:
            >>> from torchrl_ramco.optimizers import CEM
            >>> opt = CEM(population_size=4).reset(torch.arange(6.0).reshape(2, 3))
            >>> opt.shift(1, fill=0.0)
            >>> opt.mean
            tensor([[1., 2., 0.],
                    [4., 5., 0.]])
        """
        s = self.state
        steps = check_int("steps", steps, minimum=0)
        if steps > self.dim:
            raise ValueError(f"steps must be an int <= dim = {self.dim}, got {steps}")
        best = s.best_solution

        def shifted(x: Tensor) -> Tensor:
            if fill is None:
                tail = x[..., x.shape[-1] - steps :]
            else:
                tail = broadcast_value(fill, (*self.batch_shape, steps), x, "fill")
            return torch.cat([x[..., steps:], tail], dim=-1)

        self.reset(
            shifted(s.mean),
            population_size=self.population_size,
            lower=self.lower,
            upper=self.upper,
            generator=self.generator,
        )
        self.state.best_solution = self.constrain(shifted(best))

    # ----------------------------------------------------------------------- ask/tell
    @abc.abstractmethod
    def ask(self) -> Tensor:
        """Candidates ``(*batch, population, dim)`` for the next generation."""

    @abc.abstractmethod
    def tell(self, x: Tensor, losses: Tensor) -> None:
        """Update from candidates ``x`` ``(*batch, population, dim)`` and their losses.

        Args:
            x: candidates, normally those returned by :meth:`ask`.
            losses: ``(*batch, population)``, minimised; non-finite values never win.
        """

    def recommend(self) -> Tensor:
        """The answer, ``(*batch, dim)``: :attr:`mean` or :attr:`best_solution` (``solution``).

        Under ``box_handling="squash"`` it may lie outside the box: clip it with
        :meth:`project` (the caller scored it there).
        """
        s = self.state
        return s.mean if self.solution == "mean" else s.best_solution

    # ----------------------------------------------------------------------- for subclasses
    def constrain(self, x: Tensor) -> Tensor:
        """``x`` as :meth:`ask` returns it: :meth:`project`-ed under ``"project"``, else as is."""
        return self.project(x) if self.box_handling == "project" else x

    def project(self, x: Tensor) -> Tensor:
        """Clip ``x`` (``(*batch, [population,] dim)``) onto the box; identity when unbounded."""
        lower, upper = self.lower, self.upper
        if x.ndim == len(self.batch_shape) + 2:
            lower = None if lower is None else lower.unsqueeze(-2)
            upper = None if upper is None else upper.unsqueeze(-2)
        if lower is None and upper is None:
            return x
        return torch.clamp(x, min=lower, max=upper)

    def default_spread(self) -> Tensor:
        """Initial spread when none is set, ``(*batch, dim)``: ``0.25 (upper - lower)``.

        That is 0.5 on the ``[-1, 1]`` box; 1.0 in every coordinate unless both bounds are set.
        """
        if self.lower is None or self.upper is None:
            shape = (*self.batch_shape, self.dim)
            return torch.ones(shape, dtype=self._dtype, device=self._device)
        # Halves first: (upper - lower) overflows for bounds near the float limit.
        spread = 0.5 * (self.upper / 2 - self.lower / 2)
        if not bool(torch.isfinite(spread).all()):
            raise ValueError(
                f"the default spread of {type(self).__name__} needs a finite box: set the spread "
                "(sigma / std) in the constructor"
            )
        return spread

    def record(self, x: Tensor, losses: Tensor) -> tuple[Tensor, Tensor]:
        """Start of :meth:`tell`: validate, track the best candidate, count the generation.

        Returns:
            ``x`` detached and ``losses`` in ``x``'s dtype with non-finite values set to
            ``+inf``; a ``+inf`` loss never replaces the best (strict ``<``).
        """
        s = self.state
        expected = (*self.batch_shape, self.population_size, self.dim)
        if tuple(x.shape) != expected:
            raise ValueError(f"x must have shape {expected}, got {tuple(x.shape)}")
        if tuple(losses.shape) != expected[:-1]:
            raise ValueError(f"losses must have shape {expected[:-1]}, got {tuple(losses.shape)}")
        x = x.detach()
        losses = losses.detach().to(x.dtype)
        losses = torch.where(torch.isfinite(losses), losses, torch.full_like(losses, float("inf")))
        loss, idx = losses.min(dim=-1)
        cand = torch.take_along_dim(x, idx[..., None, None], dim=-2).squeeze(-2)
        better = loss < s.best_loss
        s.best_loss = torch.where(better, loss, s.best_loss)
        s.best_solution = torch.where(better[..., None], cand, s.best_solution)
        s.generation += 1
        s.num_evaluations += self.population_size
        return x, losses

    def randn(self) -> Tensor:
        """Standard-normal draws ``(*batch, population, dim)`` from the generator (one call)."""
        m = self.state.mean
        return torch.randn(
            self.sample_shape, generator=self.generator, dtype=m.dtype, device=m.device
        )

    def rand(self) -> Tensor:
        """Uniform ``[0, 1)`` draws ``(*batch, population, dim)`` from the generator (one call)."""
        m = self.state.mean
        return torch.rand(
            self.sample_shape, generator=self.generator, dtype=m.dtype, device=m.device
        )

    # ----------------------------------------------------------------------- views
    @property
    def state(self) -> OptimizerState:
        """The evolving quantities (a dataclass of tensors); set by :meth:`reset`."""
        if self._state is None:
            self._no_problem()
        return self._state

    def _no_problem(self) -> None:
        raise RuntimeError(f"{type(self).__name__} has no problem yet: call reset(mean) first")

    @property
    def batch_shape(self) -> torch.Size:
        """Batch shape of the problems (the mean's shape without its last dim)."""
        if self._batch_shape is None:
            self._no_problem()
        return self._batch_shape

    @property
    def dim(self) -> int:
        """Search-space dimension ``n``."""
        if self._batch_shape is None:
            self._no_problem()
        return self._dim

    @property
    def population_size(self) -> int | None:
        """Candidates per generation (before :meth:`reset`: the constructor's, maybe ``None``)."""
        return self._population_setting if self._population is None else self._population

    @property
    def sample_shape(self) -> tuple[int, ...]:
        """Shape of :meth:`ask`'s candidates, ``(*batch, population, dim)``."""
        return (*self.batch_shape, self.population_size, self.dim)

    @property
    def bounded(self) -> bool:
        """Whether a lower or an upper bound is set."""
        return self.lower is not None or self.upper is not None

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

    def __repr__(self) -> str:
        # The constructor's keyword arguments, read back from the attributes of the same name
        # (population_size: the constructor's, not reset's).
        names: list[str] = []
        for cls in type(self).__mro__:
            if "__init__" in vars(cls) and issubclass(cls, Optimizer):
                for p in inspect.signature(cls.__init__).parameters.values():
                    if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self":
                        names.append(p.name)
        values = {"population_size": self._population_setting}
        parts = []
        for name in dict.fromkeys(names):
            value = values[name] if name in values else getattr(self, name, _MISSING)
            if value is not _MISSING:
                parts.append(f"{name}={_short(value)}")
        return f"{type(self).__name__}({', '.join(parts)})"


_MISSING = object()


def _short(value: Any) -> str:
    if isinstance(value, Tensor):
        if value.numel() <= 4:
            return f"tensor({value.tolist()})"
        return f"Tensor(shape={tuple(value.shape)})"
    return repr(value)
