"""How a run is assembled from the factories of :mod:`utils`: the ``RAMCOTrainer`` run, the base.

:func:`build_env_and_agent` seeds the process once and builds what every run shares (the env and
a learning agent: RAMCO's warm-up agent, MBPO's SAC, a model-free baseline's learner);
:func:`build_base` adds the world model; :func:`build_components` adds the model env, planner
and baselines and returns the checked :class:`RunPlan` of a ``RAMCOTrainer`` run (RAMCO, PETS,
MBMF; :func:`ramco_plan`); :func:`make_trainer` builds any plan's loop, checkpointing the
process-global RNG states (:func:`capture_global_rng`, :func:`restore_global_rng`) with it;
:func:`run_context` is every run's ``RunContext``. Nothing here takes a real step or writes a
file. ``recipes/ramco.py`` and ``recipes/baselines.py`` (MBPO: :func:`build_base`, the
model-free baselines: :func:`build_env_and_agent`) share it; each config section's own
``make_*`` factory is in :mod:`utils`.
"""

from __future__ import annotations

import random
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco.trainers.checkpoint import CHECKPOINT_NAME
from torchrl_ramco.trainers.context import RunContext
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.settings import RAMCOSettings
from torchrl_ramco_recipes.controllers import make_baselines
from torchrl_ramco_recipes.utils import (
    CONTEXT_KEYS,
    _container,
    build,
    check_components,
    env_label,
    flip_steps_fn,
    forward_displacement_fn,
    hazard_steps_fn,
    make_env,
    make_generators,
    make_model_env,
    make_planner,
    make_settings,
    make_warmup_agent,
    make_world_model,
)


class RunPlan(NamedTuple):
    """A run, checked and not yet built: its loop class, components, settings and context.

    :func:`make_trainer` builds the loop once the run folder and logger exist:
    ``loop(**components, settings=settings, context=context)`` with the logger and checkpoint
    added to the context.

    Attributes:
        loop: ``RAMCOTrainer``, ``MBPOTrainer`` or ``ModelFreeTrainer``.
        components: the loop's component arguments (env, models, planner, agent, ...).
        settings: the loop's settings dataclass, checked.
        context: the run's ``RunContext`` without logger and checkpoint, checked.
    """

    loop: type
    components: dict[str, Any]
    settings: Any
    context: RunContext


def run_context(
    cfg: DictConfig,
    env: EnvBase,
    baselines: dict[str, Any],
    generators: dict[str, torch.Generator],
    algorithm: str,
    max_episode_steps: int | None = None,
) -> RunContext:
    """The run's ``RunContext`` from the config: labels, baselines, episode cap, metrics.

    ``max_episode_steps`` overrides ``trainer.max_episode_steps`` (a loop that resolves it);
    a bad value is a ``ConfigError`` naming its key (``utils.CONTEXT_KEYS``).
    """
    if max_episode_steps is None:
        max_episode_steps = cfg.trainer.get("max_episode_steps")
    values = dict(
        algorithm=algorithm,
        env_name=env_label(cfg.env),  # the labels of the results rows
        seed=cfg.seed,
        baselines=baselines,
        baseline_episodes=cfg.trainer.baseline_episodes,
        max_episode_steps=max_episode_steps,
        forward_displacement=forward_displacement_fn(cfg.env.name),
        hazard_steps=hazard_steps_fn(env),
        flip_steps=flip_steps_fn(env),
        generators=generators,
        progress=bool(cfg.progress),
    )
    return make_settings("run", RunContext, values, keys=CONTEXT_KEYS)


def ramco_plan(
    cfg: DictConfig,
    env: EnvBase,
    world_model: torch.nn.Module,
    planner: Any,
    agent: Any,
    baselines: dict[str, Any],
    generators: dict[str, torch.Generator],
) -> RunPlan:
    """The ``RAMCOTrainer`` run: the ``trainer`` section and the model's fit / validation
    sections as its ``RAMCOSettings``, the components, the context (nothing is built).

    ``trainer.max_episode_steps: null`` is the env's own episode length (``env.max_steps``);
    ``trainer.warmup_frames: null`` one episode of every env of the batch (PETS' single random
    trial). The top-level ``total_frames`` (the real-step budget; absent: none) and
    ``algorithm`` (absent: ``ramco``) go to the run too.
    """
    section = _container(cfg.trainer)
    section.pop("baseline_episodes", None)  # the context's (run_context)
    max_steps = section.pop("max_episode_steps", None)
    context = run_context(
        cfg,
        env,
        baselines,
        generators,
        cfg.get("algorithm", "ramco"),
        max_episode_steps=env.max_steps if max_steps is None else max_steps,
    )
    if section.get("warmup_frames") is None:
        section["warmup_frames"] = context.max_episode_steps * max(1, env.batch_size.numel())
    section.setdefault("total_frames", cfg.get("total_frames"))
    section["fit"] = _container(cfg.world_model.fit)
    section["validation"] = _container(cfg.world_model.validation)
    keys = {"fit": "world_model.fit", "validation": "world_model.validation"}
    keys["total_frames"] = "total_frames"
    settings = make_settings("trainer", RAMCOSettings, section, keys=keys)
    check_components("trainer", RAMCOTrainer.check_components, planner, agent, settings)
    components = dict(env=env, world_model=world_model, planner=planner, warmup_agent=agent,
                      generator=generators["fit"])  # fmt: skip
    return RunPlan(RAMCOTrainer, components, settings, context)


class BaseComponents(NamedTuple):
    """What every recipe's run is built on (:func:`build_base`).

    Attributes:
        generators: one generator per sampling component (:func:`make_generators`).
        env: the real env (``env`` section).
        agent: the warm-up agent (``warmup`` section); MBPO's SAC.
        world_model: the world model (``world_model`` section).
    """

    generators: dict[str, torch.Generator]
    env: EnvBase
    agent: Any
    world_model: torch.nn.Module


def build_env_and_agent(
    cfg: DictConfig, agent_cfg: DictConfig | None = None, agent_key: str = "warmup"
) -> tuple[dict[str, torch.Generator], EnvBase, Any]:
    """Seed, then the env and a learning agent, each checked (no real step).

    Args:
        cfg: the run's config.
        agent_cfg: the agent's section (``name`` and the agent's arguments); ``None``:
            ``cfg.warmup`` (RAMCO's warm-up agent, MBPO's SAC).
        agent_key: the config key of that section, for error messages (``algo`` for the
            model-free baselines, whose learner is ``algo``).
    """
    # Seed once, here; every component samples from its own generator (all checkpointed).
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    generators = make_generators(cfg.seed, cfg.device)

    # Real environment (shapes of everything below come from its specs).
    env = build("env", make_env, cfg.env, cfg.device)

    # The agent: RAMCO's warm-up agent (collects D, then warm-starts the planner, Eq. 12, and
    # keeps learning), MBPO's SAC, or a model-free baseline's learner.
    agent = build(
        agent_key,
        make_warmup_agent,
        cfg.warmup if agent_cfg is None else agent_cfg,
        env,
        cfg.device,
        generators["warmup"],
        cfg.seed,
    )
    return generators, env, agent


def build_base(cfg: DictConfig) -> BaseComponents:
    """Seed, then the env, the warm-up agent and the world model, each checked (no real step).

    The part every model-based run shares: RAMCO, PETS and MBMF (:func:`build_components` adds
    the model env, planner and baselines) and MBPO (``recipes/baselines.py``: its SAC is the
    ``warmup`` agent, its ensemble the ``world_model``).
    """
    generators, env, agent = build_env_and_agent(cfg)

    # World model (WORLD_MODELS[world_model.name]).
    world_model = build("world_model", make_world_model, cfg.world_model, env, cfg.device)
    return BaseComponents(generators, env, agent, world_model)


def build_components(cfg: DictConfig) -> RunPlan:
    """Seed, then env, warm-up agent, world model, planner, baselines: the ``RAMCOTrainer`` run.

    The components of every run of ``RAMCOTrainer``: RAMCO (``recipes/ramco.py``), PETS and
    MBMF (``recipes/baselines.py``), which differ only in their config sections. Every
    constructor checks its arguments here; no real step is taken and no file written.
    """
    generators, env, agent, world_model = build_base(cfg)

    # The imagined env built on the world model.
    model_env = build(
        "world_model.model_env",
        make_model_env,
        cfg.world_model,
        env,
        world_model,
        generators["model_env"],
        keys={k: f"world_model.model_env.{k}" for k in cfg.world_model.get("model_env") or {}},
    )

    # MPC planner: the risk measure of the imagined returns, minimised by the optimiser.
    planner = build("planner", make_planner, cfg.planner, model_env, agent, generators["planner"])

    # Baselines RAMCO must beat: random and zero actions, the same planner on the true dynamics
    # (oracle), greedy on it (horizon 1) and on the untrained model (what the learned model must
    # add). Run before the warm-up, not added to D.
    baselines = make_baselines(cfg, env, agent, generators, world_model)

    # The loop's settings (trainer section, model fit / validation), checked like the rest.
    return ramco_plan(cfg, env, world_model, planner, agent, baselines, generators)


def make_trainer(plan: RunPlan, logger: Logger | None, run_dir: Path) -> Any:
    """The loop of a checked :class:`RunPlan`, logging to ``logger``, checkpointing in ``run_dir``.

    Cheap (no real step, no file); every checkpoint also holds the global RNG states
    (:func:`capture_global_rng`).
    """
    context = replace(
        plan.context,
        logger=logger,
        extra_state=capture_global_rng,
        checkpoint_path=Path(run_dir) / CHECKPOINT_NAME,
    )
    return plan.loop(**plan.components, settings=plan.settings, context=context)


# ------------------------------------------------------------------------------ global RNG
def capture_global_rng() -> dict[str, Any]:
    """The process-global torch / NumPy / Python RNG states (the recipe seeds them once).

    The trainer checkpoints only its components' own generators; the recipe passes this as its
    ``extra_state`` so that each checkpoint also holds the global states.
    """
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def complete_generator_states(checkpoint: dict[str, Any], generators: dict[str, Any]) -> None:
    """Give a checkpoint the states of generators appended to ``GENERATORS`` after it was written.

    Such a generator did not exist in the run that wrote the checkpoint, so that run never drew
    from it: its fresh, seeded state is the state to continue from. Without this, a run
    checkpointed before the name was appended could not be resumed (``restore_rng_state``
    refuses a generator the checkpoint does not hold).
    """
    saved = checkpoint.get("rng", {}).get("generators")
    if saved is None:
        return
    for name, generator in generators.items():
        saved.setdefault(name, generator.get_state())


def restore_global_rng(checkpoint: dict[str, Any]) -> None:
    """Restore the states :func:`capture_global_rng` saved in a checkpoint's ``"extra"``."""
    state = checkpoint.get("extra")
    if state is None:
        return
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
