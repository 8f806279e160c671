"""MBPO (Janner et al. 2019, "When to Trust Your Model", Alg. 2) as one resumable loop.

Soft Actor-Critic trained mostly on short *branched* rollouts of a probabilistic ensemble,
started from real states, built from TorchRL pieces and this package's one SAC
(:class:`~torchrl_ramco.warmup.sac.SACWarmup`):

* the real buffer ``D_env`` is the SAC agent's ``TensorDictReplayBuffer``; the agent acts
  through a persistent TorchRL ``Collector``
  (:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`), one real step at a time, its first
  ``init_random_frames`` uniformly at random (MBPO's initial exploration, 5000 in the paper);
* the model is a :class:`~torchrl_ramco.modules.ensemble.GaussianEnsembleWorldModel` (7
  members, 5 elites in the paper), fitted by :func:`~torchrl_ramco.fitting.fit.
  fit_world_model` on all of ``D_env``;
* ``D_model`` is a second ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` whose capacity
  keeps the rollouts of the last ``retain_epochs`` epochs;
* SAC learns from minibatches of ``real_ratio`` real rows and the rest model rows
  (:meth:`~torchrl_ramco.warmup.sac.SACWarmup.gradient_steps`).

The model-data side (the rollouts, ``D_model``, its resizing and the minibatch mix) is a
:class:`~torchrl_ramco.trainers.branched_rollouts.BranchedRollouts` that the trainer composes
(:attr:`MBPOTrainer.rollouts`: its ``buffer`` is ``D_model``, its ``length`` the rollout length
in use); this module is the loop, the model refits and the checkpoints. The loop's settings
are an :class:`~torchrl_ramco.trainers.settings.MBPOSettings`, the run's context a
:class:`~torchrl_ramco.trainers.context.RunContext`.

Once the initial exploration is over, at ``k = real_steps - init_random_frames`` real steps into
the loop (the order of MBPO's code):

1. if ``k % model_train_freq == 0`` (250): refit the ensemble on ``D_env`` (elites chosen by
   holdout loss);
2. if ``k % rollout_freq == 0``: ``rollout_freq * model_rollouts_per_step`` branched rollouts
   (paper: every 250 steps, 1e5 = 250 x 400, as MBPO's and mbrl-lib's code batch them;
   ``rollout_freq=1`` rolls out 400 every step, as Alg. 2 reads), each from a real state drawn
   from ``D_env``, of ``rollout_length`` model steps: actions from the stochastic SAC actor, a
   random elite per row and step, the next state drawn from its Gaussian, the reward from the
   env's known ``reward_fn`` (or the model's reward head), an optional ``termination_fn``
   stopping terminated rows; rows whose prediction is not finite are dropped;
3. one real step with the SAC actor into ``D_env``;
4. ``updates_per_step`` SAC gradient steps (paper: 20) on mixed minibatches.

Before all this (once, when a run starts, not when it resumes), each of the optional
``baselines`` controllers (random and zero actions in the recipe) runs ``baseline_episodes``
real episodes, recorded as ``"eval"`` rows by the same code as RAMCO's baselines
(:func:`~torchrl_ramco.trainers.run.record_baselines`): they take no training step and
join neither ``D_env`` nor the model's data.

An *epoch* is ``epoch_length`` (1000) real steps of the loop, counted from the end of the initial
exploration (as MBPO's and mbrl-lib's epochs); the optional ``rollout_schedule``
``(min_epoch, max_epoch, min_length, max_length)`` grows the rollout length linearly from
``min_length`` at ``min_epoch`` to ``max_length`` at ``max_epoch`` (MBPO's configs, e.g.
``(20, 100, 1, 15)`` on Hopper), and ``D_model`` is resized with it, keeping its newest rows.

**Checkpoints** are due after each model refit and written at the next episode's end and at
the end of the run, by the rule of :class:`~torchrl_ramco.trainers.streamed.StreamedLoop`, the
one-step-at-a-time loop this trainer shares with the model-free baselines (a run rebuilt from a
checkpoint continues exactly as the uninterrupted one).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from torchrl.envs import EnvBase

from torchrl_ramco._checks import check_int
from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.results.transitions import TRANSITION_KEYS
from torchrl_ramco.trainers._helpers import prefixed
from torchrl_ramco.trainers.branched_rollouts import BranchedRollouts, TransitionFn
from torchrl_ramco.trainers.context import RunContext, SettingsError, checked
from torchrl_ramco.trainers.settings import MBPOSettings
from torchrl_ramco.trainers.streamed import StreamedLoop
from torchrl_ramco.warmup.sac import SACWarmup

__all__ = ["MBPOTrainer"]

_LOG = logging.getLogger(__name__)


class MBPOTrainer(StreamedLoop):
    """The MBPO loop (Janner et al. 2019, Alg. 2) on an ensemble and this package's SAC.

    See the module docstring for the loop, the rollouts and the checkpoint rule. The model data
    are :attr:`rollouts`, a :class:`~torchrl_ramco.trainers.branched_rollouts.BranchedRollouts`
    built from the settings' rollout fields (:data:`BranchedRollouts.SETTINGS`). One row per
    real episode (phase ``"warmup"`` while its last step is in the initial random exploration,
    else ``"train"``) goes to :attr:`episodes` in the results format of
    :mod:`~torchrl_ramco.results.rows`, its ``iteration`` the epoch of the episode's last
    step (:meth:`epoch_of`; -1 for the initial exploration); :meth:`summary` is the run's
    ``results.json``. Scalars go to the context's logger at every episode end
    (``train/episode_return``, ``train/episode_length``) and every model refit (``model/...``
    fit results, buffer rows and rollout length, ``sac/...`` the latest SAC losses).

    Args:
        env: the real env, unbatched (batch size ``()``), with ``"observation"`` and a
            ``Bounded`` ``"action"``; the same object the agent was built on.
        model: the ``GaussianEnsembleWorldModel`` (trained in place; paper: ``ensemble_size=7,
            num_elites=5``).
        agent: a fresh :class:`~torchrl_ramco.warmup.sac.SACWarmup` on ``env``: its replay
            buffer is ``D_env``, its ``batch_size`` the SAC minibatch, its
            ``init_random_frames`` (``>= 1``) MBPO's initial exploration.
        settings: the loop's :class:`~torchrl_ramco.trainers.settings.MBPOSettings`.
        context: the run's :class:`~torchrl_ramco.trainers.context.RunContext` (its default
            ``baselines``: none; they run before the initial exploration).
        reward_fn: ``(obs, act, next_obs) -> (..., 1)`` reward of model transitions (e.g. the
            env's ``reward_fn``); ``None``: the model's reward head (``model.reward_head``
            must be True).
        termination_fn: ``(obs, act, next_obs) -> bool (..., 1)``; a terminated model row is
            stored with ``terminated=True`` and its rollout stops. ``None``: never.
        generator: the generator of model fitting and of the rollouts' members and Gaussian
            draws (the agent's own generator drives actions and buffer sampling).

    Examples:
        >>> import torch
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
        >>> from torchrl_ramco.trainers.context import RunContext
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> agent = SACWarmup(env, hidden_sizes=[16], batch_size=16, init_random_frames=20,
        ...                   seed=0)
        >>> model = GaussianEnsembleWorldModel(3, 2, ensemble_size=3, num_elites=2,
        ...                                    hidden_sizes=(16,))
        >>> settings = MBPOSettings(total_frames=40, model_train_freq=10,
        ...                         model_rollouts_per_step=4, updates_per_step=1,
        ...                         epoch_length=20, fit={"epochs": 2})
        >>> trainer = MBPOTrainer(env, model, agent, settings, RunContext(progress=False),
        ...                       reward_fn=env.reward_fn,
        ...                       generator=torch.Generator().manual_seed(0))
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["episodes"], len(trainer.rollouts.buffer)
        (40, 4, 80)
    """

    description = "MBPO"
    default_algorithm: ClassVar[str] = "mbpo"
    text_logger: ClassVar[logging.Logger] = _LOG

    def __init__(
        self,
        env: EnvBase,
        model: torch.nn.Module,
        agent: SACWarmup,
        settings: MBPOSettings,
        context: RunContext | None = None,
        *,
        reward_fn: TransitionFn | None = None,
        termination_fn: TransitionFn | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(settings, MBPOSettings):
            raise TypeError(f"settings must be an MBPOSettings, got {type(settings).__name__}")
        self.check_components(env, model, agent, reward_fn)
        self._init_stream(env, agent, context, settings.total_frames)
        self.settings = settings
        # checks reward_fn, termination_fn and generator; owns D_model and its generation
        self.rollouts = BranchedRollouts(
            model,
            agent,
            reward_fn=reward_fn,
            termination_fn=termination_fn,
            generator=generator,
            **{name: getattr(settings, name) for name in BranchedRollouts.SETTINGS},
        )
        self.model = model
        self.generator = self.rollouts.generator
        self.generators.setdefault("mbpo", self.generator)
        self.model_optimizer = torch.optim.Adam(
            model.parameters(), lr=float(settings.fit.get("lr", 1e-3))
        )
        self.model_fits = 0
        self.last_fit: dict[str, float] = {}

    @staticmethod
    def check_components(
        env: EnvBase, model: Any, agent: Any, reward_fn: TransitionFn | None = None
    ) -> None:
        """Refuse components this loop cannot run on (nothing is built or stepped).

        Raises:
            SettingsError: naming ``env``, ``agent`` (not a fresh :class:`SACWarmup` on
                ``env`` with ``init_random_frames >= 1``) or ``model`` (not a
                ``GaussianEnsembleWorldModel`` of the env's dimensions, or without a reward
                head when ``reward_fn`` is ``None``).
        """
        if not isinstance(agent, SACWarmup):
            raise SettingsError("agent", f" must be a SACWarmup, got {type(agent).__name__}")
        StreamedLoop.check_components(env, agent)
        checked("agent.init_random_frames", check_int, agent.init_random_frames, minimum=1)
        if len(agent.replay_buffer):
            raise SettingsError(
                "agent", f" must be fresh, got {len(agent.replay_buffer)} stored rows"
            )
        if not isinstance(model, GaussianEnsembleWorldModel):
            raise SettingsError(
                "model", f" must be a GaussianEnsembleWorldModel, got {type(model).__name__}"
            )
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = env.action_spec_unbatched.shape[-1]
        if (model.observation_dim, model.action_dim) != (obs_dim, act_dim):
            raise SettingsError(
                "model",
                f" has observation_dim={model.observation_dim}, action_dim={model.action_dim}; "
                f"env has {obs_dim} and {act_dim}",
            )
        if reward_fn is None and not model.reward_head:
            raise SettingsError(
                "model", ": reward_fn is None and the model has no reward head: give one"
            )

    def epoch_of(self, step: int) -> int:
        """Epoch of the loop in which the real step of 0-based index ``step`` is taken.

        ``(step - agent.init_random_frames) // epoch_length``; -1 for the initial exploration.
        """
        k = step - self.agent.init_random_frames
        return -1 if k < 0 else k // self.settings.epoch_length

    # ----------------------------------------------------------------------------- the loop
    def _step(self) -> None:
        k = self.real_steps - self.agent.init_random_frames
        if k >= 0:
            if k % self.settings.model_train_freq == 0:
                self._fit_model()
                self._checkpoint_due = True
            if k % self.settings.rollout_freq == 0:
                self.rollouts.set_epoch(k // self.settings.epoch_length)
                self.rollouts.generate(
                    self.settings.rollout_freq * self.settings.model_rollouts_per_step
                )
        self._real_step(learn=False)
        if self.real_steps > self.agent.init_random_frames and self.settings.updates_per_step:
            self.agent.gradient_steps(
                self.settings.updates_per_step, sample=self.rollouts.sample_batch
            )

    def _phase_of(self, step: int) -> tuple[str, int]:
        """``("warmup", -1)`` in the initial exploration, else ``("train", epoch)``."""
        epoch = self.epoch_of(step)
        # The initial random exploration is MBPO's warm-up (as the random episodes that start
        # PETS and MBMF), so figures shade every algorithm's warm-up alike.
        return ("warmup" if epoch < 0 else "train"), epoch

    def _fit_model(self) -> None:
        rb = self.agent.replay_buffer
        data = rb.storage.get(slice(0, len(rb))).select(*TRANSITION_KEYS)
        fit = fit_world_model(
            self.model,
            data,
            optimizer=self.model_optimizer,
            generator=self.generator,
            progress=False,
            **self.settings.fit,
        )
        self.model_fits += 1
        self.last_fit = fit.to_dict()
        metrics = prefixed("model/", self.last_fit)
        metrics.update(prefixed("sac/", self.agent.last_losses))
        metrics.update({"model/buffer_rows": float(len(self.rollouts.buffer)),
                        "model/rollout_length": float(self.rollouts.length),
                        "time/wall_seconds": self._elapsed()})  # fmt: skip
        self._log(metrics)
        _LOG.info(
            "MBPO real step %d: model fit %d (train loss %.4g, %d epochs), %d model rows",
            self.real_steps,
            self.model_fits,
            self.last_fit.get("train_loss", math.nan),
            int(self.last_fit.get("epochs_run", 0)),
            len(self.rollouts.buffer),
        )

    # ------------------------------------------------------------------------------ results
    def summary(self) -> dict[str, Any]:
        """The run's ``results.json`` (:func:`~torchrl_ramco.results.summary.results_summary`).

        ``details``: ``model_fits``, ``rollout_batches``, ``model_rows_added``,
        ``model_buffer_rows``, ``rollout_length``, ``sac_updates``, ``last_fit`` (the latest
        :class:`~torchrl_ramco.fitting.fit.FitResult` scalars) and
        ``last_losses`` (the latest SAC losses).
        """
        details = {
            "model_fits": self.model_fits,
            "rollout_batches": self.rollouts.batches,
            "model_rows_added": self.rollouts.rows_added,
            "model_buffer_rows": len(self.rollouts.buffer),
            "rollout_length": self.rollouts.length,
            "sac_updates": self.agent.num_updates,
            "last_fit": dict(self.last_fit),
            "last_losses": dict(self.agent.last_losses),
        }
        return self._results(details)

    # --------------------------------------------------------------------------- checkpoint
    def _loop_counters(self) -> dict[str, Any]:
        return {
            "model_fits": self.model_fits,
            "rollout_batches": self.rollouts.batches,
            "model_rows_added": self.rollouts.rows_added,
            "rollout_length": self.rollouts.length,
        }

    def _loop_state(self) -> dict[str, Any]:
        return {
            "last_fit": dict(self.last_fit),
            "model": self.model.state_dict(),
            "model_optimizer": self.model_optimizer.state_dict(),
            "model_buffer": self.rollouts.buffer_state_dict(),
        }

    def _load_loop_state(self, state: Mapping[str, Any]) -> None:
        counters = state["counters"]
        self.model_fits = int(counters["model_fits"])
        self.last_fit = dict(state["last_fit"])
        self.model.load_state_dict(state["model"])
        self.model_optimizer.load_state_dict(state["model_optimizer"])
        self.rollouts.restore(
            length=counters["rollout_length"],
            buffer_state=state["model_buffer"],
            batches=counters["rollout_batches"],
            rows_added=counters["model_rows_added"],
        )
