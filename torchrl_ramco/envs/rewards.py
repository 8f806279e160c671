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
:func:`known_env_fn` asks an env *instance* instead: its ``reward_fn`` / ``termination_fn`` if it
can compute it, else ``None`` (what the model envs, MBPO and the recipes use).

Entries:

| name | reward | termination |
|---|---|---|
| ``"Pendulum-v1"`` | :func:`~torchrl_ramco.envs.gym_tasks.pendulum_reward` | none (never terminates) |
| ``"MountainCarContinuous-v0"`` | :func:`~torchrl_ramco.envs.gym_tasks.mountain_car_continuous_reward` | :func:`~torchrl_ramco.envs.gym_tasks.mountain_car_continuous_termination` |
| ``"InvertedPendulum-v5"`` | :func:`~torchrl_ramco.envs.gym_tasks.inverted_pendulum_reward` | :func:`~torchrl_ramco.envs.gym_tasks.inverted_pendulum_termination` |
| ``"InvertedDoublePendulum-v5"`` | none (learned) | :func:`~torchrl_ramco.envs.gym_tasks.inverted_double_pendulum_termination` |
| ``"Hopper-v5"`` | none (needs the x velocity) | :func:`~torchrl_ramco.envs.gym_tasks.hopper_termination` |
| ``"Walker2d-v5"`` | none (needs the x velocity) | :func:`~torchrl_ramco.envs.gym_tasks.walker2d_termination` |
| ``"Ant-v5"`` | none (needs the x velocity) | :func:`~torchrl_ramco.envs.gym_tasks.ant_termination` |
| ``"antx"``, ``"torchrl_ramco/AntX-v0"`` | :func:`~torchrl_ramco.envs.antx.antx_reward` | none (AntX is only truncated) |
| ``"eidos"``, ``"torchrl_ramco/Eidos-v0"`` | ``FromEnv(EidosEnv)``: the env's own reward network | none (only truncated) |

The gymnasium tasks' functions live in :mod:`torchrl_ramco.envs.gym_tasks` (which says how each
MuJoCo rule was checked against gymnasium and what it cannot see), AntX's in
:mod:`torchrl_ramco.envs.antx`; this module registers them and re-exports the gymnasium ones, so
``from torchrl_ramco.envs.rewards import hopper_termination`` works too.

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
    >>> TERMINATION_FNS.get("Hopper-v5") is hopper_termination
    True
    >>> known_termination_fn("Pendulum-v1") is None  # never terminates
    True
"""  # noqa: E501

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Union

import torch
from torch import Tensor

from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.antx import antx_flip_termination, antx_reward
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.gym_tasks import (
    angle_normalize,
    ant_termination,
    hopper_termination,
    inverted_double_pendulum_termination,
    inverted_pendulum_reward,
    inverted_pendulum_termination,
    mountain_car_continuous_reward,
    mountain_car_continuous_termination,
    pendulum_reward,
    walker2d_termination,
)
from torchrl_ramco.envs.registration import ANTX_ID, EIDOS_ID

__all__ = [
    "FromEnv",
    "REWARD_FNS",
    "RewardFn",
    "TERMINATION_FNS",
    "TerminationFn",
    "angle_normalize",
    "ant_termination",
    "hopper_termination",
    "inverted_double_pendulum_termination",
    "inverted_pendulum_reward",
    "inverted_pendulum_termination",
    "known_env_fn",
    "known_reward_fn",
    "known_termination_fn",
    "mountain_car_continuous_reward",
    "mountain_car_continuous_termination",
    "pendulum_reward",
    "walker2d_termination",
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


#: Reward functions by env name or gymnasium id (a :class:`FromEnv` entry needs the instance).
REWARD_FNS: Registry[Union[RewardFn, FromEnv]] = Registry("reward function")
REWARD_FNS.register("Pendulum-v1", pendulum_reward)
REWARD_FNS.register("MountainCarContinuous-v0", mountain_car_continuous_reward)
REWARD_FNS.register("InvertedPendulum-v5", inverted_pendulum_reward)
REWARD_FNS.register("antx", antx_reward)
REWARD_FNS.register(ANTX_ID, antx_reward)
REWARD_FNS.register("eidos", FromEnv(EidosEnv))
REWARD_FNS.register(EIDOS_ID, FromEnv(EidosEnv))

#: Termination functions by env name or gymnasium id; no entry: never terminates (or unknown).
#: ``"antx_flip"`` is no env's own rule but a planning prior a model env can be given by name
#: (``world_model.model_env.termination_fn=antx_flip``: imagined particles end at a flip).
TERMINATION_FNS: Registry[Union[TerminationFn, FromEnv]] = Registry("termination function")
TERMINATION_FNS.register("MountainCarContinuous-v0", mountain_car_continuous_termination)
TERMINATION_FNS.register("InvertedPendulum-v5", inverted_pendulum_termination)
TERMINATION_FNS.register("InvertedDoublePendulum-v5", inverted_double_pendulum_termination)
TERMINATION_FNS.register("Hopper-v5", hopper_termination)
TERMINATION_FNS.register("Walker2d-v5", walker2d_termination)
TERMINATION_FNS.register("Ant-v5", ant_termination)
TERMINATION_FNS.register("antx_flip", antx_flip_termination)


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


#: The transition functions an env may carry (the contract of the package's real envs).
_ENV_FNS = ("reward_fn", "termination_fn")


def known_env_fn(
    env: Any,
    name: str,
    *,
    observation_key: Any = None,
    dtype: torch.dtype | None = None,
) -> Callable[[Tensor, Tensor, Tensor], Tensor] | None:
    """``env.<name>`` if the env can compute it from a transition, else ``None``.

    The contract of the package's real envs: ``env.reward_fn`` and ``env.termination_fn`` are
    ``(observation, action, next_observation) -> (..., 1)`` callables that raise
    ``NotImplementedError`` when the env cannot compute them
    (:class:`~torchrl_ramco.envs.gym.GymTaskEnv` for an id the registries do not know,
    :class:`~torchrl_ramco.envs.eidos.EidosEnv`'s reward for a POMDP). A missing or ``None``
    attribute counts as unknown too. The function is called once, on zero tensors of the env's
    observation and action specs, and returned when that does not raise
    ``NotImplementedError`` (other errors propagate).

    Args:
        env: a TorchRL env (``observation_spec``, ``full_action_spec``, ``action_key``).
        name: ``"reward_fn"`` or ``"termination_fn"``.
        observation_key: the observation entry to probe with; ``None`` takes the env's only
            observation key, or ``"observation"`` when it has several.
        dtype: the probe's dtype (the model's); ``None`` keeps the specs'.

    Returns:
        the bound callable, or ``None``.

    Raises:
        ValueError: for another ``name``.

    Examples:
        >>> from torchrl_ramco.envs.gym import GymTaskEnv
        >>> known_env_fn(GymTaskEnv("Pendulum-v1"), "reward_fn") is not None
        True
        >>> known_env_fn(GymTaskEnv("Pendulum-v1"), "termination_fn") is None  # never ends
        True
    """
    if name not in _ENV_FNS:
        raise ValueError(f"name must be one of {_ENV_FNS}, got {name!r}")
    fn = getattr(env, name, None)
    if not callable(fn):
        return None
    if observation_key is None:
        keys = list(env.observation_keys)
        observation_key = keys[0] if len(keys) == 1 else "observation"
    observation = env.observation_spec[observation_key].zero()
    action = env.full_action_spec[env.action_key].zero()
    if dtype is not None:
        observation, action = observation.to(dtype), action.to(dtype)
    try:
        fn(observation, action, observation)
    except NotImplementedError:
        return None
    return fn
