"""Shared test helpers: loops from one flat set of keyword arguments, a tiny RAMCO run.

Each loop takes its components, a settings dataclass and a ``RunContext``; a test names the
fields it cares about in one call, and these split them by dataclass.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import torch

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.trainers.context import RunContext
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.settings import MBPOSettings, ModelFreeSettings, RAMCOSettings
from torchrl_ramco.warmup.random_agent import RandomWarmup


def split(settings_cls: type, values: dict[str, Any]) -> tuple[Any, RunContext, dict[str, Any]]:
    """``(settings_cls(...), RunContext(...), the rest)`` of ``values``, split by field name."""
    values = dict(values)
    own = {f.name for f in fields(settings_cls)}
    shared = {f.name for f in fields(RunContext)}
    settings = settings_cls(**{k: values.pop(k) for k in list(values) if k in own})
    context = RunContext(**{k: values.pop(k) for k in list(values) if k in shared})
    return settings, context, values


def ramco_trainer(env, world_model, planner, agent, cls=RAMCOTrainer, **values: Any) -> Any:
    """``cls`` (``RAMCOTrainer``) of ``RAMCOSettings`` / ``RunContext`` fields and ``generator``."""
    settings, context, rest = split(RAMCOSettings, values)
    return cls(env, world_model, planner, agent, settings, context, **rest)


def mbpo_trainer(env, model, agent, cls=MBPOTrainer, **values: Any) -> Any:
    """``cls`` (``MBPOTrainer``) of ``MBPOSettings`` / ``RunContext`` fields and components."""
    settings, context, rest = split(MBPOSettings, values)
    return cls(env, model, agent, settings, context, **rest)


def model_free_trainer(env, agent, cls=ModelFreeTrainer, **values: Any) -> Any:
    """``cls`` (``ModelFreeTrainer``) of ``ModelFreeSettings`` / ``RunContext`` fields and
    ``eval_env``."""
    settings, context, rest = split(ModelFreeSettings, values)
    return cls(env, agent, settings, context, **rest)


def plan_values(plan: Any) -> dict[str, Any]:
    """Every value of a recipe's ``RunPlan`` by name: its components, settings and context."""
    return {**plan.components, **vars(plan.settings), **vars(plan.context)}


def build_loop(plan: Any) -> Any:
    """The loop of a recipe's ``RunPlan`` as ``make_trainer`` builds it, minus logger and
    checkpoint."""
    return plan.loop(**plan.components, settings=plan.settings, context=plan.context)


T = 10  # episode length of the tiny env


def make_trainer(seed=0, batch=(), iterations=2, wrap_planner=None, **kwargs):
    """A seeded RAMCO run on a tiny Eidos (4-dim state, episodes of ``T``); ``kwargs`` override."""
    torch.manual_seed(seed)
    gens = {n: torch.Generator().manual_seed(seed + k) for k, n in enumerate(["fit", "plan", "m"])}
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, max_steps=T, batch_size=batch)
    agent = RandomWarmup(env, frames_per_batch=40, seed=seed)
    model = DropoutWorldModel(4, 2, hidden_sizes=(16, 16))
    model_env = DropoutModelEnv.from_env(env, model, generator=gens["m"])
    planner = CVaRPlanner(
        model_env,
        planning_horizon=2,
        optim_steps=1,
        num_candidates=8,
        num_particles=2,
        generator=gens["plan"],
    )
    if wrap_planner is not None:
        planner = wrap_planner(planner)
    defaults = dict(
        warmup_frames=40,
        num_iterations=iterations,
        max_episode_steps=T,
        rollouts_per_iteration=1,
        baseline_episodes=1,
        fit={"epochs": 2, "batch_size": 16},
        validation={"horizons": (1, 5), "num_samples": 2},
        generator=gens["fit"],
        generators=gens,
        seed=seed,  # the rows' label (seeding is done above)
        progress=False,
    )
    defaults.update(kwargs)
    return ramco_trainer(env, model, planner, agent, **defaults)
