"""What a run shares with every other run: :class:`RunContext`, and the errors of its checks.

The labels of a run's result rows (algorithm, env, seed), the baseline controllers it is
compared with, the per-episode metrics (forward metres, hazard steps), the generators it
checkpoints, a logger, a checkpoint file and a progress flag arrive in one
:class:`RunContext`; the loop's own settings in one settings dataclass
(:mod:`~torchrl_ramco.trainers.settings`). Every check of either raises a
:class:`SettingsError` that names the field, so that a caller maps it to its own name for the
field (a recipe: the config key).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

from torchrl_ramco._checks import ArgumentError, check_int, check_optional_int
from torchrl_ramco.results.episode_log import EpisodeFn

__all__ = ["Controller", "RunContext", "SettingsError", "check_label", "checked"]

#: A baseline controller: a TensorDict policy ``td -> td`` writing ``"action"`` (a planner is
#: one; its ``reset()`` is called at the start of each rollout).
Controller = Callable[[TensorDictBase], TensorDictBase]


class SettingsError(ArgumentError):
    """A bad value of a run's context or settings (an :class:`ArgumentError` on a field).

    Attributes:
        field: the field's name, dotted for an entry of a mapping field (``fit.epochs``); the
            same as ``name``.
        detail: the message after the name (``" must be an int >= 1, got 0"``), so that a
            caller can put its own name for the field in front.
    """

    @property
    def field(self) -> str:
        """The field's name (``name``)."""
        return self.name


def checked(field: str, check: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``check(field, *args, **kwargs)``, raising a :class:`SettingsError` on ``field``.

    ``check`` is one of the package's ``check_*`` functions (or any callable raising an
    :class:`ArgumentError` for ``field``); any other ``ValueError`` is put after the field's
    name.
    """
    try:
        return check(field, *args, **kwargs)
    except SettingsError:
        raise
    except ArgumentError as err:
        if err.name.startswith(field):  # the field, or an entry of it ("schedule[1] (max)")
            raise SettingsError(field, err.name[len(field) :] + err.detail) from None
        raise SettingsError(field, f": {err}") from None
    except ValueError as err:
        raise SettingsError(field, f": {err}") from None


def check_label(name: str, value: Any, optional: bool = True) -> str | None:
    """A result rows' label: a non-empty string (or ``None`` where ``optional``)."""
    if (value is None and optional) or (isinstance(value, str) and value):
        return value
    what = "None or a non-empty string" if optional else "a non-empty string"
    raise ArgumentError(name, f" must be {what}, got {value!r}")


@dataclass
class RunContext:
    """What a run shares with every other run, whatever its loop: labels, baselines, I/O.

    Attributes:
        algorithm: the run's name in its result rows (``ramco``, ``pets``, ``mbpo``, ``sac``,
            ...); ``None``: the loop's own (``RAMCOTrainer``: ``ramco``).
        env_name: the env's name in the result rows, or ``None``.
        seed: the run's seed in the result rows, or ``None`` (nothing is seeded by it).
        baselines: the baseline controllers by name (:data:`Controller`), run before any
            training step and recorded as ``"eval"`` rows under their names (so no name may
            be the run's algorithm); ``None``: the loop's default (``RAMCOTrainer``: uniform
            random actions; the streamed loops: none).
        baseline_episodes: real episodes of each baseline, ``>= 0`` (0 runs none).
        max_episode_steps: the cap of every real episode the loop runs itself (baselines,
            controlled rollouts, evaluations), ``>= 1``; ``None``: the env's ``max_steps``.
        forward_displacement: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` forward metres
            (e.g. :func:`~torchrl_ramco.trainers.baselines.forward_displacement` on AntX), the
            ``forward_m`` of every row; ``None``: NaN.
        hazard_steps: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state
            lies in the env's hazard region (``EidosEnv.hazard_steps``), the ``hazard_steps``
            of every row; ``None``: NaN.
        flip_steps: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state
            has the robot flipped (``AntXEnv.flip_steps``), the ``flip_steps`` of every row;
            ``None``: NaN.
        generators: every generator the run's components sample from, by name: their states
            are checkpointed.
        logger: a TorchRL logger, or ``None``.
        extra_state: ``() -> picklable`` stored as ``state["extra"]`` in every checkpoint (a
            recipe's process-global RNG states); never restored by the loop.
        checkpoint_path: where checkpoints are written atomically, or ``None`` for none.
        progress: show tqdm bars.

    Raises:
        SettingsError: naming the field.
    """

    algorithm: str | None = None
    env_name: str | None = None
    seed: int | None = None
    baselines: Mapping[str, Controller] | None = None
    baseline_episodes: int = 2
    max_episode_steps: int | None = None
    forward_displacement: EpisodeFn | None = None
    hazard_steps: EpisodeFn | None = None
    flip_steps: EpisodeFn | None = None
    generators: Mapping[str, torch.Generator] = field(default_factory=dict)
    logger: Logger | None = None
    extra_state: Callable[[], Any] | None = None
    checkpoint_path: str | os.PathLike | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        self.algorithm = checked("algorithm", check_label, self.algorithm)
        self.env_name = checked("env_name", check_label, self.env_name)
        self.seed = checked("seed", check_optional_int, self.seed)
        self.baseline_episodes = checked(
            "baseline_episodes", check_int, self.baseline_episodes, minimum=0
        )
        self.max_episode_steps = checked(
            "max_episode_steps", check_optional_int, self.max_episode_steps, minimum=1
        )
        if self.baselines is not None:
            self.baselines = dict(self.baselines)
            self.check_baseline_names(self.algorithm)
        self.generators = dict(self.generators)
        if self.checkpoint_path is not None:
            self.checkpoint_path = Path(self.checkpoint_path)

    def check_baseline_names(self, algorithm: str | None) -> None:
        """Refuse a baseline name that is empty, not a string or ``algorithm``."""
        for name in self.baselines or {}:
            if not isinstance(name, str) or not name or name == algorithm:
                raise SettingsError(
                    "baselines",
                    f": names must be non-empty strings other than the algorithm's "
                    f"({algorithm!r}), got {name!r}",
                )

    def named(self, algorithm: str) -> RunContext:
        """This context with ``algorithm`` where it has none (a loop's default name)."""
        return self if self.algorithm is not None else replace(self, algorithm=algorithm)
