"""Known reward and termination functions of envs, by env name or gymnasium id.

Model-based RL plans with a learned dynamics model and, where it is known, the env's *true*
reward as a function of a transition (PETS, Chua et al. 2018; MBPO, Janner et al. 2019; MBMF,
Nagabandi et al. 2018, all use the benchmark's reward and termination functions rather than
learning them; mbrl-lib keeps them in ``mbrl.env.reward_fns`` / ``termination_fns``). Here they
live in two registries:

* :data:`REWARD_FNS`: name -> ``reward_fn(observation, action, next_observation) -> (..., 1)``;
* :data:`TERMINATION_FNS`: name -> ``termination_fn(observation, action, next_observation) ->
  (..., 1)`` bool, ``True`` where the transition ends the episode (``terminated``, not a
  time-limit truncation). An env with no entry is one that never terminates or whose rule is
  unknown: imagined rollouts then run to the horizon.

Both take tensors of any leading shape ``(*batch, dim)`` and are pure, batched and
differentiable in the continuous inputs. ``REWARD_FNS.get(name)`` raises a ``ValueError`` for an
unknown name, as every :class:`~torchrl_ramco._registry.Registry` does; :func:`known_reward_fn`
and :func:`known_termination_fn` are the optional lookups that answer ``None`` instead (what
:class:`~torchrl_ramco.envs.gym.GymTaskEnv` uses for an arbitrary gymnasium id).

Entries:

| name | reward | termination |
|---|---|---|
| ``"Pendulum-v1"`` | :func:`pendulum_reward` | none (never terminates) |
| ``"MountainCarContinuous-v0"`` | :func:`mountain_car_continuous_reward` | :func:`mountain_car_continuous_termination` |
| ``"antx"``, ``"torchrl_ramco/AntX-v0"`` | :func:`~torchrl_ramco.envs.antx.antx_reward` | none (AntX is only truncated) |
| ``"eidos"``, ``"torchrl_ramco/Eidos-v0"`` | ``FromEnv(EidosEnv)``: the env's own reward network | none (only truncated) |

Eidos' reward is its random reward network, drawn per instance from ``world_seed`` and the
dims, so no free function can hold it: its entry is a :class:`FromEnv` marker that
:func:`known_reward_fn` resolves to ``env.reward_fn`` of the instance it is given. A user's env
joins with ``REWARD_FNS.register("MyEnv-v0", my_reward)``.

Examples:
    >>> obs = torch.tensor([[1.0, 0.0, 0.0]])  # upright and still: theta = 0, thdot = 0
    >>> REWARD_FNS.get("Pendulum-v1")(obs, torch.tensor([[2.0]]), obs)
    tensor([[-0.0040]])
    >>> known_reward_fn("CartPole-v1") is None
    True
    >>> TERMINATION_FNS.get("Pendulum-v1")
    Traceback (most recent call last):
    ...
    ValueError: unknown termination function 'Pendulum-v1': valid choices are 'MountainCarContinuous-v0'
"""  # noqa: E501

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Union

import torch
from torch import Tensor

from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.antx import antx_reward
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.registration import ANTX_ID, EIDOS_ID

__all__ = [
    "FromEnv",
    "REWARD_FNS",
    "RewardFn",
    "TERMINATION_FNS",
    "TerminationFn",
    "angle_normalize",
    "known_reward_fn",
    "known_termination_fn",
    "mountain_car_continuous_reward",
    "mountain_car_continuous_termination",
    "pendulum_reward",
]

#: ``reward_fn(observation, action, next_observation) -> (*batch, 1)``.
RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]
#: ``termination_fn(observation, action, next_observation) -> (*batch, 1)`` bool.
TerminationFn = Callable[[Tensor, Tensor, Tensor], Tensor]


@dataclass(frozen=True)
class FromEnv:
    """Registry entry for a function that belongs to an env *instance*, not to its name.

    :meth:`resolve` finds the instance of ``env_type`` in what it is given, following ``.env``
    links (gymnasium wrappers, :class:`~torchrl_ramco.envs.registration.TorchRLGymnasiumEnv`),
    and returns its ``attribute``.

    Args:
        env_type: the class whose instances carry the function.
        attribute: the name of the bound method, ``"reward_fn"`` by default.

    Examples:
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8)
        >>> FromEnv(EidosEnv).resolve(env) == env.reward_fn
        True
    """

    env_type: type
    attribute: str = "reward_fn"

    def resolve(self, env: Any) -> Callable[..., Tensor]:
        """``getattr(instance, attribute)`` of the first ``env_type`` instance in ``env``'s chain.

        Raises:
            ValueError: if there is no such instance within the ``.env`` links of ``env``.
        """
        obj, seen = env, 0
        while obj is not None and not isinstance(obj, self.env_type) and seen < 32:
            obj, seen = getattr(obj, "env", None), seen + 1
        if not isinstance(obj, self.env_type):
            raise ValueError(
                f"env must be (or wrap) a {self.env_type.__name__}, whose {self.attribute} this "
                f"is; got {type(env).__name__}"
            )
        return getattr(obj, self.attribute)


def angle_normalize(angle: Tensor) -> Tensor:
    """``angle`` wrapped into ``[-pi, pi)``, as gymnasium's Pendulum does."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def pendulum_reward(observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
    """Gymnasium ``Pendulum-v1``: ``-(angle_normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2)``.

    ``th`` and ``thdot`` are the state *before* the step, read from ``observation = (cos th,
    sin th, thdot)``; ``u`` is the action clipped to the torque box ``[-2, 2]``, as the env
    clips it. Gymnasium computes it in float64 from the exact state: from a float32 observation
    the two agree to about 1e-6.

    Args:
        observation: ``(*batch, 3)``.
        action: ``(*batch, 1)``.
        next_observation: ``(*batch, 3)``; unused (the cost is on the current state).

    Returns:
        ``(*batch, 1)``.
    """
    _check_dims(observation, action, next_observation, 3, 1)
    theta = torch.atan2(observation[..., 1:2], observation[..., 0:1])
    thdot = observation[..., 2:3]
    torque = action.clamp(-2.0, 2.0)
    return -(angle_normalize(theta).pow(2) + 0.1 * thdot.pow(2) + 0.001 * torque.pow(2))


#: MountainCarContinuous' goal: position >= 0.45 with velocity >= 0.
_GOAL_POSITION, _GOAL_VELOCITY = 0.45, 0.0


def mountain_car_continuous_termination(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``MountainCarContinuous-v0``: the car reached the goal in ``next_observation``.

    Args:
        observation: ``(*batch, 2)`` (position, velocity); unused.
        action: ``(*batch, 1)``; unused.
        next_observation: ``(*batch, 2)``.

    Returns:
        ``(*batch, 1)`` bool: ``position' >= 0.45 and velocity' >= 0``.
    """
    _check_dims(observation, action, next_observation, 2, 1)
    position, velocity = next_observation[..., 0:1], next_observation[..., 1:2]
    return (position >= _GOAL_POSITION) & (velocity >= _GOAL_VELOCITY)


def mountain_car_continuous_reward(
    observation: Tensor, action: Tensor, next_observation: Tensor
) -> Tensor:
    """Gymnasium ``MountainCarContinuous-v0``: ``100 [goal reached] - 0.1 a^2``.

    The control cost is on the action as given (gymnasium clips the force, not the cost).

    Args:
        observation: ``(*batch, 2)``.
        action: ``(*batch, 1)``.
        next_observation: ``(*batch, 2)``.

    Returns:
        ``(*batch, 1)``.
    """
    goal = mountain_car_continuous_termination(observation, action, next_observation)
    return 100.0 * goal.to(action.dtype) - 0.1 * action.pow(2)


def _check_dims(
    observation: Tensor, action: Tensor, next_observation: Tensor, obs_dim: int, act_dim: int
) -> None:
    for name, value, dim in (
        ("observation", observation, obs_dim),
        ("action", action, act_dim),
        ("next_observation", next_observation, obs_dim),
    ):
        if value.ndim == 0 or value.shape[-1] != dim:
            raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(value.shape)}")


#: Reward functions by env name or gymnasium id (a :class:`FromEnv` entry needs the instance).
REWARD_FNS: Registry[Union[RewardFn, FromEnv]] = Registry("reward function")
REWARD_FNS.register("Pendulum-v1", pendulum_reward)
REWARD_FNS.register("MountainCarContinuous-v0", mountain_car_continuous_reward)
REWARD_FNS.register("antx", antx_reward)
REWARD_FNS.register(ANTX_ID, antx_reward)
REWARD_FNS.register("eidos", FromEnv(EidosEnv))
REWARD_FNS.register(EIDOS_ID, FromEnv(EidosEnv))

#: Termination functions by env name or gymnasium id; no entry: never terminates (or unknown).
TERMINATION_FNS: Registry[Union[TerminationFn, FromEnv]] = Registry("termination function")
TERMINATION_FNS.register("MountainCarContinuous-v0", mountain_car_continuous_termination)


def _known(registry: Registry, name: str, env: Any) -> Callable[..., Tensor] | None:
    if name not in registry:
        return None
    entry = registry.get(name)
    if isinstance(entry, FromEnv):
        if env is None:
            raise ValueError(
                f"env is needed: the {registry.kind} of {name!r} belongs to the env instance"
            )
        return entry.resolve(env)
    return entry


def known_reward_fn(name: str, env: Any = None) -> RewardFn | None:
    """The registered reward function of ``name``, or ``None`` when there is none (optional).

    Args:
        name: an env name (``"antx"``) or gymnasium id (``"Pendulum-v1"``).
        env: the env instance, needed for :class:`FromEnv` entries (Eidos); any object whose
            ``.env`` chain reaches it (a gymnasium env) will do.

    Raises:
        ValueError: for a :class:`FromEnv` entry without (or with the wrong) ``env``.
    """
    return _known(REWARD_FNS, name, env)


def known_termination_fn(name: str, env: Any = None) -> TerminationFn | None:
    """The registered termination function of ``name``, or ``None`` (optional, as above)."""
    return _known(TERMINATION_FNS, name, env)
