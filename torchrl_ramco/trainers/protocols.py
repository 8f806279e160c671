"""What :class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` needs of its warm-up agent and planner.

The trainer meets its two swappable collaborators through these ``typing.Protocol``s and
nothing else: it reads no other attribute, and it does not probe for optional ones. Any object
with these members works, whatever its class; :class:`~torchrl_ramco.warmup.base.WarmupAgent`
implements :class:`WarmupAgentProtocol` (with defaults for ``has_policy``, ``last_losses``,
``last_update_transitions`` and ``check_num_updates``), and
:class:`~torchrl_ramco.modules.planners.cvar.CVaRPlanner` implements :class:`PlannerProtocol`.
The trainer checks both when it is constructed (:func:`check_protocol`), so a missing member
fails there, by name, not in the middle of a run.

Examples:
    A planner in ten lines (one that always plans the zero action):

    >>> import torch
    >>> class ZeroPlanner:
    ...     num_fallbacks = 0
    ...     last_info = {}
    ...     def __call__(self, td):
    ...         return td.set("action", torch.zeros(*td.batch_size, 2))
    ...     def reset(self):
    ...         pass
    ...     def state_dict(self):
    ...         return {}
    ...     def load_state_dict(self, state_dict):
    ...         pass
    >>> isinstance(ZeroPlanner(), PlannerProtocol)
    True
    >>> check_protocol("planner", object(), PlannerProtocol)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    TypeError: planner must implement PlannerProtocol; object lacks __call__, last_info, ...
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

from tensordict import TensorDictBase

__all__ = ["MPCPolicyProtocol", "PlannerProtocol", "WarmupAgentProtocol", "check_protocol"]


@runtime_checkable
class PlannerProtocol(Protocol):
    """An MPC planner as the trainer drives it (one call per real step, Algorithm 1).

    Attributes:
        num_fallbacks: problems (batch rows) so far for which the planner found no finite plan
            and returned its fallback; the trainer reports the increase of each iteration.
        last_info: scalar or tensor diagnostics of the latest call (e.g. ``return_mean``,
            ``risk``, ``planning_ms``), logged as ``planner/<key>``; may be empty.
    """

    num_fallbacks: int
    last_info: Mapping[str, Any]

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``"action"`` ``(*batch, action_dim)`` for ``tensordict["observation"]``."""

    def reset(self) -> None:
        """Forget what the planner carries from step to step (called at each episode start)."""

    def state_dict(self) -> Mapping[str, Any]:
        """The planner's state for a checkpoint (``{}`` when it keeps none)."""

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> Any:
        """Restore what :meth:`state_dict` returned."""


@runtime_checkable
class MPCPolicyProtocol(Protocol):
    """A controller with an episode reset and diagnostics, as the real rollouts use them.

    Plain TorchRL policies (the random and zero baselines, any ``TensorDictModule``) have
    neither and are run as they are.
    """

    last_info: Mapping[str, Any]

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write ``"action"`` for ``tensordict["observation"]``."""

    def reset(self) -> None:
        """Forget what the controller carries from step to step (at each episode start)."""


@runtime_checkable
class WarmupAgentProtocol(Protocol):
    """A warm-up agent as the trainer drives it (paper sec. 4.2.1, Algorithm 1 first/last line).

    Attributes:
        policy: ``observation -> action`` TensorDict module within the action spec: the
            fallback action of a real step whose plan is not finite.
        has_policy: whether :attr:`policy` is a learned policy (``False``: a random agent;
            the trainer then falls back on the centre of the action box instead).
        episode_returns: returns of the episodes the agent completed in the real env, in
            order (the trainer reads the ones added by each ``collect`` / ``update``).
        last_losses: mean loss terms of the latest learning step, logged as ``warmup/<key>``.
        last_update_transitions: real transitions the latest :meth:`update` collected itself
            (an on-policy agent such as PPO), which the trainer adds to D; ``None`` if none.
    """

    has_policy: bool
    episode_returns: list[float]
    last_losses: Mapping[str, float]
    last_update_transitions: TensorDictBase | None

    @property
    def policy(self) -> Any:
        """``observation -> action`` TensorDict module (see the class docstring)."""

    def collect(self, num_frames: int, *, progress: bool = True) -> TensorDictBase:
        """Act for ``num_frames`` real steps, learning as it goes; every transition, flat."""

    def update(
        self, data: TensorDictBase, *, num_updates: int | None = None, progress: bool = True
    ) -> Mapping[str, float]:
        """Algorithm 1's last line: learn from the new real transitions of D."""

    def check_num_updates(self, num_updates: int | None) -> None:
        """Raise ``ValueError`` unless :meth:`update` accepts ``num_updates``."""

    def state_dict(self) -> Mapping[str, Any]:
        """The agent's state for a checkpoint."""

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> Any:
        """Restore what :meth:`state_dict` returned."""


def check_protocol(name: str, value: Any, protocol: type) -> None:
    """Raise ``TypeError`` naming the members of ``protocol`` that ``value`` lacks.

    Args:
        name: the argument's name, for the message.
        value: the object to check.
        protocol: a ``runtime_checkable`` Protocol of this module.
    """
    if isinstance(value, protocol):
        return
    missing = [m for m in _members(protocol) if not hasattr(value, m)]
    raise TypeError(
        f"{name} must implement {protocol.__name__}; {type(value).__name__} lacks "
        + ", ".join(missing)
    )


def _members(protocol: type) -> list[str]:
    """The public members a Protocol declares (annotations and methods), ``__call__`` included."""
    names = set(getattr(protocol, "__annotations__", {}))
    names.update(k for k, v in vars(protocol).items() if callable(v) or isinstance(v, property))
    return sorted(n for n in names if n == "__call__" or not n.startswith("_"))
