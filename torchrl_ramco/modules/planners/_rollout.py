"""Imagined rollouts for :class:`~torchrl_ramco.modules.planners.cvar.CVaRPlanner`.

Two ways to turn candidate action sequences into particle returns ``V_{t,m}`` (paper sec. 4.3):

* :func:`generic_returns` -- any batch-unlocked TorchRL env, through ``env.rollout`` on a
  tensordict expanded to ``(b, num_candidates, num_particles)``, with rewards after the first
  ``done`` masked exactly as TorchRL's own planners do (``_mask_post_done_reward``).
* :func:`fast_returns` -- a :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv`: plain
  tensors, one batched world-model forward per imagined step, per-particle dropout masks fixed
  for the whole call (common random numbers across candidates).

Both see the same masks and the same actions, so on a ``DropoutModelEnv`` they agree to
floating-point accuracy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys


class _ReplayActions:
    """Policy that writes step ``t`` of precomputed actions ``(b, N, H, A)`` over particles."""

    def __init__(self, actions: Tensor, action_key: NestedKey, num_particles: int) -> None:
        self.actions = actions
        self.action_key = action_key
        self.num_particles = num_particles
        self.step = 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.step >= self.actions.shape[-2]:
            raise ValueError("the precomputed action sequence is shorter than the rollout")
        a = self.actions[..., self.step, :].unsqueeze(-2)
        shape = (*a.shape[:-2], self.num_particles, a.shape[-1])
        tensordict.set(self.action_key, a.expand(shape))
        self.step += 1
        return tensordict


def discount_weights(horizon: int, discount: float, like: Tensor) -> Tensor:
    """``discount ** t`` for ``t = 0..H-1``, shape ``(H,)``, on ``like``'s dtype and device."""
    t = torch.arange(horizon, dtype=like.dtype, device=like.device)
    return torch.as_tensor(discount, dtype=like.dtype, device=like.device) ** t


def generic_returns(
    env: EnvBase,
    base: TensorDictBase,
    actions: Tensor,
    weights: Tensor,
    reward_key: NestedKey,
) -> Tensor:
    """Discounted particle returns through ``env.rollout``.

    Args:
        env: a batch-unlocked env.
        base: start tensordict of batch size ``(b, N, M)`` (cloned, never modified).
        actions: ``(b, N, H, A)`` in env units.
        weights: discount weights ``(H,)``.
        reward_key: reward entry of the rollout, e.g. ``("next", "reward")``.

    Returns:
        returns ``(b, N, M)``: ``sum_t weights[t] * r_t`` with rewards after the first ``done``
        set to zero (the reward of the ``done`` step itself is kept).
    """
    horizon = actions.shape[-2]
    policy = _ReplayActions(actions, env.action_key, base.shape[-1])
    rollout = env.rollout(
        max_steps=horizon,
        policy=policy,
        auto_reset=False,
        tensordict=base.clone(),
        break_when_any_done=False,
    )
    if rollout.shape[-1] != horizon:
        raise RuntimeError(
            f"env.rollout returned {rollout.shape[-1]} steps instead of planning_horizon="
            f"{horizon}; the env must not stop imagined rollouts early"
        )
    reward = _mask_post_done_reward(
        rollout, reward_key=reward_key, done_key=_planning_done_keys(env), time_dim=base.ndim
    )
    reward = reward.reshape(*rollout.shape, -1).sum(-1)
    return (reward * weights).sum(-1)


# In-place activations of the world model's activation names (the fused path's buffers are ours).
_ACTIVATIONS_ = {
    "relu": torch.relu_,
    "tanh": torch.tanh_,
    "elu": torch.nn.functional.elu_,
    "silu": lambda x: torch.nn.functional.silu(x, inplace=True),
}
# Above this many weight elements (b * M * weights) the fused per-particle copies are not built:
# measured at AntX size (CPU time per action, 1 thread), fused and shared tie for one problem
# (b * M = 10, 2.8 Mi elements); at batch 16 (45 Mi) shared is 15 % faster (698 vs 813 ms).
_MAX_FUSED_WEIGHTS = 4 * 2**20
# Network rows per chunk of particles in fast_returns (AntX: 5,000 rows = 10 MB activations).
_CHUNK_ROWS = 6144


class _ParticleNetwork:
    """The ``DropoutWorldModel`` network specialised to one planning call's fixed masks.

    Built once per call: the input normalisation is folded into the first layer and the delta /
    reward de-normalisation into the last (``W' = diag(out_std) W diag(1 / in_std)``, biases to
    match), so an imagined step is the layers' matmuls, in-place activations and one add. Two
    layouts of the per-particle masks, picked by size (measured: see ``_MAX_FUSED_WEIGHTS``):

    * fused (``b * M`` small): ``(x * mask_m) @ W^T == x @ (mask_m[:, None] * W^T)``, the ``b * M``
      masked weight copies are built once and each layer is one ``baddbmm`` over particles.
    * shared (``b * M * weights > _MAX_FUSED_WEIGHTS``): one shared-weight GEMM per layer on
      in-place masked activations, ``(x * mask).reshape(-1, f) @ W^T`` -- no weight copies, so a
      batched call does not stream ``b * M`` weight matrices through the cache.

    Same maths as ``DropoutWorldModel.forward(mode="fixed")`` (equal up to float rounding).

    Args:
        model: the ``DropoutWorldModel``.
        masks: its masks, one tensor per layer, ``(b, M, f)``.
        fused: force a layout; ``None`` picks by size.
    """

    def __init__(
        self, model: torch.nn.Module, masks: Sequence[Tensor], fused: bool | None = None
    ) -> None:
        b, m = masks[0].shape[:2]
        norm, layers = model.normalizer, model.layers
        self.model, self.observation_dim = model, model.observation_dim
        if fused is None:
            fused = b * m * sum(lay.weight.numel() for lay in layers) <= _MAX_FUSED_WEIGHTS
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
        self.activation = _ACTIVATIONS_[model.activation]

    @staticmethod
    def supported(model: torch.nn.Module, masks: Sequence[Tensor] | None, k: int) -> bool:
        return masks is not None and k == 1 and model.activation in _ACTIVATIONS_

    def __call__(
        self, obs: Tensor, act: Tensor, rows: slice = slice(None)
    ) -> tuple[Tensor, Tensor | None]:
        """``obs (P, N, obs_dim)``, ``act (P, N, A)`` of particles ``rows`` of ``b * M``.

        Returns the next observation ``(P, N, obs_dim)`` and the learned reward ``(P, N, 1)``
        (``None`` without a reward head).
        """
        dtype = self.model.dtype
        obs = obs.to(dtype)
        x = torch.cat([obs, act.to(dtype)], dim=-1)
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
        next_obs = obs + x[..., :d]
        return next_obs, (x[..., d:] if self.model.reward_head else None)


def fast_returns(
    env: EnvBase,
    observation: Tensor,
    actions: Tensor,
    masks: Sequence[Tensor] | None,
    weights: Tensor,
    num_particles: int,
    network: _ParticleNetwork | None = None,
) -> Tensor:
    """Discounted particle returns through a ``DropoutModelEnv``'s world model (pure tensors).

    Mirrors ``DropoutModelEnv._step`` (same mode, ``num_samples``, reward source and generator
    use) without building a tensordict per step. With fixed masks and ``K = 1`` (the planning
    default) it runs :class:`_ParticleNetwork` on a particle-major layout ``(b * M, N, .)``;
    otherwise it calls the world model on ``(b, N, M, .)``.

    Args:
        env: a ``DropoutModelEnv``.
        observation: ``(b, obs_dim)``, the current real state of every problem.
        actions: ``(b, N, H, A)`` in env units.
        masks: for ``env.mode == "fixed"`` one tensor per dropout layer, ``(b, M, f)``
            (``env.num_samples == 1``) or ``(b, M, K, f)``, shared by the ``N`` candidates;
            else ``None``.
        weights: discount weights ``(H,)``.
        num_particles: ``M``.
        network: a :class:`_ParticleNetwork` built from ``masks`` once per planning call
            (built here when ``None`` and supported).

    Returns:
        returns ``(b, N, M)``.
    """
    model, gen, k = env.world_model, env.generator, env.num_samples
    mode, head = env.mode, env.reward_fn is None
    obs_dtype = env.observation_spec["observation"].dtype
    b, n, horizon, a_dim = actions.shape
    m = num_particles
    if network is not None or _ParticleNetwork.supported(model, masks, k):
        net = network if network is not None else _ParticleNetwork(model, masks)
        returns = actions.new_zeros(b * m, n)
        # Cache blocking: all H steps of one chunk of particles before the next chunk, so a
        # batched call keeps a single call's working set (measured: 25 % less CPU time per
        # action at b * M = 160 than one (b * M, N) block per step).
        step = max(1, _CHUNK_ROWS // max(n, 1))
        for lo in range(0, b * m, step):
            rows = slice(lo, min(lo + step, b * m))
            problem = torch.arange(rows.start, rows.stop, device=actions.device) // m
            obs = observation[problem, None, :].expand(-1, n, -1)
            acts = actions[problem]  # (P, N, H, A)
            for t in range(horizon):
                act = acts[:, :, t, :]
                next_obs, reward = net(obs, act, rows)
                next_obs = next_obs.to(obs_dtype)
                if not head:
                    reward = env.reward_fn(obs, act, next_obs)
                returns[rows] += weights[t] * reward.squeeze(-1).to(returns.dtype)
                obs = next_obs
        return returns.view(b, m, n).transpose(1, 2)

    masks = None if masks is None else tuple(mk.unsqueeze(1) for mk in masks)
    obs = observation[:, None, None, :].expand(b, n, m, observation.shape[-1])
    returns = actions.new_zeros(b, n, m)
    reward = None
    for t in range(horizon):
        act = actions[:, :, None, t, :].expand(b, n, m, a_dim)
        if k > 1:
            samples, rewards = model.sample_next(obs, act, k, masks=masks, generator=gen)
            next_obs = model.moment_match(samples, gen)
            reward = rewards.mean(-2) if head else None
        elif head:
            next_obs, reward = model.step_with_reward(
                obs, act, mode=mode, masks=masks, generator=gen
            )
        else:
            next_obs = model(obs, act, mode=mode, masks=masks, generator=gen)
        next_obs = next_obs.to(obs_dtype)
        if not head:
            reward = env.reward_fn(obs, act, next_obs)
        returns = returns + weights[t] * reward.squeeze(-1).to(returns.dtype)
        obs = next_obs
    return returns


def policy_action(policy: Callable, observation: Tensor, action_key: NestedKey) -> Tensor:
    """Apply a warm-start policy to ``observation (b, obs_dim)``, returning ``(b, A)``.

    The policy is a TensorDictModule (``"observation"`` -> ``action_key``) or a plain callable
    ``Tensor -> Tensor``.
    """
    if isinstance(policy, TensorDictModuleBase):
        td = TensorDict({"observation": observation}, batch_size=observation.shape[:-1])
        return policy(td).get(action_key)
    return policy(observation)


def model_warm_start(
    world_model: torch.nn.Module,
    policy: Callable,
    observation: Tensor,
    horizon: int,
    num_samples: int,
    advance_state: bool,
    action_key: NestedKey,
    generator: torch.Generator | None,
    project: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """Eq. 12 on a ``DropoutWorldModel``: ``a_i = pi(E(s_i))`` with ``E(s_i)`` from Eq. 9.

    Args:
        world_model: a ``DropoutWorldModel``.
        policy: the warm-start policy.
        observation: ``(b, obs_dim)``.
        horizon: ``H``.
        num_samples: ``K`` of the moment-matched step (the original used 5).
        advance_state: ``False`` reproduces the original code, which repeats ``pi(s_t)``.
        action_key: action entry written by a TensorDictModule policy.
        generator: generator for the fresh dropout masks of the moment-matched steps.
        project: maps the policy's action onto the action spec before it is stored and before
            the model is stepped with it (the action the plan would execute).

    Returns:
        actions ``(b, H, A)`` in env units.
    """
    obs, out = observation, []
    for t in range(horizon):
        a = policy_action(policy, obs, action_key)
        a = a if project is None else project(a)
        out.append(a)
        if not advance_state:
            return torch.stack([a] * horizon, dim=-2)
        if t < horizon - 1:
            obs = world_model.moment_matched_step(obs, a, num_samples, generator=generator)
            obs = obs.to(observation.dtype)
    return torch.stack(out, dim=-2)


def env_warm_start(
    env: EnvBase,
    policy: Callable,
    tensordict: TensorDictBase,
    horizon: int,
    advance_state: bool,
    action_key: NestedKey,
    project: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """Eq. 12 on a generic env: roll the policy through ``env.rollout`` from ``tensordict``.

    ``project`` (as in :func:`model_warm_start`) clips each action before the env steps on it.

    Returns:
        actions ``(b, H, A)`` in env units (``b`` = ``tensordict.shape[0]``).
    """

    def _act(obs: Tensor) -> Tensor:
        a = policy_action(policy, obs, action_key)
        return a if project is None else project(a)

    if not advance_state:
        return torch.stack([_act(tensordict.get("observation"))] * horizon, dim=-2)

    def _policy(td: TensorDictBase) -> TensorDictBase:
        return td.set(env.action_key, _act(td.get("observation")))

    rollout = env.rollout(
        max_steps=horizon,
        policy=_policy,
        auto_reset=False,
        tensordict=tensordict.clone(),
        break_when_any_done=False,
    )
    return rollout.get(env.action_key)
