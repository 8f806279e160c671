"""Algorithm 1 of RAMCO (Yu & Rosendo 2021) as a resumable library loop.

``RAMCOTrainer`` composes the pieces of this package, each built and configured by its caller:

1. *Baselines*: a few real episodes of each baseline controller (random and zero actions, a
   planner on the true dynamics, ...: :mod:`~torchrl_ramco.trainers.baselines`), for comparison
   only (they are not added to D).
2. *Warm-up* (sec. 4.2.1): the warm-up agent collects ``warmup_frames`` real transitions; all
   of them initialise the dataset D.
3. *For each iteration* ``i < num_iterations``:
   fit the dropout world model on D (Eq. 5) → C controlled rollouts of the real env with the
   planner choosing every action (Eq. 9-12, MPC) → multi-step validation of the model on those
   rollouts (Eq. 7-8; they were not in its training data) → merge them into D → update the
   warm-up policy from them (Alg. 1, last line; an on-policy agent such as PPO collects real
   frames of its own for this, and they join D too) → checkpoint.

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
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco._checks import check_int, check_optional_int
from torchrl_ramco.trainers._helpers import (
    _check_kwargs,
    _episode_ends,
    _mean_infos,
    _prefixed,
    _returns,
    _rewrite_csv,
)
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.trainers.checkpoint import (
    capture_object_rngs,
    capture_rng_state,
    restore_object_rngs,
    restore_rng_state,
    save_checkpoint,
)
from torchrl_ramco.trainers.episodes import (
    baseline_summary,
    episode_row,
    mean,
    rollout_forward,
    segment_forward,
)
from torchrl_ramco.trainers.protocols import PlannerProtocol, WarmupAgentProtocol, check_protocol
from torchrl_ramco.trainers.rollout import controlled_rollouts
from torchrl_ramco.trainers.world_model_fit import fit_world_model
from torchrl_ramco.trainers.world_model_validation import multi_step_validation

__all__ = ["RAMCOTrainer", "TRANSITION_KEYS"]

#: Keys of a transition kept in the dataset D (everything the model and the agents read).
TRANSITION_KEYS: tuple = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
_FIT_RESERVED = ("model", "data", "optimizer", "generator", "progress")
_VALIDATION_RESERVED = ("model", "trajectories", "generator")
_LOG = logging.getLogger(__name__)


class RAMCOTrainer:
    """The RAMCO loop (Algorithm 1): warm-up, then fit / plan / merge / update per iteration.

    Args:
        env: the real env, batch size ``()`` or ``(B,)``; with ``B > 1`` every real step plans
            all ``B`` rows in one planner call.
        world_model: the ``DropoutWorldModel`` (trained in place).
        planner: an MPC planner on a model env of ``world_model`` (e.g. ``CVaRPlanner``)
            implementing :class:`~torchrl_ramco.trainers.protocols.PlannerProtocol`, called as
            ``planner(td)`` on ``td["observation"]`` of shape ``(*batch, obs_dim)``.
        warmup_agent: an agent implementing :class:`~torchrl_ramco.trainers.protocols.
            WarmupAgentProtocol`, e.g. one of :func:`torchrl_ramco.warmup.base.
            make_warmup_agent`.
        warmup_frames: real transitions collected by the warm-up agent (paper: 2e4 on AntX, the
            original code 6e4 on Eidos).
        num_iterations: iterations I of Algorithm 1.
        max_episode_steps: cap of a real episode (AntX and Eidos truncate themselves at their
            ``max_steps``, 100 by default: pass ``env.max_steps``).
        rollouts_per_iteration: C, real controlled episodes per iteration (original: 2).
        baselines: the baseline controllers by name (see :mod:`~torchrl_ramco.trainers.
            baselines`), each a TensorDict policy or planner run through
            :func:`~torchrl_ramco.trainers.rollout.controlled_rollouts`; default
            ``{"random": UniformPolicy(env.action_spec, generator)}``. ``"ramco"`` is reserved.
        baseline_episodes: real episodes of *each* baseline (0 to skip them all).
        forward_displacement: ``(*episodes, T)`` rollouts ``-> (*episodes,)`` forward
            displacement in metres (e.g. :func:`~torchrl_ramco.trainers.baselines.
            forward_displacement` on AntX), recorded as ``"forward_m"`` of every episode;
            ``None`` (envs without a position): NaN. Warm-up and PPO-update episodes get it
            only from an unbatched env (the agents' data interleave the envs of a batch).
        policy_updates: ``num_updates`` passed to ``warmup_agent.update`` after each iteration
            (``None``: the agent's default; ``0``: the warm-up policy is frozen).
        fit_kwargs: keyword arguments of :func:`~torchrl_ramco.trainers.world_model_fit.
            fit_world_model` (``epochs``, an int >= 1, is required; unknown names raise at
            once).
        validation_kwargs: keyword arguments of :func:`~torchrl_ramco.trainers.
            world_model_validation.multi_step_validation` (``horizons``, ``num_samples``).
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
        >>> summary["real_steps"], len(summary["iterations"])
        (25, 1)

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
        num_iterations: int,
        max_episode_steps: int,
        rollouts_per_iteration: int = 2,
        baselines: Mapping[str, Callable[[TensorDictBase], TensorDictBase]] | None = None,
        baseline_episodes: int = 2,
        forward_displacement: Callable[[TensorDictBase], torch.Tensor] | None = None,
        policy_updates: int | None = None,
        fit_kwargs: Mapping[str, Any] | None = None,
        validation_kwargs: Mapping[str, Any] | None = None,
        generator: torch.Generator | None = None,
        generators: Mapping[str, torch.Generator] | None = None,
        logger: Logger | None = None,
        extra_state: Callable[[], Any] | None = None,
        checkpoint_path: str | os.PathLike | None = None,
        progress: bool = True,
    ) -> None:
        check_protocol("planner", planner, PlannerProtocol)
        settings = self.check_arguments(
            warmup_agent,
            warmup_frames=warmup_frames,
            num_iterations=num_iterations,
            max_episode_steps=max_episode_steps,
            rollouts_per_iteration=rollouts_per_iteration,
            baseline_episodes=baseline_episodes,
            policy_updates=policy_updates,
            fit_kwargs=fit_kwargs,
            validation_kwargs=validation_kwargs,
            baselines=baselines,
        )
        self.warmup_frames = settings["warmup_frames"]
        self.num_iterations = settings["num_iterations"]
        self.max_episode_steps = settings["max_episode_steps"]
        self.rollouts_per_iteration = settings["rollouts_per_iteration"]
        self.baseline_episodes = settings["baseline_episodes"]
        self.policy_updates = settings["policy_updates"]
        self.fit_kwargs = settings["fit_kwargs"]
        self.validation_kwargs = settings["validation_kwargs"]

        self.env, self.world_model, self.planner, self.agent = (
            env,
            world_model,
            planner,
            warmup_agent,
        )
        self.generator = generator
        if baselines is None:
            baselines = {"random": UniformPolicy(env.action_spec, generator)}
        self.baselines = dict(baselines)
        self.forward_displacement = forward_displacement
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
        self.episodes: list[dict[str, Any]] = []
        self.iterations: list[dict[str, float]] = []
        self.validation = None
        self._t0: float | None = None  # perf_counter() when the running train() started
        self._wall0 = 0.0  # wall_time then

    @staticmethod
    def check_arguments(
        warmup_agent: WarmupAgentProtocol,
        *,
        warmup_frames: int,
        num_iterations: int,
        max_episode_steps: int,
        rollouts_per_iteration: int,
        baseline_episodes: int,
        policy_updates: int | None,
        fit_kwargs: Mapping[str, Any] | None,
        validation_kwargs: Mapping[str, Any] | None,
        baselines: Mapping[str, Any] | None,
    ) -> dict[str, Any]:
        """The constructor's checks of the loop's settings, on their own.

        The constructor calls this; a caller that must refuse a bad value before it creates
        anything the trainer needs (the recipe: its run folder and logger) calls it first.

        Raises:
            ValueError: naming the argument (``policy_updates`` also when ``warmup_agent``
                refuses it, e.g. PPO's update takes no gradient-step count).
            TypeError: if ``warmup_agent`` lacks a member of ``WarmupAgentProtocol``.

        Returns:
            The settings by argument name, converted (ints, dicts).
        """
        check_protocol("warmup_agent", warmup_agent, WarmupAgentProtocol)
        out = {
            "warmup_frames": check_int("warmup_frames", warmup_frames, minimum=1),
            "num_iterations": check_int("num_iterations", num_iterations, minimum=1),
            "max_episode_steps": check_int("max_episode_steps", max_episode_steps, minimum=1),
            "rollouts_per_iteration": check_int(
                "rollouts_per_iteration", rollouts_per_iteration, minimum=1
            ),
            "baseline_episodes": check_int("baseline_episodes", baseline_episodes, minimum=0),
            "policy_updates": check_optional_int("policy_updates", policy_updates, minimum=0),
        }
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
        for name in baselines or {}:
            if not isinstance(name, str) or not name or name == "ramco":
                raise ValueError(
                    f"baselines: names must be non-empty strings but 'ramco', got {name!r}"
                )
        return out

    # ----------------------------------------------------------------------------- the loop
    def train(self) -> dict[str, Any]:
        """Run (or continue) Algorithm 1 to the end; returns :meth:`summary`."""
        self._t0, self._wall0 = time.perf_counter(), self.wall_time
        if self.phase == "start":
            if self.baseline_episodes:
                self._baseline()
            self._warmup()
            self.phase = "iterating"
            self.save()
        while self.iteration < self.num_iterations:
            self._iterate(self.iteration)
            self.iteration += 1
            self.save()
        return self.summary()

    def _baseline(self) -> None:
        for name, controller in self.baselines.items():
            rollouts, policy = controlled_rollouts(
                self.env,
                controller,
                self.baseline_episodes,
                max_steps=self.max_episode_steps,
                progress=self.progress,
                description=f"baseline {name}",
            )
            ms = sum(policy.planning_ms) / len(policy.planning_ms)
            forward = rollout_forward(self.forward_displacement, rollouts)
            returns = _returns(rollouts)
            for k, ret in enumerate(returns):
                self.episodes.append(
                    episode_row(name, "baseline", -1, k, 0, ret, forward[k], ms_per_step=ms)
                )
                self._log({f"baseline/{name}/episode_return": ret}, step=0)
            _LOG.info(
                "baseline %s: return %.3f over %d episodes, %.1f ms per step",
                name,
                mean(returns),
                len(returns),
                ms,
            )

    def _segment_forward(self, data: TensorDictBase, ends: list[int]) -> list[float]:
        batched = math.prod(self.env.batch_size) > 1
        return segment_forward(self.forward_displacement, data, ends, batched)

    def _warmup(self) -> None:
        data = self.agent.collect(self.warmup_frames, progress=self.progress)
        self.dataset = data.select(*TRANSITION_KEYS).reshape(-1).clone()
        self.real_steps = self.dataset.shape[0]
        returns = [float(r) for r in self.agent.episode_returns]
        ends = _episode_ends(data, len(returns), self.real_steps)
        forward = self._segment_forward(data, ends)
        for k, (ret, end) in enumerate(zip(returns, ends)):
            self.episodes.append(episode_row("ramco", "warmup", -1, k, end, ret, forward[k]))
            self._log({"warmup/episode_return": ret}, step=end)
        self._log(_prefixed("warmup/", self.agent.last_losses))
        self._log({"steps/real": self.real_steps, "time/wall_seconds": self._elapsed()})
        _LOG.info(
            "warm-up: %d real transitions, %d episodes, return %.3f",
            self.real_steps,
            len(returns),
            mean(returns),
        )

    def _iterate(self, iteration: int) -> None:
        fit = fit_world_model(
            self.world_model,
            self.dataset,
            optimizer=self.model_optimizer,
            generator=self.generator,
            progress=self.progress,
            **self.fit_kwargs,
        )
        self._log(_prefixed("model/", fit.to_dict()))

        fallback = self.agent.policy if self.agent.has_policy else None
        before = int(self.planner.num_fallbacks)
        rollouts, policy = controlled_rollouts(
            self.env,
            self.planner,
            self.rollouts_per_iteration,
            max_steps=self.max_episode_steps,
            fallback_policy=fallback,
            progress=self.progress,
            description=f"RAMCO iteration {iteration}",
        )
        fallbacks = int(self.planner.num_fallbacks) - before + policy.num_fallbacks
        self.num_fallbacks += fallbacks

        returns = _returns(rollouts)
        forward = rollout_forward(self.forward_displacement, rollouts)
        batch = max(1, math.prod(self.env.batch_size))
        for k, ret in enumerate(returns):
            end = self.real_steps + (k // batch + 1) * batch * rollouts.shape[-1]
            self.episodes.append(episode_row("ramco", "ramco", iteration, k, end, ret, forward[k]))
            self._log({"rollout/episode_return": ret}, step=end)

        self.validation = multi_step_validation(
            self.world_model, rollouts, generator=self.generator, **self.validation_kwargs
        )
        new = rollouts.select(*TRANSITION_KEYS).reshape(-1)
        self.dataset = torch.cat([self.dataset, new], 0)
        self.real_steps = self.dataset.shape[0]

        returns_before = len(self.agent.episode_returns)
        losses = self.agent.update(new, num_updates=self.policy_updates, progress=self.progress)
        self._merge_update_transitions(returns_before)
        info = _mean_infos(policy.infos)
        row = {
            "iteration": float(iteration),
            "episodes": float(len(returns)),
            "return_mean": sum(returns) / len(returns),
            "return_std": float(torch.tensor(returns).std(unbiased=False)),
            "forward_m": sum(forward) / len(forward),
            "planner_ms_per_step": sum(policy.planning_ms) / len(policy.planning_ms),
            "fallbacks": float(fallbacks),
            "model_train_loss": fit.to_dict()["train_loss"],
        }
        self.iterations.append(row)
        metrics = {
            "rollout/return_mean": row["return_mean"],
            "rollout/return_std": row["return_std"],
            "planner/ms_per_step": row["planner_ms_per_step"],
            "planner/fallbacks": float(fallbacks),
            "planner/fallbacks_total": float(self.num_fallbacks),
            "steps/real": float(self.real_steps),
            "steps/iteration": float(iteration),
            "time/wall_seconds": self._elapsed(),
        }
        metrics.update(_prefixed("planner/", info))
        metrics.update(_prefixed("validation/", self.validation.to_dict()))
        metrics.update(_prefixed("policy/", losses or {}))
        self._log(metrics)
        _LOG.info(
            "iteration %d/%d: return %.3f +- %.3f over %d episodes, model train loss %.4g, "
            "%.1f ms per planner step, %d fallbacks, %d real transitions",
            iteration + 1,
            self.num_iterations,
            row["return_mean"],
            row["return_std"],
            len(returns),
            row["model_train_loss"],
            row["planner_ms_per_step"],
            fallbacks,
            self.real_steps,
        )

    def _merge_update_transitions(self, returns_before: int) -> None:
        """Real frames an on-policy agent collected for its own update (PPO) also go into D."""
        extra = self.agent.last_update_transitions
        if extra is None or extra.numel() == 0:
            return
        start = self.real_steps
        self.dataset = torch.cat([self.dataset, extra.select(*TRANSITION_KEYS).reshape(-1)], 0)
        self.real_steps = self.dataset.shape[0]
        returns = [float(r) for r in self.agent.episode_returns[returns_before:]]
        ends = _episode_ends(extra, len(returns), self.real_steps - start)
        forward = self._segment_forward(extra, ends)
        for k, (ret, end) in enumerate(zip(returns, ends)):
            row = episode_row("ramco", "update", self.iteration, k, start + end, ret, forward[k])
            self.episodes.append(row)
            self._log({"policy/episode_return": ret}, step=start + end)

    # ------------------------------------------------------------------------------ results
    def summary(self) -> dict[str, Any]:
        """Returns of each phase: the baselines, warm-up, and RAMCO per iteration.

        Returns:
            ``{"baselines", "warmup_return", "warmup_return_last", "iterations",
            "real_steps", "fallbacks", "wall_seconds"}``; ``baselines`` maps each baseline's
            name to ``{"return_mean", "return_std", "returns", "forward_m",
            "planner_ms_per_step"}`` (``forward_m``: mean forward displacement, NaN without a
            position); ``warmup_return_last`` is the mean of the last
            ``rollouts_per_iteration`` warm-up episodes (the trained end of warm-up),
            ``iterations`` one row per iteration (return mean / std, forward displacement,
            planner ms per step, ...).
        """
        warmup = [e["return"] for e in self.episodes if e["phase"] == "warmup"]
        baselines = baseline_summary(self.episodes)
        return {
            "baselines": baselines,
            "warmup_return": mean(warmup),
            "warmup_return_last": mean(warmup[-self.rollouts_per_iteration :]),
            "iterations": [dict(row) for row in self.iterations],
            "real_steps": self.real_steps,
            "fallbacks": self.num_fallbacks,
            "wall_seconds": self._elapsed(),
        }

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
        self.episodes = [dict(e) for e in state["episodes"]]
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

    def _log(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if self.logger is None:
            return
        step = self.real_steps if step is None else step
        for name, value in metrics.items():
            self.logger.log_scalar(name, float(value), step=int(step))
