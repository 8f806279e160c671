"""Baseline controllers of a RAMCO run: what every RAMCO return is compared with.

A learned controller is only worth its cost if it beats controllers that learn nothing. On
AntX the alive bonus alone pays a zero-action policy about 1 per step; on Eidos a planner that
is greedy on the known reward (horizon 1) needs no model at all. :class:`RAMCOTrainer
<torchrl_ramco.trainers.ramco.RAMCOTrainer>` runs each baseline it is given for a few real
episodes before the warm-up (not added to D) and reports them next to RAMCO.

A baseline is any TensorDict policy: a callable ``td -> td`` writing ``"action"`` of shape
``(*td.batch_size, action_dim)`` from ``td["observation"]``; a planner (``reset()`` is then
called at the start of each rollout) is one too. This module holds the two trivial ones and
the forward displacement of an episode (a locomotion metric the return hides: AntX's return
mixes the alive bonus, forward speed and the control cost).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

__all__ = ["UniformPolicy", "ZeroPolicy", "forward_displacement"]


class UniformPolicy:
    """Actions drawn uniformly from the action box (the random baseline).

    Args:
        action_spec: a bounded action spec of shape ``(*env_batch, action_dim)``.
        generator: draws the actions (the global RNG is left alone).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> policy = UniformPolicy(Bounded(-1.0, 1.0, shape=(2,)), torch.Generator().manual_seed(0))
        >>> td = policy(TensorDict({"observation": torch.zeros(3, 4)}, batch_size=[3]))
        >>> td["action"].shape, bool(td["action"].abs().max() <= 1)
        (torch.Size([3, 2]), True)
    """

    def __init__(self, action_spec: Any, generator: torch.Generator | None = None) -> None:
        self.low, self.high = action_spec.space.low, action_spec.space.high
        self.action_dim = action_spec.shape[-1]
        self.generator = generator

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``"action"``: ``(*batch, action_dim)``, uniform in ``[low, high]``."""
        shape = (*tensordict.batch_size, self.action_dim)
        u = torch.rand(
            shape, generator=self.generator, device=self.low.device, dtype=self.low.dtype
        )
        return tensordict.set("action", self.low + (self.high - self.low) * u)


class ZeroPolicy:
    """The zero action at every step (on AntX: stand still and collect the alive bonus).

    Args:
        action_spec: a bounded action spec whose box contains 0.

    Raises:
        ValueError: if 0 lies outside the action box.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> policy = ZeroPolicy(Bounded(-1.0, 1.0, shape=(2,)))
        >>> policy(TensorDict({"observation": torch.ones(3, 4)}, batch_size=[3]))["action"].sum()
        tensor(0.)
    """

    def __init__(self, action_spec: Any) -> None:
        low, high = action_spec.space.low, action_spec.space.high
        if not bool(((low <= 0) & (high >= 0)).all()):
            raise ValueError("the zero action lies outside the action box")
        self.zero = torch.zeros(action_spec.shape[-1:], dtype=low.dtype, device=low.device)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``"action"``: ``(*batch, action_dim)`` zeros."""
        return tensordict.set("action", self.zero.expand(*tensordict.batch_size, -1).clone())


def forward_displacement(episodes: TensorDictBase, index: int = 0) -> torch.Tensor:
    """Forward displacement of each episode: last position minus first, in metres.

    The position is ``observation[..., index]`` (AntX: ``index=0``, the torso's x, ``qpos[0]``;
    the reward's forward term is its per-step difference over ``dt``). "Last" is the next
    observation of the episode's final step, so that the displacement covers every step.

    Args:
        episodes: rollouts of batch ``(*episodes, T)`` with ``"observation"`` and
            ``("next", "observation")``, each row one contiguous episode.
        index: observation entry holding the forward position.

    Returns:
        ``(*episodes,)`` displacements.

    Examples:
        >>> from tensordict import TensorDict
        >>> x = torch.tensor([[0.0, 0.5, 1.5]])  # one 3-step episode: 0 -> 0.5 -> 1.5 -> 2.0
        >>> nxt = torch.tensor([[0.5, 1.5, 2.0]])
        >>> td = TensorDict({"observation": x.unsqueeze(-1),
        ...                  ("next", "observation"): nxt.unsqueeze(-1)}, batch_size=[1, 3])
        >>> forward_displacement(td)
        tensor([2.])
    """
    first = episodes.get("observation")[..., 0, index]
    last = episodes.get(("next", "observation"))[..., -1, index]
    return last - first
