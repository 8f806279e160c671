"""Name registries: the one place where a string in a config becomes a class or a factory.

Every extension point with string aliases (envs, warm-up agents, optimisers, risk measures,
planners) owns one :class:`Registry`. Registering is explicit, next to the class
(``@OPTIMIZERS.register("cmaes")``), so a base module never imports its subclasses, and an
unknown name raises a ``ValueError`` that lists the valid ones.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """A named mapping from aliases to classes or factories.

    Args:
        kind: what the entries are, for messages (e.g. ``"optimizer"``).

    Examples:
        >>> SHAPES = Registry("shape")
        >>> @SHAPES.register("square")
        ... class Square:
        ...     def __init__(self, side=1.0):
        ...         self.side = side
        >>> SHAPES.build("square", side=2.0).side
        2.0
        >>> SHAPES.get("circle")
        Traceback (most recent call last):
        ...
        ValueError: unknown shape 'circle': valid choices are 'square'
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T | None = None) -> Any:
        """Register ``entry`` under ``name``; without ``entry``, a decorator.

        Raises:
            ValueError: if ``name`` is taken by another entry.
        """

        def add(obj: T) -> T:
            if not isinstance(name, str) or not name:
                raise ValueError(f"{self.kind} names must be non-empty strings, got {name!r}")
            if name in self._entries and self._entries[name] is not obj:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            self._entries[name] = obj
            return obj

        return add if entry is None else add(entry)

    def get(self, name: str) -> T:
        """The entry registered under ``name``; a ``ValueError`` listing the choices if none."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ValueError(
                f"unknown {self.kind} {name!r}: valid choices are {self.choices_text()}"
            ) from None

    def build(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Call the entry registered under ``name`` with ``args`` and ``kwargs``."""
        factory: Callable[..., Any] = self.get(name)  # type: ignore[assignment]
        return factory(*args, **kwargs)

    def names(self) -> tuple[str, ...]:
        """Registered names, in registration order."""
        return tuple(self._entries)

    def choices_text(self) -> str:
        """The names as ``'a', 'b', 'c'`` for error messages."""
        return ", ".join(repr(n) for n in self._entries)

    def name_of(self, entry: Any) -> str | None:
        """The name ``entry`` (or its class) is registered under, else ``None``."""
        for name, obj in self._entries.items():
            if obj is entry or obj is type(entry):
                return name
        return None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, [{self.choices_text()}])"
