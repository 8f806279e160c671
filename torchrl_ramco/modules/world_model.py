"""MC-dropout dynamics model of RAMCO: an MLP on normalised state deltas (paper sec. 4.1-4.3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from torchrl_ramco._checks import check_int
from torchrl_ramco.modules import _dropout_bits as bits
from torchrl_ramco.modules._particle_network import FixedMaskNetwork
from torchrl_ramco.modules._persistence import ConfigPersistence
from torchrl_ramco.modules._world_model_checks import (
    NonFinitePredictionError,
    broadcast_inputs,
    check_architecture,
    check_mode,
    check_sample_masks,
    raise_non_finite,
)
from torchrl_ramco.modules.frames import FramedModel, StateFrame, make_frame
from torchrl_ramco.modules.normalizer import Normalizer

__all__ = ["DropoutWorldModel", "NonFinitePredictionError"]

Mode = Literal["fresh", "fixed", "mean"]
_MODES = ("fresh", "fixed", "mean")
_ACTIVATIONS = {
    "relu": F.relu,
    "tanh": lambda x, inplace: x.tanh_() if inplace else torch.tanh(x),
    "elu": F.elu,
    "silu": F.silu,
}


class DropoutWorldModel(FramedModel, ConfigPersistence, nn.Module):
    """MC-dropout MLP dynamics model ``s' = s + f(s, a)`` on normalised deltas (Eq. 1, 4, 5, 9).

    The network has three dense layers ``in -> hidden_sizes[0] -> hidden_sizes[1] -> out`` and
    a Bernoulli dropout mask on the *inputs of every layer*, as in the authors' code (keep
    probability 0.9 on the inputs of all three layers, i.e. also on the normalised
    ``(s, a)`` features). Dropout is part of the model, active at inference (Eq. 4, Gal and
    Ghahramani): each mask sample is one plausible dynamics function. It is implemented as
    explicit mask multiplication with ``F.linear``, so ``.train()``/``.eval()`` change nothing.

    Inputs and outputs are in raw units; the model normalises ``(s, a)`` and de-normalises the
    predicted delta with the statistics of :attr:`normalizer` (fit them with
    :meth:`fit_normalizer`). With ``reward_head=True`` one extra output regresses the
    normalised reward, for envs whose reward is not a function of the observation.

    Three sampling modes, all explicit (``mode=``):

    * ``"fresh"``: new masks for every row at every call, drawn from ``generator``.
    * ``"fixed"``: the given ``masks`` (from :meth:`sample_masks`), broadcast over the leading
      dims. The planner samples ``(num_particles,)`` masks once per planning call and lets them
      broadcast over ``(num_candidates, num_particles)``: every candidate is scored under the
      same M sampled models (common random numbers) and the draw cost is paid once per call.
    * ``"mean"``: no dropout (the weight-scaling approximation of the predictive mean).

    Masks use inverted dropout: values ``{0, 1/keep_prob}``, so ``"mean"`` needs no rescaling.
    The original code did not rescale (and shared one mask across the whole batch); rescaling
    changes only the parametrisation, not the model class. Weights are Glorot-uniform and
    biases zero, as in the original (Keras defaults).

    Args:
        observation_dim: size of ``s``.
        action_dim: size of ``a``.
        hidden_sizes: widths of the hidden layers. Defaults to ``(500, 500)``.
        dropout: drop probability in ``[0, 1)`` on the inputs of every layer, or one per
            layer. Defaults to ``0.1`` (keep probability 0.9, as the original).
        activation: one of ``"relu"``, ``"tanh"``, ``"elu"``, ``"silu"``. Defaults to relu.
        reward_head: also predict the reward (see :meth:`step_with_reward`).
        dtype: parameter dtype (the original used float64). Defaults to ``torch.float32``.
        device: parameter device.
        frame: the coordinates the network works in
            (:class:`~torchrl_ramco.modules.frames.StateFrame`, or its ``config()`` dict):
            its ``features(s)`` are the network's input and its ``delta(s, s')`` the normalised
            target, so ``s' = frame.apply(s, f(s, a))``. ``None``: the identity frame, Eq. 1 as
            written (``s' = s + f(s, a)``).

    Attributes:
        check_finite (bool): raise :class:`NonFinitePredictionError` when a prediction is not
            finite (one reduction per call). Defaults to ``True``.

    Examples:
        >>> import torch
        >>> model = DropoutWorldModel(4, 2, hidden_sizes=(32, 32))
        >>> g = torch.Generator().manual_seed(0)
        >>> obs, act = torch.randn(7, 3, 4, generator=g), torch.rand(7, 3, 2, generator=g)
        >>> model(obs, act, generator=g).shape
        torch.Size([7, 3, 4])
        >>> masks = model.sample_masks((3,), generator=g)  # one model per particle
        >>> [tuple(m.shape) for m in masks]
        [(3, 6), (3, 32), (3, 32)]
        >>> model(obs, act, mode="fixed", masks=masks).shape  # shared over the 7 candidates
        torch.Size([7, 3, 4])
        >>> mean, std = model.predict(obs, act, num_samples=5, generator=g)
        >>> mean.shape, bool((std > 0).all())
        (torch.Size([7, 3, 4]), True)
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (500, 500),
        dropout: float | Sequence[float] = 0.1,
        activation: Literal["relu", "tanh", "elu", "silu"] = "relu",
        reward_head: bool = False,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        frame: StateFrame | dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.frame = make_frame(frame)
        hidden_sizes, drops = check_architecture(
            observation_dim, action_dim, hidden_sizes, dropout, activation, tuple(_ACTIVATIONS)
        )
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self.hidden_sizes = hidden_sizes
        self.dropout = drops
        self.activation = activation
        self.reward_head = bool(reward_head)
        self.check_finite = True
        self._act = _ACTIVATIONS[activation]
        sizes = (self.observation_dim + self.action_dim, *hidden_sizes)
        out = self.observation_dim + int(self.reward_head)
        self.layers = nn.ModuleList(
            nn.Linear(i, o, dtype=dtype, device=device) for i, o in zip(sizes, (*hidden_sizes, out))
        )
        for layer in self.layers:
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.normalizer = Normalizer(self.observation_dim, self.action_dim, dtype=dtype)
        self.normalizer.to(device)
        self._thresholds = tuple(bits.keep_threshold(d) for d in drops)
        self.keep_probs: tuple[float, ...] = tuple(t / bits.LEVELS for t in self._thresholds)
        """Effective keep probability of each layer's input mask (``1 - dropout``, rounded)."""

    @property
    def in_features(self) -> tuple[int, ...]:
        """The feature size of each dropout mask: the input size of each layer."""
        return tuple(layer.in_features for layer in self.layers)

    @property
    def dtype(self) -> torch.dtype:
        """Parameter dtype."""
        return self.layers[0].weight.dtype

    @property
    def device(self) -> torch.device:
        """Parameter device."""
        return self.layers[0].weight.device

    def sample_masks(
        self, batch_shape: Sequence[int] | torch.Size, generator: torch.Generator | None = None
    ) -> tuple[Tensor, ...]:
        """Samples one dropout mask per layer.

        Args:
            batch_shape: leading shape of the masks, e.g. ``(num_particles,)``.
            generator: source of randomness (its device must be the model's).

        Returns:
            one tensor per layer, shape ``(*batch_shape, in_features[l])``, values in
            ``{0, 1/keep_probs[l]}``, in the model's dtype. Drawing layer by layer with the same
            generator consumes it exactly as ``mode="fresh"`` does for that batch shape.
        """
        batch_shape = tuple(batch_shape)
        masks = []
        for layer, thr, keep in zip(self.layers, self._thresholds, self.keep_probs):
            shape = (*batch_shape, layer.in_features)
            if thr == bits.LEVELS:
                masks.append(torch.ones(shape, dtype=self.dtype, device=self.device))
                continue
            kept = bits.keep_bits(shape, thr, generator, self.device)
            masks.append(kept.to(self.dtype).mul_(1.0 / keep))
        return tuple(masks)

    def forward(
        self,
        observation: Tensor,
        action: Tensor,
        *,
        mode: Mode = "fresh",
        masks: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        check_finite: bool | None = None,
    ) -> Tensor:
        """Predicts the next observation (Eq. 1) under one dropout sample per row.

        Args:
            observation: ``(*batch, observation_dim)`` raw units.
            action: ``(*batch, action_dim)``; leading dims broadcast with ``observation``.
            mode: ``"fresh"``, ``"fixed"`` or ``"mean"`` (see the class docstring).
            masks: for ``mode="fixed"``, one tensor per layer ``(*mask_batch, in_features[l])``
                broadcastable against ``*batch``.
            generator: randomness of ``mode="fresh"``.
            check_finite: raise :class:`NonFinitePredictionError` on a non-finite prediction;
                ``None`` (default) follows :attr:`check_finite`. Model envs pass ``False``: a
                diverging imagined particle is scored, not raised.

        Returns:
            next observation ``(*batch, observation_dim)`` in the model's dtype.
        """
        return self._step(observation, action, mode, masks, generator, check_finite)[0]

    def step_with_reward(
        self,
        observation: Tensor,
        action: Tensor,
        *,
        mode: Mode = "fresh",
        masks: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        check_finite: bool | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Like :meth:`forward`, plus the learned reward ``(*batch, 1)`` of the reward head."""
        if not self.reward_head:
            raise ValueError("step_with_reward needs a model built with reward_head=True")
        return self._step(observation, action, mode, masks, generator, check_finite)

    def predict(
        self,
        observation: Tensor,
        action: Tensor,
        num_samples: int = 5,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Mean and std of the next observation over ``num_samples`` fresh dropout samples.

        The samples are one vectorised call with an extra ``K`` dim before the features. The
        std is the maximum-likelihood one (``correction=0``), so ``K = 1`` gives std 0.

        Returns:
            ``(mean, std)``, each ``(*batch, observation_dim)``.
        """
        samples = self.sample_next(observation, action, num_samples, generator=generator)[0]
        return samples.mean(-2), samples.std(-2, correction=0)

    def moment_matched_step(
        self,
        observation: Tensor,
        action: Tensor,
        num_samples: int = 5,
        *,
        masks: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        check_finite: bool | None = None,
    ) -> Tensor:
        """One moment-matched step (Eq. 9): K samples, a Gaussian fit, one draw from it.

        Args:
            observation: ``(*batch, observation_dim)``.
            action: ``(*batch, action_dim)``.
            num_samples: K. With ``K = 1`` the step is the single sample (as the original).
            masks: optional fixed masks broadcastable to ``(*batch, K, in_features[l])``, each
                with a K axis (size 1 or K) just before the features, e.g.
                ``sample_masks((M, K))`` for ``*batch = (N, M)`` (a ``ValueError`` otherwise;
                a ``(K, f)`` mask means K models shared by every row); without them the K
                samples use fresh masks.
            generator: randomness of the fresh masks and of the Gaussian draw.
            check_finite: as in :meth:`forward`.

        Returns:
            ``s' ~ N(mean_K, std_K^2)`` per dimension, shape ``(*batch, observation_dim)``.
        """
        samples = self.sample_next(
            observation, action, num_samples, masks=masks, generator=generator,
            check_finite=check_finite,
        )[0]  # fmt: skip
        return self.moment_match(samples, generator)

    def sample_next(
        self,
        observation: Tensor,
        action: Tensor,
        num_samples: int,
        *,
        masks: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        check_finite: bool | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """``K`` dropout samples of the next observation (and reward), in one batched call.

        Args:
            observation: ``(*batch, observation_dim)``.
            action: ``(*batch, action_dim)``.
            num_samples: K.
            masks: as in :meth:`moment_matched_step`; ``None`` draws fresh masks.
            generator: randomness of the fresh masks.
            check_finite: as in :meth:`forward`.

        Returns:
            ``(next_observation (*batch, K, observation_dim), reward (*batch, K, 1) or None)``.
        """
        num_samples = check_int("num_samples", num_samples, minimum=1)
        obs, act = self._broadcast(observation, action)
        if masks is not None:
            check_sample_masks(masks, self.in_features, num_samples, obs.shape[:-1])
        shape = (*obs.shape[:-1], num_samples)
        obs = obs.unsqueeze(-2).expand(*shape, self.observation_dim)
        act = act.unsqueeze(-2).expand(*shape, self.action_dim)
        mode = "fresh" if masks is None else "fixed"
        return self._step(obs, act, mode, masks, generator, check_finite)

    @staticmethod
    def moment_match(samples: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """One draw from the per-dimension Gaussian fitted to ``samples (..., K, d)`` (Eq. 9).

        Maximum-likelihood std (``correction=0``); ``K = 1`` returns the sample itself.
        """
        mean = samples.mean(-2)
        if samples.shape[-2] == 1:
            return mean
        std = samples.std(-2, correction=0)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + std * noise

    def fixed_mask_network(
        self, masks: Sequence[Tensor], fused: bool | None = None
    ) -> FixedMaskNetwork:
        """This network specialised to fixed per-particle masks ``(b, M, f_l)``, for inference.

        The normalisation is folded into the weights once, so each later step costs only the
        matmuls (see :class:`~torchrl_ramco.modules._particle_network.FixedMaskNetwork`). Its
        outputs equal ``forward(obs, act, mode="fixed", masks=masks)`` up to float rounding.
        Rebuild it after the weights or the normaliser change.

        Args:
            masks: from :meth:`sample_masks` with ``batch_shape=(b, M)``.
            fused: force the fused (per-particle weight copies) or shared layout; ``None``
                picks by size.
        """
        check_mode("fixed", _MODES, masks, self.in_features)
        return FixedMaskNetwork(self, masks, lambda x: self._act(x, True), fused)

    # internals -----------------------------------------------------------------------------

    def _broadcast(self, observation: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        return broadcast_inputs(
            observation, action, self.observation_dim, self.action_dim, self.dtype
        )

    def _step(
        self,
        observation: Tensor,
        action: Tensor,
        mode: Mode,
        masks: Sequence[Tensor] | None,
        generator: torch.Generator | None,
        check_finite: bool | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        obs, act = self._broadcast(observation, action)
        out = self._network(obs, act, mode, masks, generator)
        norm = self.normalizer
        delta = out[..., : self.observation_dim] * norm.delta_std + norm.delta_mean
        next_obs = self.frame.apply(obs, delta)
        check = self.check_finite if check_finite is None else check_finite
        if check and not bool(torch.isfinite(next_obs).all()):
            raise_non_finite(next_obs, observation, action)
        if not self.reward_head:
            return next_obs, None
        return next_obs, out[..., self.observation_dim :] * norm.reward_std + norm.reward_mean

    def normalized_output(
        self,
        observation: Tensor,
        action: Tensor,
        *,
        mode: Mode = "fresh",
        masks: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """The raw network output: normalised delta (and normalised reward, if any).

        This is what the loss of Eq. 5 compares with the normalised targets. Arguments as in
        :meth:`forward`; returns ``(*batch, observation_dim + reward_head)``.
        """
        obs, act = self._broadcast(observation, action)
        return self._network(obs, act, mode, masks, generator)

    def _network(
        self,
        obs: Tensor,
        act: Tensor,
        mode: Mode,
        masks: Sequence[Tensor] | None,
        generator: torch.Generator | None,
    ) -> Tensor:
        masks = check_mode(mode, _MODES, masks, self.in_features)
        norm = self.normalizer
        x = torch.cat(
            [
                (self.frame.features(obs) - norm.observation_mean) / norm.observation_std,
                (act - norm.action_mean) / norm.action_std,
            ],
            dim=-1,
        )
        # Without autograd every intermediate is ours: mask and activate in place (no new
        # (rows, 500) tensors per layer). Masks may add leading dims only on the first layer.
        inplace = not torch.is_grad_enabled()
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            weight = layer.weight
            if mode == "fixed":
                grows = i == 0 and torch.broadcast_shapes(x.shape, masks[0].shape) != x.shape
                x = x.mul_(masks[i]) if inplace and not grows else x * masks[i]
            elif mode == "fresh" and self._thresholds[i] < bits.LEVELS:
                # Zero the dropped inputs from the raw bits and fold 1/keep into the weight:
                # no float mask tensor is ever built.
                # uint8 view of the bool mask: a vectorised multiply, unlike masked_fill.
                keep = bits.keep_bits(x.shape, self._thresholds[i], generator, self.device)
                keep = keep.view(torch.uint8)
                x = x.mul_(keep) if inplace else x * keep
                weight = weight * (1.0 / self.keep_probs[i])
            x = F.linear(x, weight, layer.bias)
            if i < last:
                x = self._act(x, inplace)
        return x

    # persistence ---------------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        """Constructor arguments, enough to rebuild the model before ``load_state_dict``.

        :meth:`save`, :meth:`load` (``DropoutWorldModel.load(path)``) and ``repr`` come from
        :class:`~torchrl_ramco.modules._persistence.ConfigPersistence`.
        """
        return {
            "observation_dim": self.observation_dim,
            "action_dim": self.action_dim,
            "hidden_sizes": self.hidden_sizes,
            "dropout": self.dropout,
            "activation": self.activation,
            "reward_head": self.reward_head,
            "dtype": self.dtype,
            "frame": self.frame.config(),
        }
