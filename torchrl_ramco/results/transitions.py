"""The layout of real transitions and padded rollouts that every loop, fit and row reads.

A transition holds :data:`TRANSITION_KEYS`. Rollouts of batch ``(num_episodes, T)`` hold one
contiguous episode per row; episodes shorter than ``T`` are padded after their end and their
real steps marked by :data:`VALID_KEY` (every step is real without it).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["TRANSITION_KEYS", "VALID_KEY", "episode_lengths", "valid_mask", "valid_steps"]

#: Keys of a real transition that the loops keep (their datasets and replay buffers: everything
#: the models and agents read).
TRANSITION_KEYS: tuple = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
#: Key of the boolean ``(num_episodes, T)`` entry of padded rollouts: ``True`` at the real
#: steps of each episode (a prefix of its row), ``False`` at the padding after its end.
VALID_KEY: tuple = ("collector", "mask")


def valid_mask(rollouts: TensorDictBase) -> torch.Tensor:
    """The real steps of ``(*episodes, T)`` rollouts: their :data:`VALID_KEY`, ``(*episodes, T)``.

    Rollouts without the entry (built by hand, or all of one length) are valid everywhere.

    Examples:
        >>> from tensordict import TensorDict
        >>> valid_mask(TensorDict({}, batch_size=[2, 3])).all().item()
        True
    """
    mask = rollouts.get(VALID_KEY, None)
    if mask is None:
        return torch.ones(rollouts.batch_size, dtype=torch.bool, device=rollouts.device)
    if mask.shape != rollouts.batch_size or mask.dtype != torch.bool:
        raise ValueError(
            f"rollouts: {VALID_KEY!r} must be a bool tensor of the batch shape "
            f"{tuple(rollouts.batch_size)}, got {mask.dtype} {tuple(mask.shape)}"
        )
    return mask


def episode_lengths(rollouts: TensorDictBase) -> torch.Tensor:
    """Real steps of each episode of ``(*episodes, T)`` rollouts: long ``(*episodes,)``."""
    return valid_mask(rollouts).sum(-1)


def valid_steps(rollouts: TensorDictBase) -> TensorDictBase:
    """The real transitions of ``(*episodes, T)`` rollouts, flat ``(sum of lengths,)`` in order.

    Episode by episode, each in time order (the padding dropped); without padding this is
    ``rollouts.reshape(-1)``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"x": torch.arange(6).reshape(2, 3),
        ...                  VALID_KEY: torch.tensor([[True, True, True], [True, False, False]])},
        ...                 batch_size=[2, 3])
        >>> valid_steps(td)["x"].tolist()
        [0, 1, 2, 3]
    """
    mask = valid_mask(rollouts)
    flat = rollouts.reshape(-1)
    if bool(mask.all()):
        return flat
    return flat[mask.reshape(-1)]
