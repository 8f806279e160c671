"""MBPO (Janner et al. 2019, "When to Trust Your Model", Alg. 2) as one resumable loop.

Soft Actor-Critic trained mostly on short *branched* rollouts of a probabilistic ensemble,
started from real states, built from TorchRL pieces and this package's one SAC
(:class:`~torchrl_ramco.warmup.sac.SACWarmup`):

* the real buffer ``D_env`` is the SAC agent's ``TensorDictReplayBuffer``; the agent acts
  through a persistent TorchRL ``Collector``
  (:meth:`~torchrl_ramco.warmup.base.WarmupAgent.stream`), one real step at a time, its first
  ``init_random_frames`` uniformly at random (MBPO's initial exploration, 5000 in the paper);
* the model is a :class:`~torchrl_ramco.modules.ensemble.GaussianEnsembleWorldModel` (7
  members, 5 elites in the paper), fitted by :func:`~torchrl_ramco.trainers.world_model_fit.
  fit_world_model` on all of ``D_env``;
* ``D_model`` is a second ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` whose capacity
  keeps the rollouts of the last ``retain_epochs`` epochs;
* SAC learns from minibatches of ``real_ratio`` real rows and the rest model rows
  (:meth:`~torchrl_ramco.warmup.sac.SACWarmup.gradient_steps`).

The model-data side (the rollouts, ``D_model``, its resizing and the minibatch mix) is a
:class:`~torchrl_ramco.trainers.branched_rollouts.BranchedRollouts` that the trainer composes
(:attr:`MBPOTrainer.rollouts`); this module is the loop, the model refits and the checkpoints.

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
(:func:`~torchrl_ramco.trainers.episodes.record_baselines`): they take no training step and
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
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco._checks import check_float, check_int, check_optional_int
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.trainers._helpers import _prefixed
from torchrl_ramco.trainers.branched_rollouts import (
    TRANSITION_KEYS,
    BranchedRollouts,
    TransitionFn,
    check_schedule,
    rollout_length_at,
)
from torchrl_ramco.trainers.episodes import ForwardFn, HazardFn
from torchrl_ramco.trainers.settings import _FIT_RESERVED, _check_baseline_names, _check_kwargs
from torchrl_ramco.trainers.streamed import StreamedLoop
from torchrl_ramco.trainers.world_model_fit import fit_world_model
from torchrl_ramco.warmup.sac import SACWarmup

# TRANSITION_KEYS, TransitionFn and rollout_length_at live in branched_rollouts; re-exported.
__all__ = ["MBPOTrainer", "TRANSITION_KEYS", "TransitionFn", "rollout_length_at"]

_LOG = logging.getLogger(__name__)


class MBPOTrainer(StreamedLoop):
    """The MBPO loop (Janner et al. 2019, Alg. 2) on an ensemble and this package's SAC.

    See the module docstring for the loop, the rollouts and the checkpoint rule. The model data
    are :attr:`rollouts`, a :class:`~torchrl_ramco.trainers.branched_rollouts.BranchedRollouts`
    built from the rollout arguments below (:attr:`model_buffer`, :meth:`branched_rollouts` and
    :meth:`sample_batch` are its buffer and methods). One row per
    real episode (phase ``"warmup"`` while its last step is in the initial random exploration,
    else ``"train"``) goes to
    :attr:`episodes` in the results format of :mod:`~torchrl_ramco.trainers.results`, its
    ``iteration`` the epoch of the episode's last step (:meth:`epoch_of`; -1 for the initial
    exploration); :meth:`summary` is the run's ``results.json``. Scalars go to ``logger`` at
    every episode end (``train/episode_return``, ``train/episode_length``) and every model
    refit (``model/...`` fit results, buffer rows and rollout length, ``sac/...`` the latest
    SAC losses).

    Args:
        env: the real env, unbatched (batch size ``()``), with ``"observation"`` and a
            ``Bounded`` ``"action"``; the same object the agent was built on.
        model: the ``GaussianEnsembleWorldModel`` (trained in place; paper: ``ensemble_size=7,
            num_elites=5``).
        agent: a fresh :class:`~torchrl_ramco.warmup.sac.SACWarmup` on ``env``: its replay
            buffer is ``D_env``, its ``batch_size`` the SAC minibatch, its
            ``init_random_frames`` (``>= 1``) MBPO's initial exploration.
        total_frames: real steps of the run.
        reward_fn: ``(obs, act, next_obs) -> (..., 1)`` reward of model transitions (e.g. the
            env's ``reward_fn``); ``None``: the model's reward head (``model.reward_head``
            must be True).
        termination_fn: ``(obs, act, next_obs) -> bool (..., 1)``; a terminated model row is
            stored with ``terminated=True`` and its rollout stops. ``None``: never.
        model_train_freq: real steps between model refits (paper 250).
        rollout_freq: real steps between two batches of branched rollouts; ``None``:
            ``model_train_freq`` (MBPO's code).
        model_rollouts_per_step: rollouts per real step (paper 400: 1e5 per 250 steps).
        rollout_length: model steps per rollout without a schedule (paper default 1).
        rollout_schedule: ``None`` or ``(min_epoch, max_epoch, min_length, max_length)``.
        epoch_length: real steps per epoch (paper 1000).
        retain_epochs: epochs of rollouts ``D_model`` keeps (MBPO's ``model_retain_epochs``,
            1 in its configs): capacity ``retain_epochs * epoch_length *
            model_rollouts_per_step * rollout length``.
        updates_per_step: SAC gradient steps per real step (paper 20).
        real_ratio: fraction of real rows in each SAC minibatch, ``int(batch_size *
            real_ratio)`` of them (paper 0.05); all real while ``D_model`` is empty.
        fit_kwargs: keyword arguments of :func:`~torchrl_ramco.trainers.world_model_fit.
            fit_world_model`; ``epochs`` (``>= 1``) is required; ``update_normalizer``
            defaults to True here (the normaliser follows the growing ``D_env``).
        generator: the generator of model fitting and of the rollouts' members and Gaussian
            draws (the agent's own generator drives actions and buffer sampling).
        generators: every other generator in play, by name, checkpointed.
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
        algorithm: the rows' algorithm name.
        env_name: the rows' env name, or ``None``.
        seed: the rows' seed, or ``None``.
        baselines: ``None`` or controllers by name (names non-empty, not ``algorithm``),
            each a TensorDict policy (e.g. :class:`~torchrl_ramco.trainers.baselines.
            UniformPolicy`), run before the initial exploration; their generators belong in
            ``generators``.
        baseline_episodes: real episodes of each baseline (``>= 0``; 0 runs none).
        max_episode_steps: the baseline episodes' step cap; ``None``: ``env.max_steps``
            (required when baselines run and the env has none).

    Examples:
        >>> import torch
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10)
        >>> agent = SACWarmup(env, hidden_sizes=[16], batch_size=16, init_random_frames=20,
        ...                   seed=0)
        >>> model = GaussianEnsembleWorldModel(3, 2, ensemble_size=3, num_elites=2,
        ...                                    hidden_sizes=(16,))
        >>> trainer = MBPOTrainer(env, model, agent, total_frames=40, reward_fn=env.reward_fn,
        ...                       model_train_freq=10, model_rollouts_per_step=4,
        ...                       updates_per_step=1, epoch_length=20,
        ...                       fit_kwargs={"epochs": 2}, progress=False,
        ...                       generator=torch.Generator().manual_seed(0))
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["episodes"], len(trainer.model_buffer)
        (40, 4, 80)
    """

    description = "MBPO"

    def __init__(
        self,
        env: EnvBase,
        model: torch.nn.Module,
        agent: SACWarmup,
        *,
        total_frames: int,
        reward_fn: TransitionFn | None = None,
        termination_fn: TransitionFn | None = None,
        model_train_freq: int = 250,
        rollout_freq: int | None = None,
        model_rollouts_per_step: int = 400,
        rollout_length: int = 1,
        rollout_schedule: Sequence[int] | None = None,
        epoch_length: int = 1000,
        retain_epochs: int = 1,
        updates_per_step: int = 20,
        real_ratio: float = 0.05,
        fit_kwargs: Mapping[str, Any] | None = None,
        generator: torch.Generator | None = None,
        generators: Mapping[str, torch.Generator] | None = None,
        logger: Logger | None = None,
        extra_state: Callable[[], Any] | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        progress: bool = True,
        forward_displacement: ForwardFn | None = None,
        hazard_steps: HazardFn | None = None,
        algorithm: str = "mbpo",
        env_name: str | None = None,
        seed: int | None = None,
        baselines: Mapping[str, Callable[[TensorDictBase], TensorDictBase]] | None = None,
        baseline_episodes: int = 0,
        max_episode_steps: int | None = None,
    ) -> None:
        settings = self.check_arguments(
            agent,
            total_frames=total_frames,
            model_train_freq=model_train_freq,
            rollout_freq=rollout_freq,
            model_rollouts_per_step=model_rollouts_per_step,
            rollout_length=rollout_length,
            rollout_schedule=rollout_schedule,
            epoch_length=epoch_length,
            retain_epochs=retain_epochs,
            updates_per_step=updates_per_step,
            real_ratio=real_ratio,
            fit_kwargs=fit_kwargs,
            algorithm=algorithm,
            env_name=env_name,
            seed=seed,
            baselines=baselines,
            baseline_episodes=baseline_episodes,
            max_episode_steps=max_episode_steps,
        )
        for name, value in settings.items():
            setattr(self, name, value)
        if len(agent.replay_buffer):
            raise ValueError(f"agent must be fresh, got {len(agent.replay_buffer)} stored rows")
        self._init_loop(
            env,
            agent,
            total_frames=self.total_frames,
            algorithm=self.algorithm,
            env_name=self.env_name,
            seed=self.seed,
            generators=generators,
            logger=logger,
            extra_state=extra_state,
            checkpoint_path=checkpoint_path,
            progress=progress,
            forward_displacement=forward_displacement,
            hazard_steps=hazard_steps,
            baselines=baselines,
            baseline_episodes=self.baseline_episodes,
            max_episode_steps=self.max_episode_steps,
            text_logger=_LOG,
        )
        if not isinstance(model, GaussianEnsembleWorldModel):
            raise ValueError(
                f"model must be a GaussianEnsembleWorldModel, got {type(model).__name__}"
            )
        obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
        act_dim = env.action_spec_unbatched.shape[-1]
        if (model.observation_dim, model.action_dim) != (obs_dim, act_dim):
            raise ValueError(
                f"model has observation_dim={model.observation_dim}, action_dim="
                f"{model.action_dim}; env has {obs_dim} and {act_dim}"
            )
        # checks reward_fn, termination_fn and generator; owns D_model and its generation
        self.rollouts = BranchedRollouts(
            model,
            agent,
            reward_fn=reward_fn,
            termination_fn=termination_fn,
            model_rollouts_per_step=self.model_rollouts_per_step,
            rollout_length=self.rollout_length,
            rollout_schedule=self.rollout_schedule,
            epoch_length=self.epoch_length,
            retain_epochs=self.retain_epochs,
            real_ratio=self.real_ratio,
            generator=generator,
        )
        self.model = model
        self.generator = self.rollouts.generator
        self.generators.setdefault("mbpo", self.generator)
        self.batch_size = agent.batch_size
        self.model_optimizer = torch.optim.Adam(
            model.parameters(), lr=float(self.fit_kwargs.get("lr", 1e-3))
        )
        self.device = agent.device
        self.model_fits = 0
        self.last_fit: dict[str, float] = {}

    @staticmethod
    def check_arguments(
        agent: Any,
        *,
        total_frames: int,
        model_train_freq: int = 250,
        rollout_freq: int | None = None,
        model_rollouts_per_step: int = 400,
        rollout_length: int = 1,
        rollout_schedule: Sequence[int] | None = None,
        epoch_length: int = 1000,
        retain_epochs: int = 1,
        updates_per_step: int = 20,
        real_ratio: float = 0.05,
        fit_kwargs: Mapping[str, Any] | None = None,
        algorithm: str = "mbpo",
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
            The settings by argument name, converted (ints, floats, dicts, tuples),
            ``baselines`` excepted (only their names are checked).
        """
        if not isinstance(agent, SACWarmup):
            raise ValueError(f"agent must be a SACWarmup, got {type(agent).__name__}")
        check_int("agent.init_random_frames", agent.init_random_frames, minimum=1)
        model_train_freq = check_int("model_train_freq", model_train_freq, minimum=1)
        rollout_freq = check_optional_int("rollout_freq", rollout_freq, minimum=1)
        fit = _check_kwargs("fit_kwargs", fit_kwargs, fit_world_model, _FIT_RESERVED)
        if "epochs" not in fit:
            raise ValueError("fit_kwargs must set 'epochs' (model epochs per refit)")
        fit["epochs"] = check_int("epochs", fit["epochs"], minimum=1)
        fit.setdefault("update_normalizer", True)
        if not isinstance(algorithm, str) or not algorithm:
            raise ValueError(f"algorithm must be a non-empty string, got {algorithm!r}")
        if env_name is not None and (not isinstance(env_name, str) or not env_name):
            raise ValueError(f"env_name must be None or a non-empty string, got {env_name!r}")
        _check_baseline_names(baselines, algorithm)
        return {
            "total_frames": check_int("total_frames", total_frames, minimum=1),
            "model_train_freq": model_train_freq,
            "rollout_freq": model_train_freq if rollout_freq is None else rollout_freq,
            "model_rollouts_per_step": check_int(
                "model_rollouts_per_step", model_rollouts_per_step, minimum=1
            ),
            "rollout_length": check_int("rollout_length", rollout_length, minimum=1),
            "rollout_schedule": check_schedule(rollout_schedule),
            "epoch_length": check_int("epoch_length", epoch_length, minimum=1),
            "retain_epochs": check_int("retain_epochs", retain_epochs, minimum=1),
            "updates_per_step": check_int("updates_per_step", updates_per_step, minimum=0),
            "real_ratio": check_float("real_ratio", real_ratio, 0.0, 1.0),
            "fit_kwargs": fit,
            "algorithm": algorithm,
            "env_name": env_name,
            "seed": check_optional_int("seed", seed),
            "baseline_episodes": check_int("baseline_episodes", baseline_episodes, minimum=0),
            "max_episode_steps": check_optional_int(
                "max_episode_steps", max_episode_steps, minimum=1
            ),
        }

    # ------------------------------------------------------------------------- properties
    @property
    def init_random_frames(self) -> int:
        """Real steps of uniform-random actions before the loop (the agent's setting)."""
        return self.agent.init_random_frames

    def epoch_of(self, step: int) -> int:
        """Epoch of the loop in which the real step of 0-based index ``step`` is taken.

        ``(step - init_random_frames) // epoch_length``; -1 for the initial exploration.
        """
        k = step - self.init_random_frames
        return -1 if k < 0 else k // self.epoch_length

    def model_buffer_capacity(self, length: int) -> int:
        """Rows of ``D_model``: ``retain_epochs`` epochs of rollouts of ``length`` steps."""
        return self.rollouts.capacity(length)

    @property
    def model_buffer(self) -> Any:
        """``D_model`` (:attr:`rollouts`' ``buffer``; replaced when the schedule resizes it)."""
        return self.rollouts.buffer

    @property
    def current_rollout_length(self) -> int:
        """The rollout length in use (:attr:`rollouts`' ``length``)."""
        return self.rollouts.length

    @property
    def rollout_batches(self) -> int:
        """Calls of :meth:`branched_rollouts` so far."""
        return self.rollouts.batches

    @property
    def model_rows_added(self) -> int:
        """Model transitions added to ``D_model`` so far."""
        return self.rollouts.rows_added

    @property
    def reward_fn(self) -> TransitionFn | None:
        """The reward of model transitions (``None``: the model's reward head)."""
        return self.rollouts.reward_fn

    @property
    def termination_fn(self) -> TransitionFn | None:
        """The termination of model transitions (``None``: never)."""
        return self.rollouts.termination_fn

    # ----------------------------------------------------------------------------- the loop
    def _step(self) -> None:
        k = self.real_steps - self.init_random_frames
        if k >= 0:
            if k % self.model_train_freq == 0:
                self._fit_model()
                self._checkpoint_due = True
            if k % self.rollout_freq == 0:
                self.rollouts.set_epoch(k // self.epoch_length)
                self.branched_rollouts(self.rollout_freq * self.model_rollouts_per_step)
        self._real_step(learn=False)
        if self.real_steps > self.init_random_frames and self.updates_per_step:
            self.agent.gradient_steps(self.updates_per_step, sample=self.sample_batch)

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
            **self.fit_kwargs,
        )
        self.model_fits += 1
        self.last_fit = fit.to_dict()
        metrics = _prefixed("model/", self.last_fit)
        metrics.update(_prefixed("sac/", self.agent.last_losses))
        metrics.update({"model/buffer_rows": float(len(self.model_buffer)),
                        "model/rollout_length": float(self.current_rollout_length),
                        "time/wall_seconds": self._elapsed()})  # fmt: skip
        self._log(metrics)
        _LOG.info(
            "MBPO real step %d: model fit %d (train loss %.4g, %d epochs), %d model rows",
            self.real_steps,
            self.model_fits,
            self.last_fit.get("train_loss", math.nan),
            int(self.last_fit.get("epochs_run", 0)),
            len(self.model_buffer),
        )

    # ------------------------------------------------------------------ branched rollouts
    def branched_rollouts(self, num_rollouts: int) -> int:
        """``num_rollouts`` model rollouts from real states of ``D_env`` into ``D_model``.

        :meth:`BranchedRollouts.generate <torchrl_ramco.trainers.branched_rollouts.
        BranchedRollouts.generate>` of :attr:`rollouts`, at :attr:`current_rollout_length`.

        Returns:
            The model transitions added to ``D_model``.
        """
        return self.rollouts.generate(num_rollouts)

    def sample_batch(self) -> TensorDictBase:
        """One SAC minibatch: ``int(batch_size * real_ratio)`` real rows, then model rows.

        :meth:`BranchedRollouts.sample_batch <torchrl_ramco.trainers.branched_rollouts.
        BranchedRollouts.sample_batch>` of :attr:`rollouts`; keys :data:`TRANSITION_KEYS`.
        """
        return self.rollouts.sample_batch()

    # ------------------------------------------------------------------------------ results
    def summary(self) -> dict[str, Any]:
        """The run's ``results.json`` (:func:`~torchrl_ramco.trainers.results.results_summary`).

        ``details``: ``model_fits``, ``rollout_batches``, ``model_rows_added``,
        ``model_buffer_rows``, ``rollout_length``, ``sac_updates``, ``last_fit`` (the latest
        :class:`~torchrl_ramco.trainers.world_model_fit.FitResult` scalars) and
        ``last_losses`` (the latest SAC losses).
        """
        details = {
            "model_fits": self.model_fits,
            "rollout_batches": self.rollout_batches,
            "model_rows_added": self.model_rows_added,
            "model_buffer_rows": len(self.model_buffer),
            "rollout_length": self.current_rollout_length,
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
