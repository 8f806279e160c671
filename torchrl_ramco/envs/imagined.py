"""The base of imagined envs: rollouts start from a real observation and never end.

Shared by :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` and the oracle envs
(:mod:`~torchrl_ramco.envs.oracle`); a user's own model env may build on it too.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Categorical, Composite
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_ramco._checks import check_entries

__all__ = ["ImaginedEnvBase"]

_DONE_KEYS = ("done", "terminated", "truncated")


class ImaginedEnvBase(ModelBasedEnvBase):
    """A model env whose rollouts start from a real observation and never end.

    Shared by :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` and the oracle envs:
    :meth:`reset` needs the observation entries of the spec (``observation_keys``) in its
    input, ``done``/``terminated``/``truncated`` are always ``False`` and
    :meth:`any_done`/:meth:`maybe_reset` are no-ops (as TorchRL's ``DreamerEnv``), so a
    planner's ``env.rollout`` never resets mid-horizon.
    """

    @staticmethod
    def _from_env_arguments(
        env: EnvBase, world_model: nn.Module, reward_fn: Any, kwargs: dict[str, Any]
    ) -> dict[str, Any]:
        """Constructor arguments of a model env built from a real env's (unbatched) specs.

        The ``from_env`` of :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv` and
        :class:`~torchrl_ramco.envs.ensemble_model.EnsembleModelEnv`: ``env.reward_fn`` when
        ``reward_fn`` is ``None`` and the env can compute its reward from observations (its
        ``reward_fn`` does not raise ``NotImplementedError``), else ``None`` (the model's reward
        head; an error without one). The observation entry is the env's only observation key
        (``observation_key=`` in ``kwargs`` picks one of several), the action entry the env's
        ``action_key``. ``world_model`` needs ``dtype`` and ``reward_head``; ``kwargs`` are
        passed on.
        """
        kwargs = dict(kwargs)
        index = (0,) * len(env.batch_size)
        action_spec = env.full_action_spec[env.action_key]
        kwargs.setdefault("action_key", env.action_key)
        key = kwargs.pop("observation_key", None)
        if key is None:
            keys = env.observation_keys
            key = keys[0] if len(keys) == 1 else "observation"
        observation_spec = env.observation_spec[key]
        if index:
            action_spec, observation_spec = action_spec[index], observation_spec[index]
        if reward_fn is None and callable(getattr(env, "reward_fn", None)):
            probe = observation_spec.zero().to(world_model.dtype)
            try:
                env.reward_fn(probe, action_spec.zero().to(world_model.dtype), probe)
                reward_fn = env.reward_fn
            except NotImplementedError as err:
                if not world_model.reward_head:
                    raise ValueError(
                        f"{type(env).__name__}.reward_fn is unavailable ({err}) and the world "
                        "model has no reward head (build it with reward_head=True)"
                    ) from err
        return {
            "action_spec": action_spec,
            "observation_spec": observation_spec,
            "reward_fn": reward_fn,
            "observation_key": key,
            **kwargs,
        }

    def _set_done_spec(self) -> None:
        batch, device = self.batch_size, self.device
        flag = Categorical(2, (*batch, 1), dtype=torch.bool, device=device)
        self.full_done_spec = Composite(
            {k: flag.clone() for k in _DONE_KEYS}, shape=batch, device=device
        )

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """Always ``False``: imagined rollouts never terminate (no reset mid-horizon)."""
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """No-op: imagined rollouts need no partial resets."""
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        keys = self.observation_keys
        if tensordict is None or any(k not in tensordict.keys(True, True) for k in keys):
            raise ValueError(
                f"{type(self).__name__}.reset needs a tensordict with the observation entries "
                f"{keys}: imagined rollouts start from a real state"
            )
        batch_shape = tensordict.batch_size
        obs = {k: tensordict.get(k).to(self.observation_spec[k].dtype) for k in keys}
        out = TensorDict(obs, batch_size=batch_shape, device=self.device)
        return out.update(self._done_td(batch_shape))

    def check_observation(self, tensordict: TensorDictBase, what: str | None = None) -> None:
        """Raise ``ValueError`` unless every observation entry has the spec's shape and dtype."""
        check_entries(
            tensordict, self.observation_spec, self.observation_keys, what or type(self).__name__
        )

    def _done_td(self, batch_shape: torch.Size) -> TensorDictBase:
        shape = (*batch_shape, 1)
        flags = {k: torch.zeros(shape, dtype=torch.bool, device=self.device) for k in _DONE_KEYS}
        return TensorDict(flags, batch_size=batch_shape)
