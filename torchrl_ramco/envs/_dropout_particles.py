"""Particle rollouts of a :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` (fast path).

Implements :class:`~torchrl_ramco.modules.planners.imagination.ParticleRollout`: ``M``
particles per start state, each one sampled dynamics model (its dropout masks, Eq. 4) for a
whole planning call, stepped for every candidate action sequence from plain tensors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from torchrl_ramco.modules.planners.imagination import flat_candidate_actions

if TYPE_CHECKING:
    from torchrl_ramco.envs.model_based import DropoutModelEnv

# Network rows per chunk of particles (AntX: 5,000 rows = 10 MB of activations).
_CHUNK_ROWS = 6144


class DropoutParticleRollout:
    """``M`` particles from each row of a tensordict, fixed for one planning call.

    Built by :meth:`DropoutModelEnv.particle_rollout`. The masks (``mode="fixed"``) are drawn
    from ``generator`` here, once, with batch shape ``(b, M)`` (``(b, M, K)`` when
    ``num_samples = K > 1``), exactly as ``world_model.sample_masks`` would; the per-step
    randomness of ``mode="fresh"`` and of the moment-matched draw comes from the env's
    generator, as in :meth:`DropoutModelEnv.step`. So
    :meth:`returns` and ``env.rollout`` from :attr:`state` give the same returns.

    With fixed masks and ``K = 1`` (the planning default) the steps run the model's
    :meth:`~torchrl_ramco.modules.world_model.DropoutWorldModel.fixed_mask_network` on a
    particle-major layout ``(b * M, N, .)``, built once per rollout object; otherwise
    :meth:`DropoutModelEnv.predict_step` on ``(b, N, M, .)``.

    With a ``termination_fn`` every particle starts alive and earns nothing after the step that
    ends it, as in ``env.step``; :attr:`state` then also holds the ``"alive"`` flags.

    Args:
        env: the model env.
        tensordict: start states, batch size ``(*batch)``, with the env's observation entry.
        num_particles: ``M``.
        generator: draws the masks.
    """

    def __init__(
        self,
        env: DropoutModelEnv,
        tensordict: TensorDictBase,
        num_particles: int,
        generator: torch.Generator | None,
    ) -> None:
        self.env = env
        self.num_particles = num_particles
        self.generator = generator
        self.batch_shape = tensordict.batch_size
        obs = tensordict.get(env.observation_key)
        self.observation = obs.reshape(math.prod(self.batch_shape), obs.shape[-1])
        self.masks: tuple[Tensor, ...] | None = None
        """The particles' masks, one ``(b, M, *K, f_l)`` tensor per layer (else ``None``)."""
        if env.mask_keys:
            shape = env._mask_batch(torch.Size((self.observation.shape[0], num_particles)))
            self.masks = env.world_model.sample_masks(shape, generator=generator)
        self._network = None

    @property
    def state(self) -> TensorDictBase:
        """Per-particle entries, batch ``(*batch, M)``: the masks and the alive flags.

        The masks under ``env.mask_keys`` (``mode="fixed"``), ``env.alive_key`` all ``True``
        with a ``termination_fn``.
        """
        env = self.env
        batch = (*self.batch_shape, self.num_particles)
        masks = self.masks or ()
        entries = {
            key: mask.reshape(*batch, *mask.shape[2:]) for key, mask in zip(env.mask_keys, masks)
        }
        if env.termination_fn is not None:
            entries[env.alive_key] = env.all_alive(batch)
        return TensorDict(entries, batch_size=batch, device=env.device)

    def returns(self, actions: Tensor, discount: float) -> Tensor:
        """Discounted particle returns ``(*batch, N, M)`` of ``actions (*batch, N, H, A)``."""
        acts, weights = flat_candidate_actions(actions, self.batch_shape, discount)
        env, masks = self.env, self.masks
        if masks is not None and env.num_samples == 1:
            returns = self._fixed_mask_returns(acts, weights, masks)
        else:
            returns = self._model_env_returns(acts, weights, masks)
        return returns.reshape(*self.batch_shape, *returns.shape[1:])

    def _fixed_mask_returns(
        self, actions: Tensor, weights: Tensor, masks: Sequence[Tensor]
    ) -> Tensor:
        env, m = self.env, self.num_particles
        if self._network is None:
            self._network = env.world_model.fixed_mask_network(masks)
        net, observation = self._network, self.observation
        b, n, _, _ = actions.shape
        returns = actions.new_zeros(b * m, n)
        own_reward = env.reward_fn is None  # the reward head's, else reward_fn's
        # Cache blocking: all H steps of one chunk of particles before the next chunk, so a
        # batched call keeps a single call's working set (docs/planner.md, "cache-blocked").
        chunk = max(1, _CHUNK_ROWS // max(n, 1))
        for lo in range(0, b * m, chunk):
            rows = slice(lo, min(lo + chunk, b * m))
            problem = torch.arange(rows.start, rows.stop, device=actions.device) // m
            acts = actions[problem]  # (P, N, H, A)

            def step(obs, t, acts=acts, rows=rows):
                act = acts[:, :, t, :]
                next_obs, reward = net(obs, act, rows)
                return act, next_obs, reward if own_reward else None

            obs = observation[problem, None, :].expand(-1, n, -1)
            env.accumulate_returns(obs, weights, step, returns[rows])
        return returns.view(b, m, n).transpose(1, 2)

    def _model_env_returns(
        self, actions: Tensor, weights: Tensor, masks: Sequence[Tensor] | None
    ) -> Tensor:
        b, n, horizon, a_dim = actions.shape
        m, observation = self.num_particles, self.observation
        masks = None if masks is None else tuple(mk.unsqueeze(1) for mk in masks)
        env = self.env
        obs = observation[:, None, None, :].expand(b, n, m, observation.shape[-1])

        def step(obs, t):
            act = actions[:, :, None, t, :].expand(b, n, m, a_dim)
            return (act, *env.predict_step(obs, act, masks))

        return env.accumulate_returns(obs, weights, step, actions.new_zeros(b, n, m))
