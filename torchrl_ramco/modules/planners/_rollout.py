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
from tensordict import NestedKey, TensorDict, TensorDictBase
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
    policy: Callable, observation: Tensor, observation_key: NestedKey, action_key: NestedKey
) -> Tensor:
    """Apply a warm-start policy to ``observation (b, obs_dim)``, returning ``(b, A)``.

    The policy is a TensorDictModule (``observation_key`` -> ``action_key``) or a plain
    callable ``Tensor -> Tensor``.
    """
    if isinstance(policy, TensorDictModuleBase):
        td = TensorDict({observation_key: observation}, batch_size=observation.shape[:-1])
        return policy(td).get(action_key)
    return policy(observation)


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

    def _act(td: TensorDictBase) -> Tensor:
        if isinstance(policy, TensorDictModuleBase):
            a = policy(td.clone(False)).get(action_key)
        else:
            keys = env.observation_keys
            if len(keys) != 1:
                raise ValueError(
                    f"a plain-callable warm_start_policy needs one observation entry, the env "
                    f"has {keys}: use a TensorDictModule"
                )
            a = policy(td.get(keys[0]))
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
