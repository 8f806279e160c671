"""What the RAMCO loop accepts: its settings and their checks, apart from any object they configure.

:class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer` (RAMCO, PETS and MBMF run through it) checks
its settings with :func:`check_settings` (also ``RAMCOTrainer.check_arguments``); a caller that
must refuse a bad value before it creates anything the trainer needs (the recipe: its run
folder and logger) calls it first. Nothing is built and no real step is taken.

The length of a run is ``num_iterations`` iterations, or a real-step budget ``total_frames``
(the paper compares algorithms at equal real steps, e.g. 8e4), or both (it stops at the first
reached). The budget is checked between iterations, which are never cut: the last one runs its
C episodes to the end, so a run ends with ``real_steps >= total_frames``, overshooting by at
most one iteration's real steps.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

from torchrl_ramco._checks import check_float, check_int, check_optional_int
from torchrl_ramco.trainers.protocols import WarmupAgentProtocol, check_protocol
from torchrl_ramco.trainers.world_model_fit import fit_world_model
from torchrl_ramco.trainers.world_model_validation import multi_step_validation

__all__ = ["check_settings"]

# Arguments the loop passes itself, so a caller's kwargs may not set them.
_FIT_RESERVED = ("model", "data", "optimizer", "generator", "progress", "aggregated_from")
_VALIDATION_RESERVED = ("model", "trajectories", "generator")


def _check_kwargs(
    name: str, kwargs: Mapping[str, Any] | None, fn: Any, reserved: tuple[str, ...]
) -> dict[str, Any]:
    kwargs = dict(kwargs or {})
    allowed = set(inspect.signature(fn).parameters) - set(reserved)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"{name}: unknown keys {unknown}; allowed: {sorted(allowed)}")
    return kwargs


def _check_name(name: str, value: Any, optional: bool) -> str | None:
    if (value is None and optional) or (isinstance(value, str) and value):
        return value
    what = "None or a non-empty string" if optional else "a non-empty string"
    raise ValueError(f"{name} must be {what}, got {value!r}")


def check_settings(
    warmup_agent: WarmupAgentProtocol,
    *,
    warmup_frames: int,
    max_episode_steps: int,
    rollouts_per_iteration: int,
    baseline_episodes: int,
    policy_updates: int | None,
    fit_kwargs: Mapping[str, Any] | None,
    validation_kwargs: Mapping[str, Any] | None,
    baselines: Mapping[str, Any] | None,
    num_iterations: int | None = None,
    total_frames: int | None = None,
    algorithm: str = "ramco",
    env_name: str | None = None,
    seed: int | None = None,
    exploration_noise: float = 0.0,
) -> dict[str, Any]:
    """Check the loop's settings (the arguments of ``RAMCOTrainer`` of the same names).

    Args:
        warmup_agent: only asked whether it takes ``policy_updates``
            (``check_num_updates``).
        warmup_frames: real transitions collected by the warm-up agent, ``>= 1`` (paper: 2e4
            on AntX, the original code 6e4 on Eidos; PETS: one episode).
        max_episode_steps: cap of a real episode, ``>= 1`` (AntX and Eidos truncate
            themselves at their ``max_steps``, 100 by default: pass ``env.max_steps``).
        rollouts_per_iteration: C, real controlled episodes per iteration, ``>= 1``
            (original: 2; PETS: 1).
        baseline_episodes: real episodes of *each* baseline controller, ``>= 0`` (0 skips
            them all).
        policy_updates: ``num_updates`` passed to ``warmup_agent.update`` after each
            iteration: ``None`` (the agent's default) or ``>= 0`` (``0``: the warm-up policy
            is frozen), and accepted by ``warmup_agent``.
        fit_kwargs: keyword arguments of :func:`~torchrl_ramco.trainers.world_model_fit.
            fit_world_model`; ``epochs`` (``>= 1``) is required, unknown names raise.
        validation_kwargs: keyword arguments of :func:`~torchrl_ramco.trainers.
            world_model_validation.multi_step_validation` (``horizons``, ``num_samples``).
        baselines: the baseline controllers by name (only the names are checked: non-empty
            strings other than ``algorithm``, since they name their ``eval`` rows).
        num_iterations: iterations I of Algorithm 1, ``>= 1``, or ``None`` (unbounded:
            ``total_frames`` ends the run).
        total_frames: the real-step budget (transitions in D, warm-up included),
            ``>= warmup_frames``, or ``None``; at least one of ``num_iterations`` and
            ``total_frames`` is required (see the module docstring).
        algorithm: the run's name in its result rows (``ramco``, ``pets``, ``mbmf``, ...).
        env_name: the env's name in the result rows, or ``None``.
        seed: the run's seed in the result rows, or ``None`` (nothing is seeded by it).
        exploration_noise: std of the Gaussian noise added to every planned action of the
            controlled rollouts (then projected onto the box), ``>= 0``; ``0`` (the paper):
            the planner's action as it is.

    Raises:
        ValueError: naming the argument (``policy_updates`` also when ``warmup_agent``
            refuses it, e.g. PPO's update takes no gradient-step count).
        TypeError: if ``warmup_agent`` lacks a member of ``WarmupAgentProtocol``.

    Returns:
        The settings by argument name, converted (ints, dicts), ``baselines`` excepted.
    """
    check_protocol("warmup_agent", warmup_agent, WarmupAgentProtocol)
    out = {
        "warmup_frames": check_int("warmup_frames", warmup_frames, minimum=1),
        "num_iterations": check_optional_int("num_iterations", num_iterations, minimum=1),
        "total_frames": check_optional_int("total_frames", total_frames, minimum=1),
        "max_episode_steps": check_int("max_episode_steps", max_episode_steps, minimum=1),
        "rollouts_per_iteration": check_int(
            "rollouts_per_iteration", rollouts_per_iteration, minimum=1
        ),
        "baseline_episodes": check_int("baseline_episodes", baseline_episodes, minimum=0),
        "policy_updates": check_optional_int("policy_updates", policy_updates, minimum=0),
        "algorithm": _check_name("algorithm", algorithm, optional=False),
        "env_name": _check_name("env_name", env_name, optional=True),
        "seed": check_optional_int("seed", seed),
        "exploration_noise": check_float("exploration_noise", exploration_noise, 0.0),
    }
    if out["num_iterations"] is None and out["total_frames"] is None:
        raise ValueError("num_iterations and total_frames are both None: give at least one")
    if out["total_frames"] is not None and out["total_frames"] < out["warmup_frames"]:
        raise ValueError(
            f"total_frames must be >= warmup_frames ({out['warmup_frames']}), "
            f"got {out['total_frames']}"
        )
    try:  # here, not after the warm-up and C rollouts (PPO takes only None or 0)
        warmup_agent.check_num_updates(out["policy_updates"])
    except ValueError as err:
        raise ValueError(f"policy_updates: {err}") from None
    fit = _check_kwargs("fit_kwargs", fit_kwargs, fit_world_model, _FIT_RESERVED)
    if "epochs" not in fit:
        raise ValueError("fit_kwargs must set 'epochs' (model epochs per iteration)")
    fit["epochs"] = check_int("epochs", fit["epochs"], minimum=1)
    out["fit_kwargs"] = fit
    out["validation_kwargs"] = _check_kwargs(
        "validation_kwargs", validation_kwargs, multi_step_validation, _VALIDATION_RESERVED
    )
    _check_baseline_names(baselines, out["algorithm"])
    return out


def _check_baseline_names(baselines: Mapping[str, Any] | None, algorithm: str) -> None:
    """Refuse a baseline name that is empty, not a string or the algorithm's own."""
    for name in baselines or {}:
        if not isinstance(name, str) or not name or name == algorithm:
            raise ValueError(
                f"baselines: names must be non-empty strings other than the algorithm's "
                f"({algorithm!r}), got {name!r}"
            )
