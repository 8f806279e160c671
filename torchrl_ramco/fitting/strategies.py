"""What differs between models when ``fit_world_model`` fits them: one strategy per family.

:func:`~torchrl_ramco.fitting.fit.fit_world_model` runs one epoch loop (split,
normaliser, Adam steps, holdout scoring, early stopping, best-weights restore) for every model;
a strategy, picked structurally by :func:`strategy_for` from the protocols of
:mod:`torchrl_ramco.objectives`, supplies the rest:

* :class:`_DropoutFit`, ``DropoutWorldModel`` (paper sec. 4.2, Eq. 5): shuffled
  ``(batch_size,)`` minibatches of :class:`~torchrl_ramco.objectives.world_model_loss.
  DropoutWorldModelLoss`, holdout scored with dropout off, best = lowest holdout loss;
* :class:`_EnsembleFit`, ``GaussianEnsembleWorldModel`` (Chua et al. 2018; Janner et al. 2019):
  one bootstrap per member, ``(E, batch_size)`` minibatches of the Gaussian NLL of
  :class:`~torchrl_ramco.objectives.ensemble_loss.GaussianEnsembleLoss`, per-member holdout
  error with MBPO's 1 % improvement rule, the starting weights as the first candidate, and the
  elites set at the end.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_ramco._checks import ArgumentError, check_float
from torchrl_ramco.objectives.ensemble_loss import EnsembleDynamicsModel, GaussianEnsembleLoss
from torchrl_ramco.objectives.world_model_loss import DropoutDynamicsModel, DropoutWorldModelLoss


class _FitStrategy:
    """The model-specific parts of ``fit_world_model``'s one epoch loop.

    A subclass serves the models that satisfy its ``protocol`` (checked structurally) and
    builds the loss modules, draws the minibatches, scores the holdout split, decides what a
    new best epoch is and finishes the fit.
    """

    protocol: ClassVar[type]
    default_patience: ClassVar[int | None]
    #: ``loss_kwargs`` keys the fit sets itself (with the argument to use instead).
    reserved: ClassVar[dict[str, str]]
    loss_cls: ClassVar[type[nn.Module]]

    def __init__(
        self,
        model: nn.Module,
        weight_decay: float | Sequence[float] | None,
        loss_kwargs: Mapping[str, Any] | None,
        generator: torch.Generator | None,
    ) -> None:
        self.model = model
        self.generator = generator
        self.loss_kwargs = self._check_loss_kwargs(loss_kwargs)

    def _check_loss_kwargs(self, loss_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
        if loss_kwargs is None:
            return {}
        if not isinstance(loss_kwargs, Mapping):
            raise ArgumentError(
                "loss_kwargs", f" must be a mapping or None, got {type(loss_kwargs).__name__}"
            )
        params = inspect.signature(self.loss_cls).parameters
        allowed = sorted(set(params) - set(self.reserved) - {"world_model"})
        for key in loss_kwargs:
            if key in self.reserved or key == "world_model":
                instead = self.reserved.get(key, "model")
                raise ValueError(f"loss_kwargs: {key!r} is set by fit_world_model (use {instead})")
            if key not in params:
                raise ValueError(
                    f"loss_kwargs: unknown argument {key!r} of {self.loss_cls.__name__}; "
                    f"allowed: {allowed}"
                )
        return dict(loss_kwargs)

    def prepare(self, train: TensorDict, gen_device: torch.device) -> None:
        """Called once, after the split and the normaliser, before the first epoch."""

    def minibatches(
        self, train: TensorDict, batch_size: int, gen_device: torch.device
    ) -> Iterator[TensorDict]:
        """One epoch's minibatches of training rows."""
        raise NotImplementedError

    def train_loss(self, batch: TensorDict) -> TensorDictBase:
        """The loss terms whose sum is minimised."""
        return self.loss_module(batch)

    def logged(self, losses: TensorDictBase, batch: TensorDict) -> tuple[float, int]:
        """``(value, rows)`` of one minibatch; the epoch logs ``sum(value) / sum(rows)``."""
        raise NotImplementedError

    def holdout_loss(self, holdout: TensorDict, batch_size: int) -> float:
        """The epoch's holdout score (lower is better)."""
        raise NotImplementedError

    def initial_holdout_loss(self, holdout: TensorDict, batch_size: int) -> float | None:
        """Before the first epoch: the starting weights' score, or ``None``.

        A score makes the starting weights the first candidate for the best weights (the bar
        the epochs must beat); ``None`` (the dropout model): the first epoch is the first.
        """
        return None

    def improved(self, holdout_loss: float) -> bool:
        """Whether the epoch just scored is a new best (snapshot, patience reset)."""
        raise NotImplementedError

    def finish(
        self, train: TensorDict, batch_size: int, restored: bool
    ) -> tuple[list[float] | None, list[int] | None]:
        """After the loop: ``(holdout_loss_per_member, elites)`` of the ``FitResult``."""
        return None, None


class _DropoutFit(_FitStrategy):
    """``DropoutWorldModel``: shuffled ``(batch_size,)`` minibatches, Eq. 5, best = lowest."""

    protocol = DropoutDynamicsModel
    default_patience = None
    reserved = {
        "lambda_l2": "weight_decay_l2",
        "generator": "generator",
        "reduction": "Eq. 5's sum, fixed",
    }
    loss_cls = DropoutWorldModelLoss

    def __init__(self, model, weight_decay, loss_kwargs, generator) -> None:
        super().__init__(model, weight_decay, loss_kwargs, generator)
        lam = 1e-4 if weight_decay is None else check_float("weight_decay_l2", weight_decay, 0.0)
        self.loss_module = DropoutWorldModelLoss(
            model, lambda_l2=lam, generator=generator, **self.loss_kwargs
        )
        self.holdout_module = DropoutWorldModelLoss(model, lambda_l2=0.0, mode="mean")
        self.best = math.inf

    def minibatches(self, train, batch_size, gen_device):
        order = torch.randperm(train.shape[0], generator=self.generator, device=gen_device)
        for idx in order.split(batch_size):
            yield train[idx.to(train.device)]

    def logged(self, losses, batch):
        # The loss term is a sum over rows (Eq. 5); the log is per row.
        return losses["loss_model"].detach().item(), batch.shape[0]

    def holdout_loss(self, holdout, batch_size):
        return _holdout_loss(self.holdout_module, holdout, batch_size)

    def improved(self, holdout_loss):
        if holdout_loss < self.best:
            self.best = holdout_loss
            return True
        return False


class _EnsembleFit(_FitStrategy):
    """``GaussianEnsembleWorldModel``: ``(E, batch_size)`` bootstrap minibatches, NLL, elites."""

    protocol = EnsembleDynamicsModel
    default_patience = 5
    #: relative improvement of a member's holdout error that counts (mbrl-lib, MBPO: 1 %).
    improvement_threshold: ClassVar[float] = 0.01
    reserved = {"weight_decay": "weight_decay_l2"}
    loss_cls = GaussianEnsembleLoss

    def __init__(self, model, weight_decay, loss_kwargs, generator) -> None:
        super().__init__(model, weight_decay, loss_kwargs, generator)
        try:
            self.loss_module = GaussianEnsembleLoss(
                model, weight_decay=weight_decay, **self.loss_kwargs
            )
        except ValueError as err:
            msg = str(err)
            if msg.startswith("weight_decay"):
                msg = "weight_decay_l2" + msg[len("weight_decay") :]
            raise ValueError(msg) from None
        self.best = torch.full((model.ensemble_size,), math.inf, dtype=torch.float64)
        self.last: torch.Tensor | None = None
        self.kept: torch.Tensor | None = None
        self.bootstrap: torch.Tensor | None = None

    def prepare(self, train, gen_device):
        n, e = train.shape[0], self.model.ensemble_size
        self.bootstrap = torch.randint(n, (e, n), generator=self.generator, device=gen_device).to(
            train.device
        )

    def minibatches(self, train, batch_size, gen_device):
        order = torch.randperm(train.shape[0], generator=self.generator, device=gen_device)
        for pos in order.split(batch_size):
            yield train[self.bootstrap[:, pos.to(train.device)]]

    def logged(self, losses, batch):
        # loss_model sums over members the per-row means: times B over E*B member-rows.
        return losses["loss_model"].detach().item() * batch.shape[1], batch.numel()

    @torch.no_grad()
    def member_loss(self, rows: TensorDict, batch_size: int) -> torch.Tensor:
        """Every member's squared error on every one of ``rows``: ``(E,)`` float64."""
        total = torch.zeros(self.model.ensemble_size, dtype=torch.float64)
        for idx in _chunks(rows.shape[0], max(batch_size, 4096)):
            chunk = rows[idx]
            total += self.loss_module.member_mse(chunk).double().cpu() * chunk.shape[0]
        return total / rows.shape[0]

    def holdout_loss(self, holdout, batch_size):
        self.last = self.member_loss(holdout, batch_size)
        return float(self.last.mean())

    def initial_holdout_loss(self, holdout, batch_size):
        # mbrl-lib's ModelTrainer.train: best_val_score = evaluate() before the first epoch
        # (mbrl/models/model_trainer.py). Without it, each refit's first epoch always counted as
        # a best, and patience then ran from that (possibly damaged) snapshot.
        self.best = self.member_loss(holdout, batch_size)
        self.kept = self.best.clone()
        return float(self.best.mean())

    def improved(self, holdout_loss):
        better = self.last < (1.0 - self.improvement_threshold) * self.best
        if not bool(better.any()):
            return False
        self.best = torch.where(better, self.last, self.best)
        self.kept = self.last.clone()
        return True

    def finish(self, train, batch_size, restored):
        scores = self.kept if restored else self.last
        per_member = None if scores is None else [float(x) for x in scores]
        if scores is None:  # no holdout split: rank on the training rows (as mbrl-lib)
            scores = self.member_loss(train, batch_size)
        elites = self.model.set_elites(scores)
        return per_member, [int(i) for i in elites]


_STRATEGIES: tuple[type[_FitStrategy], ...] = (_EnsembleFit, _DropoutFit)


def strategy_for(model: Any) -> type[_FitStrategy]:
    """The strategy whose protocol ``model`` satisfies; a clear error for any other model."""
    if isinstance(model, nn.Module):
        for strategy in _STRATEGIES:
            if isinstance(model, strategy.protocol):
                return strategy
    raise ValueError(
        "model must be a DropoutWorldModel or a GaussianEnsembleWorldModel (an nn.Module "
        "satisfying DropoutDynamicsModel or EnsembleDynamicsModel of torchrl_ramco.objectives), "
        f"got {type(model).__name__}"
    )


@torch.no_grad()
def _holdout_loss(loss_module: torch.nn.Module, holdout: TensorDict, batch_size: int) -> float:
    total = 0.0
    for idx in _chunks(holdout.shape[0], max(batch_size, 4096)):
        total += loss_module(holdout[idx])["loss_model"].item()
    return total / holdout.shape[0]


def _chunks(n: int, size: int) -> Sequence[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]
