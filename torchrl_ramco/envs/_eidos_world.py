"""The random networks of an Eidos world (paper sec. 5.2, Fig. 4), kept apart from the env API."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

#: Dtype in which every world is drawn (on CPU) before it is cast to float32 and moved to the
#: env's device, so that a ``world_seed`` names the same world on every machine.
WORLD_DRAW_DTYPE = torch.float64


def _glorot_uniform(fan_in: int, fan_out: int, generator: torch.Generator) -> Tensor:
    """Glorot-uniform matrix of shape ``(fan_in, fan_out)`` (Keras' default initialiser)."""
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    u = torch.rand(fan_in, fan_out, generator=generator, dtype=WORLD_DRAW_DTYPE)
    return (2.0 * u - 1.0) * limit


class EidosWorld(nn.Module):
    """Dynamics network, reward network and observed state subset of one Eidos world.

    Dynamics ``s' = W3 tanh(W2 tanh(W1 [s, a]))`` (MLP[hidden tanh, hidden tanh, linear]) and
    reward ``r = tanh(V2 tanh(V1 [s, a]))`` (MLP[hidden tanh, 1 tanh]), Glorot-uniform weights and
    zero biases, never trained, as in the original code. The zero biases are omitted. Both
    networks are evaluated with the same GEMM calls in :meth:`step` and :meth:`reward`, so the
    reward of a transition is reproduced bit for bit from inputs of the same shape.

    The world is drawn from ``torch.Generator().manual_seed(world_seed)`` on CPU in float64, in
    the fixed order W1, W2, W3, V1, V2, then the observation index
    ``randperm(state_dim)[:observation_dim]``, and finally cast to float32.

    Args:
        state_dim: ``d_s``.
        action_dim: ``d_a``.
        observation_dim: ``d_o <= d_s``, the number of observed state dims.
        hidden_dim: width of the hidden layers.
        world_seed: seed of the world.

    Examples:
        >>> world = EidosWorld(4, 2, 3, hidden_dim=8, world_seed=0)
        >>> s_next, r = world.step(torch.zeros(5, 4), torch.ones(5, 2))
        >>> s_next.shape, r.shape, world.observe(s_next).shape
        (torch.Size([5, 4]), torch.Size([5, 1]), torch.Size([5, 3]))
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        observation_dim: int,
        hidden_dim: int,
        world_seed: int,
    ) -> None:
        super().__init__()
        self.state_dim = state_dim
        self.action_dim = action_dim
        self.observation_dim = observation_dim
        self.hidden_dim = hidden_dim
        g = torch.Generator().manual_seed(world_seed)
        in_dim = state_dim + action_dim
        w1 = _glorot_uniform(in_dim, hidden_dim, g)
        w2 = _glorot_uniform(hidden_dim, hidden_dim, g)
        w3 = _glorot_uniform(hidden_dim, state_dim, g)
        v1 = _glorot_uniform(in_dim, hidden_dim, g)
        v2 = _glorot_uniform(hidden_dim, 1, g)
        obs_index = torch.randperm(state_dim, generator=g)[:observation_dim]
        f32 = torch.float32
        self.register_buffer("dynamics_w1", w1.to(f32))
        self.register_buffer("reward_w1", v1.to(f32))
        self.register_buffer("dynamics_w2", w2.to(f32))
        self.register_buffer("dynamics_w3", w3.to(f32))
        self.register_buffer("reward_w2", v2.to(f32))
        self.register_buffer("obs_index", obs_index)
        # Inverse of the permutation when every dim is observed; -1 marks unobserved dims.
        inverse = torch.full((state_dim,), -1, dtype=torch.long)
        inverse[obs_index] = torch.arange(observation_dim)
        self.register_buffer("obs_inverse", inverse)

    def step(self, state: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Noise-free transition and reward, in one batched forward.

        Args:
            state: ``(*batch, state_dim)``.
            action: ``(*batch, action_dim)``.

        Returns:
            ``next_state (*batch, state_dim)`` and ``reward (*batch, 1)`` (reward of ``(s, a)``).
        """
        x = torch.cat([state, action], dim=-1)
        hidden = torch.tanh(torch.tanh(x @ self.dynamics_w1) @ self.dynamics_w2)
        reward = torch.tanh(torch.tanh(x @ self.reward_w1) @ self.reward_w2)
        return hidden @ self.dynamics_w3, reward

    def reward(self, state: Tensor, action: Tensor) -> Tensor:
        """Noise-free reward ``r(s, a)``, ``(*batch, 1)``; broadcasting, differentiable."""
        lead = torch.broadcast_shapes(state.shape[:-1], action.shape[:-1])
        x = torch.cat([state.expand(*lead, -1), action.expand(*lead, -1)], dim=-1)
        return torch.tanh(torch.tanh(x @ self.reward_w1) @ self.reward_w2)

    def observe(self, state: Tensor) -> Tensor:
        """Observed part of the state, ``(*batch, observation_dim)``, in observation order."""
        return state.index_select(-1, self.obs_index)

    def unobserve(self, observation: Tensor) -> Tensor:
        """Undo the observation permutation; only defined when every state dim is observed."""
        if self.observation_dim != self.state_dim:
            raise NotImplementedError(
                f"the world observes {self.observation_dim} of {self.state_dim} state dims, "
                "so the state cannot be recovered from an observation"
            )
        return observation.index_select(-1, self.obs_inverse)
