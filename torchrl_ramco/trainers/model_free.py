"""The paper's model-free baselines (sec. 6: PPO, DDPG, SAC) as one resumable loop.

The paper compares RAMCO with PPO, DDPG and SAC trained for 8e4 real steps (Figs 8, 10-12).
:class:`ModelFreeTrainer` trains any of the package's learning agents, the same objects that
warm RAMCO up (:class:`~torchrl_ramco.warmup.sac.SACWarmup`,
:class:`~torchrl_ramco.warmup.ppo.PPOWarmup`, :class:`~torchrl_ramco.warmup.ddpg.DDPGWarmup`:
one implementation of each), for ``total_frames`` real steps. The agent acts through its
persistent TorchRL ``Collector`` (:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`), one
real step at a time, and learns on its own schedule, which counts frames, not collector
batches: SAC and DDPG take ``utd_ratio * frames_per_batch`` gradient steps after every
``frames_per_batch`` frames once their ``init_random_frames`` uniformly random frames are in
(TorchRL's ``sota-implementations/sac`` and ``ddpg`` loops), PPO runs its epochs on every
on-policy batch of ``frames_per_batch`` frames (``ppo_mujoco.py``).

One results row per real episode (:mod:`~torchrl_ramco.trainers.results`): phase
``"warmup"`` while the episode's last step is among the agent's random frames, else
``"train"``; ``iteration`` the agent's batch of ``frames_per_batch`` frames (after the random
ones) in which the episode ended, -1 for the random ones. With ``eval_every``, every
``eval_every`` real steps the deterministic policy (:attr:`~torchrl_ramco.warmup.base.
WarmupAgent.policy`: the TanhNormal median of SAC and PPO, DDPG's actor without noise) runs
``eval_episodes`` episodes on a separate ``eval_env`` (as TorchRL's SOTA scripts evaluate on
a test env), reseeded with ``eval_seed`` each time, so that every evaluation starts from the
same initial states (common random numbers) and a resumed run evaluates exactly as an
uninterrupted one: ``"eval"`` rows under the algorithm's name, which take no training step. The
baseline controllers (random and zero actions in the recipe) run first, once per run, as
:class:`~torchrl_ramco.trainers.streamed.StreamedLoop` describes with the checkpoint rule:
every ``checkpoint_every`` real steps, at the next episode boundary.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco._checks import check_int, check_optional_int
from torchrl_ramco.trainers._helpers import _prefixed
from torchrl_ramco.trainers.episodes import ForwardFn, HazardFn
from torchrl_ramco.trainers.results import mean
from torchrl_ramco.trainers.rollout import controlled_rollouts
from torchrl_ramco.trainers.settings import _check_baseline_names
from torchrl_ramco.trainers.streamed import StreamedLoop
from torchrl_ramco.warmup.base import WarmupAgent

__all__ = ["ModelFreeTrainer"]

_LOG = logging.getLogger(__name__)


class ModelFreeTrainer(StreamedLoop):
    """A model-free learner trained for ``total_frames`` real steps (paper sec. 6 baselines).

    See the module docstring for the loop, the rows and the evaluations. Scalars go to
    ``logger`` at every episode end (``train/episode_return``, ``train/episode_length`` and the
    agent's latest losses under ``<algorithm>/``) and every evaluation (``eval/return_mean``).

    Args:
        env: the real env, unbatched (batch size ``()``), with ``"observation"`` and a
            ``Bounded`` ``"action"``; the same object the agent was built on.
        agent: a fresh learning :class:`~torchrl_ramco.warmup.base.WarmupAgent` on ``env``
            (SAC, PPO, DDPG): its hyperparameters are the algorithm's.
        total_frames: real training steps of the run.
        eval_env: the env of the evaluations, a second instance of ``env``'s task (same
            world: Eidos' ``world_seed``), seeded apart; required with ``eval_every``.
        eval_every: real steps between two evaluations; ``None``: none.
        eval_episodes: episodes of each evaluation (``>= 1``).
        eval_seed: the seed ``eval_env`` gets before every evaluation; ``None``: ``seed``
            (or 0).
        checkpoint_every: real steps after which a checkpoint is due (written at the next
            episode boundary); ``None``: only at the end.
        generators: every generator in play, by name, checkpointed (the agent's own is in its
            state).
        logger: a TorchRL logger, or ``None``.
        extra_state: ``() -> picklable`` stored as ``state["extra"]`` in every checkpoint (the
            recipe's global RNG states); never restored here.
        checkpoint_path: where to write checkpoints, or ``None``.
        progress: show a tqdm bar over real steps.
        forward_displacement: ``(1, T)`` episode ``-> (1,)`` forward displacement, the
            ``forward_m`` of each row; ``None``: NaN.
        hazard_steps: ``(1, T)`` episode ``-> (1,)`` steps whose next state lies in the env's
            hazard region (``EidosEnv.hazard_steps``), the ``hazard_steps`` of each row;
            ``None``: NaN.
        algorithm: the rows' algorithm name (``sac``, ``ppo``, ``ddpg``).
        env_name: the rows' env name, or ``None``.
        seed: the rows' seed, or ``None``.
        baselines: ``None`` or controllers by name (names non-empty, not ``algorithm``),
            each a TensorDict policy, run on ``env`` before training; their generators
            belong in ``generators``.
        baseline_episodes: real episodes of each baseline (``>= 0``; 0 runs none).
        max_episode_steps: the baseline and evaluation episodes' step cap; ``None``:
            ``env.max_steps`` (required when they run and the env has none).

    Examples:
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.warmup.sac import SACWarmup
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> agent = SACWarmup(env, hidden_sizes=[16], batch_size=16, init_random_frames=20,
        ...                   frames_per_batch=10, seed=0)
        >>> eval_env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> trainer = ModelFreeTrainer(env, agent, total_frames=60, eval_env=eval_env,
        ...                            eval_every=30, eval_episodes=2, algorithm="sac",
        ...                            progress=False)
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["episodes"], summary["phases"][:3], agent.num_updates
        (60, 6, ['warmup', 'warmup', 'train'], 50)
        >>> summary["eval"]["sac"]["episodes"], summary["eval"]["sac"]["real_steps_end"]
        (4, [30, 30, 60, 60])
    """

    description = "model-free"

    def __init__(
        self,
        env: EnvBase,
        agent: WarmupAgent,
        *,
        total_frames: int,
        eval_env: EnvBase | None = None,
        eval_every: int | None = None,
        eval_episodes: int = 5,
        eval_seed: int | None = None,
        checkpoint_every: int | None = 10_000,
        generators: Mapping[str, torch.Generator] | None = None,
        logger: Logger | None = None,
        extra_state: Callable[[], Any] | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        progress: bool = True,
        forward_displacement: ForwardFn | None = None,
        hazard_steps: HazardFn | None = None,
        algorithm: str = "sac",
        env_name: str | None = None,
        seed: int | None = None,
        baselines: Mapping[str, Callable[[TensorDictBase], TensorDictBase]] | None = None,
        baseline_episodes: int = 0,
        max_episode_steps: int | None = None,
    ) -> None:
        settings = self.check_arguments(
            agent,
            total_frames=total_frames,
            eval_every=eval_every,
            eval_episodes=eval_episodes,
            eval_seed=eval_seed,
            checkpoint_every=checkpoint_every,
            algorithm=algorithm,
            env_name=env_name,
            seed=seed,
            baselines=baselines,
            baseline_episodes=baseline_episodes,
            max_episode_steps=max_episode_steps,
        )
        self._init_loop(
            env,
            agent,
            total_frames=settings["total_frames"],
            algorithm=settings["algorithm"],
            env_name=settings["env_name"],
            seed=settings["seed"],
            generators=generators,
            logger=logger,
            extra_state=extra_state,
            checkpoint_path=checkpoint_path,
            progress=progress,
            forward_displacement=forward_displacement,
            hazard_steps=hazard_steps,
            baselines=baselines,
            baseline_episodes=settings["baseline_episodes"],
            max_episode_steps=settings["max_episode_steps"],
            text_logger=_LOG,
        )
        self.eval_every = settings["eval_every"]
        self.eval_episodes = settings["eval_episodes"]
        self.eval_seed = settings["eval_seed"]
        if self.eval_seed is None:
            self.eval_seed = 0 if self.seed is None else self.seed
        self.checkpoint_every = settings["checkpoint_every"]
        if self.eval_every is not None:
            if not isinstance(eval_env, EnvBase):
                raise ValueError(
                    f"eval_env must be a torchrl EnvBase when eval_every is set, got "
                    f"{type(eval_env).__name__}"
                )
            if eval_env is env:
                raise ValueError("eval_env must be another env than env (whose episode runs)")
            if self.max_episode_steps is None:
                raise ValueError("max_episode_steps must be given for the evaluations")
        self.eval_env = eval_env
        self.evaluations = 0

    @staticmethod
    def check_arguments(
        agent: Any,
        *,
        total_frames: int,
        eval_every: int | None = None,
        eval_episodes: int = 5,
        eval_seed: int | None = None,
        checkpoint_every: int | None = 10_000,
        algorithm: str = "sac",
        env_name: str | None = None,
        seed: int | None = None,
        baselines: Mapping[str, Any] | None = None,
        baseline_episodes: int = 0,
        max_episode_steps: int | None = None,
    ) -> dict[str, Any]:
        """The constructor's checks of the loop's settings, on their own (nothing is built).

        A caller that must refuse a bad value before it creates anything the trainer needs
        (the recipe: its run folder and logger) calls it first.

        Raises:
            ValueError: naming the argument.

        Returns:
            The settings by argument name, converted, ``baselines`` excepted (only their names
            are checked).
        """
        if not isinstance(agent, WarmupAgent) or not agent.has_policy:
            raise ValueError(
                f"agent must be a learning WarmupAgent (SAC, PPO, DDPG), got {type(agent).__name__}"
            )
        if not isinstance(algorithm, str) or not algorithm:
            raise ValueError(f"algorithm must be a non-empty string, got {algorithm!r}")
        if env_name is not None and (not isinstance(env_name, str) or not env_name):
            raise ValueError(f"env_name must be None or a non-empty string, got {env_name!r}")
        _check_baseline_names(baselines, algorithm)
        return {
            "total_frames": check_int("total_frames", total_frames, minimum=1),
            "eval_every": check_optional_int("eval_every", eval_every, minimum=1),
            "eval_episodes": check_int("eval_episodes", eval_episodes, minimum=1),
            "eval_seed": check_optional_int("eval_seed", eval_seed),
            "checkpoint_every": check_optional_int("checkpoint_every", checkpoint_every, minimum=1),
            "algorithm": algorithm,
            "env_name": env_name,
            "seed": check_optional_int("seed", seed),
            "baseline_episodes": check_int("baseline_episodes", baseline_episodes, minimum=0),
            "max_episode_steps": check_optional_int(
                "max_episode_steps", max_episode_steps, minimum=1
            ),
        }

    # ----------------------------------------------------------------------------- the loop
    def _step(self) -> None:
        self._real_step(learn=True)
        if self.eval_every is not None and self.real_steps % self.eval_every == 0:
            self.evaluate()
        if self.checkpoint_every is not None and self.real_steps % self.checkpoint_every == 0:
            self._checkpoint_due = True

    def _record(self, data: TensorDictBase) -> None:
        rows = len(self.episodes)
        super()._record(data)
        if len(self.episodes) > rows:
            self._log(_prefixed(f"{self.algorithm}/", self.agent.last_losses))

    def _phase_of(self, step: int) -> tuple[str, int]:
        """``("warmup", -1)`` among the agent's random frames, else ``("train", batch)``."""
        k = step - self.agent.init_random_frames
        if k < 0:
            return "warmup", -1
        return "train", k // self.agent.frames_per_batch

    def evaluate(self) -> list[dict[str, Any]]:
        """``eval_episodes`` episodes of the deterministic policy on ``eval_env``: eval rows.

        Returns:
            The new rows (``algorithm`` the run's, ``real_steps_end`` the current count).
        """
        t0 = self._elapsed()
        self.eval_env.set_seed(self.eval_seed)
        rollouts, _ = controlled_rollouts(
            self.eval_env,
            self.agent.policy,
            self.eval_episodes,
            max_steps=self.max_episode_steps,
            progress=False,
            description=f"eval {self.algorithm}",
        )
        rows = self.episode_log.record_rollouts(
            "eval", rollouts, real_steps=self.real_steps, t0=t0, t1=self._elapsed()
        )
        self.evaluations += 1
        value = mean([row["return"] for row in rows])
        self._log({"eval/return_mean": value})
        _LOG.info("%s real step %d: eval return %.4g", self.algorithm, self.real_steps, value)
        return rows

    # ------------------------------------------------------------------------------ results
    def summary(self) -> dict[str, Any]:
        """The run's ``results.json`` (:func:`~torchrl_ramco.trainers.results.results_summary`).

        ``details``: ``updates`` (the agent's gradient steps), ``evaluations``,
        ``eval_return_last`` (the mean return of the latest evaluation, NaN without one) and
        ``last_losses`` (the agent's latest losses).
        """
        own = [
            r for r in self.episodes if r["phase"] == "eval" and r["algorithm"] == self.algorithm
        ]
        # the latest evaluation's rows: those at its real-step count
        last = [r["return"] for r in own if r["real_steps_end"] == own[-1]["real_steps_end"]]
        details = {
            "updates": int(self.agent.num_updates),
            "evaluations": self.evaluations,
            "eval_return_last": mean(last) if own else math.nan,
            "last_losses": dict(self.agent.last_losses),
        }
        return self._results(details)

    # --------------------------------------------------------------------------- checkpoint
    def _loop_counters(self) -> dict[str, Any]:
        return {"evaluations": self.evaluations}

    def _load_loop_state(self, state: Mapping[str, Any]) -> None:
        self.evaluations = int(state["counters"]["evaluations"])
