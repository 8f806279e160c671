"""Factories of the recipes: one ``make_*`` per config section (``conf/<section>/``).

Each factory takes its config section, pops the selector key (``name`` / ``backend``), finds the
class in its registry (``ENVS``, ``WARMUP_AGENTS``, ``WORLD_MODELS``, ``PLANNERS``) and passes
every other key to the constructor unchanged: YAML keys are constructor argument names, so a
typo or a bad value fails at construction, before any real step, and :func:`build` names the
key. Shapes come from the env specs. :func:`check_config` checks only what no constructor can
(logger, run flags); which run a command continues is :mod:`resume`. How a run is
assembled from these factories (``build_base``, ``build_components``, ``make_trainer``, the
global RNG states) is :mod:`components`; the baseline controllers (``make_baselines``) are
:mod:`controllers`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger, generate_exp_name, get_logger

from torchrl_ramco._checks import ArgumentError, check_device, check_int, check_optional_int
from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.envs.registry import ENVS
from torchrl_ramco.envs.rewards import known_env_fn
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.frames import StateFrame
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.trainers.context import SettingsError
from torchrl_ramco.warmup import WARMUP_AGENTS

T = TypeVar("T")
#: Logger backends and the keys each takes besides ``backend`` (None: any, passed to wandb.init).
LOGGERS: dict[str, tuple[str, ...] | None] = {"csv": ("exp_name",), "wandb": None, "none": ()}
# Appended names keep the seeds of the earlier ones.
GENERATORS = (
    "fit",
    "planner",
    "model_env",
    "warmup",
    "random",
    "greedy_h1",
    "oracle",
    "untrained",
    "untrained_model_env",
    "oracle_noise",
)
#: Baseline controllers by name: built by controllers.make_baselines, run before the warm-up,
#: not in D.
#: greedy_h1 and oracle are the run's planner (horizon 1 / as configured) on the env's oracle;
#: untrained is the run's planner on a copy of its world model before any fitting (what the
#: planner reaches with the env's reward function alone: the yardstick of the learned model).
BASELINES = ("random", "zero", "greedy_h1", "oracle", "untrained")
#: ``baselines: null``: these, per env. AntX's oracle steps MuJoCo for every candidate, horizon
#: step and CMA-ES step (seconds per real step at the default planner: docs/baselines.md), so
#: its planner baselines are opt-in.
#: Other envs (yours, registered in ``ENVS``): random and zero.
DEFAULT_BASELINES = {
    "eidos": ("random", "zero", "greedy_h1", "oracle", "untrained"),
    "antx": ("random", "zero"),
}


@dataclass(frozen=True)
class WorldModelKind:
    """A world-model class and the imagined env its planner rolls out on (``world_model.name``).

    Attributes:
        model: the model class, built as ``model(observation_dim=, action_dim=, device=,
            **section)`` (``DropoutWorldModel``, ``GaussianEnsembleWorldModel``).
        model_env: the model env class, built as ``model_env.from_env(env, model,
            reward_fn=, generator=, **section.model_env)``.
    """

    model: type[torch.nn.Module]
    model_env: type[EnvBase]


#: ``world_model.name`` -> its :class:`WorldModelKind`: ``dropout`` (RAMCO's MC-dropout MLP,
#: also MBMF's deterministic MLP with ``dropout: 0``), ``ensemble`` (PETS / MBPO).
WORLD_MODELS: Registry[WorldModelKind] = Registry("world model")
WORLD_MODELS.register("dropout", WorldModelKind(DropoutWorldModel, DropoutModelEnv))
WORLD_MODELS.register("ensemble", WorldModelKind(GaussianEnsembleWorldModel, EnsembleModelEnv))


class ConfigError(ValueError):
    """An invalid configuration value; the message names the key."""


# ------------------------------------------------------------------------------ validation
def check_config(cfg: DictConfig) -> None:
    """Check the values that no constructor sees, before any work.

    The logger (built only once the run folder exists), the run flags, the seed and thread
    count, the device (used by the generators before any constructor) and the baseline names.
    Every other value is checked by the constructor that takes it (see :func:`build`).

    Raises:
        ConfigError: one message listing every invalid key with its value.
    """
    errors: list[str] = []

    def check(key: str, ok: bool, requirement: str) -> None:
        if not ok:
            errors.append(f"{key} {requirement}, got {OmegaConf.select(cfg, key)!r}")

    def run(key: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        try:
            fn(*args, **kwargs)
        except ValueError as err:
            errors.append(f"{key}{str(err).removeprefix(key)}")

    backend = cfg.logger.get("backend")
    check("logger.backend", backend in LOGGERS, f"must be one of {list(LOGGERS)}")
    allowed = LOGGERS.get(backend)
    unknown = sorted(set(cfg.logger) - {"backend", *allowed}) if allowed is not None else []
    if unknown:
        errors.append(f"logger: unknown keys {unknown} for the {backend} backend")
    for flag in ("overwrite", "progress"):
        check(flag, isinstance(cfg.get(flag), bool), "must be true or false")
    resume = cfg.get("resume")
    check("resume", isinstance(resume, (bool, str)), "must be true, false or a run folder")
    run("seed", check_int, "seed", cfg.get("seed"), minimum=0)
    run("num_threads", check_optional_int, "num_threads", cfg.get("num_threads"), minimum=1)
    run("device", check_device, cfg.get("device"))
    baselines = cfg.get("baselines")
    if baselines is not None:
        names = list(baselines) if OmegaConf.is_list(baselines) else None
        check(
            "baselines",
            names is not None
            and all(n in BASELINES for n in names)
            and len(set(names)) == len(names),
            f"must be null or a list of distinct names of {list(BASELINES)}",
        )
    if errors:
        raise ConfigError("invalid configuration: " + "; ".join(errors))


def build(
    section: str,
    factory: Callable[..., T],
    *args: Any,
    keys: Mapping[str, str] | None = None,
    **kwargs: Any,
) -> T:
    """Call a factory; a ``ValueError``/``TypeError`` of its constructor becomes a ConfigError.

    Constructors raise :class:`~torchrl_ramco._checks.ArgumentError` for a bad argument, which
    carries the argument's name, and YAML keys are argument names, so the error is made to name
    the config key: ``planner.num_candidates=0`` reads ``planner.num_candidates must be an int
    >= 1, got 0``. Any other error is prefixed by ``section``
    (``env.name: unknown env 'ant': valid choices are 'eidos', 'antx'``).

    Args:
        section: the config key of what is built (``"env"``, ``"world_model.model_env"``).
        factory: the factory or constructor.
        *args: its positional arguments.
        keys: argument name -> config key, for arguments whose key is not
            ``<section>.<argument>``; by default the keys of the first argument, when it is a
            config section, under ``section``.
        **kwargs: its keyword arguments.
    """
    try:
        return factory(*args, **kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        if keys is None:
            own = args[0] if args and isinstance(args[0], DictConfig) else {}
            keys = {str(k): f"{section}.{k}" for k in own}
        if isinstance(err, ArgumentError) and err.name in keys:
            message = keys[err.name] + err.detail
        else:
            message = f"{section}: {err}"
        raise ConfigError(f"invalid configuration: {message}") from err


#: Config keys of the :class:`~torchrl_ramco.trainers.context.RunContext` fields a recipe sets.
CONTEXT_KEYS = {
    "algorithm": "algorithm",
    "env_name": "env.name",
    "seed": "seed",
    "baselines": "baselines",
    "baseline_episodes": "trainer.baseline_episodes",
    "max_episode_steps": "trainer.max_episode_steps",
}


def make_settings(
    section: str, cls: type[T], values: Mapping[str, Any], keys: Mapping[str, str] | None = None
) -> T:
    """``cls(**values)``: a loop's settings or context dataclass, checked when it is built.

    Its :class:`~torchrl_ramco.trainers.context.SettingsError` names the field, and the field's
    config key is ``keys[field]``, or ``<section>.<field>`` for a field of the section itself;
    an entry of a mapping field adds its name (field ``fit.epochs``, key ``world_model.fit``:
    ``world_model.fit.epochs must be an int >= 1, got 0``).

    Raises:
        ConfigError: naming the key of the bad value, or the section's unknown keys.
    """
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ConfigError(f"invalid configuration: {section}: unknown keys {unknown}")
    try:
        return cls(**values)
    except SettingsError as err:
        raise ConfigError(f"invalid configuration: {config_key(section, err, keys)}") from err


def config_key(section: str, err: SettingsError, keys: Mapping[str, str] | None = None) -> str:
    """The message of ``err`` with its field replaced by the field's config key."""
    head, dot, tail = err.field.partition(".")
    return (keys or {}).get(head, f"{section}.{head}") + dot + tail + err.detail


def check_components(
    section: str, check: Callable[..., Any], *args: Any, keys: Mapping[str, str] | None = None
) -> None:
    """A loop's ``check_components(*args)``; its ``SettingsError`` becomes a ``ConfigError``
    naming the config key (:func:`make_settings`'s rule)."""
    try:
        check(*args)
    except SettingsError as err:
        raise ConfigError(f"invalid configuration: {config_key(section, err, keys)}") from err


# ------------------------------------------------------------------------------- factories
def make_logger(cfg: DictConfig, run_dir: Path, state: dict | None = None) -> Logger | None:
    """TorchRL logger in ``run_dir``: ``csv`` (default), ``wandb`` (offline by default), none."""
    kwargs = dict(cfg)
    backend = kwargs.pop("backend")  # backend and keys: checked by check_config
    if backend == "none":
        return None
    exp_name = generate_exp_name("RAMCO", kwargs.pop("exp_name", "ramco"))
    logger_state = None if state is None else state.get("logger")
    extra = {"wandb_kwargs": kwargs} if backend == "wandb" else {}
    return get_logger(backend, str(run_dir), exp_name, state_dict=logger_state, **extra)


def make_generators(seed: int, device: str) -> dict[str, torch.Generator]:
    """One generator per sampling component, seeded from ``seed``; all are checkpointed.

    The warm-up agent's generator is on the CPU (TorchRL collectors need it there).
    """
    out = {}
    for k, name in enumerate(GENERATORS):
        where = "cpu" if name == "warmup" else device
        out[name] = torch.Generator(device=where).manual_seed(1000 * int(seed) + k)
    return out


def make_env(cfg: DictConfig, device: str) -> EnvBase:
    """The real env ``ENVS[cfg.name]`` (``EidosEnv``, ``AntXEnv``) with the section's keys."""
    kwargs = _container(cfg)
    env_cls = build("env.name", ENVS.get, kwargs.pop("name"))
    if "batch_size" in kwargs:
        kwargs["batch_size"] = tuple(kwargs["batch_size"])
    return env_cls(device=device, **kwargs)


def make_warmup_agent(
    cfg: DictConfig, env: EnvBase, device: str, generator: torch.Generator, seed: int
) -> Any:
    """The warm-up agent ``WARMUP_AGENTS[cfg.name]`` with the section's keys as hyperparameters."""
    from torchrl_ramco.warmup.base import make_warmup_agent as _make

    kwargs = _container(cfg)
    name = kwargs.pop("name")
    build("warmup.name", WARMUP_AGENTS.get, name)
    return _make(name, env, device=device, generator=generator, seed=int(seed), **kwargs)


def make_world_model(cfg: DictConfig, env: EnvBase, device: str) -> torch.nn.Module:
    """The world model ``WORLD_MODELS[cfg.name].model`` sized from the env specs.

    ``reward_head: null`` learns a reward head only if the env has no ``reward_fn``.
    """
    kwargs = _container(cfg)
    kind = build("world_model.name", WORLD_MODELS.get, kwargs.pop("name", None))
    for section in ("fit", "validation", "model_env"):
        kwargs.pop(section, None)
    if kwargs.get("reward_head") is None:
        kwargs["reward_head"] = not has_reward_fn(env)
    kwargs["dtype"] = _dtype(kwargs.get("dtype", "float32"))
    kwargs["frame"] = make_model_frame(kwargs.pop("frame", None), env)
    return kind.model(
        observation_dim=env.observation_spec["observation"].shape[-1],
        action_dim=env.action_spec.shape[-1],
        device=device,
        **kwargs,
    )


def make_model_frame(name: str | None, env: EnvBase) -> StateFrame | None:
    """The world model's frame ``world_model.frame``: ``null``/``identity`` or ``heading``.

    ``heading`` is the env's own floating-base frame (``env.heading_frame()``, AntX).
    """
    if name in (None, "identity"):
        return None
    if name != "heading":
        raise ConfigError(f"world_model.frame must be null, identity or heading, got {name!r}")
    base = getattr(env, "base_env", env)
    if not hasattr(base, "heading_frame"):
        raise ConfigError(
            f"world_model.frame=heading needs an env with a floating base (AntX); "
            f"{type(base).__name__} has no heading_frame()"
        )
    return base.heading_frame()


def make_model_env(
    cfg: DictConfig, env: EnvBase, world_model: torch.nn.Module, generator: torch.Generator
) -> EnvBase:
    """The imagined env ``WORLD_MODELS[cfg.name].model_env`` on ``world_model``.

    It has the real env's specs, and its ``reward_fn`` unless the model learns the reward;
    ``model_env.termination_fn`` may name a registered termination function
    (``TERMINATION_FNS``, e.g. ``antx_flip``: imagined particles end at a flip), else the env's
    own rule, if any, applies.
    """
    kind = build("world_model.name", WORLD_MODELS.get, cfg.get("name"))
    kwargs = _container(cfg.get("model_env") or {})
    if isinstance(kwargs.get("termination_fn"), str):  # a name in TERMINATION_FNS
        from torchrl_ramco.envs.rewards import TERMINATION_FNS, known_termination_fn

        name = kwargs["termination_fn"]
        build("world_model.model_env.termination_fn", TERMINATION_FNS.get, name)
        kwargs["termination_fn"] = known_termination_fn(name, env)
    reward_fn = env.reward_fn if not world_model.reward_head else None
    return kind.model_env.from_env(
        env, world_model, reward_fn=reward_fn, generator=generator, **kwargs
    )


def make_planner(
    cfg: DictConfig, model_env: EnvBase, agent: Any, generator: torch.Generator
) -> torch.nn.Module:
    """The planner named by ``cfg.name`` (``PLANNERS``), warm-started by the agent (Eq. 12).

    ``optimizer`` and ``risk_measure`` are built from their ``_target_`` nodes first (a bad
    value names its key, e.g. ``risk_measure.alpha``); ``alpha`` is the sweepable CVaR level the
    risk-measure node interpolates, not a planner argument.
    """
    from torchrl_ramco.modules.planners import PLANNERS

    kwargs = _container(cfg)
    planner_cls = PLANNERS.get(kwargs.pop("name"))
    kwargs.pop("alpha", None)
    for key in ("optimizer", "risk_measure"):
        if isinstance(kwargs.get(key), dict):
            kwargs[key] = _instantiate(key, kwargs[key])
    policy = agent.policy if agent.has_policy else None
    return planner_cls(model_env, warm_start_policy=policy, generator=generator, **kwargs)


def _instantiate(key: str, node: dict[str, Any]) -> Any:
    """``hydra.utils.instantiate`` of a ``_target_`` node; its constructor errors name ``key``."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate(node)
    except InstantiationException as err:
        cause = err.__cause__ if isinstance(err.__cause__, (ValueError, TypeError)) else err
        raise ArgumentError(key, f": {cause}") from err


def env_label(cfg: DictConfig) -> str:
    """The env's name in the results rows: its gymnasium id for ``env=gym``, else ``env.name``.

    Examples:
        >>> env_label(OmegaConf.create({"name": "gym", "id": "Pendulum-v1"}))
        'Pendulum-v1'
        >>> env_label(OmegaConf.create({"name": "eidos", "state_dim": 10}))
        'eidos'
    """
    return str(cfg.get("id") or cfg.name)


def forward_displacement_fn(env_name: str) -> Any:
    """The per-episode forward displacement of an env with a position (AntX), else None."""
    from torchrl_ramco.trainers.baselines import forward_displacement

    # AntX: x = observation[..., 0], the torso's qpos[0]; Eidos has no position.
    return {"antx": forward_displacement}.get(env_name)


def hazard_steps_fn(env: EnvBase) -> Any:
    """The per-episode hazard count of an env with a hazard region, else None.

    ``env.hazard_steps`` (``(*episodes, T)`` rollouts ``-> (*episodes,)``) where the env has a
    hazard (a hazard Eidos: ``env=eidos_hazard``, or ``env.hazard_dims`` > 0), the
    ``hazard_steps`` column of ``episodes.csv``; ``None`` (an empty column) otherwise.
    """
    if getattr(env, "hazard", None) is None:
        return None
    return env.hazard_steps


def flip_steps_fn(env: EnvBase) -> Any:
    """The per-episode flip count of an env whose robot can flip (AntX), else None.

    ``env.flip_steps`` (``(*episodes, T)`` rollouts ``-> (*episodes,)``), the ``flip_steps``
    column of ``episodes.csv``; ``None`` (an empty column) otherwise.
    """
    return getattr(env, "flip_steps", None)


# --------------------------------------------------------------------------------- helpers
def has_reward_fn(env: EnvBase) -> bool:
    """Whether ``env.reward_fn`` computes the reward from observations (``known_env_fn``)."""
    return known_env_fn(env, "reward_fn") is not None


def _container(cfg: Any) -> dict[str, Any]:
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def _dtype(name: str | torch.dtype) -> torch.dtype:
    if isinstance(name, torch.dtype):
        return name
    dtype = getattr(torch, str(name), None)
    if not isinstance(dtype, torch.dtype):
        raise ArgumentError("dtype", f" must name a torch dtype, got {name!r}")
    return dtype
