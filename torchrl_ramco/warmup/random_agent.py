"""Random warm-up agent: uniform actions in the action spec (paper sec. 4.2.1, "random policy")."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.envs import EnvBase

from torchrl_ramco.warmup.base import WARMUP_AGENTS, WarmupAgent

__all__ = ["RandomWarmup", "UniformRandomPolicy"]


class UniformRandomPolicy(TensorDictModuleBase):
    """Writes ``"action"`` drawn uniformly in ``[low, high]`` of a ``Bounded`` spec.

    Not deterministic: it draws from its own ``generator`` at every call. The action has shape
    ``(*td.batch_size, action_dim)``, so it works for any leading batch dims.

    Args:
        low: lower bound, shape ``(action_dim,)``.
        high: upper bound, shape ``(action_dim,)``.
        generator: CPU generator the actions are drawn from.

    Examples:
        >>> from tensordict import TensorDict
        >>> g = torch.Generator().manual_seed(0)
        >>> pi = UniformRandomPolicy(-torch.ones(2), torch.ones(2), generator=g)
        >>> td = pi(TensorDict({"observation": torch.zeros(5, 3)}, [5]))
        >>> td["action"].shape, bool(td["action"].abs().max() <= 1)
        (torch.Size([5, 2]), True)
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, low: torch.Tensor, high: torch.Tensor, *, generator: torch.Generator):
        super().__init__()
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())
        self.generator = generator

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``"action"`` of shape ``(*tensordict.batch_size, action_dim)``."""
        shape = (*tensordict.batch_size, self.low.shape[-1])
        u = torch.rand(shape, generator=self.generator, dtype=self.low.dtype)
        action = self.low + (self.high - self.low) * u.to(self.low.device)
        return tensordict.set("action", action)


@WARMUP_AGENTS.register("random")
class RandomWarmup(WarmupAgent):
    """Collects D with TorchRL's uniform ``RandomPolicy``; learns nothing.

    ``policy`` is a :class:`UniformRandomPolicy` with its own generator (not deterministic), and
    ``has_policy`` is False: the planner initialises CMA-ES arbitrarily, as the paper does for
    a random warm-up (sec. 4.3, before Eq. 12). ``update`` is a no-op.

    Args:
        env: the real environment.
        frames_per_batch: frames per collector batch (only the progress-bar granularity here).
        device: device of the returned data.
        generator: CPU generator of the agent's randomness.
        seed: seeds the env and the default generator.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> agent = RandomWarmup(GymEnv("Pendulum-v1"), seed=0)
        >>> data = agent.collect(200, progress=False)
        >>> data.batch_size, agent.episode_returns.__len__(), agent.has_policy
        (torch.Size([200]), 1, False)
    """

    has_policy = False

    def __init__(
        self,
        env: EnvBase,
        *,
        frames_per_batch: int = 1000,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(
            env, frames_per_batch=frames_per_batch, device=device, generator=generator, seed=seed
        )
        self._policy_generator = torch.Generator().manual_seed(
            int(torch.randint(0, 2**62, (), generator=self.generator))
        )
        space = env.action_spec_unbatched.space
        self._policy = UniformRandomPolicy(
            space.low.to(self.device), space.high.to(self.device), generator=self._policy_generator
        )

    @property
    def policy(self) -> TensorDictModule:
        """Uniform-random ``observation -> action`` policy (not deterministic)."""
        return self._policy

    def _collector_policy(self) -> None:
        return None

    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> dict[str, float]:
        """No-op: a random policy has nothing to learn. Returns ``{"real_frames": 0.0}``."""
        self.last_update_transitions = None
        return {"real_frames": 0.0}

    def _extra_state_dict(self) -> dict[str, Any]:
        return {"policy_generator": self._policy_generator.get_state()}

    def _load_extra_state_dict(self, state: dict[str, Any]) -> None:
        self._policy_generator.set_state(state["policy_generator"])
