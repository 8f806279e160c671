"""Algorithm 1 of RAMCO (Yu & Rosendo 2021) as a resumable library loop.

``RAMCOTrainer`` composes the pieces of this package, each built and configured by its caller:

1. *Baselines*: a few real episodes of each baseline controller (random and zero actions, a
   planner on the true dynamics, ...: :mod:`~torchrl_ramco.trainers.baselines`), for comparison
   only (they are not added to D).
2. *Warm-up* (sec. 4.2.1): the warm-up agent collects ``warmup_frames`` real transitions; all
   of them initialise the dataset D.
3. *Each iteration*, until ``num_iterations`` or the real-step budget ``total_frames``
   (:mod:`~torchrl_ramco.trainers.settings`):
   fit the world model on D (Eq. 5) → C controlled rollouts of the real env with the
   planner choosing every action (Eq. 9-12, MPC) → multi-step validation of the model on those
   rollouts (Eq. 7-8; they were not in its training data) → merge them into D → update the
   warm-up policy from them (Alg. 1, last line; an on-policy agent such as PPO collects real
   frames of its own for this, and they join D too) → checkpoint.

The same loop runs PETS (Chua et al. 2018: an ensemble, CEM, the mean return, one random
warm-up episode, one rollout per iteration, a frozen warm-up policy) and the model-based part
of MBMF (Nagabandi et al. 2018: a deterministic MLP and random shooting), named by
``algorithm`` in the results. Every real episode becomes one row of the results format of
:mod:`~torchrl_ramco.trainers.results` (``episodes.csv``); :meth:`RAMCOTrainer.summary` is its
``results.json``.

A checkpoint (see :mod:`~torchrl_ramco.trainers.checkpoint`) is written atomically after the
warm-up and after every iteration; :meth:`RAMCOTrainer.load_state_dict` continues from it.

The warm-up agent and the planner are whatever objects implement
:class:`~torchrl_ramco.trainers.protocols.WarmupAgentProtocol` and
:class:`~torchrl_ramco.trainers.protocols.PlannerProtocol`; everything else the loop needs
arrives through the constructor, which is cheap (no real step, no file). One line per phase
goes to the ``logging`` logger of this module (a recipe's log file, e.g. Hydra's).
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

from torchrl_ramco.trainers._helpers import (
    _prefixed,
    _rewrite_csv,
    iteration_metrics,
    iteration_row,
)
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.trainers.checkpoint import (
    capture_object_rngs,
    capture_rng_state,
    restore_object_rngs,
    restore_rng_state,
    save_checkpoint,
)
from torchrl_ramco.trainers.episodes import EpisodeLog, record_baselines
from torchrl_ramco.trainers.protocols import PlannerProtocol, WarmupAgentProtocol, check_protocol
from torchrl_ramco.trainers.results import complete_rows, mean, results_summary
from torchrl_ramco.trainers.rollout import TRANSITION_KEYS, controlled_rollouts, valid_steps
from torchrl_ramco.trainers.settings import check_settings
from torchrl_ramco.trainers.world_model_fit import fit_world_model
from torchrl_ramco.trainers.world_model_validation import multi_step_validation

__all__ = ["RAMCOTrainer", "TRANSITION_KEYS"]

_LOG = logging.getLogger(__name__)


class RAMCOTrainer:
    """The RAMCO loop (Algorithm 1): warm-up, then fit / plan / merge / update per iteration.

    Args:
        env: the real env, batch size ``()`` or ``(B,)``; with ``B > 1`` every real step plans
            all ``B`` rows in one planner call.
        world_model: the world model fitted by :func:`~torchrl_ramco.trainers.world_model_fit.
            fit_world_model` (trained in place).
        planner: an MPC planner on a model env of ``world_model`` (e.g. ``CVaRPlanner``)
            implementing :class:`~torchrl_ramco.trainers.protocols.PlannerProtocol`, called as
            ``planner(td)`` on ``td["observation"]`` of shape ``(*batch, obs_dim)``.
        warmup_agent: an agent implementing :class:`~torchrl_ramco.trainers.protocols.
            WarmupAgentProtocol`, e.g. one of :func:`torchrl_ramco.warmup.base.
            make_warmup_agent`.
        warmup_frames, num_iterations, total_frames, max_episode_steps,
            rollouts_per_iteration, baseline_episodes, policy_updates, fit_kwargs,
            validation_kwargs, algorithm, env_name, seed: the loop's settings, documented and
            checked by :func:`~torchrl_ramco.trainers.settings.check_settings` (also
            :meth:`check_arguments`); they become attributes of the same names.
        baselines: the baseline controllers by name (see :mod:`~torchrl_ramco.trainers.
            baselines`), each a TensorDict policy or planner run through
            :func:`~torchrl_ramco.trainers.rollout.controlled_rollouts`; default
            ``{"random": UniformPolicy(env.action_spec, generator)}``. Their names are their
            rows' ``algorithm`` (phase ``eval``), so ``algorithm`` is reserved.
        forward_displacement: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` forward
            displacement in metres (e.g. :func:`~torchrl_ramco.trainers.baselines.
            forward_displacement` on AntX), recorded as ``"forward_m"`` of every episode;
            ``None`` (envs without a position): NaN. Warm-up and PPO-update episodes get it
            only from an unbatched env (the agents' data interleave the envs of a batch).
        hazard_steps: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` steps whose next state
            lies in the env's hazard region (e.g. :meth:`~torchrl_ramco.envs.eidos.EidosEnv.
            hazard_steps` of a hazard Eidos), recorded as ``"hazard_steps"`` of every episode
            as ``forward_displacement`` is; ``None`` (no hazard): NaN.
        generator: the generator of model fitting, validation and the baseline's actions.
        generators: every other generator the run's components sample from (planner, model
            env, warm-up agent, ...), by name: their states are checkpointed.
        logger: a TorchRL logger, or ``None``.
        extra_state: a ``() -> picklable`` whose value every checkpoint stores as
            ``state["extra"]`` (the recipe saves the process-global RNG states there); the
            trainer never restores it: that is its caller's business.
        checkpoint_path: where to write checkpoints, or ``None`` for none.
        progress: show tqdm bars (warm-up, model fitting, controlled rollouts).

    Examples:
        >>> import torch
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.envs.model_based import DropoutModelEnv
        >>> from torchrl_ramco.modules.planners.cvar import CVaRPlanner
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> from torchrl_ramco.warmup.random_agent import RandomWarmup
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=5)
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(8, 8))
        >>> planner = CVaRPlanner(DropoutModelEnv.from_env(env, model), planning_horizon=2,
        ...                       optim_steps=1, num_candidates=4, num_particles=2,
        ...                       generator=torch.Generator().manual_seed(0))
        >>> trainer = RAMCOTrainer(env, model, planner, RandomWarmup(env, seed=0),
        ...                        warmup_frames=20, num_iterations=1, max_episode_steps=5,
        ...                        rollouts_per_iteration=1, fit_kwargs={"epochs": 1},
        ...                        validation_kwargs={"horizons": [1]},
        ...                        generator=torch.Generator().manual_seed(0), progress=False)
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["phases"], len(summary["details"]["iterations"])
        (25, ['warmup', 'warmup', 'warmup', 'warmup', 'control'], 1)

        ``recipes/ramco.py`` builds the full run from ``conf/``.
    """

    def __init__(
        self,
        env: EnvBase,
        world_model: torch.nn.Module,
        planner: PlannerProtocol,
        warmup_agent: WarmupAgentProtocol,
        *,
        warmup_frames: int,
        num_iterations: int | None = None,
        total_frames: int | None = None,
        max_episode_steps: int,
        rollouts_per_iteration: int = 2,
        baselines: Mapping[str, Callable[[TensorDictBase], TensorDictBase]] | None = None,
        baseline_episodes: int = 2,
        forward_displacement: Callable[[TensorDictBase], torch.Tensor] | None = None,
        hazard_steps: Callable[[TensorDictBase], torch.Tensor] | None = None,
        policy_updates: int | None = None,
        fit_kwargs: Mapping[str, Any] | None = None,
        validation_kwargs: Mapping[str, Any] | None = None,
        algorithm: str = "ramco",
        env_name: str | None = None,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        generators: Mapping[str, torch.Generator] | None = None,
        logger: Logger | None = None,
        extra_state: Callable[[], Any] | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        progress: bool = True,
        exploration_noise: float = 0.0,
    ) -> None:
        check_protocol("planner", planner, PlannerProtocol)
        settings = self.check_arguments(
            warmup_agent,
            warmup_frames=warmup_frames,
            num_iterations=num_iterations,
            total_frames=total_frames,
            max_episode_steps=max_episode_steps,
            rollouts_per_iteration=rollouts_per_iteration,
            baseline_episodes=baseline_episodes,
            policy_updates=policy_updates,
            fit_kwargs=fit_kwargs,
            validation_kwargs=validation_kwargs,
            baselines=baselines,
            algorithm=algorithm,
            env_name=env_name,
            seed=seed,
            exploration_noise=exploration_noise,
        )
        # warmup_frames, num_iterations, ..., seed: the settings' names (see check_settings).
        vars(self).update(settings)
        self.env, self.world_model, self.planner = env, world_model, planner
        self.agent, self.generator = warmup_agent, generator
        if baselines is None:
            baselines = {"random": UniformPolicy(env.action_spec, generator)}
        self.baselines = dict(baselines)
        self.forward_displacement = forward_displacement
        self.hazard_steps = hazard_steps
        self.generators = dict(generators or {})
        if generator is not None:
            self.generators.setdefault("fit", generator)
        self.logger, self.progress = logger, progress
        self.extra_state = extra_state
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        # The optimiser lives across iterations (and in the checkpoint): Alg. 1 retrains the
        # same model on the growing D rather than starting over.
        self.model_optimizer = torch.optim.Adam(
            world_model.parameters(), lr=float(self.fit_kwargs.get("lr", 1e-3))
        )

        self.phase = "start"  # "start" -> "iterating"
        self.iteration = 0  # completed iterations
        self.real_steps = 0  # transitions in D
        self.num_fallbacks = 0
        self.wall_time = 0.0
        self.dataset: TensorDictBase | None = None
        self.episode_log = EpisodeLog(
            algorithm=self.algorithm,
            env_name=self.env_name,
            seed=self.seed,
            batch_size=env.batch_size,
            forward_displacement=forward_displacement,
            hazard_steps=hazard_steps,
        )
        self.baseline_ms: dict[str, float] = {}  # planner ms per real step of each baseline
        self.iterations: list[dict[str, float]] = []
        self.validation = None
        self._t0: float | None = None  # perf_counter() when the running train() started
        self._wall0 = 0.0  # wall_time then

    #: The constructor's checks of the loop's settings, on their own (nothing is built):
    #: :func:`~torchrl_ramco.trainers.settings.check_settings`.
    check_arguments = staticmethod(check_settings)

    # ----------------------------------------------------------------------------- the loop
    def train(self) -> dict[str, Any]:
        """Run (or continue) the loop to the end; returns :meth:`summary`."""
        self._t0, self._wall0 = time.perf_counter(), self.wall_time
        if self.phase == "start":
            if self.baseline_episodes:
                self._baseline()
            self._warmup()
            self.phase = "iterating"
            self.save()
        while not self._finished():
            self._iterate(self.iteration)
            self.iteration += 1
            self.save()
        return self.summary()

    def _finished(self) -> bool:
        # Checked between iterations only: an iteration is never cut mid-episode.
        if self.num_iterations is not None and self.iteration >= self.num_iterations:
            return True
        return self.total_frames is not None and self.real_steps >= self.total_frames

    def _baseline(self) -> None:
        done = record_baselines(
            self.episode_log,
            self.env,
            self.baselines,
            self.baseline_episodes,
            max_steps=self.max_episode_steps,
            real_steps=self.real_steps,
            clock=self._elapsed,
            progress=self.progress,
            text_logger=_LOG,
        )
        for name, (rows, ms) in done.items():
            self.baseline_ms[name] = ms
            self._log_returns(f"baseline/{name}/episode_return", rows)

    def _warmup(self) -> None:
        t0 = self._elapsed()
        data = self.agent.collect(self.warmup_frames, progress=self.progress)
        self.dataset = data.select(*TRANSITION_KEYS).reshape(-1).clone()
        self.real_steps = self.dataset.shape[0]
        returns = [float(r) for r in self.agent.episode_returns]
        rows = self.episode_log.record_segment(
            "warmup", data, returns, start=0, t0=t0, t1=self._elapsed()
        )
        self._log_returns("warmup/episode_return", rows)
        self._log(_prefixed("warmup/", self.agent.last_losses))
        self._log({"steps/real": self.real_steps, "time/wall_seconds": self._elapsed()})
        _LOG.info(
            "warm-up: %d real transitions, %d episodes, return %.3f",
            self.real_steps,
            len(returns),
            mean(returns),
        )

    def _iterate(self, iteration: int) -> None:
        extra = {}
        if self.fit_kwargs.get("aggregated_fraction") is not None:
            # D is the warm-up data followed by the aggregated rollouts (the warm-up agent's
            # updates add no rows): the first warmup_frames rows are the warm-up's.
            extra["aggregated_from"] = min(self.warmup_frames, self.dataset.shape[0])
        fit = fit_world_model(
            self.world_model,
            self.dataset,
            optimizer=self.model_optimizer,
            generator=self.generator,
            progress=self.progress,
            **self.fit_kwargs,
            **extra,
        )
        self._log(_prefixed("model/", fit.to_dict()))

        fallback = self.agent.policy if self.agent.has_policy else None
        before = int(self.planner.num_fallbacks)
        t0 = self._elapsed()
        rollouts, policy = controlled_rollouts(
            self.env,
            self.planner,
            self.rollouts_per_iteration,
            max_steps=self.max_episode_steps,
            fallback_policy=fallback,
            progress=self.progress,
            description=f"{self.algorithm} iteration {iteration}",
            action_noise=self.exploration_noise,
            generator=self.generator,
        )
        fallbacks = int(self.planner.num_fallbacks) - before + policy.num_fallbacks
        self.num_fallbacks += fallbacks

        rows = self.episode_log.record_rollouts(
            "control",
            rollouts,
            real_steps=self.real_steps,
            t0=t0,
            t1=self._elapsed(),
            iteration=iteration,
        )
        self._log_returns("rollout/episode_return", rows)

        self.validation = multi_step_validation(
            self.world_model, rollouts, generator=self.generator, **self.validation_kwargs
        )
        # Episodes that ended early are padded in ``rollouts``: only their real steps join D.
        new = valid_steps(rollouts).select(*TRANSITION_KEYS)
        self.dataset = torch.cat([self.dataset, new], 0)
        self.real_steps = self.dataset.shape[0]

        returns_before, t0 = len(self.agent.episode_returns), self._elapsed()
        losses = self.agent.update(new, num_updates=self.policy_updates, progress=self.progress)
        self._merge_update_transitions(returns_before, t0)
        row = iteration_row(iteration, rows, policy, fallbacks, fit.to_dict()["train_loss"])
        self.iterations.append(row)
        metrics = iteration_metrics(row, policy, self.validation, losses)
        metrics.update(
            {
                "planner/fallbacks_total": float(self.num_fallbacks),
                "steps/real": float(self.real_steps),
                "time/wall_seconds": self._elapsed(),
            }
        )
        self._log(metrics)
        of = "" if self.num_iterations is None else f"/{self.num_iterations}"
        _LOG.info(
            "iteration %d%s: return %.3f +- %.3f over %d episodes, model train loss %.4g, "
            "%.1f ms per planner step, %d fallbacks, %d real transitions",
            iteration + 1,
            of,
            row["return_mean"],
            row["return_std"],
            len(rows),
            row["model_train_loss"],
            row["planner_ms_per_step"],
            fallbacks,
            self.real_steps,
        )

    def _merge_update_transitions(self, returns_before: int, t0: float) -> None:
        """Real frames an on-policy agent collected for its own update (PPO) also go into D."""
        extra = self.agent.last_update_transitions
        if extra is None or extra.numel() == 0:
            return
        start = self.real_steps
        self.dataset = torch.cat([self.dataset, extra.select(*TRANSITION_KEYS).reshape(-1)], 0)
        self.real_steps = self.dataset.shape[0]
        returns = [float(r) for r in self.agent.episode_returns[returns_before:]]
        rows = self.episode_log.record_segment(
            "update",
            extra,
            returns,
            start=start,
            t0=t0,
            t1=self._elapsed(),
            iteration=self.iteration,
        )
        self._log_returns("policy/episode_return", rows)

    # ------------------------------------------------------------------------------ results
    @property
    def episodes(self) -> list[dict[str, Any]]:
        """The results rows of every real episode so far, in order: ``episodes.csv``."""
        return self.episode_log.rows

    def summary(self) -> dict[str, Any]:
        """The run's ``results.json``: :func:`~torchrl_ramco.trainers.results.results_summary`.

        Returns:
            The keys common to every algorithm (one ``"eval"`` entry per baseline), and under
            ``"details"`` this loop's own: ``"iterations"`` (a row per iteration),
            ``"fallbacks"``, ``"warmup_return"`` / ``"warmup_return_last"`` (all / the last C
            warm-up episodes), ``"baseline_ms_per_step"``, ``"validation"`` (the last
            iteration's table or ``None``); ``docs/architecture.md``, "Results format".
        """
        warmup = [e["return"] for e in self.episodes if e["phase"] == "warmup"]
        details = {
            "iterations": [dict(row) for row in self.iterations],
            "fallbacks": self.num_fallbacks,
            "warmup_return": mean(warmup),
            "warmup_return_last": mean(warmup[-self.rollouts_per_iteration :]),
            "baseline_ms_per_step": dict(self.baseline_ms),
            "validation": None if self.validation is None else self.validation.to_dict(),
        }
        return results_summary(
            self.episodes,
            algorithm=self.algorithm,
            env=self.env_name,
            seed=self.seed,
            real_steps=self.real_steps,
            wall_s=self._elapsed(),
            details=details,
        )

    # --------------------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the run exactly (see the module docstring)."""
        self.wall_time = self._elapsed()
        return {
            "counters": {
                "phase": self.phase,
                "iteration": self.iteration,
                "real_steps": self.real_steps,
                "num_fallbacks": self.num_fallbacks,
                "wall_time": self.wall_time,
            },
            "dataset": self.dataset,
            "episodes": [dict(e) for e in self.episodes],
            "baseline_ms": dict(self.baseline_ms),
            "iterations": [dict(r) for r in self.iterations],
            "validation": self.validation,
            "world_model": self.world_model.state_dict(),
            "model_optimizer": self.model_optimizer.state_dict(),
            "agent": self.agent.state_dict(),
            "planner": self.planner.state_dict(),
            # The trainer's own generators only: global RNGs belong to the application.
            "rng": capture_rng_state(self.generators, include_global=False),
            "env_rng": capture_object_rngs(self.env),
            "logger": self.logger.state_dict() if self.logger is not None else None,
            "extra": None if self.extra_state is None else self.extra_state(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` into a trainer built the same way."""
        counters = state["counters"]
        self.phase, self.iteration = counters["phase"], counters["iteration"]
        self.real_steps, self.num_fallbacks = counters["real_steps"], counters["num_fallbacks"]
        self.wall_time = counters["wall_time"]
        self.dataset = state["dataset"]
        self.episode_log.rows = complete_rows(state["episodes"])  # no hazard_steps: NaN
        self.baseline_ms = dict(state["baseline_ms"])
        self.iterations = [dict(r) for r in state["iterations"]]
        self.validation = state["validation"]
        self.world_model.load_state_dict(state["world_model"])
        self.model_optimizer.load_state_dict(state["model_optimizer"])
        self.agent.load_state_dict(state["agent"])
        if state["planner"]:
            self.planner.load_state_dict(state["planner"])
        restore_rng_state(state["rng"], self.generators)
        restore_object_rngs(self.env, state["env_rng"])
        if self.logger is not None and state.get("logger") is not None:
            self.logger.load_state_dict(state["logger"])
            _rewrite_csv(self.logger)

    def save(self) -> Path | None:
        """Write the checkpoint atomically (no-op without ``checkpoint_path``)."""
        if self.checkpoint_path is None:
            return None
        return save_checkpoint(self.checkpoint_path, self.state_dict())

    # ------------------------------------------------------------------------------ helpers
    def _elapsed(self) -> float:
        if self._t0 is None:
            return self.wall_time
        return self._wall0 + time.perf_counter() - self._t0

    def _log_returns(self, name: str, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            self._log({name: row["return"]}, step=row["real_steps_end"])

    def _log(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if self.logger is None:
            return
        step = self.real_steps if step is None else step
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value), step=int(step))
