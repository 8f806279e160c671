"""Any gymnasium env as a real env of the package: TorchRL's ``GymEnv`` plus what RAMCO expects."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import torch
from torch import Tensor
from torchrl.data import Bounded
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

import torchrl_ramco.envs.registration  # noqa: F401  (the package's own gymnasium ids)
from torchrl_ramco._checks import (
    ArgumentError,
    check_action,
    check_batch_size,
    check_device,
    check_optional_int,
)
from torchrl_ramco.envs.rewards import (
    REWARD_FNS,
    TERMINATION_FNS,
    known_reward_fn,
    known_termination_fn,
)

__all__ = ["GymTaskEnv"]


def _gym_spec(id: str) -> Any:
    if not isinstance(id, str) or not id:
        raise ArgumentError("id", f" must be a gymnasium env id such as 'Pendulum-v1', got {id!r}")
    try:
        return gymnasium.spec(id)
    except gymnasium.error.Error as err:
        raise ArgumentError("id", f" {id!r} is not a registered gymnasium env ({err})") from None


class GymTaskEnv(TransformedEnv):
    """A gymnasium env (TorchRL ``GymEnv``) with the contract of the package's real envs.

    What the trainers, recipes and model envs read from a real env (``EidosEnv``,
    ``AntXEnv``) is here for any gymnasium id with a ``Box`` observation and a ``Box`` action:

    * keys ``"observation"`` ``(obs_dim,)`` float32 (float64 entries are cast by a
      ``DoubleToFloat`` transform; the env gets float64 actions back), ``"action"`` a
      ``Bounded`` spec, ``("next", "reward")`` ``(1,)``, ``"done"``/``"terminated"``/
      ``"truncated"`` ``(1,)``; ``batch_size == ()``;
    * :attr:`max_steps`, the episode cap, enforced by gymnasium's ``TimeLimit`` (``truncated``);
    * :meth:`reward_fn` from :data:`~torchrl_ramco.envs.rewards.REWARD_FNS` and
      :meth:`termination_fn` from :data:`~torchrl_ramco.envs.rewards.TERMINATION_FNS`. Both
      are always methods and behave alike for an id their registry does not know: calling
      them raises ``NotImplementedError`` (the contract of the package's real envs, as
      ``EidosEnv.reward_fn`` for a POMDP). :func:`~torchrl_ramco.envs.rewards.known_env_fn`
      turns that into ``None``: model-based algorithms then learn the reward with a reward
      head, and imagined rollouts run to the horizon (an env that never terminates, such as
      Pendulum, has no termination rule either);
    * seeding by :meth:`set_seed` (gymnasium's ``reset(seed=...)``).

    The ids ``torchrl_ramco/Eidos-v0`` and ``torchrl_ramco/AntX-v0`` work too (their known
    rewards included); those envs truncate themselves at their own ``max_steps`` (100), so pass
    theirs as a gymnasium keyword (``max_steps`` here caps below it only).

    Args:
        id: the gymnasium env id, e.g. ``"Pendulum-v1"``.
        max_steps: episode length; ``None`` takes the id's registered ``max_episode_steps``
            (200 for Pendulum-v1), or the wrapped env's own ``max_steps`` for the package's ids.
        device: torch device of the tensors.
        batch_size: ``()`` only (one gymnasium env).
        **gym_kwargs: passed to ``gymnasium.make`` (e.g. ``g=9.81`` for Pendulum).

    Raises:
        ValueError: naming the argument for an unknown id, a non-``Box`` observation or action
            space, ``max_steps < 1``, no episode cap to default to, or a non-empty batch size.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_ramco.envs.rewards import known_env_fn
        >>> env = GymTaskEnv("Pendulum-v1", max_steps=5)
        >>> check_env_specs(env, seed=0)
        >>> td = env.rollout(10)
        >>> td.batch_size, env.max_steps, bool(td["next", "truncated"][-1])
        (torch.Size([5]), 5, True)
        >>> r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
        >>> torch.allclose(r, td["next", "reward"], atol=1e-5)
        True
        >>> known_env_fn(env, "termination_fn") is None  # Pendulum never terminates
        True
    """

    def __init__(
        self,
        id: str,  # ``env.id`` in the configs, as in gymnasium
        *,
        max_steps: int | None = None,
        device: torch.device | str | None = None,
        batch_size: Sequence[int] | torch.Size = (),
        **gym_kwargs: Any,
    ) -> None:
        spec = _gym_spec(id)
        max_steps = check_optional_int("max_steps", max_steps, minimum=1)
        if check_batch_size(batch_size) != torch.Size(()):
            raise ArgumentError(
                "batch_size", f" must be () (one gymnasium env), got {batch_size!r}"
            )
        device = check_device(device)
        if max_steps is not None:
            gym_kwargs["max_episode_steps"] = max_steps
        base = GymEnv(id, device=device, **gym_kwargs)
        try:
            self._check_spaces(id, base)
            if max_steps is None:
                max_steps = self._default_max_steps(id, spec, base._env)
        except ValueError:
            base.close()
            raise
        super().__init__(base, DoubleToFloat())
        self.env_id = id
        self.max_steps = max_steps
        gym_env = base._env
        self._reward_fn = known_reward_fn(id, gym_env)
        self._termination_fn = known_termination_fn(id, gym_env)

    @staticmethod
    def _check_spaces(id: str, base: GymEnv) -> None:
        obs_spec = base.observation_spec
        if list(obs_spec.keys()) != ["observation"] or obs_spec["observation"].ndim != 1:
            raise ArgumentError(
                "id",
                f" {id!r} must have a flat Box observation space (one 'observation' vector), "
                f"got {base._env.observation_space}",
            )
        action_spec = base.action_spec
        if not isinstance(action_spec, Bounded) or not action_spec.dtype.is_floating_point:
            raise ArgumentError(
                "id",
                f" {id!r} must have a bounded continuous (Box) action space, got "
                f"{base._env.action_space}",
            )

    @staticmethod
    def _default_max_steps(id: str, spec: Any, gym_env: Any) -> int:
        if spec.max_episode_steps is not None:
            return int(spec.max_episode_steps)
        inner = getattr(gym_env, "unwrapped", gym_env)
        own = getattr(getattr(inner, "env", None), "max_steps", None)
        if isinstance(own, int):
            return own
        raise ValueError(
            f"max_steps: id {id!r} has no registered max_episode_steps; pass max_steps"
        )

    def _step(self, tensordict):
        check_action(tensordict.get("action"), self.action_spec.shape, f"GymTaskEnv[{self.env_id}]")
        return super()._step(tensordict)

    def reward_fn(self, observation: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
        """The env's reward from a transition, ``(*batch, 1)``, if the registry knows it.

        Args:
            observation: ``(*batch, obs_dim)``.
            action: ``(*batch, action_dim)``.
            next_observation: ``(*batch, obs_dim)``.

        Raises:
            NotImplementedError: when no reward function is registered for :attr:`env_id`.
        """
        if self._reward_fn is None:
            raise NotImplementedError(
                f"no known reward function for gymnasium env {self.env_id!r}: register one with "
                f"torchrl_ramco.envs.rewards.REWARD_FNS.register({self.env_id!r}, fn), or let "
                f"the world model learn the reward (reward_head=True); known: "
                f"{REWARD_FNS.choices_text()}"
            )
        return self._reward_fn(observation, action, next_observation)

    def termination_fn(
        self, observation: Tensor, action: Tensor, next_observation: Tensor
    ) -> Tensor:
        """Whether a transition ends the episode, ``(*batch, 1)`` bool, if the registry knows it.

        ``terminated``, not the time limit's ``truncated``.

        Args:
            observation: ``(*batch, obs_dim)``.
            action: ``(*batch, action_dim)``.
            next_observation: ``(*batch, obs_dim)``.

        Raises:
            NotImplementedError: when no termination function is registered for
                :attr:`env_id` (the env never terminates, or its rule is unknown).
        """
        if self._termination_fn is None:
            raise NotImplementedError(
                f"no known termination function for gymnasium env {self.env_id!r} (it never "
                f"terminates, or its rule is unknown): imagined rollouts run to the horizon; "
                f"register one with torchrl_ramco.envs.rewards.TERMINATION_FNS.register("
                f"{self.env_id!r}, fn); known: {TERMINATION_FNS.choices_text()}"
            )
        return self._termination_fn(observation, action, next_observation)
