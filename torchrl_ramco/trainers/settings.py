"""The loops' settings: one dataclass per loop, checked when it is built, errors naming the field.

A loop takes its components, one settings object and a
:class:`~torchrl_ramco.trainers.context.RunContext`. Building the settings checks every value and
builds nothing else, so a caller that must refuse a bad value before it creates anything (a
recipe: its run folder and logger) builds them first; a bad value raises a
:class:`~torchrl_ramco.trainers.context.SettingsError` whose ``field`` is the dataclass field
(dotted for an entry of ``fit`` or ``validation``: ``fit.epochs``).

The length of a RAMCO run is ``num_iterations`` iterations, or a real-step budget
``total_frames`` (the paper compares algorithms at equal real steps, e.g. 8e4), or both (it
stops at the first reached). The budget is checked between iterations, which are never cut: the
last one runs its C episodes to the end, so a run ends with ``real_steps >= total_frames``,
overshooting by at most one iteration's real steps.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from torchrl_ramco._checks import check_float, check_int, check_optional_int
from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.validation import multi_step_validation
from torchrl_ramco.trainers.branched_rollouts import check_schedule
from torchrl_ramco.trainers.context import SettingsError, checked

__all__ = ["MBPOSettings", "ModelFreeSettings", "RAMCOSettings", "check_fit", "check_kwargs"]

# Arguments the loops pass themselves, so a caller's fit / validation entries may not set them.
FIT_RESERVED = ("model", "data", "optimizer", "generator", "progress", "aggregated_from")
VALIDATION_RESERVED = ("model", "trajectories", "generator")


def check_kwargs(
    name: str, kwargs: Mapping[str, Any] | None, fn: Callable[..., Any], reserved: Sequence[str]
) -> dict[str, Any]:
    """``kwargs`` of ``fn`` as a dict; a name ``fn`` does not take (or ``reserved``) raises."""
    if kwargs is not None and not isinstance(kwargs, Mapping):
        raise SettingsError(name, f" must be a mapping, got {type(kwargs).__name__}")
    kwargs = dict(kwargs or {})
    allowed = set(inspect.signature(fn).parameters) - set(reserved)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise SettingsError(name, f": unknown keys {unknown}; allowed: {sorted(allowed)}")
    return kwargs


def check_fit(fit: Mapping[str, Any] | None, what: str) -> dict[str, Any]:
    """The keyword arguments of :func:`~torchrl_ramco.fitting.fit.fit_world_model` of a loop.

    ``epochs`` (``>= 1``) is required: the model epochs per ``what`` (iteration, refit).
    """
    out = check_kwargs("fit", fit, fit_world_model, FIT_RESERVED)
    if "epochs" not in out:
        raise SettingsError("fit", f" must set 'epochs' (model epochs per {what})")
    out["epochs"] = checked("fit.epochs", check_int, out["epochs"], minimum=1)
    return out


@dataclass(kw_only=True)
class RAMCOSettings:
    """The settings of :class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` (Algorithm 1).

    Attributes:
        warmup_frames: real transitions collected by the warm-up agent, ``>= 1`` (paper: 2e4
            on AntX, the original code 6e4 on Eidos; PETS: one episode).
        num_iterations: iterations I of Algorithm 1, ``>= 1``, or ``None`` (unbounded:
            ``total_frames`` ends the run).
        total_frames: the real-step budget (transitions in D, warm-up included),
            ``>= warmup_frames``, or ``None``; at least one of the two is required (module
            docstring).
        rollouts_per_iteration: C, real controlled episodes per iteration, ``>= 1``
            (original: 2; PETS: 1).
        policy_updates: ``num_updates`` passed to the warm-up agent's ``update`` after each
            iteration: ``None`` (the agent's default) or ``>= 0`` (``0``: frozen); whether the
            agent takes it is :meth:`check_agent`'s.
        exploration_noise: std of the Gaussian noise added to every planned action of the
            controlled rollouts (then projected onto the box), ``>= 0``; ``0`` (the paper):
            the planner's action as it is.
        fit: keyword arguments of :func:`~torchrl_ramco.fitting.fit.fit_world_model`;
            ``epochs`` (``>= 1``, per iteration) is required, unknown names raise.
        validation: keyword arguments of :func:`~torchrl_ramco.fitting.validation.
            multi_step_validation` (``horizons``, ``num_samples``).

    Raises:
        SettingsError: naming the field.
    """

    warmup_frames: int
    num_iterations: int | None = None
    total_frames: int | None = None
    rollouts_per_iteration: int = 2
    policy_updates: int | None = None
    exploration_noise: float = 0.0
    fit: Mapping[str, Any]
    validation: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.warmup_frames = checked("warmup_frames", check_int, self.warmup_frames, minimum=1)
        self.num_iterations = checked(
            "num_iterations", check_optional_int, self.num_iterations, minimum=1
        )
        self.total_frames = checked(
            "total_frames", check_optional_int, self.total_frames, minimum=1
        )
        self.rollouts_per_iteration = checked(
            "rollouts_per_iteration", check_int, self.rollouts_per_iteration, minimum=1
        )
        self.policy_updates = checked(
            "policy_updates", check_optional_int, self.policy_updates, minimum=0
        )
        self.exploration_noise = checked(
            "exploration_noise", check_float, self.exploration_noise, 0.0
        )
        if self.num_iterations is None and self.total_frames is None:
            raise SettingsError(
                "num_iterations", " and total_frames are both None: give at least one"
            )
        if self.total_frames is not None and self.total_frames < self.warmup_frames:
            raise SettingsError(
                "total_frames",
                f" must be >= warmup_frames ({self.warmup_frames}), got {self.total_frames}",
            )
        self.fit = check_fit(self.fit, "iteration")
        self.validation = check_kwargs(
            "validation", self.validation, multi_step_validation, VALIDATION_RESERVED
        )

    def check_agent(self, agent: Any) -> None:
        """Whether ``agent`` takes :attr:`policy_updates` (PPO's update takes only None or 0).

        Raises:
            SettingsError: naming ``policy_updates``.
        """
        try:
            agent.check_num_updates(self.policy_updates)
        except ValueError as err:
            raise SettingsError("policy_updates", f": {err}") from None


@dataclass(kw_only=True)
class MBPOSettings:
    """The settings of :class:`~torchrl_ramco.trainers.mbpo.MBPOTrainer` (Janner et al. 2019).

    Attributes:
        total_frames: real steps of the run, ``>= 1``.
        model_train_freq: real steps between model refits (paper 250).
        rollout_freq: real steps between two batches of branched rollouts; ``None``:
            ``model_train_freq`` (MBPO's code).
        model_rollouts_per_step: rollouts per real step (paper 400: 1e5 per 250 steps).
        rollout_length: model steps per rollout without a schedule (paper default 1).
        rollout_schedule: ``None`` or ``(min_epoch, max_epoch, min_length, max_length)``: the
            rollout length grows linearly from ``min_length`` at ``min_epoch`` to
            ``max_length`` at ``max_epoch``.
        epoch_length: real steps per epoch (paper 1000).
        retain_epochs: epochs of rollouts ``D_model`` keeps (MBPO's ``model_retain_epochs``).
        updates_per_step: SAC gradient steps per real step (paper 20).
        real_ratio: fraction of real rows in each SAC minibatch, in ``[0, 1]`` (paper 0.05).
        fit: keyword arguments of :func:`~torchrl_ramco.fitting.fit.fit_world_model`;
            ``epochs`` (``>= 1``, per refit) is required; ``update_normalizer`` defaults to
            True here (the normaliser follows the growing ``D_env``).

    Raises:
        SettingsError: naming the field.
    """

    total_frames: int
    model_train_freq: int = 250
    rollout_freq: int | None = None
    model_rollouts_per_step: int = 400
    rollout_length: int = 1
    rollout_schedule: Sequence[int] | None = None
    epoch_length: int = 1000
    retain_epochs: int = 1
    updates_per_step: int = 20
    real_ratio: float = 0.05
    fit: Mapping[str, Any]

    def __post_init__(self) -> None:
        self.total_frames = checked("total_frames", check_int, self.total_frames, minimum=1)
        self.model_train_freq = checked(
            "model_train_freq", check_int, self.model_train_freq, minimum=1
        )
        rollout_freq = checked("rollout_freq", check_optional_int, self.rollout_freq, minimum=1)
        self.rollout_freq = self.model_train_freq if rollout_freq is None else rollout_freq
        for name in ("model_rollouts_per_step", "rollout_length", "epoch_length", "retain_epochs"):
            setattr(self, name, checked(name, check_int, getattr(self, name), minimum=1))
        self.rollout_schedule = checked(
            "rollout_schedule", lambda _, value: check_schedule(value), self.rollout_schedule
        )
        self.updates_per_step = checked(
            "updates_per_step", check_int, self.updates_per_step, minimum=0
        )
        self.real_ratio = checked("real_ratio", check_float, self.real_ratio, 0.0, 1.0)
        self.fit = check_fit(self.fit, "refit")
        self.fit.setdefault("update_normalizer", True)


@dataclass(kw_only=True)
class ModelFreeSettings:
    """The settings of :class:`~torchrl_ramco.trainers.model_free.ModelFreeTrainer`.

    Attributes:
        total_frames: real training steps of the run, ``>= 1``.
        eval_every: real steps between two evaluations of the deterministic policy; ``None``:
            none.
        eval_episodes: episodes of each evaluation, ``>= 1``.
        eval_seed: the seed the evaluation env gets before every evaluation; ``None``: the
            run's seed (or 0).
        checkpoint_every: real steps after which a checkpoint is due (written at the next
            episode boundary); ``None``: only at the end.

    Raises:
        SettingsError: naming the field.
    """

    total_frames: int
    eval_every: int | None = None
    eval_episodes: int = 5
    eval_seed: int | None = None
    checkpoint_every: int | None = 10_000

    def __post_init__(self) -> None:
        self.total_frames = checked("total_frames", check_int, self.total_frames, minimum=1)
        self.eval_every = checked("eval_every", check_optional_int, self.eval_every, minimum=1)
        self.eval_episodes = checked("eval_episodes", check_int, self.eval_episodes, minimum=1)
        self.eval_seed = checked("eval_seed", check_optional_int, self.eval_seed)
        self.checkpoint_every = checked(
            "checkpoint_every", check_optional_int, self.checkpoint_every, minimum=1
        )
