"""Factories of the RAMCO recipe: one ``make_*`` per config section (``conf/<section>/``).

Each factory takes its config section, pops the selector key (``name`` / ``backend``) and passes
every other key to the constructor unchanged: YAML keys are constructor argument names, so a
typo fails at construction, before any real step. Shapes come from the env specs.
"""

from __future__ import annotations

import random
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger, generate_exp_name, get_logger

from torchrl_ramco.trainers.checkpoint import CHECKPOINT_NAME, find_checkpoint, load_checkpoint
from torchrl_ramco.trainers.ramco import RAMCOTrainer

ENVS = ("eidos", "antx")
WARMUPS = ("random", "sac", "ppo")
PLANNERS = ("cvar",)
LOGGERS = ("csv", "wandb", "none")
# Appended names keep the seeds of the earlier ones.
GENERATORS = ("fit", "planner", "model_env", "warmup", "random", "greedy_h1", "oracle")
#: Baseline controllers by name: built by make_baselines, run before the warm-up, not in D.
#: greedy_h1 and oracle are the run's planner (horizon 1 / as configured) on the env's oracle.
BASELINES = ("random", "zero", "greedy_h1", "oracle")
#: ``baselines: null``: these, per env. AntX's oracle steps MuJoCo for every candidate, horizon
#: step and CMA-ES step (one particle; 0.6-0.8 ms each on one thread: 3.5-6 s per real step at
#: the default planner, measured 6.2 s on a loaded machine), so its planner baselines are opt-in.
DEFAULT_BASELINES = {
    "eidos": ("random", "zero", "greedy_h1", "oracle"),
    "antx": ("random", "zero"),
}
RUN_CONFIG = "ramco_config.yaml"  # the config a run started with, for resume=<run folder>


class ConfigError(ValueError):
    """An invalid configuration value; the message names the key."""


# ------------------------------------------------------------------------------ validation
def validate_config(cfg: DictConfig) -> None:
    """Check the values that would otherwise fail late (or silently), before any work.

    Raises:
        ConfigError: one message listing every invalid key with its value.
    """
    errors: list[str] = []

    def check(key: str, ok: bool, requirement: str) -> None:
        if not ok:
            errors.append(f"{key} {requirement}, got {OmegaConf.select(cfg, key)!r}")

    def integer(key: str, minimum: int) -> None:
        value = OmegaConf.select(cfg, key)
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum
        check(key, ok, f"must be an integer >= {minimum}")

    alpha = cfg.planner.get("alpha")
    check("planner.alpha", isinstance(alpha, (int, float)) and 0 < alpha <= 1, "must lie in (0, 1]")
    for key in ("planning_horizon", "optim_steps", "num_candidates", "num_particles"):
        integer(f"planner.{key}", 1)
    integer("trainer.warmup_frames", 1)
    integer("trainer.num_iterations", 1)
    integer("trainer.rollouts_per_iteration", 1)
    integer("trainer.baseline_episodes", 0)
    integer("world_model.fit.epochs", 1)
    if cfg.trainer.get("max_episode_steps") is not None:
        integer("trainer.max_episode_steps", 1)
    if cfg.trainer.get("policy_updates") is not None:
        integer("trainer.policy_updates", 0)
    if "frames_per_batch" in cfg.warmup:
        integer("warmup.frames_per_batch", 1)
    if cfg.warmup.get("name") in WARMUPS:
        from torchrl_ramco.warmup.base import warmup_agent_class

        try:  # PPO takes no gradient-step count: fail now, not after the first iteration
            warmup_agent_class(cfg.warmup.name).check_num_updates(cfg.trainer.get("policy_updates"))
        except ValueError as err:
            errors.append(f"trainer.policy_updates: {err}")
    try:
        _dtype(cfg.world_model.get("dtype", "float32"))
    except ConfigError as err:
        errors.append(str(err))
    if cfg.logger.get("backend") == "csv":
        unknown = sorted(set(cfg.logger) - {"backend", "exp_name"})
        if unknown:
            errors.append(f"logger: unknown keys {unknown} for the csv backend")
    if cfg.get("num_threads") is not None:
        integer("num_threads", 1)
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
    check("env.name", cfg.env.get("name") in ENVS, f"must be one of {list(ENVS)}")
    check("warmup.name", cfg.warmup.get("name") in WARMUPS, f"must be one of {list(WARMUPS)}")
    check("planner.name", cfg.planner.get("name") in PLANNERS, f"must be one of {list(PLANNERS)}")
    check("logger.backend", cfg.logger.get("backend") in LOGGERS, f"must be one of {list(LOGGERS)}")
    device_error = _device_error(cfg.get("device"))
    if device_error:
        errors.append(f"device {device_error}, got {cfg.get('device')!r}")
    if errors:
        raise ConfigError("invalid configuration: " + "; ".join(errors))


def _device_error(device: Any) -> str | None:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        return "is not a torch device"
    if dev.type == "cuda" and not torch.cuda.is_available():
        return "is CUDA but CUDA is not available"
    if dev.type == "mps" and not torch.backends.mps.is_available():
        return "is MPS but MPS is not available"
    if dev.type not in ("cpu", "cuda", "mps"):
        return "must be cpu, cuda[:i] or mps"
    return None


def resolve_resume(
    cfg: DictConfig, output_dir: str, overrides: list[str] | tuple[str, ...] = ()
) -> tuple[DictConfig, Path, dict | None]:
    """Pick the run folder and the checkpoint to continue from.

    ``resume=false``: a new run in Hydra's output folder, refused if that folder holds a
    checkpoint unless ``overwrite=true``. ``resume=true``: the checkpoint of the
    output folder (the same command line names the same folder), or a new run if it has none.
    ``resume=<run folder>``: that folder's checkpoint and the config the run started with
    (``ramco_config.yaml``; Hydra's own ``.hydra/config.yaml`` is rewritten on every call).

    Returns:
        ``(config, run_dir, checkpoint state or None)``.
    """
    resume = cfg.get("resume", False)
    if resume is False or resume is None:
        run_dir = Path(output_dir)
        if find_checkpoint(run_dir) is not None:
            if not cfg.get("overwrite", False):
                raise ConfigError(
                    f"{run_dir} already holds a run ({CHECKPOINT_NAME}): pass resume=true to "
                    "continue it, overwrite=true to start it over, or hydra.run.dir=<new folder>"
                )
            warnings.warn(f"overwrite=true: starting {run_dir} over", stacklevel=2)
        return cfg, run_dir, None
    if resume is True:
        run_dir = Path(output_dir)
        ckpt = find_checkpoint(run_dir)
        return cfg, run_dir, None if ckpt is None else load_checkpoint(ckpt)
    run_dir = Path(str(resume))
    ckpt = find_checkpoint(run_dir)
    if ckpt is None:
        raise ConfigError(f"resume: no {CHECKPOINT_NAME} in {run_dir}")
    ignored = [o for o in overrides if not o.startswith("resume=")]
    if ignored:
        warnings.warn(f"resume={run_dir} uses that run's config; ignoring {ignored}", stacklevel=2)
    saved = run_dir / RUN_CONFIG
    if saved.is_file():
        cfg = OmegaConf.merge(OmegaConf.load(saved), {"resume": str(run_dir)})
    return cfg, run_dir, load_checkpoint(ckpt)


def build(section: str, factory: Any, *args: Any) -> Any:
    """Call a factory; a ``ValueError``/``TypeError`` of its constructor becomes a ConfigError.

    Constructors name the bad argument (= YAML key) in their message; this prefixes the section,
    so that ``warmup.frames_per_batch=0`` reads ``warmup: frames_per_batch must be ...``.
    """
    try:
        return factory(*args)
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"invalid configuration: {section}: {err}") from err


# ------------------------------------------------------------------------------- factories
def make_logger(cfg: DictConfig, run_dir: Path, state: dict | None = None) -> Logger | None:
    """TorchRL logger in ``run_dir``: ``csv`` (default), ``wandb`` (offline by default), none."""
    kwargs = dict(cfg)
    backend = kwargs.pop("backend")
    if backend == "none":
        return None
    exp_name = generate_exp_name("RAMCO", kwargs.pop("exp_name", "ramco"))
    logger_state = None if state is None else state.get("logger")
    extra = {"wandb_kwargs": kwargs} if backend == "wandb" else {}
    if backend == "csv" and kwargs:
        raise ConfigError(f"logger: unknown keys {sorted(kwargs)} for the csv backend")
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
    """The real env: ``EidosEnv`` or ``AntXEnv`` with the section's keys as arguments."""
    kwargs = _container(cfg)
    name = kwargs.pop("name")
    if "batch_size" in kwargs:
        kwargs["batch_size"] = tuple(kwargs["batch_size"])
    if name == "eidos":
        from torchrl_ramco.envs.eidos import EidosEnv

        return EidosEnv(device=device, **kwargs)
    from torchrl_ramco.envs.antx import AntXEnv

    return AntXEnv(device=device, **kwargs)


def make_warmup_agent(
    cfg: DictConfig, env: EnvBase, device: str, generator: torch.Generator, seed: int
) -> Any:
    """The warm-up agent (random / SAC / PPO) with the section's keys as hyperparameters."""
    from torchrl_ramco.warmup.base import make_warmup_agent as _make

    kwargs = _container(cfg)
    name = kwargs.pop("name")
    return _make(name, env, device=device, generator=generator, seed=int(seed), **kwargs)


def make_world_model(cfg: DictConfig, env: EnvBase, device: str) -> torch.nn.Module:
    """``DropoutWorldModel`` sized from the env specs; ``reward_head: null`` picks it for you."""
    from torchrl_ramco.modules.world_model import DropoutWorldModel

    kwargs = _container(cfg)
    for section in ("fit", "validation", "model_env"):
        kwargs.pop(section, None)
    if kwargs.get("reward_head") is None:
        kwargs["reward_head"] = not has_reward_fn(env)
    kwargs["dtype"] = _dtype(kwargs.get("dtype", "float32"))
    return DropoutWorldModel(
        observation_dim=env.observation_spec["observation"].shape[-1],
        action_dim=env.action_spec.shape[-1],
        device=device,
        **kwargs,
    )


def make_model_env(
    cfg: DictConfig, env: EnvBase, world_model: torch.nn.Module, generator: torch.Generator
) -> EnvBase:
    """The imagined env the planner rolls out on, with the real env's specs and ``reward_fn``."""
    from torchrl_ramco.envs.model_based import DropoutModelEnv

    kwargs = _container(cfg.get("model_env") or {})
    reward_fn = env.reward_fn if not world_model.reward_head else None
    return DropoutModelEnv.from_env(
        env, world_model, reward_fn=reward_fn, generator=generator, **kwargs
    )


def make_planner(
    cfg: DictConfig, model_env: EnvBase, agent: Any, generator: torch.Generator
) -> torch.nn.Module:
    """``CVaRPlanner`` warm-started by the warm-up agent's policy when it has one (Eq. 12)."""
    from torchrl_ramco.modules.planners.cvar import CVaRPlanner

    kwargs = _container(cfg)
    kwargs.pop("name")
    policy = agent.policy if agent.has_policy else None
    return CVaRPlanner(model_env, warm_start_policy=policy, generator=generator, **kwargs)


def make_oracle_env(env_name: str, env: EnvBase) -> EnvBase:
    """The env's oracle model env (its true dynamics, batch-unlocked), for the planner baselines."""
    from torchrl_ramco.envs.oracle import AntXOracleEnv, EidosOracleEnv

    return {"eidos": EidosOracleEnv, "antx": AntXOracleEnv}[env_name](env)


def make_baselines(
    cfg: DictConfig, env: EnvBase, agent: Any, generators: dict[str, torch.Generator]
) -> dict[str, Any]:
    """The baseline controllers named by ``cfg.baselines`` (``null``: the env's defaults).

    ``greedy_h1`` and ``oracle`` are built by :func:`make_planner` from the ``planner`` section
    (so they follow every planner change), on the env's oracle model env, each with its own
    generator; ``greedy_h1`` with ``planning_horizon=1``. Both plan with one particle: the
    oracle's dynamics are deterministic, so ``M`` particles would be ``M`` identical copies (the
    same scores for ``M`` times the cost).
    """
    from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy

    env_name = cfg.env.name
    default = cfg.get("baselines") is None
    names = list(DEFAULT_BASELINES[env_name] if default else cfg.baselines)
    on_oracle = ("greedy_h1", "oracle")
    oracle_env = None
    if any(n in on_oracle for n in names):
        if not default:
            oracle_env = build("baselines", make_oracle_env, env_name, env)
        else:
            try:  # a partially observed Eidos has no oracle: the defaults then go without
                oracle_env = make_oracle_env(env_name, env)
            except ValueError:
                names = [n for n in names if n not in on_oracle]

    def planner_on_oracle(name: str, overrides: dict[str, Any]) -> Any:
        planner_cfg = OmegaConf.merge(cfg.planner, {"num_particles": 1, **overrides})
        return build(
            f"baselines.{name}", make_planner, planner_cfg, oracle_env, agent, generators[name]
        )

    factories = {
        "random": lambda: UniformPolicy(env.action_spec, generators["random"]),
        "zero": lambda: build("baselines.zero", ZeroPolicy, env.action_spec),
        "greedy_h1": lambda: planner_on_oracle("greedy_h1", {"planning_horizon": 1}),
        "oracle": lambda: planner_on_oracle("oracle", {}),
    }
    return {name: factories[name]() for name in names}


def forward_displacement_fn(env_name: str) -> Any:
    """The per-episode forward displacement of an env with a position (AntX), else None."""
    from torchrl_ramco.trainers.baselines import forward_displacement

    # AntX: x = observation[..., 0], the torso's qpos[0]; Eidos has no position.
    return {"antx": forward_displacement}.get(env_name)


def make_trainer(
    cfg: DictConfig, env, world_model, planner, agent, baselines, generators, logger, run_dir
):
    """``RAMCOTrainer`` with the ``trainer`` section and the model's fit/validation sections."""
    trainer = RAMCOTrainer(
        env,
        world_model,
        planner,
        agent,
        baselines=baselines,
        forward_displacement=forward_displacement_fn(cfg.env.name),
        fit_kwargs=_container(cfg.world_model.fit),
        validation_kwargs=_container(cfg.world_model.validation),
        generator=generators["fit"],
        generators=generators,
        logger=logger,
        checkpoint_path=Path(run_dir) / CHECKPOINT_NAME,
        progress=bool(cfg.progress),
        **_container(cfg.trainer),
    )
    trainer.extra_state = capture_global_rng  # the global RNGs go into every checkpoint
    return trainer


# ------------------------------------------------------------------------------ global RNG
def capture_global_rng() -> dict[str, Any]:
    """The process-global torch / NumPy / Python RNG states (the recipe seeds them once).

    The trainer checkpoints only its components' own generators; the recipe registers this as
    ``trainer.extra_state`` so that each checkpoint also holds the global states.
    """
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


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


# --------------------------------------------------------------------------------- helpers
def has_reward_fn(env: EnvBase) -> bool:
    """Whether ``env.reward_fn`` computes the reward from observations (contract of the envs)."""
    fn = getattr(env, "reward_fn", None)
    if fn is None:
        return False
    obs = env.observation_spec["observation"].zero()
    try:
        fn(obs, env.action_spec.zero(), obs)
    except NotImplementedError:
        return False
    return True


def _container(cfg: Any) -> dict[str, Any]:
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def _dtype(name: str | torch.dtype) -> torch.dtype:
    if isinstance(name, torch.dtype):
        return name
    dtype = getattr(torch, str(name), None)
    if not isinstance(dtype, torch.dtype):
        raise ConfigError(f"world_model.dtype must name a torch dtype, got {name!r}")
    return dtype
