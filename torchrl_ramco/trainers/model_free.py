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

One results row per real episode (:mod:`~torchrl_ramco.results.rows`): phase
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
from collections.abc import Mapping
from typing import Any, ClassVar

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from torchrl_ramco.results.summary import mean
from torchrl_ramco.trainers._helpers import prefixed
from torchrl_ramco.trainers.context import RunContext, SettingsError
from torchrl_ramco.trainers.rollout import controlled_rollouts
from torchrl_ramco.trainers.settings import ModelFreeSettings
from torchrl_ramco.trainers.streamed import StreamedLoop
from torchrl_ramco.warmup.base import WarmupAgent

__all__ = ["ModelFreeTrainer"]

_LOG = logging.getLogger(__name__)


class ModelFreeTrainer(StreamedLoop):
    """A model-free learner trained for ``total_frames`` real steps (paper sec. 6 baselines).

    See the module docstring for the loop, the rows and the evaluations. Scalars go to the
    context's logger at every episode end (``train/episode_return``, ``train/episode_length``
    and the agent's latest losses under ``<algorithm>/``) and every evaluation
    (``eval/return_mean``).

    Args:
        env: the real env, unbatched (batch size ``()``), with ``"observation"`` and a
            ``Bounded`` ``"action"``; the same object the agent was built on.
        agent: a fresh learning :class:`~torchrl_ramco.warmup.base.WarmupAgent` on ``env``
            (SAC, PPO, DDPG): its hyperparameters are the algorithm's.
        settings: the loop's :class:`~torchrl_ramco.trainers.settings.ModelFreeSettings`.
        context: the run's :class:`~torchrl_ramco.trainers.context.RunContext` (its default
            ``algorithm``: ``sac``; default ``baselines``: none); its ``max_episode_steps``
            caps the baseline and evaluation episodes.
        eval_env: the env of the evaluations, a second instance of ``env``'s task (same
            world: Eidos' ``world_seed``), seeded apart; required with ``settings.eval_every``.

    Examples:
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.trainers.context import RunContext
        >>> from torchrl_ramco.warmup.sac import SACWarmup
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> agent = SACWarmup(env, hidden_sizes=[16], batch_size=16, init_random_frames=20,
        ...                   frames_per_batch=10, seed=0)
        >>> eval_env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> settings = ModelFreeSettings(total_frames=60, eval_every=30, eval_episodes=2)
        >>> trainer = ModelFreeTrainer(env, agent, settings,
        ...                            RunContext(algorithm="sac", progress=False),
        ...                            eval_env=eval_env)
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["episodes"], summary["phases"][:3], agent.num_updates
        (60, 6, ['warmup', 'warmup', 'train'], 50)
        >>> summary["eval"]["sac"]["episodes"], summary["eval"]["sac"]["real_steps_end"]
        (4, [30, 30, 60, 60])
    """

    description = "model-free"
    default_algorithm: ClassVar[str] = "sac"
    text_logger: ClassVar[logging.Logger] = _LOG

    def __init__(
        self,
        env: EnvBase,
        agent: WarmupAgent,
        settings: ModelFreeSettings,
        context: RunContext | None = None,
        *,
        eval_env: EnvBase | None = None,
    ) -> None:
        if not isinstance(settings, ModelFreeSettings):
            raise TypeError(f"settings must be a ModelFreeSettings, got {type(settings).__name__}")
        self.check_components(env, agent, settings, eval_env)
        self._init_stream(env, agent, context, settings.total_frames)
        self.settings = settings
        self.eval_seed = settings.eval_seed
        if self.eval_seed is None:
            self.eval_seed = 0 if self.seed is None else self.seed
        if settings.eval_every is not None and self.max_episode_steps is None:
            raise SettingsError("max_episode_steps", " must be given for the evaluations")
        self.eval_env = eval_env
        self.evaluations = 0

    @staticmethod
    def check_components(
        env: EnvBase, agent: Any, settings: ModelFreeSettings, eval_env: EnvBase | None
    ) -> None:
        """Refuse components this loop cannot run on (nothing is built or stepped).

        Raises:
            SettingsError: naming ``agent`` (not a fresh learning agent on ``env``), ``env``
                or ``eval_env`` (missing with ``settings.eval_every``, or ``env`` itself).
        """
        if not isinstance(agent, WarmupAgent) or not agent.has_policy:
            raise SettingsError(
                "agent",
                f" must be a learning WarmupAgent (SAC, PPO, DDPG), got {type(agent).__name__}",
            )
        StreamedLoop.check_components(env, agent)
        if settings.eval_every is not None:
            if not isinstance(eval_env, EnvBase):
                raise SettingsError(
                    "eval_env",
                    f" must be a torchrl EnvBase when eval_every is set, got "
                    f"{type(eval_env).__name__}",
                )
            if eval_env is env:
                raise SettingsError(
                    "eval_env", " must be another env than env (whose episode runs)"
                )

    # ----------------------------------------------------------------------------- the loop
    def _step(self) -> None:
        self._real_step(learn=True)
        if self.settings.eval_every is not None and self.real_steps % self.settings.eval_every == 0:
            self.evaluate()
        if (
            self.settings.checkpoint_every is not None
            and self.real_steps % self.settings.checkpoint_every == 0
        ):
            self._checkpoint_due = True

    def _record(self, data: TensorDictBase) -> None:
        rows = len(self.episodes)
        super()._record(data)
        if len(self.episodes) > rows:
            self._log(prefixed(f"{self.algorithm}/", self.agent.last_losses))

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
            self.settings.eval_episodes,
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
        """The run's ``results.json`` (:func:`~torchrl_ramco.results.summary.results_summary`).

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
