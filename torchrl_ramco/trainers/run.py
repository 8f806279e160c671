"""The loop base every loop of this package is: :class:`RunLoop`, and the baseline controllers.

A run of any loop (RAMCO, PETS and MBMF through
:class:`~torchrl_ramco.trainers.ramco.RAMCOTrainer`, MBPO, the model-free baselines) has the
same surroundings, its :class:`~torchrl_ramco.trainers.context.RunContext`. :class:`RunLoop`
owns what follows from it: the run's clock (continued across resumes), the scalar log, the
baseline controllers (run once per run, before any training step: ``"eval"`` rows under each
controller's name, :func:`record_baselines`), the episode log, the results summary and the part
of the checkpoint every loop writes (counters, rows, agent, generators, the env's generators,
logger, the caller's extra state).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import torch
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco.results.episode_log import EpisodeLog
from torchrl_ramco.results.rows import complete_rows
from torchrl_ramco.results.summary import mean, results_summary
from torchrl_ramco.trainers._helpers import rewrite_csv
from torchrl_ramco.trainers.checkpoint import (
    capture_object_rngs,
    capture_rng_state,
    restore_object_rngs,
    restore_rng_state,
    save_checkpoint,
)
from torchrl_ramco.trainers.context import Controller, RunContext, SettingsError
from torchrl_ramco.trainers.rollout import controlled_rollouts

__all__ = ["RunLoop", "record_baselines"]

_LOG = logging.getLogger(__name__)


def record_baselines(
    log: EpisodeLog,
    env: EnvBase,
    baselines: Mapping[str, Controller],
    num_episodes: int,
    *,
    max_steps: int,
    real_steps: int,
    clock: Callable[[], float],
    progress: bool = True,
    text_logger: logging.Logger | None = None,
) -> dict[str, tuple[list[dict[str, Any]], float]]:
    """Run each baseline controller for ``num_episodes`` real episodes into ``log``'s rows.

    :func:`~torchrl_ramco.trainers.rollout.controlled_rollouts` of each controller in turn,
    recorded by :meth:`~torchrl_ramco.results.episode_log.EpisodeLog.record_rollouts` as
    ``"eval"`` rows whose ``algorithm`` is the controller's name and whose ``real_steps_end``
    is ``real_steps`` (they take no training step and join no data).

    Args:
        log: the run's episode log.
        env: the real env.
        baselines: the controllers by name.
        num_episodes: real episodes of each controller (``>= 1``).
        max_steps: episode length cap.
        real_steps: real training steps so far.
        clock: ``() -> run wall seconds`` (the rows' ``wall_s``).
        progress: show a tqdm bar per controller.
        text_logger: where each controller's one INFO line goes; ``None``: this module's.

    Returns:
        ``{name: (rows, ms)}``: each controller's new rows and its mean ms per real step.
    """
    out: dict[str, tuple[list[dict[str, Any]], float]] = {}
    for name, controller in baselines.items():
        t0 = clock()
        rollouts, policy = controlled_rollouts(
            env,
            controller,
            num_episodes,
            max_steps=max_steps,
            progress=progress,
            description=f"baseline {name}",
        )
        ms = mean(policy.planning_ms)
        rows = log.record_rollouts(
            "eval", rollouts, real_steps=real_steps, t0=t0, t1=clock(), algorithm=name
        )
        out[name] = (rows, ms)
        counts = {"hazard_steps": "hazard steps", "flip_steps": "flipped steps"}
        hazard = "".join(
            f", {mean([row[key] for row in rows]):.2f} {text} per episode"
            for key, text in counts.items()
            if log.metric_fns[key] is not None
        )
        (text_logger or _LOG).info(
            "baseline %s: return %.3f over %d episodes, %.1f ms per step%s",
            name,
            mean([row["return"] for row in rows]),
            len(rows),
            ms,
            hazard,
        )
    return out


class RunLoop:
    """Base of every loop: the run's clock, log, baselines, episode log, results, checkpoint.

    A subclass calls :meth:`_init_run` from its constructor and implements ``train()`` (which
    calls :meth:`_start_clock` first and :meth:`_run_baselines` while
    :attr:`baselines_done` is false), :meth:`summary` and, for what it adds to a checkpoint,
    :meth:`_loop_counters`, :meth:`_loop_state` and :meth:`_load_loop_state`.

    Attributes:
        context: the run's :class:`RunContext` (its ``algorithm`` resolved).
        env: the real env; agent: the loop's learning or warm-up agent.
        baselines: the baseline controllers by name; baseline_ms: each one's planner ms per
            real step, once run.
        real_steps: real training steps so far.
        wall_time: the run's wall seconds at the last checkpoint (continues across resumes).
        baselines_done: whether the baseline controllers have run (checkpointed).
        episode_log: the run's :class:`~torchrl_ramco.results.episode_log.EpisodeLog`.
    """

    #: The run's ``algorithm`` where the context gives none.
    default_algorithm: ClassVar[str] = "run"
    #: The module logger of the loop's one line per phase.
    text_logger: ClassVar[logging.Logger] = _LOG

    def _init_run(
        self,
        env: EnvBase,
        agent: Any,
        context: RunContext | None,
        default_baselines: Mapping[str, Controller] | None = None,
    ) -> None:
        if not isinstance(env, EnvBase):
            raise ValueError(f"env must be a torchrl EnvBase, got {type(env).__name__}")
        # named() rebuilds the context, whose checks then see the baselines against the name.
        context = (context or RunContext()).named(self.default_algorithm)
        self.context = context
        self.env, self.agent = env, agent
        baselines = context.baselines if context.baselines is not None else default_baselines
        self.baselines: dict[str, Controller] = dict(baselines or {})
        self.baseline_episodes = context.baseline_episodes
        max_steps = context.max_episode_steps
        self.max_episode_steps = getattr(env, "max_steps", None) if max_steps is None else max_steps
        if self.baselines and self.baseline_episodes and self.max_episode_steps is None:
            raise SettingsError(
                "max_episode_steps", " must be given for the baselines: env has no max_steps"
            )
        self.generators: dict[str, torch.Generator] = dict(context.generators)
        self.real_steps = 0
        self.wall_time = 0.0
        self.baselines_done = False  # checkpointed: a resumed run does not rerun them
        self.baseline_ms: dict[str, float] = {}
        self.episode_log = EpisodeLog(
            algorithm=context.algorithm,
            env_name=context.env_name,
            seed=context.seed,
            batch_size=env.batch_size,
            forward_displacement=context.forward_displacement,
            hazard_steps=context.hazard_steps,
            flip_steps=context.flip_steps,
        )
        self._t0: float | None = None  # perf_counter() when the running train() started
        self._wall0 = 0.0  # wall_time then

    # ------------------------------------------------------------------ the context's parts
    @property
    def algorithm(self) -> str:
        """The run's name in its result rows."""
        return self.context.algorithm

    @property
    def env_name(self) -> str | None:
        """The env's name in the result rows."""
        return self.context.env_name

    @property
    def seed(self) -> int | None:
        """The run's seed in the result rows."""
        return self.context.seed

    @property
    def logger(self) -> Logger | None:
        """The run's TorchRL logger."""
        return self.context.logger

    @property
    def progress(self) -> bool:
        """Whether tqdm bars show."""
        return self.context.progress

    @property
    def checkpoint_path(self) -> Path | None:
        """Where checkpoints go."""
        return self.context.checkpoint_path

    @property
    def episodes(self) -> list[dict[str, Any]]:
        """The results rows of every real episode so far, in order: ``episodes.csv``."""
        return self.episode_log.rows

    # ---------------------------------------------------------------- subclass interface
    def summary(self) -> dict[str, Any]:
        """The run's ``results.json``."""
        raise NotImplementedError

    def _loop_counters(self) -> dict[str, Any]:
        """The loop's own counters, saved with the common ones under ``"counters"``."""
        return {}

    def _loop_state(self) -> dict[str, Any]:
        """The loop's own checkpoint entries (networks, data, buffers, ...)."""
        return {}

    def _load_loop_state(self, state: Mapping[str, Any]) -> None:  # noqa: B027 - optional
        """Restore what :meth:`_loop_counters` and :meth:`_loop_state` saved."""

    def _before_checkpoint(self) -> None:  # noqa: B027 - optional
        """Called before every checkpoint, written or not (a streamed loop closes its stream)."""

    # ------------------------------------------------------------------------ the run
    def _start_clock(self) -> None:
        self._t0, self._wall0 = time.perf_counter(), self.wall_time

    def _elapsed(self) -> float:
        if self._t0 is None:
            return self.wall_time
        return self._wall0 + time.perf_counter() - self._t0

    def _run_baselines(self) -> None:
        """Each baseline's ``baseline_episodes`` episodes (none at 0), then never again."""
        if self.baseline_episodes and self.baselines:
            done = record_baselines(
                self.episode_log,
                self.env,
                self.baselines,
                self.baseline_episodes,
                max_steps=self.max_episode_steps,
                real_steps=self.real_steps,
                clock=self._elapsed,
                progress=self.progress,
                text_logger=self.text_logger,
            )
            for name, (rows, ms) in done.items():
                self.baseline_ms[name] = ms
                self._log_returns(f"baseline/{name}/episode_return", rows)
        self.baselines_done = True

    def _results(self, details: Mapping[str, Any]) -> dict[str, Any]:
        """:func:`~torchrl_ramco.results.summary.results_summary` of the run with ``details``."""
        return results_summary(
            self.episodes,
            algorithm=self.algorithm,
            env=self.env_name,
            seed=self.seed,
            real_steps=self.real_steps,
            wall_s=self._elapsed(),
            details=details,
        )

    def _log_returns(self, name: str, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            self._log({name: row["return"]}, step=row["real_steps_end"])

    def _log(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if self.logger is None:
            return
        step = self.real_steps if step is None else step
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value), step=int(step))

    # ------------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run exactly."""
        self._before_checkpoint()
        self.wall_time = self._elapsed()
        return {
            "counters": {
                "real_steps": self.real_steps,
                "wall_time": self.wall_time,
                "baselines_done": self.baselines_done,
                **self._loop_counters(),
            },
            "episodes": [dict(e) for e in self.episodes],
            "baseline_ms": dict(self.baseline_ms),
            "agent": self.agent.state_dict(),
            # The run's own generators only: global RNGs belong to the application.
            "rng": capture_rng_state(self.generators, include_global=False),
            "env_rng": capture_object_rngs(self.env),
            "logger": self.logger.state_dict() if self.logger is not None else None,
            "extra": None if self.context.extra_state is None else self.context.extra_state(),
            **self._loop_state(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` into a loop built the same way."""
        counters = state["counters"]
        self.real_steps = int(counters["real_steps"])
        self.wall_time = float(counters["wall_time"])
        # Checkpoints are written after the baselines; one without the flag had them run.
        self.baselines_done = bool(counters.get("baselines_done", True))
        self.episode_log.rows = complete_rows(state["episodes"])  # no hazard_steps: NaN
        self.baseline_ms = dict(state.get("baseline_ms") or {})
        self.agent.load_state_dict(state["agent"])
        restore_rng_state(state["rng"], self.generators)
        restore_object_rngs(self.env, state["env_rng"])
        self._load_loop_state(state)
        if self.logger is not None and state.get("logger") is not None:
            self.logger.load_state_dict(state["logger"])
            rewrite_csv(self.logger)

    def save(self) -> Path | None:
        """Write the checkpoint atomically (without ``checkpoint_path``: nothing is written).

        :meth:`_before_checkpoint` runs either way, so that a run's data never depend on
        whether it writes checkpoints.
        """
        if self.checkpoint_path is None:
            self._before_checkpoint()
            return None
        return save_checkpoint(self.checkpoint_path, self.state_dict())
