"""What the loops that act one real step at a time share: episodes, baselines, checkpoints.

MBPO (:class:`~torchrl_ramco.trainers.mbpo.MBPOTrainer`) and the model-free baselines
(:class:`~torchrl_ramco.trainers.model_free.ModelFreeTrainer`) drive an agent's persistent
TorchRL collector (:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`) one real step per
call, so that they can stop between any two steps. :class:`StreamedLoop` is that common part,
on the loop base :class:`~torchrl_ramco.trainers.run.RunLoop` (clock, log, baselines, results,
checkpoint):

* the run: the optional baseline controllers first (once per run, ``"eval"`` rows by
  :func:`~torchrl_ramco.trainers.run.record_baselines`), then the subclass's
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

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_ramco.results.rows import episode_row
from torchrl_ramco.results.transitions import TRANSITION_KEYS
from torchrl_ramco.trainers.context import RunContext, SettingsError
from torchrl_ramco.trainers.run import RunLoop

__all__ = ["StreamedLoop"]


class StreamedLoop(RunLoop):
    """Base of the loops that step an agent's stream one real step at a time.

    A subclass calls its ``check_components`` (which includes :meth:`check_components`) and
    :meth:`_init_stream` from its constructor, implements :meth:`_step` (one
    real step through :meth:`_real_step` and whatever the loop does around it, setting
    :attr:`_checkpoint_due` when a checkpoint is due), :meth:`_phase_of`, :meth:`summary` and,
    for what it adds to a checkpoint, :meth:`_loop_counters`, :meth:`_loop_state` and
    :meth:`_load_loop_state`.

    Attributes:
        total_frames: real training steps of the run.
    """

    #: The tqdm bar's label.
    description = "training"

    @staticmethod
    def check_components(env: EnvBase, agent: Any) -> None:
        """Refuse an env and agent this loop cannot step (nothing is built or stepped).

        Raises:
            SettingsError: naming ``env`` (not a TorchRL env, or batched) or ``agent`` (on
                another env, or not fresh).
        """
        if not isinstance(env, EnvBase):
            raise SettingsError("env", f" must be a torchrl EnvBase, got {type(env).__name__}")
        if tuple(env.batch_size) != ():
            raise SettingsError(
                "env", f" must be unbatched (batch_size ()), got {tuple(env.batch_size)}"
            )
        if agent.env is not env:
            raise SettingsError(
                "agent", " must act on env (build the agent on the same env object)"
            )
        if agent.frames:
            raise SettingsError(
                "agent", f" must be fresh (no frames collected yet), got {agent.frames} frames"
            )

    def _init_stream(
        self, env: EnvBase, agent: Any, context: RunContext | None, total_frames: int
    ) -> None:
        self._init_run(env, agent, context)
        self.total_frames = total_frames
        self._episode_return = 0.0
        self._episode_steps = 0
        self._episode_data: list[TensorDictBase] = []
        self._checkpoint_due = False
        self._bar: Any = None

    # ------------------------------------------------------------------ subclass interface
    def _step(self) -> None:
        """One real step (:meth:`_real_step`) and what the loop does around it."""
        raise NotImplementedError

    def _phase_of(self, step: int) -> tuple[str, int]:
        """``(phase, iteration)`` of the row of an episode whose last step has index ``step``."""
        raise NotImplementedError

    # -------------------------------------------------------------------------- the loop
    def train(self) -> dict[str, Any]:
        """Run (or continue) the loop to ``total_frames`` real steps; returns :meth:`summary`."""
        self._start_clock()
        if not self.baselines_done:
            self._run_baselines()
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
        metric_fns = self.episode_log.metric_fns
        if any(fn is not None for fn in metric_fns.values()):
            self._episode_data.append(data.select(*TRANSITION_KEYS))
        if not bool(data["next", "done"].any()):
            return
        values: dict[str, float | None] = dict.fromkeys(metric_fns)
        if self._episode_data:
            episode = torch.cat(self._episode_data, 0).unsqueeze(0)
            for name, fn in metric_fns.items():
                if fn is not None:
                    values[name] = float(fn(episode)[0])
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
            **values,
        )
        self.episodes.append(row)
        self._log({"train/episode_return": row["return"], "train/episode_length": row["length"]})
        if self._bar is not None:
            self._bar.set_postfix(ret=f"{row['return']:.3g}", refresh=False)
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []

    # ------------------------------------------------------------------------ checkpoint
    def _before_checkpoint(self) -> None:
        """Close the agent's collector; a running episode is abandoned (no row)."""
        self.agent.close_stream()
        self._checkpoint_due = False
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []

    def load_state_dict(self, state: Any) -> None:
        """Restore a :meth:`state_dict` into a loop built the same way."""
        super().load_state_dict(state)
        self._checkpoint_due = False
        self._episode_return, self._episode_steps, self._episode_data = 0.0, 0, []
