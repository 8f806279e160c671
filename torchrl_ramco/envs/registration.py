"""Gymnasium registration of Eidos and AntX, so that gymnasium and ``GymEnv`` users reach them.

Importing this module registers (idempotently):

| id | dynamics (kwargs of ``gymnasium.make`` go to its constructor) |
|---|---|
| ``torchrl_ramco/Eidos-v0`` | :class:`torchrl_ramco.envs.eidos.EidosEnv` |
| ``torchrl_ramco/AntX-v0`` | :class:`torchrl_ramco.envs.antx.AntXEnv` (imported lazily) |

Each id makes a :class:`TorchRLGymnasiumEnv`: a thin ``gymnasium.Env`` around one *unbatched*
instance of the TorchRL env, so the dynamics, seeding and truncation are the same code. The
episode limit is the env's own ``truncated`` flag (``max_episode_steps`` is not set).

How to reach the envs:

* TorchRL, directly (fastest, batched): ``EidosEnv(state_dim=100, batch_size=(256,))``.
* TorchRL through gymnasium: ``GymEnv("torchrl_ramco/Eidos-v0", state_dim=100)`` after
  ``import torchrl_ramco.envs.registration``, or without the import via gymnasium's module
  prefix: ``GymEnv("torchrl_ramco.envs.registration:torchrl_ramco/Eidos-v0")``.
* gymnasium: ``gymnasium.make("torchrl_ramco/Eidos-v0", observation_dim=5)`` after the import.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from torchrl.envs import EnvBase

EIDOS_ID = "torchrl_ramco/Eidos-v0"
ANTX_ID = "torchrl_ramco/AntX-v0"


def _numpy_dtype(dtype: torch.dtype) -> np.dtype:
    return torch.empty((), dtype=dtype).numpy().dtype


class TorchRLGymnasiumEnv(gymnasium.Env):
    """``gymnasium.Env`` view of an unbatched TorchRL env with ``"observation"``/``"action"`` keys.

    Observations are numpy arrays ``(observation_dim,)`` of the spec's dtype (float32 for Eidos);
    actions are passed on unclipped. ``reset(seed=s)`` calls ``env.set_seed(s)``, so gymnasium's
    seeding gives the same episodes as TorchRL's.

    Args:
        env: a TorchRL env with ``batch_size == ()``.

    Examples:
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> genv = TorchRLGymnasiumEnv(EidosEnv(state_dim=4, action_dim=2, hidden_dim=8))
        >>> obs, info = genv.reset(seed=0)
        >>> obs.shape, obs.dtype
        ((4,), dtype('float32'))
        >>> obs, reward, terminated, truncated, info = genv.step(genv.action_space.sample())
        >>> type(reward), terminated, truncated
        (<class 'float'>, False, False)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: EnvBase) -> None:
        if env.batch_size != torch.Size(()):
            raise ValueError(f"env must be unbatched, got batch_size={tuple(env.batch_size)}")
        self.env = env
        obs_spec = env.observation_spec["observation"]
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, shape=tuple(obs_spec.shape), dtype=_numpy_dtype(obs_spec.dtype)
        )
        action_spec = env.action_spec
        if not isinstance(action_spec, Bounded):
            raise ValueError(f"env.action_spec must be Bounded, got {type(action_spec).__name__}")
        self._action_dtype = action_spec.dtype
        self.action_space = gymnasium.spaces.Box(
            action_spec.space.low.cpu().numpy(),
            action_spec.space.high.cpu().numpy(),
            dtype=_numpy_dtype(action_spec.dtype),
        )
        self._td: TensorDictBase | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode; returns ``(observation, {})``."""
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        self._td = self.env.reset()
        return self._td["observation"].cpu().numpy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Steps once; returns ``(observation, reward, terminated, truncated, {})``."""
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td.exclude("next")
        td.set("action", torch.as_tensor(action, dtype=self._action_dtype, device=self.env.device))
        nxt = self.env.step(td).get("next")
        self._td = nxt.exclude("reward")
        return (
            nxt["observation"].cpu().numpy(),
            float(nxt["reward"].item()),
            bool(nxt["terminated"].item()),
            bool(nxt["truncated"].item()),
            {},
        )


def make_eidos(**kwargs: Any) -> TorchRLGymnasiumEnv:
    """Gymnasium entry point of ``torchrl_ramco/Eidos-v0``: kwargs go to ``EidosEnv``."""
    from torchrl_ramco.envs.eidos import EidosEnv

    return TorchRLGymnasiumEnv(EidosEnv(**kwargs))


def make_antx(**kwargs: Any) -> TorchRLGymnasiumEnv:
    """Gymnasium entry point of ``torchrl_ramco/AntX-v0``: kwargs go to ``AntXEnv``."""
    from torchrl_ramco.envs.antx import AntXEnv

    return TorchRLGymnasiumEnv(AntXEnv(**kwargs))


def register_gymnasium_envs() -> None:
    """Registers both ids with gymnasium; a no-op for ids already registered."""
    for env_id, entry_point in ((EIDOS_ID, make_eidos), (ANTX_ID, make_antx)):
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=f"{__name__}:{entry_point.__name__}")


register_gymnasium_envs()
