"""The dynamics-model loss of RAMCO (paper Eq. 5): SSE on normalised deltas plus weight decay."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives.common import LossModule

from torchrl_ramco._checks import check_choice, check_float


@runtime_checkable
class DropoutDynamicsModel(Protocol):
    """What the loss needs of its model, e.g. a ``DropoutWorldModel`` (checked structurally).

    Structural so that ``objectives`` does not import ``modules``, whose planners import the
    risk measures from here (no import cycle between subpackages).
    """

    observation_dim: int
    reward_head: bool
    keep_probs: tuple[float, ...]
    layers: Sequence[nn.Linear]
    normalizer: nn.Module

    def normalized_output(self, observation: Tensor, action: Tensor, **kwargs) -> Tensor:
        """The network's normalised delta (and reward) prediction, as Eq. 5 compares it."""
        ...


class DropoutWorldModelLoss(LossModule):
    r"""Loss of Eq. 5 for a :class:`~torchrl_ramco.modules.world_model.DropoutWorldModel`.

    .. math::

        \varepsilon = \sum_n \lVert \Delta s_n - \Delta \hat s_n \rVert_2^2
        + \lambda \sum_l p_l \lVert W_l \rVert_2^2

    ``loss_model`` is the sum of squared errors between the network output under one fresh
    dropout sample per row (MC-dropout training, Eq. 4) and the normalised target delta
    ``(s' - s - mean_delta) / std_delta``. ``loss_l2`` is the weight decay of each layer's
    weight matrix scaled by that layer's keep probability ``p_l`` (Gal and Ghahramani's
    ``p_l / 2 ||M_l||^2`` terms of Eq. 4, with one ``lambda``); biases are not decayed. Eq. 5
    prints the regulariser with a minus sign; as a loss to minimise it is added. The original
    code defined this term but left it out of its training loss (``lambda_l2=0`` reproduces
    that). With a reward head, ``loss_reward`` is the SSE on the normalised reward.

    The input is only read, never modified. Gaussian input noise (paper sec. 4.2.1) is the
    fit routine's business, applied to a copy before this loss.

    Args:
        world_model: the model to train.
        lambda_l2: weight decay ``lambda``. Defaults to ``1e-4``.
        reduction: ``"sum"`` over rows (Eq. 5, the default) or ``"mean"`` over rows of the
            per-row SSE (makes ``lambda_l2`` independent of the batch size).
        mode: dropout during the loss: ``"fresh"`` (MC-dropout training, default) or
            ``"mean"`` (no dropout, e.g. for a deterministic evaluation).
        generator: randomness of the dropout masks.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        >>> loss_fn = DropoutWorldModelLoss(model, generator=torch.Generator().manual_seed(0))
        >>> obs = torch.randn(8, 3)
        >>> batch = TensorDict(
        ...     {"observation": obs, "action": torch.rand(8, 2), "next": {"observation": obs + 1}},
        ...     batch_size=[8],
        ... )
        >>> losses = loss_fn(batch)
        >>> sorted(losses.keys())
        ['loss_l2', 'loss_model']
        >>> total = sum(losses.values())
        >>> total.backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys read by the loss (change them with ``set_keys``).

        Attributes:
            observation: ``s``, shape ``(*batch, observation_dim)``. Defaults to
                ``"observation"``.
            action: ``a``, ``(*batch, action_dim)``. Defaults to ``"action"``.
            next_observation: ``s'``, ``(*batch, observation_dim)``. Defaults to
                ``("next", "observation")``.
            reward: ``r``, ``(*batch, 1)``, read only with a reward head. Defaults to
                ``("next", "reward")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: DropoutDynamicsModel,
        *,
        lambda_l2: float = 1e-4,
        reduction: Literal["sum", "mean"] = "sum",
        mode: Literal["fresh", "mean"] = "fresh",
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(world_model, nn.Module) or not isinstance(
            world_model, DropoutDynamicsModel
        ):
            raise ValueError(
                f"world_model must be a DropoutWorldModel, got {type(world_model).__name__}"
            )
        lambda_l2 = check_float("lambda_l2", lambda_l2, 0.0)
        reduction = check_choice("reduction", reduction, ("sum", "mean"))
        mode = check_choice("mode", mode, ("fresh", "mean"))
        super().__init__()
        self.world_model = world_model
        self.lambda_l2 = lambda_l2
        self.reduction = reduction
        self.mode = mode
        self.generator = generator

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def out_keys(self) -> list[str]:
        """Entries of the returned tensordict."""
        keys = ["loss_model", "loss_l2"]
        return keys + ["loss_reward"] if self.world_model.reward_head else keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the loss terms on a batch of transitions.

        Args:
            tensordict: transitions of any batch shape with the keys of ``tensor_keys``
                (e.g. a sample of a TorchRL replay buffer). Not modified.

        Returns:
            a tensordict with scalar entries ``loss_model``, ``loss_l2`` (and ``loss_reward``
            with a reward head); their sum is the loss of Eq. 5.
        """
        model = self.world_model
        keys = self.tensor_keys
        obs, act, next_obs = read_transition(tensordict, keys)
        if obs.shape[:-1].numel() == 0:
            raise ValueError("the loss needs a non-empty batch")
        obs, act, next_obs = (t.to(model.dtype) for t in (obs, act, next_obs))
        norm = model.normalizer
        pred = model.normalized_output(obs, act, mode=self.mode, generator=self.generator)
        target = model.delta_target(obs, next_obs)
        d = model.observation_dim
        out = {"loss_model": self._reduce((pred[..., :d] - target).pow(2))}
        decay = sum(
            keep * layer.weight.pow(2).sum() for keep, layer in zip(model.keep_probs, model.layers)
        )
        out["loss_l2"] = self.lambda_l2 * decay
        if model.reward_head:
            reward = read_entry(tensordict, keys.reward, "reward").to(model.dtype)
            if reward.shape != (*obs.shape[:-1], 1):
                raise ValueError(
                    f"{keys.reward!r} must have shape {(*obs.shape[:-1], 1)}, "
                    f"got {tuple(reward.shape)}"
                )
            target_r = norm.normalize("reward", reward)
            out["loss_reward"] = self._reduce((pred[..., d:] - target_r).pow(2))
        return TensorDict(out, batch_size=[])

    def _reduce(self, sq: torch.Tensor) -> torch.Tensor:
        per_row = sq.sum(-1)
        return per_row.sum() if self.reduction == "sum" else per_row.mean()


def read_entry(tensordict: TensorDictBase, key: NestedKey, name: str) -> torch.Tensor:
    """The batch's entry ``key`` (``name`` in messages); ``ValueError`` if missing or not finite."""
    value = tensordict.get(key, None)
    if value is None:
        raise ValueError(f"the batch has no {name} entry {key!r} (see set_keys)")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"the batch's {name} entry {key!r} contains nan or inf")
    return value


def read_transition(
    tensordict: TensorDictBase, keys: Any
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(observation, action, next_observation)`` of a world-model loss's batch, checked.

    ``keys`` is the loss's ``tensor_keys`` (``observation``, ``action``, ``next_observation``);
    the next observation must have the observation's shape and the action its leading dims.
    Shared by the world-model losses of this package.
    """
    obs = read_entry(tensordict, keys.observation, "observation")
    act = read_entry(tensordict, keys.action, "action")
    next_obs = read_entry(tensordict, keys.next_observation, "next_observation")
    if next_obs.shape != obs.shape:
        raise ValueError(
            f"{keys.next_observation!r} has shape {tuple(next_obs.shape)}, "
            f"{keys.observation!r} has {tuple(obs.shape)}"
        )
    if act.shape[:-1] != obs.shape[:-1]:
        raise ValueError(
            f"{keys.action!r} has shape {tuple(act.shape)}, incompatible with "
            f"{keys.observation!r} of shape {tuple(obs.shape)}"
        )
    return obs, act, next_obs
