"""Hand-written toy model envs for the planner tests, unrelated to ``DropoutModelEnv``.

* :class:`TwoArmedRiskEnv` -- a batch-unlocked ``EnvBase``: action < 0 pulls the *safe* arm
  (reward ``safe_mean`` + tiny noise), action >= 0 the *risky* arm (higher mean, large noise).
  Every row of the tensordict draws its own noise, so the particles of one candidate disagree.
* :class:`PointMassModelEnv` -- a ``ModelBasedEnvBase`` whose world model is a deterministic
  2-D single integrator ``p' = p + dt * a`` with reward ``-||p'||`` (goal at the origin).
* :class:`DoneTrapEnv` -- action >= 0 pays 2 and ends the episode, after which the env keeps
  emitting (bogus) reward 10; action < 0 pays 1 per step forever. Only a planner that masks
  rewards after ``done`` prefers the negative action over a horizon of 3.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.model_based import ModelBasedEnvBase


class _UnlockedEnv(EnvBase):
    """Batch-unlocked env with a 1-D observation, a box action and no partial resets."""

    @classmethod
    def __new__(cls, *args, **kwargs):
        return super().__new__(cls, *args, _batch_locked=False, **kwargs)

    def _make_specs(self, obs_dim: int, action_dim: int) -> None:
        self.observation_spec = Composite(observation=Unbounded((obs_dim,)))
        self.state_spec = Composite(observation=Unbounded((obs_dim,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(action_dim,))
        self.reward_spec = Unbounded((1,))

    # Imagined rollouts must not be reset mid-horizon (as torchrl's DreamerEnv does).
    def any_done(self, tensordict: TensorDictBase) -> bool:
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        shape = tensordict.batch_size if tensordict is not None else self.batch_size
        obs = torch.zeros(*shape, *self.observation_spec["observation"].shape)
        if tensordict is not None and "observation" in tensordict.keys():
            obs = tensordict.get("observation").clone()
        done = torch.zeros(*shape, 1, dtype=torch.bool)
        return TensorDict(
            {"observation": obs, "done": done, "terminated": done.clone()}, batch_size=shape
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.generator.manual_seed(seed)


class TwoArmedRiskEnv(_UnlockedEnv):
    """A two-armed bandit with per-row noise; the observation never changes.

    Args:
        safe_mean: mean reward of the safe arm (action < 0).
        risky_mean: mean reward of the risky arm (action >= 0); higher than ``safe_mean``
            in the classic setting, lower in the winner's-curse test.
        safe_std: noise of the safe arm.
        risky_std: noise of the risky arm.
        seed: seed of the env's own generator (used for the reward noise).
    """

    def __init__(
        self,
        safe_mean: float = 0.0,
        risky_mean: float = 1.0,
        safe_std: float = 0.01,
        risky_std: float = 2.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self._make_specs(obs_dim=1, action_dim=1)
        self.safe_mean, self.risky_mean = safe_mean, risky_mean
        self.safe_std, self.risky_std = safe_std, risky_std
        self.generator = torch.Generator().manual_seed(seed)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        noise = torch.randn(action.shape, generator=self.generator)
        risky = action >= 0
        reward = torch.where(
            risky,
            self.risky_mean + self.risky_std * noise,
            self.safe_mean + self.safe_std * noise,
        )
        done = torch.zeros(*tensordict.batch_size, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": tensordict.get("observation").clone(),
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
            },
            batch_size=tensordict.batch_size,
        )


class DoneTrapEnv(_UnlockedEnv):
    """Action >= 0: reward 2 then ``done`` (and bogus reward 10 afterwards); else 1 per step.

    The observation is ``[has_ended]``; once ended, the env stays ended.
    """

    def __init__(self) -> None:
        super().__init__()
        self._make_specs(obs_dim=1, action_dim=1)
        self.generator = torch.Generator()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        ended = tensordict.get("observation") > 0.5
        trap = tensordict.get("action") >= 0
        reward = torch.where(ended, 10.0, torch.where(trap, 2.0, 1.0))
        ended_next = ended | trap
        return TensorDict(
            {
                "observation": ended_next.float(),
                "reward": reward,
                "done": ended_next,
                "terminated": ended_next.clone(),
            },
            batch_size=tensordict.batch_size,
        )


class _PointMassDynamics(nn.Module):
    def __init__(self, dt: float) -> None:
        super().__init__()
        self.dt = dt

    def forward(self, observation: torch.Tensor, action: torch.Tensor):
        next_obs = observation + self.dt * action.clamp(-1.0, 1.0)
        reward = -next_obs.norm(dim=-1, keepdim=True)
        done = torch.zeros_like(reward, dtype=torch.bool)
        return next_obs, reward, done, done.clone()


class PointMassModelEnv(ModelBasedEnvBase):
    """A 2-D point mass ``p' = p + dt * a`` with reward ``-||p'||`` (a hand-written model env).

    Args:
        dt: integration step.
        start: initial position, shape ``(2,)``.
    """

    def __init__(self, dt: float = 0.2, start: tuple[float, float] = (1.0, -1.0)) -> None:
        world_model = TensorDictModule(
            _PointMassDynamics(dt),
            in_keys=["observation", "action"],
            out_keys=["observation", "reward", "done", "terminated"],
        )
        super().__init__(world_model)
        self.observation_spec = Composite(observation=Unbounded((2,)))
        self.state_spec = Composite(observation=Unbounded((2,)))
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,))
        self.reward_spec = Unbounded((1,))
        self.start = torch.tensor(start)

    def any_done(self, tensordict: TensorDictBase) -> bool:
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        shape = tensordict.batch_size if tensordict is not None else self.batch_size
        if tensordict is not None and "observation" in tensordict.keys():
            obs = tensordict.get("observation").clone()
        else:
            obs = self.start.expand(*shape, 2).clone()
        done = torch.zeros(*shape, 1, dtype=torch.bool)
        return TensorDict(
            {"observation": obs, "done": done, "terminated": done.clone()}, batch_size=shape
        )
