"""The dropout world model specialised to one set of fixed per-particle masks.

Built by :meth:`DropoutWorldModel.fixed_mask_network
<torchrl_ramco.modules.world_model.DropoutWorldModel.fixed_mask_network>` once per planning
call and stepped ``G * H`` times by the model env's particle rollouts
(:class:`~torchrl_ramco.envs.model_based.DropoutModelEnv`), so that an imagined step is the
layers' matmuls, in-place activations and one add (paper Eq. 1 with the masks of Eq. 4 held
fixed per particle).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

# Above this many weight elements (b * M * weights) the fused per-particle copies are not built:
# beyond it the shared weights are faster (docs/planner.md, "fused / shared" at AntX size).
MAX_FUSED_WEIGHTS = 4 * 2**20


class FixedMaskNetwork:
    """``DropoutWorldModel.forward(mode="fixed")`` for ``b * M`` particles, weights pre-folded.

    The input normalisation is folded into the first layer and the delta / reward
    de-normalisation into the last (``W' = diag(out_std) W diag(1 / in_std)``, biases to match).
    Two layouts of the per-particle masks, picked by size (``MAX_FUSED_WEIGHTS``):

    * fused (``b * M`` small): ``(x * mask_m) @ W^T == x @ (mask_m[:, None] * W^T)``, the
      ``b * M`` masked weight copies are built once and each layer is one ``baddbmm`` over
      particles.
    * shared (``b * M * weights > MAX_FUSED_WEIGHTS``): one shared-weight GEMM per layer on
      in-place masked activations, ``(x * mask).reshape(-1, f) @ W^T``, with no weight copies,
      so a batched call does not stream ``b * M`` weight matrices through the cache.

    Equal to the model's ``forward(mode="fixed")`` up to float rounding. Inference only (the
    activations are in place); never checks finiteness (a diverging particle is scored).

    Args:
        model: the ``DropoutWorldModel``.
        masks: its masks, one tensor per layer, ``(b, M, f_l)``.
        activation: the model's in-place activation ``x -> x``.
        fused: force a layout; ``None`` picks by size.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        masks: Sequence[Tensor],
        activation: Callable[[Tensor], Tensor],
        fused: bool | None = None,
    ) -> None:
        if len(masks) != len(model.layers) or any(m.ndim != 3 for m in masks):
            raise ValueError(
                "masks must hold one (b, M, f_l) tensor per layer, got shapes "
                f"{[tuple(m.shape) for m in masks]}"
            )
        b, m = masks[0].shape[:2]
        norm, layers = model.normalizer, model.layers
        self.dtype, self.observation_dim = model.dtype, model.observation_dim
        self.frame = model.frame
        self.reward_head = model.reward_head
        self.num_rows = b * m
        if fused is None:
            fused = b * m * sum(lay.weight.numel() for lay in layers) <= MAX_FUSED_WEIGHTS
        self.fused = fused
        # Fold x_n = x * s - c (input normalisation) into layer 0, y = z * o + p into the last.
        s = torch.cat([1 / norm.observation_std, 1 / norm.action_std])
        c = torch.cat([norm.observation_mean, norm.action_mean]) * s
        o, p = norm.delta_std, norm.delta_mean
        if model.reward_head:
            o, p = torch.cat([o, norm.reward_std]), torch.cat([p, norm.reward_mean])
        weights = [lay.weight.t() for lay in layers]  # (in, out)
        biases = [lay.bias for lay in layers]
        weights[-1], biases[-1] = weights[-1] * o, biases[-1] * o + p
        mk = [mask.reshape(b * m, 1, -1) for mask in masks]  # (b * M, 1, f)
        if fused:
            weights[0] = weights[0] * s[:, None]
            # Layer 0's bias depends on the particle's mask: b_0 - (mask_0 * c) @ W_0^T.
            biases[0] = biases[0] - (mk[0] * c) @ layers[0].weight.t()
            self.weights = [w.unsqueeze(0) * mask.transpose(1, 2) for w, mask in zip(weights, mk)]
        else:
            self.in_scale, self.in_shift = mk[0] * s, mk[0] * c
            self.masks = mk[1:]
            self.weights = weights
        self.biases = biases
        self.activation = activation

    def __call__(
        self, obs: Tensor, act: Tensor, rows: slice = slice(None)
    ) -> tuple[Tensor, Tensor | None]:
        """Step particles ``rows`` of the ``b * M``: ``obs (P, N, obs_dim)``, ``act (P, N, A)``.

        Returns the next observation ``(P, N, obs_dim)`` and the learned reward ``(P, N, 1)``
        (``None`` without a reward head), in the model's dtype.
        """
        obs = obs.to(self.dtype)
        x = torch.cat([self.frame.features(obs), act.to(self.dtype)], dim=-1)
        last = len(self.weights) - 1
        if self.fused:
            for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
                x = torch.baddbmm(bias if bias.ndim == 1 else bias[rows], x, weight[rows])
                if i < last:
                    self.activation(x)
        else:
            bm, n = x.shape[:2]
            x = x.mul_(self.in_scale[rows]).sub_(self.in_shift[rows])
            for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
                x = torch.addmm(bias, x.view(bm * n, -1), weight).view(bm, n, -1)
                if i < last:
                    self.activation(x).mul_(self.masks[i][rows])
        d = self.observation_dim
        next_obs = self.frame.apply(obs, x[..., :d])
        return next_obs, (x[..., d:] if self.reward_head else None)
