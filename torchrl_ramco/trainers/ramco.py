"""Algorithm 1 of RAMCO (Yu & Rosendo 2021) as a resumable library loop.

``RAMCOTrainer`` composes the pieces of this package, each built and configured by its caller:

1. *Baselines*: a few real episodes of each baseline controller (random and zero actions, a
   planner on the true dynamics, ...: :mod:`~torchrl_ramco.trainers.baselines`), for comparison
   only (they are not added to D).
2. *Warm-up* (sec. 4.2.1): the warm-up agent collects ``warmup_frames`` real transitions; all
   of them initialise the dataset D.
3. *Each iteration*, until ``num_iterations`` or the real-step budget ``total_frames``
   (:class:`~torchrl_ramco.trainers.settings.RAMCOSettings`):
   fit the world model on D (Eq. 5) → C controlled rollouts of the real env with the
   planner choosing every action (Eq. 9-12, MPC) → multi-step validation of the model on those
   rollouts (Eq. 7-8; they were not in its training data) → merge them into D → update the
   warm-up policy from them (Alg. 1, last line; an on-policy agent such as PPO collects real
   frames of its own for this, and they join D too) → checkpoint.

The same loop runs PETS (Chua et al. 2018: an ensemble, CEM, the mean return, one random
warm-up episode, one rollout per iteration, a frozen warm-up policy) and the model-based part
of MBMF (Nagabandi et al. 2018: a deterministic MLP and random shooting), named by
``algorithm`` in the results. Every real episode becomes one row of the results format of
:mod:`~torchrl_ramco.results.rows` (``episodes.csv``); :meth:`RAMCOTrainer.summary` is its
``results.json``.

A checkpoint (see :mod:`~torchrl_ramco.trainers.checkpoint`) is written atomically after the
warm-up and after every iteration; :meth:`RAMCOTrainer.load_state_dict` continues from it.

The warm-up agent and the planner are whatever objects implement
:class:`~torchrl_ramco.trainers.protocols.WarmupAgentProtocol` and
:class:`~torchrl_ramco.trainers.protocols.PlannerProtocol`; everything else the loop needs
arrives through the constructor, which is cheap (no real step, no file): the loop's settings
(:class:`~torchrl_ramco.trainers.settings.RAMCOSettings`) and the run's context (labels,
baselines, logger, checkpoint: :class:`~torchrl_ramco.trainers.context.RunContext`, whose loop
base :class:`~torchrl_ramco.trainers.run.RunLoop` this trainer is). One line per phase goes to
the ``logging`` logger of this module (a recipe's log file, e.g. Hydra's).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.validation import multi_step_validation
from torchrl_ramco.results.summary import mean
from torchrl_ramco.results.transitions import TRANSITION_KEYS, valid_steps
from torchrl_ramco.trainers._helpers import iteration_metrics, iteration_row, prefixed
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.trainers.context import RunContext, SettingsError
from torchrl_ramco.trainers.protocols import PlannerProtocol, WarmupAgentProtocol, check_protocol
from torchrl_ramco.trainers.rollout import controlled_rollouts
from torchrl_ramco.trainers.run import RunLoop
from torchrl_ramco.trainers.settings import RAMCOSettings

__all__ = ["RAMCOTrainer", "TRANSITION_KEYS"]

_LOG = logging.getLogger(__name__)


class RAMCOTrainer(RunLoop):
    """The RAMCO loop (Algorithm 1): warm-up, then fit / plan / merge / update per iteration.

    Args:
        env: the real env, batch size ``()`` or ``(B,)``; with ``B > 1`` every real step plans
            all ``B`` rows in one planner call.
        world_model: the world model fitted by :func:`~torchrl_ramco.fitting.fit.
            fit_world_model` (trained in place).
        planner: an MPC planner on a model env of ``world_model`` (e.g. ``CVaRPlanner``)
            implementing :class:`~torchrl_ramco.trainers.protocols.PlannerProtocol`, called as
            ``planner(td)`` on ``td["observation"]`` of shape ``(*batch, obs_dim)``.
        warmup_agent: an agent implementing :class:`~torchrl_ramco.trainers.protocols.
            WarmupAgentProtocol`, e.g. one of :func:`torchrl_ramco.warmup.base.
            make_warmup_agent`; it must take ``settings.policy_updates``.
        settings: the loop's :class:`~torchrl_ramco.trainers.settings.RAMCOSettings`.
        context: the run's :class:`~torchrl_ramco.trainers.context.RunContext`; its
            ``max_episode_steps`` (or ``env.max_steps``) caps every real episode, its default
            baselines are ``{"random": UniformPolicy(env.action_spec, generator)}``.
        generator: the generator of model fitting, validation, exploration noise and the
            default random baseline (checkpointed as ``"fit"`` unless ``context.generators``
            names one so).

    Raises:
        SettingsError: a context that misses ``max_episode_steps`` for an env without
            ``max_steps``, or a warm-up agent that refuses ``settings.policy_updates``.
        TypeError: a planner or agent lacking a member of its protocol.

    Examples:
        >>> import torch
        >>> from torchrl_ramco.envs.eidos import EidosEnv
        >>> from torchrl_ramco.envs.model_based import DropoutModelEnv
        >>> from torchrl_ramco.modules.planners.cvar import CVaRPlanner
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> from torchrl_ramco.trainers.context import RunContext
        >>> from torchrl_ramco.warmup.random_agent import RandomWarmup
        >>> env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=5)
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(8, 8))
        >>> planner = CVaRPlanner(DropoutModelEnv.from_env(env, model), planning_horizon=2,
        ...                       optim_steps=1, num_candidates=4, num_particles=2,
        ...                       generator=torch.Generator().manual_seed(0))
        >>> settings = RAMCOSettings(warmup_frames=20, num_iterations=1,
        ...                          rollouts_per_iteration=1, fit={"epochs": 1},
        ...                          validation={"horizons": [1]})
        >>> trainer = RAMCOTrainer(env, model, planner, RandomWarmup(env, seed=0), settings,
        ...                        RunContext(progress=False),
        ...                        generator=torch.Generator().manual_seed(0))
        >>> summary = trainer.train()
        >>> summary["real_steps"], summary["phases"], len(summary["details"]["iterations"])
        (25, ['warmup', 'warmup', 'warmup', 'warmup', 'control'], 1)

        ``recipes/ramco.py`` builds the full run from ``conf/``.
    """

    default_algorithm: ClassVar[str] = "ramco"
    text_logger: ClassVar[logging.Logger] = _LOG

    def __init__(
        self,
        env: EnvBase,
        world_model: torch.nn.Module,
        planner: PlannerProtocol,
        warmup_agent: WarmupAgentProtocol,
        settings: RAMCOSettings,
        context: RunContext | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        if not isinstance(settings, RAMCOSettings):
            raise TypeError(f"settings must be a RAMCOSettings, got {type(settings).__name__}")
        self.check_components(planner, warmup_agent, settings)
        self._init_run(
            env,
            warmup_agent,
            context,
            default_baselines={"random": UniformPolicy(env.action_spec, generator)},
        )
        if self.max_episode_steps is None:
            raise SettingsError("max_episode_steps", " must be given: env has no max_steps")
        self.settings = settings
        self.world_model, self.planner, self.generator = world_model, planner, generator
        if generator is not None:
            self.generators.setdefault("fit", generator)
        # The optimiser lives across iterations (and in the checkpoint): Alg. 1 retrains the
        # same model on the growing D rather than starting over.
        self.model_optimizer = torch.optim.Adam(
            world_model.parameters(), lr=float(settings.fit.get("lr", 1e-3))
        )
        self.phase = "start"  # "start" -> "iterating"
        self.iteration = 0  # completed iterations
        self.num_fallbacks = 0
        self.dataset: TensorDictBase | None = None
        self.iterations: list[dict[str, float]] = []
        self.validation = None

    @staticmethod
    def check_components(
        planner: PlannerProtocol, warmup_agent: WarmupAgentProtocol, settings: RAMCOSettings
    ) -> None:
        """Refuse a planner or warm-up agent this loop cannot run (nothing is built or run).

        Raises:
            TypeError: a planner or agent lacking a member of its protocol.
            SettingsError: naming ``policy_updates`` when the agent refuses it.
        """
        check_protocol("planner", planner, PlannerProtocol)
        check_protocol("warmup_agent", warmup_agent, WarmupAgentProtocol)
        settings.check_agent(warmup_agent)

    # ----------------------------------------------------------------------------- the loop
    def train(self) -> dict[str, Any]:
        """Run (or continue) the loop to the end; returns :meth:`summary`."""
        self._start_clock()
        if self.phase == "start":
            if not self.baselines_done:
                self._run_baselines()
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
        num_iterations, total_frames = self.settings.num_iterations, self.settings.total_frames
        if num_iterations is not None and self.iteration >= num_iterations:
            return True
        return total_frames is not None and self.real_steps >= total_frames

    def _warmup(self) -> None:
        t0 = self._elapsed()
        data = self.agent.collect(self.settings.warmup_frames, progress=self.progress)
        self.dataset = data.select(*TRANSITION_KEYS).reshape(-1).clone()
        self.real_steps = self.dataset.shape[0]
        returns = [float(r) for r in self.agent.episode_returns]
        rows = self.episode_log.record_segment(
            "warmup", data, returns, start=0, t0=t0, t1=self._elapsed()
        )
        self._log_returns("warmup/episode_return", rows)
        self._log(prefixed("warmup/", self.agent.last_losses))
        self._log({"steps/real": self.real_steps, "time/wall_seconds": self._elapsed()})
        _LOG.info(
            "warm-up: %d real transitions, %d episodes, return %.3f",
            self.real_steps,
            len(returns),
            mean(returns),
        )

    def _iterate(self, iteration: int) -> None:
        extra = {}
        if self.settings.fit.get("aggregated_fraction") is not None:
            # D is the warm-up data followed by the aggregated rollouts (the warm-up agent's
            # updates add no rows): the first warmup_frames rows are the warm-up's.
            extra["aggregated_from"] = min(self.settings.warmup_frames, self.dataset.shape[0])
        fit = fit_world_model(
            self.world_model,
            self.dataset,
            optimizer=self.model_optimizer,
            generator=self.generator,
            progress=self.progress,
            **self.settings.fit,
            **extra,
        )
        self._log(prefixed("model/", fit.to_dict()))

        fallback = self.agent.policy if self.agent.has_policy else None
        before = int(self.planner.num_fallbacks)
        t0 = self._elapsed()
        rollouts, policy = controlled_rollouts(
            self.env,
            self.planner,
            self.settings.rollouts_per_iteration,
            max_steps=self.max_episode_steps,
            fallback_policy=fallback,
            progress=self.progress,
            description=f"{self.algorithm} iteration {iteration}",
            action_noise=self.settings.exploration_noise,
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
            self.world_model, rollouts, generator=self.generator, **self.settings.validation
        )
        # Episodes that ended early are padded in ``rollouts``: only their real steps join D.
        new = valid_steps(rollouts).select(*TRANSITION_KEYS)
        self.dataset = torch.cat([self.dataset, new], 0)
        self.real_steps = self.dataset.shape[0]

        returns_before, t0 = len(self.agent.episode_returns), self._elapsed()
        losses = self.agent.update(
            new, num_updates=self.settings.policy_updates, progress=self.progress
        )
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
        of = "" if self.settings.num_iterations is None else f"/{self.settings.num_iterations}"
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
    def summary(self) -> dict[str, Any]:
        """The run's ``results.json``: :func:`~torchrl_ramco.results.summary.results_summary`.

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
            "warmup_return_last": mean(warmup[-self.settings.rollouts_per_iteration :]),
            "baseline_ms_per_step": dict(self.baseline_ms),
            "validation": None if self.validation is None else self.validation.to_dict(),
        }
        return self._results(details)

    # --------------------------------------------------------------------------- checkpoint
    def _loop_counters(self) -> dict[str, Any]:
        return {"phase": self.phase, "iteration": self.iteration,
                "num_fallbacks": self.num_fallbacks}  # fmt: skip

    def _loop_state(self) -> dict[str, Any]:
        return {
            "dataset": self.dataset,
            "iterations": [dict(r) for r in self.iterations],
            "validation": self.validation,
            "world_model": self.world_model.state_dict(),
            "model_optimizer": self.model_optimizer.state_dict(),
            "planner": self.planner.state_dict(),
        }

    def _load_loop_state(self, state: Mapping[str, Any]) -> None:
        counters = state["counters"]
        self.phase, self.iteration = counters["phase"], counters["iteration"]
        self.num_fallbacks = counters["num_fallbacks"]
        self.dataset = state["dataset"]
        self.iterations = [dict(r) for r in state["iterations"]]
        self.validation = state["validation"]
        self.world_model.load_state_dict(state["world_model"])
        self.model_optimizer.load_state_dict(state["model_optimizer"])
        if state["planner"]:
            self.planner.load_state_dict(state["planner"])
