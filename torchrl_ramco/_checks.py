"""Argument checks shared by every constructor of the package (one home, one wording).

Each check raises :class:`ArgumentError` (a ``ValueError``) naming the argument and the value
it got, and returns the value converted to its canonical type, so a constructor can write
``self.horizon = check_int("planning_horizon", planning_horizon, minimum=1)``. Booleans are
never accepted as numbers, and strings never as anything but choices: ``alpha="0.5"`` is a
typo in a config file, not a float. Integers are any ``numbers.Integral`` (NumPy's too),
returned as ``int``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

import torch

__all__ = [
    "ArgumentError",
    "check_batch_size",
    "check_action",
    "check_bool",
    "check_choice",
    "check_device",
    "check_float",
    "check_int",
    "check_int_sequence",
    "check_optional_float",
    "check_optional_int",
]


class ArgumentError(ValueError):
    """A bad argument value, raised by the ``check_*`` functions and by constructors.

    Its message is ``name + detail``. A caller that knows the argument under another name (a
    recipe's config key, a settings field) puts its own name in front of ``detail``: the
    mapping is by ``name``, never by parsing the message.

    Attributes:
        name: the argument's name (``"num_candidates"``), dotted for an entry of a mapping.
        detail: the rest of the message (``" must be an int >= 1, got 0"``).
    """

    def __init__(self, name: str, detail: str) -> None:
        super().__init__(f"{name}{detail}")
        self.name, self.detail = name, detail

    def __reduce__(self) -> tuple[Any, ...]:  # picklable across processes (launchers)
        return type(self), (self.name, self.detail)


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_int(value: Any, minimum: int | None) -> bool:
    return (
        isinstance(value, numbers.Integral)
        and not isinstance(value, bool)
        and (minimum is None or value >= minimum)
    )


def check_int(name: str, value: Any, minimum: int | None = None) -> int:
    """An ``int`` (not a bool, not a float) ``>= minimum``.

    Examples:
        >>> check_int("num_particles", 10, minimum=1)
        10
        >>> check_int("num_particles", 0, minimum=1)
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: num_particles must be an int >= 1, got 0
    """
    if not _is_int(value, minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ArgumentError(name, f" must be an int{bound}, got {value!r}")
    return int(value)


def check_optional_int(name: str, value: Any, minimum: int | None = None) -> int | None:
    """``None`` or :func:`check_int`."""
    if value is None:
        return None
    if not _is_int(value, minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ArgumentError(name, f" must be None or an int{bound}, got {value!r}")
    return int(value)


def check_int_sequence(name: str, value: Any, minimum: int | None = None) -> tuple[int, ...]:
    """A sequence (not a string) of ints ``>= minimum``, as a tuple; it may be empty.

    Examples:
        >>> check_int_sequence("hidden_sizes", [64, 64], minimum=1)
        (64, 64)
        >>> check_int_sequence("widths", (64, 0), minimum=1)
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: widths must be a sequence of ints >= 1, got (64, 0)
    """
    items = None
    if isinstance(value, Iterable) and not isinstance(value, (str, bytes)):
        items = tuple(value)
    if items is None or not all(_is_int(v, minimum) for v in items):
        bound = "" if minimum is None else f" >= {minimum}"
        raise ArgumentError(name, f" must be a sequence of ints{bound}, got {value!r}")
    return tuple(int(v) for v in items)


def check_batch_size(value: Any, name: str = "batch_size") -> torch.Size:
    """A batch shape: an int or a sequence of ints ``>= 1`` (``()`` is unbatched).

    Examples:
        >>> check_batch_size(4), check_batch_size((2, 3)), check_batch_size(())
        (torch.Size([4]), torch.Size([2, 3]), torch.Size([]))
        >>> check_batch_size((4, 0), "b")
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: b must be an int or a sequence of ints >= 1, got (4, 0)
    """
    sizes = (value,) if _is_int(value, None) else value
    try:
        return torch.Size(check_int_sequence(name, sizes, minimum=1))
    except ArgumentError:
        raise ArgumentError(
            name, f" must be an int or a sequence of ints >= 1, got {value!r}"
        ) from None


def check_float(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite real number (int or float, or a one-element tensor) in a range.

    ``low``/``high`` are inclusive unless ``low_open``/``high_open``; ``None`` is unbounded.
    The message writes the range in interval notation.

    Examples:
        >>> check_float("alpha", 0.05, 0.0, 1.0, low_open=True)
        0.05
        >>> check_float("alpha", "0.5", 0.0, 1.0, low_open=True)
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: alpha must be a float in (0, 1], got '0.5'
    """
    if isinstance(value, torch.Tensor) and value.numel() == 1 and value.is_floating_point():
        value = float(value)
    ok = _is_real(value) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise ArgumentError(name, f" must be a float{_interval(low, high, low_open, high_open)}, "
                         f"got {value!r}")  # fmt: skip
    return float(value)


def check_optional_float(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float | None:
    """``None`` or :func:`check_float`.

    Examples:
        >>> check_optional_float("reward_snr_db", None) is None
        True
        >>> check_optional_float("reward_snr_db", float("inf"))
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: reward_snr_db must be None or a float (finite), got inf
    """
    if value is None:
        return None
    try:
        return check_float(name, value, low, high, low_open=low_open, high_open=high_open)
    except ArgumentError as err:
        raise ArgumentError(
            name, err.detail.replace(" must be a ", " must be None or a ", 1)
        ) from None


def _interval(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None and high is None:
        return " (finite)"
    if high is None:
        return f" {'>' if low_open else '>='} {_num(low)}"
    if low is None:
        return f" {'<' if high_open else '<='} {_num(high)}"
    left, right = "(" if low_open else "[", ")" if high_open else "]"
    return f" in {left}{_num(low)}, {_num(high)}{right}"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def check_bool(name: str, value: Any) -> bool:
    """A ``bool`` (``0``/``1`` and strings such as ``"false"`` are refused: ``"false"`` is true).

    Examples:
        >>> check_bool("unbiased", False)
        False
        >>> check_bool("unbiased", "false")
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: unbiased must be a bool, got 'false'
    """
    if not isinstance(value, bool):
        raise ArgumentError(name, f" must be a bool, got {value!r}")
    return value


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> Any:
    """``value`` must be one of ``choices`` (the message lists them).

    Examples:
        >>> check_choice("mode", "fixed", ("fixed", "fresh", "mean"))
        'fixed'
        >>> check_choice("mode", "fix", ("fixed", "fresh", "mean"))
        Traceback (most recent call last):
        ...
        torchrl_ramco._checks.ArgumentError: mode must be one of 'fixed', 'fresh', 'mean', got 'fix'
    """
    choices = tuple(choices)
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ArgumentError(name, f" must be one of {listed}, got {value!r}")
    return value


def check_device(device: Any, name: str = "device") -> torch.device:
    """A ``torch.device`` this machine can allocate on (``None``: CPU).

    Every component with a ``device`` argument (envs, model envs, planners) calls this, so a
    missing CUDA build or device gives one message, before any work.

    Raises:
        ValueError: for a malformed device, or one this machine lacks (e.g. ``"cuda"`` on a
            CPU-only build).

    Examples:
        >>> check_device("cpu")
        device(type='cpu')
    """
    if device is None:
        return torch.device("cpu")
    try:
        device = torch.device(device)
        torch.empty(0, device=device)
    except (RuntimeError, TypeError, AssertionError) as err:
        raise ArgumentError(name, f" {device!r} is not usable here: {err}") from err
    return device


def check_entries(
    tensordict: Any, spec: Any, keys: Iterable[Any], what: str, finite: bool = False
) -> None:
    """Every ``key`` of ``spec`` is in ``tensordict`` with the spec's trailing shape and dtype.

    The planners and model envs call this on observations before any model step, so a wrong
    input names the entry and what was expected instead of failing inside a matmul.

    Args:
        tensordict: the input (any batch size).
        spec: a ``Composite`` spec holding ``keys`` (unbatched leaves).
        keys: the entries to check, e.g. ``env.observation_keys``.
        what: who needs them, for the message (e.g. ``"CVaRPlanner"``).
        finite: also require every floating entry to be finite (no NaN or infinity).

    Raises:
        ValueError: naming the entry, the expected ``(*batch, ...)`` shape and dtype, and what
            was found; with ``finite``, naming a non-finite entry and how many values are.
    """
    present = tensordict.keys(True, True)
    for key in keys:
        leaf = spec[key]
        want = tuple(leaf.shape[len(spec.shape) :])
        expected = f"shape (*batch, {', '.join(map(str, want))}) and dtype {leaf.dtype}"
        if key not in present:
            raise ValueError(f"{what} needs the observation {key!r} with {expected}; the "
                             f"tensordict has keys {sorted(map(str, present))}")  # fmt: skip
        value = tensordict.get(key)
        shape = tuple(value.shape)
        if (
            shape[len(shape) - len(want) :] != want
            or len(shape) < len(want)
            or (value.dtype != leaf.dtype)
        ):
            raise ValueError(f"{what}: observation {key!r} must have {expected}, got shape "
                             f"{shape} and dtype {value.dtype}")  # fmt: skip
        if finite and value.is_floating_point():
            bad = int((~torch.isfinite(value)).sum())
            if bad:
                raise ValueError(f"{what}: observation {key!r} has {bad} non-finite value(s) "
                                 f"(NaN or infinity) of {value.numel()}")  # fmt: skip


def check_action(action: Any, shape: Sequence[int], what: str) -> torch.Tensor:
    """An env's incoming action: a floating tensor of exactly ``shape``, every value finite.

    Every env of the package calls this first in ``_step``, so a wrong action names itself
    instead of failing in a matmul or being copied, as NaN, into a simulator.

    Args:
        action: the ``"action"`` entry given to ``step``.
        shape: the expected shape, ``(*batch_size, action_dim)``.
        what: the env, for the message (e.g. ``"AntXEnv"``).

    Returns:
        ``action`` unchanged.

    Raises:
        ValueError: naming the action, the expected shape and what was found.

    Examples:
        >>> check_action(torch.zeros(2, 3), (2, 3), "MyEnv").shape
        torch.Size([2, 3])
        >>> check_action(torch.zeros(3), (2, 3), "MyEnv")
        Traceback (most recent call last):
        ...
        ValueError: MyEnv.step: the action must have shape (2, 3) (batch_size + (action_dim,)), got shape (3,)
    """  # noqa: E501
    want = tuple(int(n) for n in shape)
    if not isinstance(action, torch.Tensor):
        raise ValueError(f"{what}.step: the action must be a tensor of shape {want}, got "
                         f"{type(action).__name__}")  # fmt: skip
    if tuple(action.shape) != want:
        raise ValueError(f"{what}.step: the action must have shape {want} (batch_size + "
                         f"(action_dim,)), got shape {tuple(action.shape)}")  # fmt: skip
    if not action.is_floating_point():
        raise ValueError(f"{what}.step: the action must be a floating-point tensor of shape "
                         f"{want}, got dtype {action.dtype}")  # fmt: skip
    bad = int((~torch.isfinite(action)).sum())
    if bad:
        raise ValueError(f"{what}.step: the action of shape {want} has {bad} non-finite "
                         f"value(s) (NaN or infinity)")  # fmt: skip
    return action
