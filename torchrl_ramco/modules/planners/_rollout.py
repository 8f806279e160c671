"""The generic path of :class:`~torchrl_ramco.modules.planners.cvar.CVaRPlanner`: ``env.rollout``.

:func:`generic_returns` turns candidate action sequences into particle returns ``V_{t,m}``
(paper sec. 4.3) on any batch-unlocked TorchRL env, through ``env.rollout`` on a tensordict
expanded to ``(b, num_candidates, num_particles)``, with rewards after the first ``done`` masked
exactly as TorchRL's own planners do (``_mask_post_done_reward``). :func:`env_warm_start` rolls
a warm-start policy the same way (Eq. 12). The fast path belongs to the env
(:mod:`~torchrl_ramco.modules.planners.imagination`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.modules.planners.common import _mask_post_done_reward, _planning_done_keys

from torchrl_ramco.modules.planners.imagination import discount_weights

__all__ = ["discount_weights", "env_warm_start", "generic_returns", "policy_action"]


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


def policy_action(
    policy: Callable,
    tensordict: TensorDictBase,
    observation_key: NestedKey | None,
    action_key: NestedKey,
) -> Tensor:
    """Apply a warm-start policy to the states of ``tensordict (b)``, returning ``(b, A)``.

    A TensorDictModule reads ``tensordict`` (a shallow copy) and writes ``action_key``; a plain
    callable ``Tensor -> Tensor`` gets ``tensordict[observation_key]``, so it needs the env's
    single observation entry (``observation_key=None``: the env has several).
    """
    if isinstance(policy, TensorDictModuleBase):
        return policy(tensordict.clone(False)).get(action_key)
    if observation_key is None:
        raise ValueError(
            "a plain-callable warm_start_policy needs an env with one observation entry; this "
            "env has several: use a TensorDictModule"
        )
    return policy(tensordict.get(observation_key))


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

    A TensorDictModule policy reads the tensordict itself; a plain callable gets the env's
    (single) observation entry. ``project`` clips each action onto the action spec before the
    env steps on it (the action the plan would execute).

    Returns:
        actions ``(b, H, A)`` in env units (``b`` = ``tensordict.shape[0]``).
    """
    keys = env.observation_keys
    obs_key = keys[0] if len(keys) == 1 else None

    def _act(td: TensorDictBase) -> Tensor:
        a = policy_action(policy, td, obs_key, action_key)
        return a if project is None else project(a)

    if not advance_state:
        return torch.stack([_act(tensordict)] * horizon, dim=-2)

    def _policy(td: TensorDictBase) -> TensorDictBase:
        return td.set(env.action_key, _act(td))

    rollout = env.rollout(
        max_steps=horizon,
        policy=_policy,
        auto_reset=False,
        tensordict=tensordict.clone(),
        break_when_any_done=False,
    )
    return rollout.get(env.action_key)
