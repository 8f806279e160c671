"""Oracle model envs: the true dynamics of a real env behind the model-env interface.

A planner that rolls out on an oracle env plans with a perfect model, so its score is the upper
bound of every learned model at the same planner budget ("the planner on the true dynamics"),
and the gap between the two is the model's share of the error. The oracles are batch-unlocked
model envs (``batch_size=()``) like :class:`~torchrl_ramco.envs.model_based.DropoutModelEnv`:
each row of a tensordict is one imagined particle, started from its ``"observation"``. They
never emit ``done`` and never reset mid-horizon (``any_done``/``maybe_reset`` are no-ops).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_ramco.envs.eidos import EidosEnv

_DONE_KEYS = ("done", "terminated", "truncated")


class _OracleEnvBase(ModelBasedEnvBase):
    """Specs from a real env, reset from a given observation, no ``done`` (shared by oracles).

    Subclasses implement :meth:`_next` ``(observation, action) -> (next_observation, reward)``.
    """

    def __init__(self, env: EnvBase, dynamics: nn.Module) -> None:
        super().__init__(dynamics, device=env.device, batch_size=torch.Size(()))
        index = (0,) * len(env.batch_size)
        obs_spec = env.observation_spec["observation"]
        act_spec = env.full_action_spec[env.action_key]
        if index:
            obs_spec, act_spec = obs_spec[index], act_spec[index]
        self.observation_spec = Composite(observation=obs_spec.clone(), shape=())
        self.action_spec = act_spec.clone()
        self.reward_spec = Unbounded((1,), dtype=obs_spec.dtype, device=self.device)
        flag = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.full_done_spec = Composite({k: flag.clone() for k in _DONE_KEYS}, shape=())

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """Always ``False``: imagined rollouts never terminate."""
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """No-op: imagined rollouts need no partial resets."""
        return tensordict

    def _flags(self, batch_shape: torch.Size) -> dict[str, torch.Tensor]:
        zeros = torch.zeros((*batch_shape, 1), dtype=torch.bool, device=self.device)
        return {k: zeros.clone() for k in _DONE_KEYS}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is None or "observation" not in tensordict.keys():
            raise ValueError(
                f"{type(self).__name__}.reset needs a tensordict with an 'observation' entry: "
                "imagined rollouts start from a real state"
            )
        obs = tensordict.get("observation")
        out = {"observation": obs.to(self.observation_spec["observation"].dtype)}
        return TensorDict(
            {**out, **self._flags(tensordict.batch_size)},
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        next_obs, reward = self._next(obs, tensordict.get(self.action_key))
        dtype = self.observation_spec["observation"].dtype
        return TensorDict(
            {
                "observation": next_obs.to(dtype),
                "reward": reward.to(self.reward_spec.dtype),
                **self._flags(tensordict.batch_size),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    def _next(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _set_seed(self, seed: int | None) -> None:
        """Oracles are deterministic: nothing to seed."""


class EidosOracleEnv(_OracleEnvBase):
    """The Eidos world's own networks as a batch-unlocked model env (paper sec. 5.2).

    Each row's observation is taken as the (permuted) state, stepped through the world's
    dynamics network and observed again; the reward is the world's reward network. Noise-free:
    with the default 60 dB observation noise the real env observes ``s + noise``, and the oracle
    plans from that noisy observation as if it were the state (as ``EidosEnv.reward_fn`` does).
    It needs every state dim observed (``observation_dim == state_dim``): in a POMDP the next
    state depends on dims the observation does not show.

    Args:
        env: the real :class:`~torchrl_ramco.envs.eidos.EidosEnv` (its world, specs and
            device; any batch size).

    Raises:
        ValueError: for a partially observed Eidos.

    Examples:
        >>> env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=8, observation_snr_db=None)
        >>> oracle = EidosOracleEnv(env)
        >>> td = env.reset()
        >>> real = env.step(td.set("action", torch.full((2,), 0.5)))["next"]
        >>> start = oracle.reset(td.select("observation").expand(3))
        >>> imagined = oracle.step(start.set("action", torch.full((3, 2), 0.5)))["next"]
        >>> torch.allclose(imagined["observation"][0], real["observation"], atol=1e-6)
        True
        >>> torch.allclose(imagined["reward"][0], real["reward"], atol=1e-6)
        True
    """

    def __init__(self, env: EidosEnv) -> None:
        if not isinstance(env, EidosEnv):
            raise ValueError(f"env must be an EidosEnv, got {type(env).__name__}")
        if env.observation_dim != env.state_dim:
            raise ValueError(
                f"EidosOracleEnv needs every state dim observed, got observation_dim="
                f"{env.observation_dim} < state_dim={env.state_dim} (a POMDP)"
            )
        super().__init__(env, env.world)

    def _next(
        self, observation: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        world = self.world_model
        state = world.unobserve(observation.to(world.dynamics_w1.dtype))
        next_state, reward = world.step(state, action.to(state.dtype).clamp(-1.0, 1.0))
        return world.observe(next_state), reward
