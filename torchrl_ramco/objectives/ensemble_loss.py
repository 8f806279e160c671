"""The loss of a probabilistic ensemble (PETS, Chua et al. 2018; MBPO, Janner et al. 2019).

Gaussian negative log-likelihood of every member on its own bootstrap rows, the penalty that
pulls the learned log-variance bounds together, and per-layer weight decay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives.common import LossModule

from torchrl_ramco._checks import ArgumentError, check_float
from torchrl_ramco.objectives.world_model_loss import read_entry, read_transition

__all__ = [
    "PETS_WEIGHT_DECAY",
    "EnsembleDynamicsModel",
    "GaussianEnsembleLoss",
    "default_weight_decay",
]

#: Per-layer weight decay of PETS and MBPO for 4 hidden layers of 200 units plus the output
#: layer (Chua et al. 2018's code, ``decays`` of the half-cheetah model; MBPO's ``bnn`` uses the
#: same five values).
PETS_WEIGHT_DECAY: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)


@runtime_checkable
class EnsembleDynamicsModel(Protocol):
    """What the loss needs of its model, e.g. a ``GaussianEnsembleWorldModel`` (structural).

    Structural, as :class:`~torchrl_ramco.objectives.world_model_loss.DropoutDynamicsModel`,
    so that ``objectives`` does not import ``modules``.
    """

    ensemble_size: int
    observation_dim: int
    output_dim: int
    reward_head: bool
    weights: Sequence[nn.Parameter]
    max_logvar: nn.Parameter
    min_logvar: nn.Parameter
    normalizer: nn.Module

    def normalized_output(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Member ``e`` on ``observation[e]``: normalised ``(mean, logvar)``."""
        ...

    def all_members(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Every member on every row: normalised ``(mean, logvar)``, ``(E, *batch, out)``."""
        ...

    def set_elites(self, holdout_loss: Tensor | Sequence[float]) -> Tensor:
        """Keeps the members with the lowest holdout loss."""
        ...


def default_weight_decay(num_layers: int) -> tuple[float, ...]:
    """PETS' per-layer decay for ``num_layers`` dense layers.

    Exactly :data:`PETS_WEIGHT_DECAY` for 5 layers (4 hidden + output, the PETS size). Other
    depths get the same profile resampled by linear interpolation, first layer ``2.5e-5`` to
    last ``1e-4`` (our extension: PETS tuned one tuple per environment).

    Examples:
        >>> default_weight_decay(5)
        (2.5e-05, 5e-05, 7.5e-05, 7.5e-05, 0.0001)
        >>> [round(x, 7) for x in default_weight_decay(3)]
        [2.5e-05, 7.5e-05, 0.0001]
    """
    if num_layers == len(PETS_WEIGHT_DECAY):
        return PETS_WEIGHT_DECAY
    ref = torch.tensor(PETS_WEIGHT_DECAY, dtype=torch.float64)
    if num_layers == 1:
        return (float(ref[-1]),)
    pos = torch.linspace(0, len(ref) - 1, num_layers, dtype=torch.float64)
    lo = pos.floor().long().clamp(max=len(ref) - 2)
    frac = pos - lo
    return tuple(float(x) for x in ref[lo] * (1 - frac) + ref[lo + 1] * frac)


class GaussianEnsembleLoss(LossModule):
    r"""Loss of a Gaussian ensemble: NLL, log-variance bound penalty, per-layer weight decay.

    For member ``e`` with normalised prediction ``(mu_e, log sigma_e^2)`` and normalised target
    ``y`` (the delta ``(s' - s - mean_delta) / std_delta``, then the normalised reward with a
    reward head):

    .. math::

        \mathcal{L} = \sum_e \frac{1}{B} \sum_n \sum_j
            \left[(\mu_{e,nj} - y_{nj})^2 e^{-\log\sigma^2_{e,nj}} + \log\sigma^2_{e,nj}\right]
        + c \left(\textstyle\sum_j \overline{\log\sigma^2}_j - \sum_j
            \underline{\log\sigma^2}_j\right)
        + \sum_l \lambda_l \tfrac{1}{2} \lVert W_l \rVert_2^2

    ``loss_model`` is the first term (Chua et al. 2018, sec. 4.1, without the constant;
    summed over output dims, averaged over the rows, summed over members),
    ``loss_logvar_bounds`` the second (their appendix A.1, ``c = 0.01``; without it the learned
    bounds would only widen), ``loss_weight_decay`` the third, over every member's weight
    matrix of layer ``l`` (biases and bounds are not decayed). PETS' code averages the NLL over
    output dims where we sum (as Eq. 5 of RAMCO sums its SSE): the decay and bound terms weigh
    ``output_dim`` times less against it here.

    The batch has batch shape ``(E, *B)``: member ``e`` trains on the rows ``[e]`` (its
    bootstrap minibatch, drawn by the fit routine). A batch of shape ``(B,)`` (one batch dim)
    trains every member on the same rows. The input is only read, never modified.

    Args:
        world_model: the ensemble to train (see :class:`EnsembleDynamicsModel`).
        weight_decay: ``lambda_l`` per dense layer (input to output), one float for every
            layer, or ``None``: :func:`default_weight_decay` (PETS' five values at the PETS
            size).
        bound_coef: ``c``, weight of the bound penalty. Defaults to 0.01 (PETS).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
        >>> model = GaussianEnsembleWorldModel(3, 2, ensemble_size=4, hidden_sizes=(16, 16))
        >>> loss_fn = GaussianEnsembleLoss(model)
        >>> obs = torch.randn(4, 8, 3)  # 8 rows for each of the 4 members
        >>> batch = TensorDict(
        ...     {"observation": obs, "action": torch.rand(4, 8, 2), "next": {"observation": obs}},
        ...     batch_size=[4, 8],
        ... )
        >>> losses = loss_fn(batch)
        >>> sorted(losses.keys())
        ['loss_logvar_bounds', 'loss_model', 'loss_weight_decay']
        >>> sum(losses.values()).backward()
        >>> loss_fn.member_mse(batch[0]).shape  # every member on the rows of member 0
        torch.Size([4])
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys read by the loss (change them with ``set_keys``).

        Attributes:
            observation: ``s``, shape ``(E, *B, observation_dim)``. Defaults to
                ``"observation"``.
            action: ``a``, ``(E, *B, action_dim)``. Defaults to ``"action"``.
            next_observation: ``s'``, ``(E, *B, observation_dim)``. Defaults to
                ``("next", "observation")``.
            reward: ``r``, ``(E, *B, 1)``, read only with a reward head. Defaults to
                ``("next", "reward")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_model", "loss_logvar_bounds", "loss_weight_decay"]

    def __init__(
        self,
        world_model: EnsembleDynamicsModel,
        *,
        weight_decay: float | Sequence[float] | None = None,
        bound_coef: float = 0.01,
    ) -> None:
        if not isinstance(world_model, nn.Module) or not isinstance(
            world_model, EnsembleDynamicsModel
        ):
            raise ValueError(
                "world_model must be a GaussianEnsembleWorldModel, got "
                f"{type(world_model).__name__}"
            )
        num_layers = len(world_model.weights)
        if weight_decay is None:
            decay = default_weight_decay(num_layers)
        elif isinstance(weight_decay, Sequence) and not isinstance(weight_decay, str):
            decay = tuple(check_float("weight_decay", w, 0.0) for w in weight_decay)
            if len(decay) != num_layers:
                raise ArgumentError(
                    "weight_decay",
                    f" must have one value per layer ({num_layers}), got {len(decay)}",
                )
        else:
            decay = (check_float("weight_decay", weight_decay, 0.0),) * num_layers
        bound_coef = check_float("bound_coef", bound_coef, 0.0)
        super().__init__()
        self.world_model = world_model
        self.weight_decay = decay
        self.bound_coef = bound_coef

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the loss terms on a batch of transitions.

        Args:
            tensordict: batch shape ``(E, *B)`` (member ``e`` on ``[e]``) or ``(B,)`` (every
                member on every row), with the keys of ``tensor_keys``. Not modified.

        Returns:
            a tensordict with the scalar entries ``loss_model``, ``loss_logvar_bounds`` and
            ``loss_weight_decay``; their sum is the training loss.
        """
        mean, logvar, target = self._predict(tensordict)
        nll = (mean - target).pow(2) * torch.exp(-logvar) + logvar
        model = self.world_model
        out = {
            "loss_model": nll.sum(-1).flatten(1).mean(1).sum(),
            "loss_logvar_bounds": self.bound_coef
            * (model.max_logvar.sum() - model.min_logvar.sum()),
            "loss_weight_decay": sum(
                lam * 0.5 * w.pow(2).sum() for lam, w in zip(self.weight_decay, model.weights)
            ),
        }
        return TensorDict(out, batch_size=[])

    def member_mse(self, tensordict: TensorDictBase) -> Tensor:
        """Per-member squared error of the mean on normalised targets: holdout score ``(E,)``.

        Summed over the output dims (delta, then reward with a reward head), averaged over
        rows; the score for early stopping and the elites (as mbrl-lib's ``eval_score``, which
        averages over dims too). Rows as in :meth:`forward`: ``(B,)`` scores every member on
        every row, the holdout case.
        """
        mean, _, target = self._predict(tensordict)
        return (mean - target).pow(2).sum(-1).flatten(1).mean(1)

    def _predict(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """``(mean, logvar, target)``, each ``(E, rows..., output_dim)``, normalised."""
        model = self.world_model
        keys = self.tensor_keys
        obs, act, next_obs = read_transition(tensordict, keys)
        lead = obs.shape[:-1]
        if lead.numel() == 0:
            raise ValueError("the loss needs a non-empty batch")
        if len(lead) >= 2 and lead[0] != model.ensemble_size:
            raise ValueError(
                f"the batch must have batch shape (E={model.ensemble_size}, ...) (member e on "
                f"its rows [e]) or (B,) (every member on every row), got {tuple(lead)}"
            )
        dtype = model.max_logvar.dtype
        obs, act, next_obs = (t.to(dtype) for t in (obs, act, next_obs))
        norm = model.normalizer
        target = model.delta_target(obs, next_obs)
        if model.reward_head:
            reward = read_entry(tensordict, keys.reward, "reward").to(dtype)
            if reward.shape != (*lead, 1):
                raise ValueError(
                    f"{keys.reward!r} must have shape {(*lead, 1)}, got {tuple(reward.shape)}"
                )
            target = torch.cat([target, norm.normalize("reward", reward)], -1)
        if len(lead) == 1:
            mean, logvar = model.all_members(obs, act)
            target = target.expand(model.ensemble_size, *target.shape)
        else:
            mean, logvar = model.normalized_output(obs, act)
        return mean, logvar, target
