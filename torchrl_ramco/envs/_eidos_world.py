"""The random networks of an Eidos world (paper sec. 5.2, Fig. 4), kept apart from the env API."""

from __future__ import annotations

import math

import numpy as np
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


#: ``SeedSequence`` spawn key of the hazard's stream: the hazard of ``world_seed`` is drawn from
#: its own generator, never from the world's (whose draws it leaves unchanged).
_HAZARD_STREAM = (1,)


def hazard_generator(world_seed: int) -> torch.Generator:
    """The CPU generator of the hazard of ``world_seed``, separate from the world's generator.

    Seeded by ``numpy.random.SeedSequence(world_seed mod 2^64, spawn_key=(1,))``: a stream of
    its own for every seed, unrelated to ``torch.Generator().manual_seed(world_seed)``.

    Examples:
        >>> a, b = hazard_generator(0), hazard_generator(0)
        >>> torch.equal(torch.rand(3, generator=a), torch.rand(3, generator=b))
        True
        >>> torch.equal(torch.rand(3, generator=hazard_generator(0)),
        ...             torch.rand(3, generator=torch.Generator().manual_seed(0)))
        False
    """
    seq = np.random.SeedSequence(int(world_seed) % 2**64, spawn_key=_HAZARD_STREAM)
    return torch.Generator().manual_seed(int(seq.generate_state(1, np.uint64)[0]) % 2**63)


def greedy_point(
    world: EidosWorld,
    generator: torch.Generator,
    *,
    steps: int = 20,
    starts: int = 16,
    ascent_steps: int = 10,
    step_size: float = 0.2,
) -> Tensor:
    """Where a controller greedy on the reward settles: the mean state of a greedy trajectory.

    From the zero state (the fixed point of the zero action, the world's biases being zero),
    ``steps`` noise-free steps of ``s' = f(s, a*)`` with ``a* ~ argmax_a r(s, a)``: ``starts``
    actions drawn uniformly in the box from ``generator``, each improved by ``ascent_steps``
    steps of normalised gradient ascent on ``r(s, .)`` of length ``step_size``, projected on
    the box, and the best one taken. Returns the mean of the trajectory's second half (the
    greedy trajectory wanders around a point rather than stopping on it). Computed in float64
    on CPU from the world's float32 weights, so that the result does not depend on the machine.

    Args:
        world: the world (its weights are read, on their device, cast to CPU float64).
        generator: CPU generator of the starting actions.
        steps: length of the greedy trajectory.
        starts: random starting actions per step.
        ascent_steps: gradient-ascent steps per starting action.
        step_size: length of one ascent step in action units.

    Returns:
        ``(state_dim,)`` float64 state.
    """
    f64 = torch.float64
    w1, w2, w3 = (getattr(world, f"dynamics_w{k}").detach().cpu().to(f64) for k in (1, 2, 3))
    v1, v2 = world.reward_w1.detach().cpu().to(f64), world.reward_w2.detach().cpu().to(f64)
    v1_s, v1_a = v1[: world.state_dim], v1[world.state_dim :]
    state = torch.zeros(world.state_dim, dtype=f64)
    visited = []
    for _ in range(steps):
        actions = 2.0 * torch.rand(starts, world.action_dim, generator=generator, dtype=f64) - 1
        pre_s = state @ v1_s
        for _ in range(ascent_steps):
            hidden = torch.tanh(pre_s + actions @ v1_a)
            # d r / d a of r = tanh(v2 . tanh(V1 [s, a])), up to the positive factor 1 - r^2.
            grad = ((1.0 - hidden**2) * v2.squeeze(-1)) @ v1_a.T
            norm = torch.linalg.vector_norm(grad, dim=-1, keepdim=True).clamp_min(1e-12)
            actions = (actions + step_size * grad / norm).clamp(-1.0, 1.0)
        reward = torch.tanh(pre_s + actions @ v1_a) @ v2
        best = actions[int(reward.squeeze(-1).argmax())]
        state = torch.tanh(torch.tanh(torch.cat([state, best]) @ w1) @ w2) @ w3
        visited.append(state)
    return torch.stack(visited[steps // 2 :]).mean(0)


class EidosHazard(nn.Module):
    """A half-space of the state where an Eidos reward takes a penalty, drawn from the world.

    ``H = {s : sum_k u_k s[d_k] > b}`` in ``num_dims`` state dims ``d``: the dims in which the
    greedy point ``g`` (:func:`greedy_point`, where a controller greedy on the reward settles)
    lies farthest from the origin, ``u = g[d] / |g[d]|`` and ``b = offset * |g[d]|``. With
    ``offset < 1`` the greedy point lies inside ``H`` and the origin (where the zero action and
    random actions keep the state) outside: a controller that maximises the reward without
    knowing ``H`` walks into it, one that knows it stays on its boundary. Everything is a
    function of ``world_seed`` through :func:`hazard_generator` (the world's own draws are
    untouched).

    :meth:`contains` sums ``u_k s[d_k]`` one dim at a time in a fixed order (elementwise ops,
    no reduction kernel), so every batch shape and layout gives the same bits: the env's
    reward and ``reward_fn`` agree exactly on the boundary too.

    Args:
        world: the world whose reward network the greedy point maximises.
        num_dims: ``k``, state dims of the half-space's normal, ``1 <= k <= state_dim``.
        offset: ``b / |g[d]|``, the boundary's place between the origin (0) and the greedy
            point (1); ``> 0``.
        penalty: subtracted from the reward of a step whose next state lies in ``H``.
        world_seed: the world's seed (of :func:`hazard_generator`).

    Examples:
        >>> world = EidosWorld(4, 2, 4, hidden_dim=8, world_seed=0)
        >>> hazard = EidosHazard(world, num_dims=2, offset=0.5, penalty=10.0, world_seed=0)
        >>> inside = hazard.contains(torch.zeros(3, 4))
        >>> inside.shape, bool(inside.any())
        (torch.Size([3]), False)
    """

    def __init__(
        self, world: EidosWorld, num_dims: int, offset: float, penalty: float, world_seed: int
    ) -> None:
        super().__init__()
        self.num_dims, self.offset, self.penalty = num_dims, offset, penalty
        point = greedy_point(world, hazard_generator(world_seed))
        # Stable sort: ties (none in practice) go to the lower dim.
        dims = torch.sort(point.abs(), descending=True, stable=True).indices[:num_dims]
        dims = torch.sort(dims).values
        distance = torch.linalg.vector_norm(point[dims])
        if not float(distance) > 0.0:
            raise ValueError("the greedy point of this world is the origin: no hazard direction")
        self.register_buffer("dims", dims)
        self.register_buffer("normal", (point[dims] / distance).to(torch.float32))
        self.register_buffer("threshold", (offset * distance).to(torch.float32))
        self.register_buffer("greedy_point", point.to(torch.float32))

    def projection(self, state: Tensor) -> Tensor:
        """``sum_k u_k s[d_k]``, ``(*batch,)``, summed in a fixed order (class docstring)."""
        normal = self.normal.to(state.dtype)
        total = state[..., self.dims[0]] * normal[0]
        for k in range(1, self.num_dims):
            total = total + state[..., self.dims[k]] * normal[k]
        return total

    def contains(self, state: Tensor) -> Tensor:
        """Whether each state lies in ``H``: bool ``(*batch,)`` of ``state (*batch, state_dim)``."""
        return self.projection(state) > self.threshold.to(state.dtype)

    def penalise(self, reward: Tensor, next_state: Tensor) -> Tensor:
        """``reward - penalty * 1[next_state in H]``, ``(*batch, 1)``."""
        inside = self.contains(next_state).unsqueeze(-1)
        return reward - self.penalty * inside.to(reward.dtype)
