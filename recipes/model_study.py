"""Figs 5-7 of the paper (sec. 6.1): the dropout world model learning from each warm-up's data.

    python recipes/model_study.py                            # the paper's values, Eidos-10
    python recipes/model_study.py model_study_experiment=smoke    # seconds
    python recipes/model_study.py model_study_experiment=quick env=antx warmup=sac
    python recipes/model_study.py model_study_experiment=quick env=gym env.id=HalfCheetah-v5
    python recipes/model_study.py -m model_study_experiment=quick warmup=random,sac,ppo seed=0,1,2
    python recipes/model_study.py model_study_experiment=quick resume=true   # skip / continue

One run, through the orchestration every recipe shares (``command.run_command``, with the
study's own folder policy, checks and outputs: :data:`RECIPE`): config check, seed, env and
warm-up agent (``components.build_env_and_agent``, as RAMCO's), world model
(``utils.make_world_model``); then :class:`StudyRun`: the warm-up
agent collects ``study.warmup_frames`` real steps, learning as it goes (the warm-up of
Algorithm 1, line 1: SAC and PPO are trained from scratch, "whose creation cost is also part
of the cost of the warm-up"), and a uniformly random policy ``study.validation_episodes``
held-out episodes (Eq. 7's trajectories, Fig. 6's random action sequence). The warm-up data are
split once into a training set and a fixed holdout set (``world_model.fit.holdout_fraction``);
the model is fitted by ``fit_world_model`` segment by segment up to each epoch mark, continuing
the same Adam and generator (so the marks change nothing about the training), and after each
mark it is validated (``multi_step_validation``, Eq. 7-8, ``world_model.validation``) and its
prediction fan is sampled (``open_loop_samples`` on the longest validation episode, the state
averaged over its dims as the paper does). These stages (``collect``, ``fit_to_marks``) are in
``recipes/model_study_stages.py``.

The run folder (``outputs/model_study/<overrides>``) gets ``episodes.csv`` (the warm-up
episodes, phase ``warmup``, and the validation episodes, phase ``eval`` with algorithm
``random``: they take no training step) and ``results.json``
(``results_summary(..., algorithm="model_study")``), whose ``details`` are described in
``docs/world_model.md`` ("Figs 5-7: model study"); ``torchrl_ramco.figures.model_loss``,
``model_fans`` and ``model_errors`` draw the figures from them (Figs 5, 6, 7).

Resume: a checkpoint (``model_study_checkpoint.pt``) is written after the data collection and
after each epoch mark, and removed once ``results.json`` is written. ``resume=true`` skips a
finished run of the same config, continues an unfinished one from its checkpoint (same numbers
as an uninterrupted run: every generator state is in it), and starts a run with no checkpoint
from the start; a run killed during the collection starts over. ``resume=false`` refuses
(exit 2) a folder that holds a run unless ``overwrite=true``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_ramco._checks import (
    check_device,
    check_float,
    check_int,
    check_int_sequence,
    check_optional_int,
)
from torchrl_ramco._io import remove_stale_temporaries, write_json
from torchrl_ramco.results.rows import write_episodes_csv
from torchrl_ramco.results.summary import mean, results_summary
from torchrl_ramco.results.transitions import valid_steps
from torchrl_ramco.trainers.checkpoint import save_checkpoint
from torchrl_ramco_recipes import command, components, outputs, resume, utils
from torchrl_ramco_recipes.model_study_stages import (
    ALGORITHM,
    collect,
    dry_fit,
    fit_kwargs,
    fit_to_marks,
)
from torchrl_ramco_recipes.utils import ConfigError

log = logging.getLogger("model_study")
CHECKPOINT = "model_study_checkpoint.pt"
RUN_CONFIG = "model_study_config.yaml"
RESULTS = "results.json"
#: Keys that do not change a run's numbers (left out when a resumed config is compared).
RUN_FLAGS = ("resume", "overwrite", "progress")
#: Units of the recorded numbers, copied into ``details["units"]`` for the figure code.
UNITS = {
    "train_loss": "Eq. 5 squared error of the normalised state delta, summed over the state "
    "dims, mean per transition (dropout on; L2 term excluded)",
    "holdout_loss": "the same on the fixed holdout split, no dropout (mode='mean')",
    "validation": "Eq. 7 multi-step MSE summed over the state dims: mse_raw in raw units, "
    "mse_normalized z-scored by the model normaliser's observation std",
    "fan": "state averaged over its dims, raw units",
}


# ---------------------------------------------------------------------------- config check
def check_study(cfg: DictConfig) -> dict[str, Any]:
    """Check the run flags and the ``study`` section; returns the study settings, typed.

    Raises:
        ConfigError: one message listing every invalid key with its value.
    """
    errors: list[str] = []

    def run(key: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(key, *args, **kwargs)
        except ValueError as err:
            errors.append(f"{key}{str(err).removeprefix(key)}")
            return None

    for flag in RUN_FLAGS:
        if not isinstance(cfg.get(flag), bool):
            errors.append(f"{flag} must be true or false, got {cfg.get(flag)!r}")
    run("seed", check_int, cfg.get("seed"), minimum=0)
    run("num_threads", check_optional_int, cfg.get("num_threads"), minimum=1)
    try:
        check_device(cfg.get("device"))
    except ValueError as err:
        errors.append(str(err))
    study, fit = cfg.study, cfg.world_model.fit
    out = {
        "warmup_frames": run("study.warmup_frames", check_int, study.warmup_frames, minimum=1),
        "validation_episodes": run(
            "study.validation_episodes", check_int, study.validation_episodes, minimum=1
        ),
        "validation_max_steps": run(
            "study.validation_max_steps", check_optional_int, study.validation_max_steps, minimum=1
        ),
        "fan_samples": run("study.fan_samples", check_int, study.fan_samples, minimum=1),
        "fan_steps": run("study.fan_steps", check_int, study.fan_steps, minimum=1),
        "fan_lines": run("study.fan_lines", check_int, study.fan_lines, minimum=0),
    }
    epochs = run("world_model.fit.epochs", check_int, fit.get("epochs"), minimum=1)
    marks = run("study.epoch_marks", check_int_sequence, study.epoch_marks, minimum=1)
    if marks is not None:
        if not marks or any(b <= a for a, b in zip(marks, marks[1:])):
            errors.append(
                f"study.epoch_marks must be a non-empty, strictly increasing list of ints >= 1, "
                f"got {list(marks)}"
            )
        elif epochs is not None and marks[-1] > epochs:
            errors.append(
                f"study.epoch_marks: the last mark {marks[-1]} exceeds world_model.fit.epochs "
                f"({epochs})"
            )
    out["epoch_marks"], out["epochs"] = marks, epochs
    percentiles = study.fan_percentiles
    values = list(percentiles) if OmegaConf.is_list(percentiles) else None
    if (
        values is None
        or not values
        or not all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in values)
        or not all(0 <= p <= 100 for p in values)
        or any(b <= a for a, b in zip(values, values[1:]))
    ):
        errors.append(
            "study.fan_percentiles must be a non-empty, strictly increasing list of numbers in "
            f"[0, 100], got {percentiles!r}"
        )
    else:
        out["fan_percentiles"] = [float(p) for p in values]
    if out["fan_lines"] is not None and out["fan_samples"] is not None:
        if out["fan_lines"] > out["fan_samples"]:
            errors.append(
                f"study.fan_lines ({out['fan_lines']}) exceeds study.fan_samples "
                f"({out['fan_samples']})"
            )
    if cfg.world_model.get("name") != "dropout":
        errors.append(
            "world_model.name must be dropout (the study fits RAMCO's DropoutWorldModel: Eq. 5, "
            f"its fan samples dropout masks), got {cfg.world_model.get('name')!r}"
        )
    if fit.get("restore_best") is not False:
        errors.append(
            "world_model.fit.restore_best must be false (the study trains continuously through "
            f"its epoch marks), got {fit.get('restore_best')!r}"
        )
    if fit.get("early_stopping_patience") is not None:
        errors.append(
            "world_model.fit.early_stopping_patience must be null (every epoch mark is reached), "
            f"got {fit.get('early_stopping_patience')!r}"
        )
    run(
        "world_model.fit.holdout_fraction",
        check_float,
        fit.get("holdout_fraction"),
        0.0,
        1.0,
        high_open=True,
    )
    validation = cfg.world_model.validation
    run("world_model.validation.horizons", check_int_sequence, validation.horizons, minimum=1)
    if not validation.horizons:
        errors.append("world_model.validation.horizons must not be empty")
    run("world_model.validation.num_samples", check_int, validation.num_samples, minimum=1)
    if errors:
        raise ConfigError("invalid configuration: " + "; ".join(errors))
    return out


def details(cfg: DictConfig, settings: dict, state: dict, wall_s: float) -> dict[str, Any]:
    """``results.json``'s ``details`` (documented in docs/world_model.md, "Figs 5-7")."""
    holdout = state["holdout"]
    return {
        "warmup": str(cfg.warmup.name),
        "env_label": outputs.run_label(cfg),
        "world_model": "dropout",
        "hidden_sizes": list(cfg.world_model.hidden_sizes),
        "epochs": settings["epochs"],
        "epoch_marks": list(settings["epoch_marks"]),
        "train_loss": state["train_loss"],
        "holdout_loss": state["holdout_loss"],
        "validation": state["tables"],
        "fan": state["fans"],
        "warmup_frames": settings["warmup_frames"],
        "warmup_episodes": len(state["warmup_returns"]),
        "warmup_return_mean": mean(state["warmup_returns"]),
        "num_train": int(state["train"].shape[0]),
        "num_holdout": 0 if holdout is None else int(holdout.shape[0]),
        "validation_episodes": len(state["validation_lengths"]),
        "validation_lengths": state["validation_lengths"],
        "validation_transitions": int(valid_steps(state["val_rollouts"]).numel()),
        "fit_samples_per_second": mean(state["samples_per_second"]),
        "units": UNITS,
        "wall_s": {
            **state["wall"],
            "fit_s": state["fit_s"],
            "validation_s": state["validation_s"],
            "fan_s": state["fan_s"],
            "total_s": wall_s,
        },
    }


# ------------------------------------------------------------------------------------ run
class StudyRun:
    """One model-study run as ``command.run_command`` drives it (cheap to build: no real step).

    :meth:`train` collects the warm-up and validation data (a new run) and fits the model to
    each epoch mark, checkpointing after the collection and after each mark;
    :meth:`load_state_dict` continues from such a checkpoint; :meth:`finish` writes
    ``episodes.csv`` and ``results.json`` and removes the checkpoint.
    """

    def __init__(self, cfg: DictConfig, settings: dict, generators: dict, env: Any, agent: Any,
                 model: torch.nn.Module, run_dir: Path) -> None:  # fmt: skip
        self.cfg, self.settings, self.generators = cfg, settings, generators
        self.env, self.agent, self.model, self.run_dir = env, agent, model, run_dir
        # The dropout masks of validation and fans: a generator of their own, so that the fit's
        # draws do not depend on how often the model is validated.
        generators["validation"] = torch.Generator(cfg.device).manual_seed(1000 * cfg.seed + 500)
        self.state: dict[str, Any] | None = None
        self.optimizer: torch.optim.Optimizer | None = None
        self._t_start = time.perf_counter()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint of :meth:`save` (model, generators, Adam)."""
        state = dict(state)
        self.model.load_state_dict(state.pop("model"))
        for name, rng in state.pop("generators").items():
            self.generators[name].set_state(rng)
        saved = state.pop("optimizer")
        if saved is not None:
            self.optimizer = torch.optim.Adam(self.model.parameters())
            self.optimizer.load_state_dict(saved)  # the saved lr and moments
        self.state = state

    def wall_s(self) -> float:
        """The run's wall seconds, across resumes."""
        return self.state["wall_before"] + time.perf_counter() - self._t_start

    def save(self, optimizer: torch.optim.Optimizer | None) -> None:
        """The checkpoint: the run's state, the model, Adam and the fit / validation RNGs."""
        with resume.exit_on_checkpoint_error(log):
            save_checkpoint(
                self.run_dir / CHECKPOINT,
                {
                    **self.state,
                    "wall_before": self.wall_s(),
                    "model": self.model.state_dict(),
                    "optimizer": None if optimizer is None else optimizer.state_dict(),
                    "generators": {
                        k: self.generators[k].get_state() for k in ("fit", "validation")
                    },
                },
            )

    def train(self) -> None:
        """Collect (a new run), then fit to each epoch mark."""
        self._t_start = time.perf_counter()
        cfg, run_dir = self.cfg, self.run_dir
        if self.state is None:
            (run_dir / CHECKPOINT).unlink(missing_ok=True)
            (run_dir / RESULTS).unlink(missing_ok=True)
            self.state = collect(cfg, self.settings, self.env, self.agent, self.generators)
            self.state.update(
                done=0, train_loss=[], holdout_loss=[], tables={}, fans={}, fit_s=0.0,
                validation_s=0.0, fan_s=0.0, samples_per_second=[], wall_before=0.0,
            )  # fmt: skip
            self.save(None)  # after the collection: the costly part of a SAC or PPO warm-up
        fit_to_marks(cfg, self.settings, self.state, self.model, self.optimizer,
                     self.generators, self.save)  # fmt: skip

    def finish(self) -> dict[str, Any]:
        """Write ``episodes.csv`` and ``results.json``, remove the checkpoint; the results."""
        cfg, state, run_dir = self.cfg, self.state, self.run_dir
        wall_s = self.wall_s()
        label = utils.env_label(cfg.env)
        results = results_summary(
            state["rows"],
            algorithm=ALGORITHM,
            env=label,
            seed=int(cfg.seed),
            real_steps=state["real_steps"],
            wall_s=wall_s,
            details=details(cfg, self.settings, state, wall_s),
        )
        write_episodes_csv(state["rows"], run_dir / "episodes.csv")
        write_json(run_dir / RESULTS, results)
        (run_dir / CHECKPOINT).unlink(missing_ok=True)
        wall = results["details"]["wall_s"]
        log.info(
            "model study %s / %s / seed %d: %d warm-up transitions, final train loss %.4g, "
            "%.1f s (warm-up %.1f s, fit %.1f s, validation %.1f s, fans %.1f s)\nrun folder: %s",
            label, cfg.warmup.name, cfg.seed, state["real_steps"], state["train_loss"][-1],
            wall_s, wall["warmup_s"], wall["fit_s"], wall["validation_s"], wall["fan_s"], run_dir,
        )  # fmt: skip
        return results


def resolve(
    cfg: DictConfig, output_dir: str, overrides: Any, run_config: str
) -> tuple[DictConfig, Path, Any]:
    """The study's folder policy (``resume.study_state``), after its run flags are checked."""
    check_study(cfg)
    run_dir = Path(output_dir)
    action, state = resume.study_state(
        cfg, run_dir, checkpoint=CHECKPOINT, run_config=run_config, flags=RUN_FLAGS
    )
    if action == "skip":
        return cfg, run_dir, command.SKIP
    remove_stale_temporaries(run_dir)  # a checkpoint write killed midway
    return cfg, run_dir, state


def build(cfg: DictConfig) -> dict[str, Any]:
    """The study's settings and components, every value checked, nothing written."""
    settings = check_study(cfg)
    generators, env, agent = components.build_env_and_agent(cfg)
    model = utils.build("world_model", utils.make_world_model, cfg.world_model, env, cfg.device)
    dry_fit(model, fit_kwargs(cfg))
    return dict(cfg=cfg, settings=settings, generators=generators, env=env, agent=agent,
                model=model)  # fmt: skip


#: The model study for ``command.run_command``: its own folder policy (finished runs are
#: skipped), checks, no logger, its own outputs.
RECIPE = command.Recipe(
    log=log,
    run_config=RUN_CONFIG,
    build=build,
    started=lambda cfg, run_dir: f"run folder: {run_dir}",
    resumed=lambda run: f"after epoch {run.state['done']}",
    resolve=resolve,
    check=lambda cfg: None,  # check_study, in resolve (the run flags) and build
    make=lambda plan, logger, run_dir: StudyRun(cfg=plan.pop("cfg"), run_dir=run_dir, **plan),
    finish=lambda run, cfg, run_dir: run.finish(),
    has_logger=False,
)


@hydra.main(version_base="1.3", config_path="../conf", config_name="model_study")
def main(cfg: DictConfig) -> None:
    """The run of the command line (skipped when finished and ``resume=true``)."""
    command.run_command(cfg, RECIPE)


if __name__ == "__main__":
    main()
