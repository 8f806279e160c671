"""Fitting a world model on transitions: one epoch loop for both of the package's models.

For a :class:`~torchrl_ramco.modules.world_model.DropoutWorldModel`, the routine of paper
sec. 4.2: Adam on minibatches of the Eq. 5 loss (SSE on normalised state deltas plus the
keep-probability-scaled L2 term), optional Gaussian input noise (sec. 4.2.1), early stopping on
a held-out split of the data. For a :class:`~torchrl_ramco.modules.ensemble.
GaussianEnsembleWorldModel`, the routine of PETS and MBPO (Chua et al. 2018; Janner et al.
2019): each member on its own bootstrap of the training rows, the Gaussian NLL of
:class:`~torchrl_ramco.objectives.ensemble_loss.GaussianEnsembleLoss`, early stopping on the
per-member holdout error, and the elites set from it. What differs between the two lives in a
small private strategy object picked structurally (``_DropoutFit``, ``_EnsembleFit`` of
:mod:`torchrl_ramco.fitting.strategies`).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from tqdm.auto import tqdm

from torchrl_ramco._checks import check_float, check_int
from torchrl_ramco.fitting.data import (
    AGGREGATED,
    REWARD,
    WorldModel,
    add_input_noise,
    balance,
    check_fit_args,
    generator_device,
    input_noise_std,
    read_transitions,
    split_rows,
)
from torchrl_ramco.fitting.strategies import strategy_for


@dataclass
class FitResult:
    """What :func:`fit_world_model` did.

    Dropout model: losses are per-row means of the squared error on *normalised* state deltas
    (the SSE of Eq. 5 divided by the number of rows, without the L2 term), so that train and
    holdout values and values of different batch sizes are comparable. Ensemble: the train
    loss is the Gaussian NLL per row and member (``loss_model`` of
    :class:`~torchrl_ramco.objectives.ensemble_loss.GaussianEnsembleLoss` over the members,
    without the bound and decay terms), the holdout loss the squared error of the members'
    means on normalised targets (delta, and reward with a reward head), averaged over members.

    Attributes:
        train_loss: per epoch, the mean over the epoch's minibatches, dropout on (fresh masks).
        holdout_loss: per epoch, on the held-out split with ``mode="mean"`` (no dropout: the
            deterministic approximation of the predictive mean, so the early-stopping signal is
            not Monte Carlo noise); for the ensemble, the mean of the per-member errors. Empty
            when ``holdout_fraction == 0``.
        best_epoch: index (0-based) of the epoch with the lowest holdout loss (the last epoch
            when there is no holdout split). Ensemble: the last epoch at which some member
            improved its own best holdout error by more than 1 % (the snapshot restored), the
            weights the call started with counting as the first candidate: ``-1`` when no
            epoch beat them (then those weights are the ones kept with ``restore_best``).
        stopped_early: whether early stopping ended the fit before ``epochs``.
        num_train: rows used for the gradient steps.
        num_holdout: rows held out.
        samples_per_second: training rows processed per second of gradient steps (for the
            ensemble, member-rows: ``E`` per bootstrap row index).
        optimizer: the optimiser used; pass it back in to continue training.
        holdout_loss_per_member: ensemble only: each member's holdout error ``(E,)`` at
            ``best_epoch`` with ``restore_best`` (the weights kept), else at the last epoch;
            ``None`` for the dropout model or without a holdout split.
        elites: ensemble only: the member indices kept by ``model.set_elites`` (sorted);
            ``None`` for the dropout model.
        holdout_loss_initial: ensemble only: the holdout loss (mean over members) of the
            weights the call started with, scored after the normaliser update and before the
            first epoch; ``None`` for the dropout model or without a holdout split.
    """

    train_loss: list[float]
    holdout_loss: list[float]
    best_epoch: int
    stopped_early: bool
    num_train: int
    num_holdout: int
    samples_per_second: float
    optimizer: torch.optim.Optimizer = field(repr=False)
    holdout_loss_per_member: list[float] | None = None
    elites: list[int] | None = None
    holdout_loss_initial: float | None = None

    @property
    def epochs_run(self) -> int:
        """Number of epochs actually run."""
        return len(self.train_loss)

    def to_dict(self) -> dict[str, float]:
        """Scalars of the final state for a logger (ensemble: also ``num_elites``)."""
        out = {
            "train_loss": self.train_loss[-1] if self.train_loss else math.nan,
            "best_epoch": float(self.best_epoch),
            "epochs_run": float(self.epochs_run),
            "samples_per_second": self.samples_per_second,
        }
        if self.holdout_loss_initial is not None:
            out["holdout_loss_initial"] = self.holdout_loss_initial
        if self.holdout_loss:
            out["holdout_loss"] = self.holdout_loss[-1]
            out["best_holdout_loss"] = (
                self.holdout_loss_initial
                if self.best_epoch < 0
                else self.holdout_loss[self.best_epoch]
            )
        if self.holdout_loss_per_member is not None:
            for e, value in enumerate(self.holdout_loss_per_member):
                out[f"holdout_loss_member{e}"] = value
        if self.elites is not None:
            out["num_elites"] = float(len(self.elites))
        return out


def fit_world_model(
    model: WorldModel,
    data: ReplayBuffer | TensorDictBase,
    *,
    epochs: int,
    batch_size: int = 512,
    lr: float = 1e-3,
    weight_decay_l2: float | Sequence[float] | None = None,
    loss_kwargs: Mapping[str, Any] | None = None,
    input_noise: float = 0.0,
    input_noise_scale: Literal["std", "mean"] = "std",
    holdout_fraction: float = 0.1,
    holdout_data: ReplayBuffer | TensorDictBase | None = None,
    early_stopping_patience: int | None | Literal["auto"] = "auto",
    optimizer: torch.optim.Optimizer | None = None,
    update_normalizer: bool | None = None,
    restore_best: bool = True,
    generator: torch.Generator | None = None,
    progress: bool = True,
    device: torch.device | str | None = None,
    aggregated_fraction: float | None = None,
    aggregated_from: int | None = None,
) -> FitResult:
    """Train a dropout world model (paper sec. 4.2, Eq. 5) or a Gaussian ensemble (PETS).

    Each epoch shuffles the training rows with ``generator`` and takes one Adam step per
    minibatch on the sum of the training loss's terms:

    * ``DropoutWorldModel``: ``loss_model + loss_l2`` of
      :class:`~torchrl_ramco.objectives.world_model_loss.DropoutWorldModelLoss`, minibatches
      ``(batch_size,)``.
    * ``GaussianEnsembleWorldModel``: all terms of
      :class:`~torchrl_ramco.objectives.ensemble_loss.GaussianEnsembleLoss`. Once per call,
      each member draws its bootstrap, ``N`` row indices with replacement out of the ``N``
      training rows (Chua et al. 2018, sec. 4.1; as PETS' and mbrl-lib's code); an epoch walks
      one shuffled order of the ``N`` positions, so minibatches are ``(E, batch_size)``,
      member ``e`` on rows of its own bootstrap. The holdout split scores every member on every
      held-out row (squared error of its mean, normalised, ``(E,)``). Best weights: the
      weights the call starts with (after the normaliser update) are scored first and are the
      first candidate, as mbrl-lib's ``ModelTrainer.train`` starts ``best_val_score`` from
      ``evaluate()`` before the first epoch; a snapshot of the whole model is then kept
      whenever *some* member improves its own best holdout error by more than 1 % (mbrl-lib's
      ``improvement_threshold=0.01``, MBPO's rule); patience counts epochs without such an
      improvement; ``restore_best`` reloads the last snapshot, the starting weights when no
      epoch beat them (``best_epoch == -1``; mbrl-lib keeps the last epoch's weights then).
      So a refit whose first epochs are destructive (new rows, a reused Adam state) cannot
      end on a snapshot worse than the model it was given.
      At the end ``model.set_elites`` keeps the ``num_elites`` members with the lowest holdout
      error *of the weights kept* (without a holdout split: of the training rows, as mbrl-lib).

    Args:
        model: the ``DropoutWorldModel`` or ``GaussianEnsembleWorldModel`` to train, in place.
            Another model raises a ``ValueError``.
        data: a TorchRL ``ReplayBuffer`` (e.g. on a ``LazyTensorStorage``) or a tensordict of
            transitions of any batch shape with the keys ``"observation"``
            ``(*batch, observation_dim)``, ``"action"`` ``(*batch, action_dim)`` and
            ``("next", "observation")`` ``(*batch, observation_dim)``. All of it is read once
            per call and flattened to rows.
        epochs: maximal number of passes over the training split.
        batch_size: rows per Adam step (the original used 512; per member for the ensemble).
        lr: Adam learning rate, used only when ``optimizer`` is ``None``.
        weight_decay_l2: the weight decay of the training loss; ``None`` (default): that
            loss's own default. Dropout model: lambda of the L2 term of Eq. 5 (``loss_l2``,
            one float, default ``1e-4``; the original code left the term out: pass 0 to
            reproduce it). Ensemble: ``weight_decay`` of ``GaussianEnsembleLoss``, one float
            for every layer or one per layer (default PETS' ``(2.5e-5, 5e-5, 7.5e-5, 7.5e-5,
            1e-4)`` at the PETS size).
        loss_kwargs: further keyword arguments of the training loss module, e.g.
            ``{"bound_coef": 0.01}`` for the ensemble. The model, the weight decay (use
            ``weight_decay_l2``), the generator and the dropout loss's ``reduction`` (the log
            assumes Eq. 5's sum) are set here and refused.
        input_noise: std of zero-mean Gaussian noise added to the inputs ``(s, a)`` of every
            minibatch (paper sec. 4.2.1), in the unit chosen by ``input_noise_scale``. The noise
            is added to ``s`` and ``s'`` alike, so the regression target ``s' - s`` stays clean.
        input_noise_scale: ``"std"``: noise std = ``input_noise`` x the column's std
            (``input_noise`` is in normalised units); ``"mean"``: noise std = ``input_noise`` x
            ``|column mean|``, the original code's rule (``input_noise=0.01``). Column statistics
            are taken on the training split.
        holdout_fraction: fraction of rows, drawn with ``generator``, held out for the holdout
            loss and early stopping; in ``[0, 1)``. The split is drawn anew at every call, so
            when training continues over calls, rows held out now may have been trained on
            before: pass ``holdout_data`` for a clean, fixed validation set.
        holdout_data: transitions (same format as ``data``) to use as the holdout split
            instead of drawing one; then every row of ``data`` is trained on and
            ``holdout_fraction`` is ignored.
        early_stopping_patience: stop after this many epochs without a new best holdout loss;
            ``None`` trains all ``epochs``. ``"auto"`` (default): the model's usual rule,
            ``None`` for the dropout model (the paper trains fixed epochs), 5 for the ensemble
            (MBPO's ``max_epochs_since_update``, mbrl-lib's MBPO ``patience``); ``None``
            without a holdout split.
        optimizer: an optimiser over ``model.parameters()`` to continue with (the RAMCO loop
            retrains each iteration, Alg. 1); a new Adam when ``None``.
        update_normalizer: refit the model's normaliser on the training split of ``data``
            (never on the holdout rows) before training.
            ``None`` (default) fits it only if it was never fitted, which reproduces the
            original code (statistics of the warm-up data, never updated).
        restore_best: with a holdout split, load the weights of the best holdout epoch at the
            end.
        generator: drives the split, the bootstrap, the shuffling, the input noise and the
            dropout masks.
        progress: show a tqdm bar over epochs.
        device: where to train (the model is moved there); default the model's device.
        aggregated_fraction: the share of every epoch's training rows that comes from the
            aggregated rows of D (rows ``aggregated_from:`` of ``data``, the controlled
            rollouts of Algorithm 1), in ``(0, 1)``. The original code drew each minibatch
            half from the warm-up data and half from the aggregated data (``0.5``); here the
            aggregated training rows are repeated (the split is made first, so no held-out row
            is repeated into training) until they make up about this share. ``None``
            (default): every row once, the paper's plain fit on D.
        aggregated_from: the first aggregated row of ``data`` (the warm-up size); with
            ``aggregated_fraction`` only. Without any aggregated row the fit is the plain one.

    Returns:
        A :class:`FitResult`.

    Raises:
        ValueError: an unsupported model, empty data, a missing key, shapes that do not match
            the model, non-finite values (the key is named), bad arguments, or a non-finite
            loss during training.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> g = torch.Generator().manual_seed(0)
        >>> obs, act = torch.randn(256, 3, generator=g), torch.rand(256, 2, generator=g) * 2 - 1
        >>> td = TensorDict(
        ...     {"observation": obs, "action": act, ("next", "observation"): 0.9 * obs},
        ...     batch_size=[256],
        ... )
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(32, 32))
        >>> result = fit_world_model(model, td, epochs=3, batch_size=64, generator=g,
        ...                          progress=False)
        >>> result.epochs_run, result.num_train, result.num_holdout
        (3, 230, 26)
        >>> result.holdout_loss[-1] < result.holdout_loss[0]
        True

        The same call fits an ensemble and picks its elites:

        >>> from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
        >>> ensemble = GaussianEnsembleWorldModel(3, 2, ensemble_size=4, num_elites=2,
        ...                                       hidden_sizes=(32, 32))
        >>> result = fit_world_model(ensemble, td, epochs=3, batch_size=64, generator=g,
        ...                          progress=False)
        >>> len(result.holdout_loss_per_member), result.elites == ensemble.elite_indices.tolist()
        (4, True)
    """
    strategy_cls = strategy_for(model)
    check_fit_args(epochs, batch_size, holdout_fraction, early_stopping_patience, input_noise)
    if input_noise_scale not in ("std", "mean"):
        raise ValueError(f"input_noise_scale must be 'std' or 'mean', got {input_noise_scale!r}")
    device = model.device if device is None else torch.device(device)
    model.to(device)
    gen_device = generator_device(generator)
    strategy = strategy_cls(model, weight_decay_l2, loss_kwargs, generator)

    if aggregated_fraction is not None:
        aggregated_fraction = check_float(
            "aggregated_fraction", aggregated_fraction, 0.0, 1.0, low_open=True, high_open=True
        )
        aggregated_from = check_int("aggregated_from", aggregated_from, minimum=0)
    rows = read_transitions(data, model).to(device)
    if aggregated_fraction is not None:
        rows.set(AGGREGATED, torch.arange(rows.shape[0], device=device) >= aggregated_from)
    if holdout_data is not None:
        train, holdout = rows, read_transitions(holdout_data, model, "holdout_data").to(device)
    else:
        train, holdout = split_rows(rows, holdout_fraction, generator)
    if aggregated_fraction is not None:
        train = balance(train, aggregated_fraction)
        holdout = holdout.exclude(AGGREGATED) if AGGREGATED in holdout.keys() else holdout
    if update_normalizer or (update_normalizer is None and not model.normalizer.fitted):
        # On the training split only: the holdout loss must not see its own statistics.
        reward = train.get(REWARD) if model.reward_head else None
        model.fit_normalizer(
            train.get("observation"),
            train.get("action"),
            train.get(("next", "observation")),
            reward,
        )
    num_holdout = holdout.shape[0]
    if early_stopping_patience == "auto":
        early_stopping_patience = strategy.default_patience if num_holdout else None
    if early_stopping_patience is not None and num_holdout == 0:
        raise ValueError("early_stopping_patience needs holdout_fraction > 0 or holdout_data")
    noise_std = input_noise_std(train, input_noise, input_noise_scale)
    strategy.prepare(train, gen_device)
    if optimizer is None:
        optimizer = torch.optim.Adam(model.parameters(), lr=lr)

    train_losses: list[float] = []
    holdout_losses: list[float] = []
    best_epoch, best_state, since_best = 0, None, 0
    initial = strategy.initial_holdout_loss(holdout, batch_size) if num_holdout else None
    if initial is not None:  # the weights the call starts with are the first candidate
        best_epoch = -1
        if restore_best:
            best_state = copy.deepcopy(model.state_dict())
    stopped_early = False
    rows_done, step_time = 0, 0.0
    bar = tqdm(range(epochs), desc="world model", disable=not progress, leave=False)
    for epoch in bar:
        t0 = time.perf_counter()
        total, count = 0.0, 0
        for batch in strategy.minibatches(train, batch_size, gen_device):
            if noise_std is not None:
                batch = add_input_noise(batch, noise_std, generator)
            losses = strategy.train_loss(batch)
            loss = sum(losses.values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            value, rows_in_batch = strategy.logged(losses, batch)
            total += value
            count += rows_in_batch
        step_time += time.perf_counter() - t0
        rows_done += count
        train_losses.append(total / count)
        if not math.isfinite(train_losses[-1]):
            raise ValueError(f"the training loss became non-finite at epoch {epoch}; lower lr")
        postfix = {"train": f"{train_losses[-1]:.4g}"}
        if num_holdout:
            holdout_losses.append(strategy.holdout_loss(holdout, batch_size))
            postfix["holdout"] = f"{holdout_losses[-1]:.4g}"
            if strategy.improved(holdout_losses[-1]):
                best_epoch, since_best = epoch, 0
                if restore_best:
                    best_state = copy.deepcopy(model.state_dict())
            else:
                since_best += 1
        else:
            best_epoch = epoch
        bar.set_postfix(postfix)
        if early_stopping_patience is not None and since_best >= early_stopping_patience:
            stopped_early = epoch < epochs - 1
            break
    bar.close()
    if best_state is not None:
        model.load_state_dict(best_state)
    per_member, elites = strategy.finish(train, batch_size, restored=best_state is not None)
    return FitResult(
        train_loss=train_losses,
        holdout_loss=holdout_losses,
        best_epoch=best_epoch,
        stopped_early=stopped_early,
        num_train=train.shape[0],
        num_holdout=num_holdout,
        samples_per_second=rows_done / max(step_time, 1e-12),
        optimizer=optimizer,
        holdout_loss_per_member=per_member,
        elites=elites,
        holdout_loss_initial=initial,
    )
