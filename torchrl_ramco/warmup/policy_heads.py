"""The deterministic policies the agents hand to the planner's warm start (paper Eq. 12).

An agent's :attr:`~torchrl_ramco.warmup.base.WarmupAgent.policy` maps ``observation ->
action`` within the action box, without exploration noise and without a graph (the planner,
``MPCPlannerBase``, has no ``no_grad`` and calls it at every real step); the model-free
baselines evaluate the same policies. They share their parameters with the agent's trained
actor: SAC's and PPO's ``TanhNormal`` median (:func:`_deterministic_policy`), DDPG's actor
squashed onto the box (:class:`_ToBox`, run through :class:`_NoGrad`).
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase


class _TanhMedianHead(nn.Module):
    """Deterministic action of a ``TanhNormal`` policy: ``low + (high - low) (tanh(loc) + 1) / 2``.

    ``tanh`` is monotone, so this is the *median* of the TanhNormal whose ``loc`` the wrapped
    network outputs (its mode has no closed form). Shares parameters with the stochastic actor.
    """

    def __init__(self, net: nn.Module, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())

    @torch.no_grad()
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        # No graph: the planner (MPCPlannerBase has no no_grad) calls this at every step.
        loc, _ = self.net(observation)
        return self.low + (self.high - self.low) * (torch.tanh(loc) + 1) / 2


def _deterministic_policy(net: nn.Module, env: EnvBase, device: torch.device) -> TensorDictModule:
    """``observation -> action`` module taking the TanhNormal median of ``net``'s ``loc``."""
    space = env.action_spec_unbatched.space
    head = _TanhMedianHead(net, space.low.to(device), space.high.to(device))
    return TensorDictModule(head, in_keys=["observation"], out_keys=["action"])


class _ToBox(nn.Module):
    """``low + (high - low) (tanh(x) + 1) / 2``: the actor's output squashed into the box."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.low + (self.high - self.low) * (torch.tanh(x) + 1) / 2


class _NoGrad(nn.Module):
    """Runs the wrapped network without a graph (the planner calls the policy every step)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    @torch.no_grad()
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation)
