"""The optional fast interface between planners and model envs (the imagined-step contract).

A planner such as :class:`~torchrl_ramco.modules.planners.cvar.CVaRPlanner` needs, for every
candidate action sequence, the returns of ``M`` imagined particle trajectories (paper sec.
4.3, Eq. 9-10). Any batch-unlocked TorchRL env can provide them through ``env.rollout`` on a
tensordict expanded to ``(*batch, N, M)``. A model env that can do it faster from plain
tensors, or that keeps per-particle state (one sampled dynamics model per particle), offers
the protocols below; the planner calls them when the env has them and ``env.rollout``
otherwise. The planner never tests for a concrete env class and never reads a model's
internals: what a model's particles are (dropout masks, ensemble members, ...) and how it steps
them stays in the env.

* :class:`ParticleEnv`: ``env.particle_rollout(tensordict, num_particles, generator=...)``
  starts ``M`` particles from each row and returns a :class:`ParticleRollout`, whose
  :meth:`~ParticleRollout.returns` maps actions ``(*batch, N, H, A)`` to discounted returns
  ``(*batch, N, M)`` (the same particles, i.e. the same sampled models, for every candidate
  and every call: common random numbers; a stochastic step, e.g. a moment-matched draw, still
  draws its per-step noise as ``env.step`` would), and whose :attr:`~ParticleRollout.state`
  is the particles' per-particle state as tensordict entries ``(*batch, M)`` for
  ``env.rollout`` (the generic path, which must give the same returns).
* :class:`ExpectedStepEnv`: ``env.expected_step(observation, action, generator=...)``, the
  state estimate ``E(s')`` used to roll a warm-start policy through the model (Eq. 12).

``docs/architecture.md`` states the contract with its shapes and sign conventions.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase
from torch import Tensor

from torchrl_ramco._checks import check_float

__all__ = [
    "ExpectedStepEnv",
    "ParticleEnv",
    "ParticleRollout",
    "discount_weights",
    "flat_candidate_actions",
]


class ParticleRollout(Protocol):
    """``M`` imagined particles from each of ``*batch`` start states, fixed for one planning call.

    Built by :meth:`ParticleEnv.particle_rollout`, which draws the randomness that defines a
    particle (e.g. its dropout masks) once, so every candidate and every optimiser generation
    of a planning call is scored under the same particles.
    """

    @property
    def state(self) -> TensorDictBase:
        """Per-particle entries, batch size ``(*batch, M)``, to plant before ``env.rollout``.

        Expanded over candidates to ``(*batch, N, M)`` by the planner's generic path, so that
        ``env.rollout`` steps the same particles as :meth:`returns`. May be empty (a
        deterministic model has no per-particle state).
        """
        ...

    def returns(self, actions: Tensor, discount: float) -> Tensor:
        """Discounted returns ``sum_t discount^t r_t`` of every particle under every candidate.

        Args:
            actions: ``(*batch, N, H, A)`` in env units (already inside the action box).
            discount: per-step discount in ``(0, 1]``.

        Returns:
            ``(*batch, N, M)``; a diverging particle gives a non-finite return (never raises),
            which the planner scores ``+inf``.
        """
        ...


@runtime_checkable
class ParticleEnv(Protocol):
    """A model env that rolls out ``M`` particles per row from plain tensors (the fast path)."""

    def particle_rollout(
        self,
        tensordict: TensorDictBase,
        num_particles: int,
        *,
        generator: torch.Generator | None = None,
    ) -> ParticleRollout:
        """Start ``num_particles`` particles from each row of ``tensordict`` (batch ``(*batch)``).

        Reads the env's observation entries (its ``observation_spec``); a missing entry, a
        wrong shape or a wrong dtype raises ``ValueError`` naming the entry and what was
        expected. ``generator`` draws what defines a particle (``None``: the env's own).
        """
        ...


@runtime_checkable
class ExpectedStepEnv(Protocol):
    """A model env that estimates the expected next state, for warm-start rollouts (Eq. 12)."""

    def expected_step(
        self, observation: Tensor, action: Tensor, *, generator: torch.Generator | None = None
    ) -> Tensor:
        """``E(s')`` for ``observation (*batch, obs_dim)`` and ``action (*batch, A)``."""
        ...


def discount_weights(horizon: int, discount: float, like: Tensor) -> Tensor:
    """``discount ** t`` for ``t = 0..H-1``, shape ``(H,)``, on ``like``'s dtype and device."""
    t = torch.arange(horizon, dtype=like.dtype, device=like.device)
    return torch.as_tensor(discount, dtype=like.dtype, device=like.device) ** t


def flat_candidate_actions(
    actions: Tensor, batch_shape: torch.Size | tuple[int, ...], discount: float
) -> tuple[Tensor, Tensor]:
    """The checked arguments of :meth:`ParticleRollout.returns`, for its implementers.

    Args:
        actions: ``(*batch_shape, N, H, A)`` candidate action sequences.
        batch_shape: the rollout's start-state batch shape.
        discount: in ``(0, 1]``.

    Returns:
        ``(actions (b, N, H, A), weights (H,))`` with ``b = prod(batch_shape)`` and
        ``weights = discount ** t`` (:func:`discount_weights`).

    Raises:
        ValueError: on a bad ``discount`` or shape.
    """
    check_float("discount", discount, 0.0, 1.0, low_open=True)
    lead = len(batch_shape)
    if tuple(actions.shape[:lead]) != tuple(batch_shape) or actions.ndim != lead + 3:
        raise ValueError(
            f"actions must have shape (*{tuple(batch_shape)}, N, H, A), got {tuple(actions.shape)}"
        )
    acts = actions.reshape(math.prod(batch_shape), *actions.shape[lead:])
    return acts, discount_weights(acts.shape[2], discount, acts)
