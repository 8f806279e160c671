"""Shared test helpers: build a loop from one flat set of keyword arguments.

Each loop takes its components, a settings dataclass and a ``RunContext``; a test names the
fields it cares about in one call, and these split them by dataclass.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from torchrl_ramco.trainers.context import RunContext
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.settings import MBPOSettings, ModelFreeSettings, RAMCOSettings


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
