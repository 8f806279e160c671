"""What the loops that act one real step at a time share: episodes, baselines, checkpoints.

MBPO (:class:`~torchrl_ramco.trainers.mbpo.MBPOTrainer`) and the model-free baselines
(:class:`~torchrl_ramco.trainers.model_free.ModelFreeTrainer`) drive an agent's persistent
TorchRL collector (:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`) one real step per
call, so that they can stop between any two steps. :class:`StreamedLoop` is that common part:

* the run: the optional baseline controllers first (once per run, ``"eval"`` rows by
  :func:`~torchrl_ramco.trainers.episodes.record_baselines`), then the subclass's
  :meth:`StreamedLoop._step` until ``total_frames`` real steps, under a tqdm bar over real
  steps and inside the agent's RNG scope;
* one results row per real episode, recorded from the streamed steps
  (:meth:`StreamedLoop._real_step`), its phase and iteration the subclass's
  (:meth:`StreamedLoop._phase_of`);
* checkpoints between episodes. The envs keep their physical state out of reach (no get/set
  state), so a checkpoint made due by the subclass (:attr:`StreamedLoop._checkpoint_due`)
  waits for the running episode to end; then the agent's collector is closed and the state
  saved atomically. Whether a checkpoint is written or not, the collector is closed at these
  points (the next step reopens it: the env is reseeded from the agent's generator and reset),
  so a run's data never depend on its ``checkpoint_path``, and a run rebuilt from a checkpoint
  continues exactly as the uninterrupted one. ``total_frames`` ends a run even mid-episode:
  that last unfinished episode has no row.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger
from tqdm.auto import tqdm

from torchrl_ramco.trainers._helpers import _rewrite_csv
from torchrl_ramco.trainers.checkpoint import (
    capture_object_rngs,
    capture_rng_state,
    restore_object_rngs,
    restore_rng_state,
    save_checkpoint,
)
from torchrl_ramco.trainers.episodes import EpisodeLog, ForwardFn, HazardFn, record_baselines
from torchrl_ramco.trainers.results import complete_rows, episode_row, results_summary
from torchrl_ramco.trainers.rollout import TRANSITION_KEYS

__all__ = ["StreamedLoop"]


class StreamedLoop:
    """Base of the loops that step an agent's stream one real step at a time.

    A subclass calls :meth:`_init_loop` from its constructor, implements :meth:`_step` (one
    real step through :meth:`_real_step` and whatever the loop does around it, setting
    :attr:`_checkpoint_due` when a checkpoint is due), :meth:`_phase_of`, :meth:`summary` and,
    for what it adds to a checkpoint, :meth:`_loop_counters`, :meth:`_loop_state` and
    :meth:`_load_loop_state`.

    Attributes:
        real_steps: real training steps so far.
        wall_time: the run's wall seconds at the last checkpoint (continues across resumes).
        baselines_done: whether the baseline controllers have run (checkpointed).
        episode_log: the run's :class:`~torchrl_ramco.trainers.episodes.EpisodeLog`.
    """

    #: The tqdm bar's label.
    description = "training"

    def _init_loop(
        self,
        env: EnvBase,
        agent: Any,
        *,
        total_frames: int,
        algorithm: str,
        env_name: str | None,
        seed: int | None,
        generators: Mapping[str, torch.Generator] | None,
        logger: Logger | None,
        extra_state: Callable[[], Any] | None,
        checkpoint_path: str | os.PathLike | None,
        progress: bool,
        forward_displacement: ForwardFn | None,
        hazard_steps: HazardFn | None,
        baselines: Mapping[str, Callable[[TensorDictBase], TensorDictBase]] | None,
        baseline_episodes: int,
        max_episode_steps: int | None,
        text_logger: logging.Logger,
    ) -> None:
        if not isinstance(env, EnvBase):
            raise ValueError(f"env must be a torchrl EnvBase, got {type(env).__name__}")
        if tuple(env.batch_size) != ():
            raise ValueError(f"env must be unbatched (batch_size ()), got {tuple(env.batch_size)}")
        if agent.env is not env:
            raise ValueError("agent must act on env (build the agent on the same env object)")
        if agent.frames:
            raise ValueError(
                f"agent must be fresh (no frames collected yet), got {agent.frames} frames"
            )
        self.env, self.agent = env, agent
        self.total_frames = total_frames
        self.algorithm, self.env_name, self.seed = algorithm, env_name, seed
        self.generators = dict(generators or {})
        self.logger, self.progress = logger, progress
        self.extra_state = extra_state
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        self.forward_displacement = forward_displacement
        self.hazard_steps = hazard_steps
        self.baselines = dict(baselines or {})
        self.baseline_episodes = baseline_episodes
        if max_episode_steps is None:
            max_episode_steps = getattr(env, "max_steps", None)
        if self.baselines and baseline_episodes and max_episode_steps is None:
            raise ValueError(
                "max_episode_steps must be given for the baselines: env has no max_steps"
            )
        self.max_episode_steps = max_episode_steps
        self._text_logger = text_logger

        self.real_steps = 0
        self.wall_time = 0.0
        self.baselines_done = False  # checkpointed: a resumed run does not rerun them
        self.episode_log = EpisodeLog(
            algorithm=algorithm,
            env_name=env_name,
            seed=seed,
            forward_displacement=forward_displacement,
            hazard_steps=hazard_steps,
        )
        self._episode_return = 0.0
        self._episode_steps = 0
        self._episode_data: list[TensorDictBase] = []
        self._checkpoint_due = False
        self._t0: float | None = None
        self._wall0 = 0.0
        self._bar: Any = None

    # ------------------------------------------------------------------ subclass interface
    def _step(self) -> None:
        """One real step (:meth:`_real_step`) and what the loop does around it."""
        raise NotImplementedError

    def _phase_of(self, step: int) -> tuple[str, int]:
        """``(phase, iteration)`` of the row of an episode whose last step has index ``step``."""
        raise NotImplementedError

    def summary(self) -> dict[str, Any]:
        """The run's ``results.json``."""
        raise NotImplementedError

    def _results(self, details: Mapping[str, Any]) -> dict[str, Any]:
        """:func:`~torchrl_ramco.trainers.results.results_summary` of the run with ``details``."""
        return results_summary(
            self.episodes,
            algorithm=self.algorithm,
            env=self.env_name,
            seed=self.seed,
            real_steps=self.real_steps,
            wall_s=self._elapsed(),
            details=details,
        )

    def _loop_counters(self) -> dict[str, Any]:
        """The loop's own counters, saved with the common ones under ``"counters"``."""
        return {}

    def _loop_state(self) -> dict[str, Any]:
        """The loop's own checkpoint entries (networks, buffers, ...)."""
        return {}

    def _load_loop_state(self, state: Mapping[str, Any]) -> None:  # noqa: B027 - optional
        """Restore what :meth:`_loop_counters` and :meth:`_loop_state` saved."""

    # ------------------------------------------------------------------------ properties
    @property
    def episodes(self) -> list[dict[str, Any]]:
        """The results rows of every real episode so far, in order: ``episodes.csv``."""
        return self.episode_log.rows

    # -------------------------------------------------------------------------- the loop
    def train(self) -> dict[str, Any]:
        """Run (or continue) the loop to ``total_frames`` real steps; returns :meth:`summary`."""
        self._t0, self._wall0 = time.perf_counter(), self.wall_time
        if not self.baselines_done:
            self._baseline()
        self._bar = tqdm(
            total=self.total_frames, initial=self.real_steps, desc=self.description,
            disable=not self.progress,
        )  # fmt: skip
        try:
            while True:
                with self.agent.rng_scope():
                    self._run_to_checkpoint()
                self.save()
                if self.real_steps >= self.total_frames:
                    break
        finally:
            self._bar.close()
            self._bar = None
        return self.summary()

    def _baseline(self) -> None:
        if self.baseline_episodes:
            done = record_baselines(
                self.episode_log,
                self.env,
                self.baselines,
                self.baseline_episodes,
                max_steps=self.max_episode_steps,
                real_steps=self.real_steps,
                clock=self._elapsed,
                progress=self.progress,
                text_logger=self._text_logger,
            )
            for name, (rows, _) in done.items():
                for row in rows:
                    self._log({f"baseline/{name}/episode_return": row["return"]})
        self.baselines_done = True

    def _run_to_checkpoint(self) -> None:
        """Steps until a due checkpoint meets an episode boundary, or the end."""
        while self.real_steps < self.total_frames:
            if self._checkpoint_due and self._episode_steps == 0:
                return
            self._step()

    def _real_step(self, *, learn: bool) -> TensorDictBase:
        """One real step of the agent's stream (``learn``: the agent's own schedule)."""
        data = self.agent.stream(1, learn=learn)
        self.real_steps += 1
        self._record(data)
        if self._bar is not None:
            self._bar.update(1)
        return data

    def _record(self, data: TensorDictBase) -> None:
        self._episode_return += float(data["next", "reward"].sum())
        self._episode_steps += 1
        per_episode = (self.forward_displacement, self.hazard_steps)
        if any(fn is not None for fn in per_episode):
            self._episode_data.append(data.select(*TRANSITION_KEYS))
        if not bool(data["next", "done"].any()):
            return
        forward = hazard = None
        if self._episode_data:
            episode = torch.cat(self._episode_data, 0).unsqueeze(0)
            if self.forward_displacement is not None:
                forward = float(self.forward_displacement(episode)[0])
            if self.hazard_steps is not None:
                hazard = float(self.hazard_steps(episode)[0])
        phase, iteration = self._phase_of(self.real_steps - 1)  # of the episode's last step
        row = episode_row(
            algorithm=self.algorithm,
            phase=phase,
            episode=len(self.episodes),
            real_steps_end=self.real_steps,
            episode_return=self._episode_return,
            wall_s=self._elapsed(),
            length=self._episode_steps,
            env=self.env_name,
            seed=self.seed,
            iteration=iteration,
            forward_m=forward,
            hazard_steps=hazard,
        )
        self.episodes.append(row)
        self._log({"train/episode_return": row["return"], "train/episode_length": row["length"]})
        if self._bar is not None:
            self._bar.set_postfix(ret=f"{row['return']:.3g}", refresh=False)
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []

    # ------------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run exactly (see the module docstring).

        Closes the agent's collector first (the running episode, if any, is abandoned: call it
        between episodes, as :meth:`train` does).
        """
        self._end_episode_stream()
        self.wall_time = self._elapsed()
        return {
            "counters": {
                "real_steps": self.real_steps,
                "wall_time": self.wall_time,
                "baselines_done": self.baselines_done,
                **self._loop_counters(),
            },
            "episodes": [dict(e) for e in self.episodes],
            "agent": self.agent.state_dict(),
            "rng": capture_rng_state(self.generators, include_global=False),
            "env_rng": capture_object_rngs(self.env),
            "logger": self.logger.state_dict() if self.logger is not None else None,
            "extra": None if self.extra_state is None else self.extra_state(),
            **self._loop_state(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` into a trainer built the same way."""
        counters = state["counters"]
        self.real_steps = int(counters["real_steps"])
        self.wall_time = float(counters["wall_time"])
        # A checkpoint without the flag predates the baselines: none are to run.
        self.baselines_done = bool(counters.get("baselines_done", True))
        self.episode_log.rows = complete_rows(state["episodes"])  # no hazard_steps: NaN
        self.agent.load_state_dict(state["agent"])
        restore_rng_state(state["rng"], self.generators)
        restore_object_rngs(self.env, state["env_rng"])
        self._load_loop_state(state)
        self._checkpoint_due = False
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []
        if self.logger is not None and state.get("logger") is not None:
            self.logger.load_state_dict(state["logger"])
            _rewrite_csv(self.logger)

    def save(self) -> Path | None:
        """Close the agent's collector and write the checkpoint atomically.

        Without ``checkpoint_path`` only the collector is closed (so that a run's data do not
        depend on whether it writes checkpoints).
        """
        if self.checkpoint_path is None:
            self._end_episode_stream()
            return None
        return save_checkpoint(self.checkpoint_path, self.state_dict())

    def _end_episode_stream(self) -> None:
        """Close the agent's collector; a running episode is abandoned (no row)."""
        self.agent.close_stream()
        self._checkpoint_due = False
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []

    # ---------------------------------------------------------------------------- helpers
    def _elapsed(self) -> float:
        if self._t0 is None:
            return self.wall_time
        return self._wall0 + time.perf_counter() - self._t0

    def _log(self, metrics: Mapping[str, float]) -> None:
        if self.logger is None:
            return
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value), step=int(self.real_steps))
