"""Saving and loading a module from its constructor arguments (``config()``) and ``state_dict``.

Shared by :class:`~torchrl_ramco.modules.world_model.DropoutWorldModel` and
:class:`~torchrl_ramco.modules.ensemble.GaussianEnsembleWorldModel`.
"""

from __future__ import annotations

from typing import Any, TypeVar

import torch

__all__ = ["ConfigPersistence"]

_Self = TypeVar("_Self", bound="ConfigPersistence")


class ConfigPersistence:
    """Mixin for an ``nn.Module`` rebuilt by ``cls(**config(), device=...)``.

    The module implements :meth:`config` (its constructor arguments, no ``device``); the mixin
    gives :meth:`save`, :meth:`load` and an :meth:`extra_repr` listing that config. List it
    before ``nn.Module`` in the bases so that its ``extra_repr`` wins.
    """

    def config(self) -> dict[str, Any]:
        """Constructor arguments, enough to rebuild the module before ``load_state_dict``."""
        raise NotImplementedError(f"{type(self).__name__} must implement config()")

    def save(self, path: str) -> None:
        """Saves :meth:`config` and the ``state_dict`` (parameters and buffers) to ``path``."""
        torch.save({"config": self.config(), "state_dict": self.state_dict()}, path)

    @classmethod
    def load(cls: type[_Self], path: str, map_location: torch.device | str | None = None) -> _Self:
        """Rebuilds a module written by :meth:`save`, on ``map_location`` (``None``: the CPU).

        Loaded with ``weights_only=True``: the config must hold plain values (ints, floats,
        strings, tuples, ``torch.dtype``).
        """
        data = torch.load(path, map_location=map_location, weights_only=True)
        module = cls(**data["config"], device=map_location)
        module.load_state_dict(data["state_dict"])
        return module

    def extra_repr(self) -> str:
        """Constructor arguments shown by ``repr``."""
        return ", ".join(f"{k}={v!r}" for k, v in self.config().items())
