"""Particle rollouts of an :class:`~torchrl_ramco.envs.ensemble_model.EnsembleModelEnv` (fast path).

Implements :class:`~torchrl_ramco.modules.planners.imagination.ParticleRollout`: ``M``
particles per start state, stepped for every candidate action sequence from plain tensors.
Under TS-inf (Chua et al. 2018) a particle is its ensemble member, fixed for a planning call,
and the rows are grouped by member once, so every imagined step is a single batched ensemble
call on ``(U, rows_per_member, in)`` with no routing.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from torchrl_ramco.modules.planners.imagination import flat_candidate_actions

if TYPE_CHECKING:
    from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv


def balanced_members(
    elites: Tensor, batch: int, num_particles: int, generator: torch.Generator | None
) -> Tensor:
    """Members ``(batch, M)`` spread over ``elites`` as evenly as possible, in random order.

    Per row, a random order of the elites is repeated over the particles, which are shuffled:
    each elite serves ``floor(M / n)`` or ``ceil(M / n)`` particles (a uniformly random subset
    of ``M mod n`` elites takes the extra ones) and each particle's member is uniform among the
    elites. With ``M`` a multiple of ``n`` this is PETS' even split of the particles over the
    members (mbrl-lib's shuffled ``fixed_model`` propagation).
    """
    n, device = elites.numel(), elites.device
    elite_order = torch.argsort(torch.rand(batch, n, generator=generator, device=device), -1)
    slots = torch.argsort(torch.rand(batch, num_particles, generator=generator, device=device), -1)
    return elites[elite_order.gather(-1, slots % n)]


class EnsembleParticleRollout:
    """``M`` particles from each row of a tensordict, fixed for one planning call.

    Built by :meth:`EnsembleModelEnv.particle_rollout`. Per propagation:

    * ``"tsinf"``: the members ``(b, M)`` are drawn here, once, by :func:`balanced_members`
      from ``generator``: each row's ``M`` particles spread over the elites as evenly as
      possible (counts differ by at most one, as PETS' code and mbrl-lib split them). The
      ``b * M`` particles are then grouped by member (``U`` members in use, ``R`` slots each,
      padded where the groups differ in size) and every step runs the model's batched layers
      once on ``(U, R * N, in)``; the Gaussian noise is drawn from the env's generator as
      ``(b, N, M, output_dim)`` in row order and gathered into the groups, so :meth:`returns`
      equals ``env.rollout`` from :attr:`state` on ``(b, N, M)`` rows.
    * ``"ts1"``: every step draws a member per ``(b, N, M)`` row and then the noise, from the
      env's generator, and calls :meth:`EnsembleModelEnv.predict_step` (the rows are routed to
      their members every step), in the order of ``env.step``: the same returns for the same
      generator state.
    * ``"expectation"``: deterministic, so the ``(b, N)`` rows are stepped once and their
      returns repeated over the ``M`` particles.

    With a ``termination_fn`` every particle starts alive and earns nothing after the step that
    ends it, as in ``env.step``; :attr:`state` then also holds the ``"alive"`` flags.

    Args:
        env: the model env.
        tensordict: start states, batch size ``(*batch)``, with the env's observation entry.
        num_particles: ``M``.
        generator: draws the TS-inf members.
    """

    def __init__(
        self,
        env: EnsembleModelEnv,
        tensordict: TensorDictBase,
        num_particles: int,
        generator: torch.Generator | None,
    ) -> None:
        self.env = env
        self.num_particles = num_particles
        self.batch_shape = tensordict.batch_size
        obs = tensordict.get(env.observation_key)
        b, m = math.prod(self.batch_shape), num_particles
        self.observation = obs.reshape(b, obs.shape[-1])
        self.members: Tensor | None = None
        """The particles' members ``(b, M)`` (``"tsinf"`` only, else ``None``)."""
        if env.propagation == "tsinf":
            model = env.world_model
            self.members = balanced_members(model.elite_indices, b, m, generator)
            self._group(self.members.reshape(-1))

    def _group(self, members: Tensor) -> None:
        """Slots ``(U, R)`` of the ``b * M`` particles grouped by member, once per rollout."""
        used, inverse = torch.unique(members, sorted=True, return_inverse=True)
        order = torch.argsort(inverse, stable=True)
        counts = torch.bincount(inverse, minlength=used.numel())
        starts = torch.cumsum(counts, 0) - counts
        group = inverse[order]
        rank = torch.arange(members.numel(), device=members.device) - starts[group]
        width = int(counts.max())
        slot = torch.zeros(used.numel(), width, dtype=torch.long, device=members.device)
        valid = torch.zeros(used.numel(), width, dtype=torch.bool, device=members.device)
        slot[group, rank] = order  # padding slots repeat particle 0: finite, then dropped
        valid[group, rank] = True
        e = self.env.world_model.ensemble_size
        # All members in use (PETS: every member is an elite): no weight gather per step.
        self._used = None if torch.equal(used, torch.arange(e, device=used.device)) else used
        self._slot, self._valid = slot, valid
        self._slot_b, self._slot_m = slot // self.num_particles, slot % self.num_particles

    @property
    def state(self) -> TensorDictBase:
        """Per-particle entries, batch ``(*batch, M)``: the members and the alive flags."""
        batch = (*self.batch_shape, self.num_particles)
        env = self.env
        state = TensorDict(batch_size=batch, device=env.device)
        if self.members is not None:
            state.set(env.member_key, self.members.reshape(batch))
        if env.termination_fn is not None:
            state.set(env.alive_key, env.all_alive(batch))
        return state

    def returns(self, actions: Tensor, discount: float) -> Tensor:
        """Discounted particle returns ``(*batch, N, M)`` of ``actions (*batch, N, H, A)``."""
        acts, weights = flat_candidate_actions(actions, self.batch_shape, discount)
        propagation = self.env.propagation
        if propagation == "tsinf":
            returns = self._grouped_returns(acts, weights)
        elif propagation == "ts1":
            returns = self._routed_returns(acts, weights)
        else:
            returns = self._expected_returns(acts, weights)
        return returns.reshape(*self.batch_shape, *returns.shape[1:])

    def _grouped_returns(self, actions: Tensor, weights: Tensor) -> Tensor:
        env, model, m = self.env, self.env.world_model, self.num_particles
        b, n, horizon, _ = actions.shape
        slot_b, slot_m = self._slot_b, self._slot_m
        obs = self.observation[slot_b, None, :].expand(*slot_b.shape, n, -1)  # (U, R, N, d)
        acts = actions[slot_b]  # (U, R, N, H, A)
        own_reward = env.reward_fn is None  # the reward head's, else reward_fn's

        def step(obs, t):
            act = acts[..., t, :]
            mean, logvar = model.normalized_output(obs, act, self._used)
            if env.sample:
                # The noise of env.step on (b, N, M) rows, in row order, gathered to the slots.
                shape = (b, n, m, mean.shape[-1])
                noise = torch.randn(shape, generator=env.generator, dtype=mean.dtype,
                                    device=mean.device)[slot_b, :, slot_m]  # fmt: skip
                mean = mean + noise * (0.5 * logvar).exp()
            next_obs, reward = model.denormalize(obs.to(model.dtype), mean)
            return act, next_obs, reward if own_reward else None

        returns = env.accumulate_returns(obs, weights, step, actions.new_zeros(obs.shape[:-1]))
        out = returns.new_empty(b * m, n)
        out[self._slot[self._valid]] = returns[self._valid]
        return out.view(b, m, n).transpose(1, 2)

    def _routed_returns(self, actions: Tensor, weights: Tensor) -> Tensor:
        env, m = self.env, self.num_particles
        b, n, horizon, a_dim = actions.shape
        obs = self.observation[:, None, None, :].expand(b, n, m, -1)
        return self._loop(obs, actions[:, :, None].expand(b, n, m, horizon, a_dim), weights,
                          lambda shape: env.sample_members(shape))  # fmt: skip

    def _expected_returns(self, actions: Tensor, weights: Tensor) -> Tensor:
        b, n = actions.shape[:2]
        obs = self.observation[:, None, :].expand(b, n, -1)
        returns = self._loop(obs, actions, weights, lambda shape: None)
        return returns.unsqueeze(-1).expand(b, n, self.num_particles).contiguous()

    def _loop(self, obs: Tensor, actions: Tensor, weights: Tensor, members_of) -> Tensor:
        """``env.step``'s arithmetic on rows ``obs (*rows, d)``, actions ``(*rows, H, A)``."""
        env, rows = self.env, obs.shape[:-1]

        def step(obs, t):
            act = actions[..., t, :]
            return (act, *env.predict_step(obs, act, members_of(rows)))

        return env.accumulate_returns(obs, weights, step, actions.new_zeros(rows))
