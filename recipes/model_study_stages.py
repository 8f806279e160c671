"""The model study's stages (Figs 5-7): the data, the fit to the epoch marks, the evaluation.

``recipes/model_study.py`` checks the config, keeps the run folder and its checkpoint and writes
the results; this module does the work of a run. ``collect``: the warm-up agent's data (the
agent learning as it collects), random held-out episodes and the fixed train / holdout split;
``fit_kwargs`` and ``dry_fit`` (one epoch on a copy of the model and random rows: a bad fit
value fails before any work); ``fit_to_marks``: ``fit_world_model`` segment by segment
(``segments``) up to every epoch mark, one Adam and one generator throughout, and ``evaluate``
at each mark: Fig. 7's ``multi_step_validation`` table and Fig. 6's ``prediction_fan``.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDict

from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.validation import multi_step_validation, open_loop_samples
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.results.episode_log import EpisodeLog
from torchrl_ramco.results.summary import mean
from torchrl_ramco.results.transitions import TRANSITION_KEYS, episode_lengths
from torchrl_ramco.trainers.rollout import random_rollouts
from torchrl_ramco_recipes import utils
from torchrl_ramco_recipes.utils import ConfigError, _container

log = logging.getLogger("model_study")
ALGORITHM = "model_study"
#: The fit arguments the study sets itself (per segment / the fixed holdout split).
STUDY_FIT_KEYS = ("epochs", "holdout_fraction")


def fit_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """``fit_world_model``'s arguments of ``world_model.fit`` but those the study sets itself."""
    kwargs = _container(cfg.world_model.fit)
    for key in STUDY_FIT_KEYS:
        kwargs.pop(key, None)
    return kwargs


def dry_fit(model: DropoutWorldModel, kwargs: dict[str, Any]) -> None:
    """One epoch on a copy of ``model`` and random rows: a bad fit value fails before any work."""
    g = torch.Generator().manual_seed(0)
    n, obs_dim, act_dim = 8, model.observation_dim, model.action_dim
    obs = torch.randn(n, obs_dim, generator=g, dtype=model.dtype)
    rows = TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, act_dim, generator=g, dtype=model.dtype),
            ("next", "observation"): obs + 0.1 * torch.randn(n, obs_dim, generator=g),
        },
        batch_size=[n],
    )
    probe = copy.deepcopy(model).cpu()
    keys = {k: f"world_model.fit.{k}" for k in kwargs}
    utils.build(
        "world_model.fit",
        fit_world_model,
        probe,
        rows,
        epochs=1,
        holdout_data=rows[:2],
        generator=g,
        progress=False,
        keys=keys,
        **kwargs,
    )


def collect(cfg: DictConfig, settings: dict, env: Any, agent: Any, gens: dict) -> dict[str, Any]:
    """Warm-up data (the agent learning as it collects) and random held-out episodes.

    Returns the part of the run's state the fit needs: ``train`` and ``holdout`` transitions
    (the fixed split of the warm-up data), ``val_rollouts``: the validation rollouts
    ``(num_episodes, T)`` (padded, ``VALID_KEY``), the results ``rows`` and the stage wall
    times.
    """
    label = utils.env_label(cfg.env)
    episode_log = EpisodeLog(
        algorithm=ALGORITHM,
        env_name=label,
        seed=int(cfg.seed),
        batch_size=tuple(env.batch_size),
        forward_displacement=utils.forward_displacement_fn(cfg.env.name),
    )
    t0 = time.perf_counter()
    data = agent.collect(settings["warmup_frames"], progress=bool(cfg.progress))
    warmup_s = time.perf_counter() - t0
    returns = [float(r) for r in agent.episode_returns]
    episode_log.record_segment("warmup", data, returns, start=0, t0=0.0, t1=warmup_s)
    data = data.select(*TRANSITION_KEYS).reshape(-1).clone()
    log.info(
        "warm-up (%s): %d real transitions, %d episodes, mean return %.4g, %.1f s",
        cfg.warmup.name,
        data.shape[0],
        len(returns),
        mean(returns),
        warmup_s,
    )

    max_steps = env.max_steps
    if settings["validation_max_steps"] is not None:
        max_steps = min(max_steps, settings["validation_max_steps"])
    t1 = time.perf_counter()
    validation = random_rollouts(
        env, settings["validation_episodes"], max_steps=max_steps, generator=gens["random"]
    )
    validation_s = time.perf_counter() - t1
    episode_log.record_rollouts(
        "eval",
        validation,
        real_steps=data.shape[0],
        t0=warmup_s,
        t1=warmup_s + validation_s,
        algorithm="random",
    )
    lengths = episode_lengths(validation).tolist()
    log.info("validation: %d random episodes, lengths %s", len(lengths), lengths)
    too_long = [h for h in cfg.world_model.validation.horizons if h > max(lengths)]
    if too_long:
        log.warning(
            "horizons %s exceed every validation episode (longest %d steps): no error for them",
            too_long,
            max(lengths),
        )

    # The fixed split: every fit call trains on the same rows and scores the same holdout.
    n = data.shape[0]
    fraction = float(cfg.world_model.fit.holdout_fraction)
    num_holdout = max(1, round(n * fraction)) if fraction > 0 else 0
    if n - num_holdout < 1:
        raise ConfigError(
            f"invalid configuration: world_model.fit.holdout_fraction={fraction} leaves no "
            f"training rows of the {n} warm-up transitions"
        )
    perm = torch.randperm(n, generator=gens["fit"], device=gens["fit"].device).cpu()
    return {
        "train": data[perm[num_holdout:]],
        "holdout": data[perm[:num_holdout]] if num_holdout else None,
        "val_rollouts": validation,
        "validation_lengths": lengths,
        "rows": episode_log.rows,
        "warmup_returns": returns,
        "real_steps": n,
        "wall": {"warmup_s": warmup_s, "validation_data_s": validation_s},
    }


@torch.no_grad()
def prediction_fan(
    model: DropoutWorldModel,
    validation: TensorDict,
    lengths: list[int],
    settings: dict,
    generator: torch.Generator,
) -> dict[str, Any]:
    """Fig. 6: open-loop samples from the longest validation episode, averaged over state dims.

    Returns the fan's JSON: ``episode`` (its index in the validation rollouts), ``steps``
    ``T + 1`` (step 0 is the shared first state), ``observation_dim``, ``num_samples``,
    ``truth`` ``(T + 1,)``: the true state averaged over its dims; ``mean`` / ``std``
    ``(T + 1,)``: of the samples' dim-averaged states; ``percentiles``: ``{"p5": (T + 1,),
    ...}``; ``lines``: the first ``fan_lines`` samples ``(fan_lines, T + 1)``;
    ``non_finite_samples``: samples that diverged (left out of the statistics).
    """
    episode = max(range(len(lengths)), key=lambda k: lengths[k])  # the first of the longest
    steps = min(lengths[episode], settings["fan_steps"])
    trajectory = validation[episode, :steps]
    samples, truth = open_loop_samples(
        model, trajectory, num_samples=settings["fan_samples"], generator=generator
    )
    avg = samples.mean(-1).double()  # (num_samples, T + 1)
    finite = torch.isfinite(avg).all(-1)
    kept = avg[finite] if bool(finite.any()) else avg.new_full((1, avg.shape[1]), math.nan)
    q = torch.tensor(settings["fan_percentiles"], dtype=kept.dtype) / 100
    quantiles = torch.quantile(kept, q, dim=0)  # (num_percentiles, T + 1)
    return {
        "episode": episode,
        "steps": steps + 1,
        "observation_dim": int(samples.shape[-1]),
        "num_samples": int(samples.shape[0]),
        "non_finite_samples": int((~finite).sum()),
        "truth": truth.mean(-1).double().tolist(),
        "mean": kept.mean(0).tolist(),
        "std": kept.std(0, unbiased=False).tolist(),
        "percentiles": {
            f"p{p:g}": row.tolist() for p, row in zip(settings["fan_percentiles"], quantiles)
        },
        "lines": avg[: settings["fan_lines"]].tolist(),
    }


def evaluate(
    cfg: DictConfig, model: DropoutWorldModel, state: dict, settings: dict, generator: Any
) -> tuple[dict, dict, float, float]:
    """Fig. 7's table and Fig. 6's fan of the model at an epoch mark, with their wall times.

    The table is ``ValidationTable``'s fields plus ``skipped_horizons``: the ``T_val`` longer
    than every validation episode (random episodes of Hopper, Walker2d or the double pendulum
    end after a few dozen steps), which have no window.
    """
    validation = cfg.world_model.validation
    longest = max(state["validation_lengths"])
    horizons = [int(h) for h in validation.horizons]
    kept = sorted({h for h in horizons if h <= longest})
    skipped = sorted({h for h in horizons if h > longest})
    check = model.check_finite
    model.check_finite = False  # a diverging open-loop sample is data here (inf), not an error
    try:
        t0 = time.perf_counter()
        if kept:
            table = asdict(
                multi_step_validation(
                    model,
                    state["val_rollouts"],
                    horizons=kept,
                    num_samples=int(validation.num_samples),
                    generator=generator,
                )
            )
        else:
            table = {
                "horizons": [],
                "mse_raw": [],
                "mse_normalized": [],
                "num_windows": [],
                "num_samples": int(validation.num_samples),
                "observation_dim": model.observation_dim,
            }
        t1 = time.perf_counter()
        fan = prediction_fan(
            model, state["val_rollouts"], state["validation_lengths"], settings, generator
        )
        t2 = time.perf_counter()
    finally:
        model.check_finite = check
    table["skipped_horizons"] = skipped
    return table, fan, t1 - t0, t2 - t1


def segments(marks: tuple[int, ...], epochs: int) -> list[int]:
    """Epoch counts at which the fit pauses: every mark, then ``epochs`` if it is later.

    Examples:
        >>> segments((20, 60, 200), 200), segments((1, 2), 5)
        ([20, 60, 200], [1, 2, 5])
    """
    return [*marks, epochs] if epochs > marks[-1] else list(marks)


def fit_to_marks(
    cfg: DictConfig,
    settings: dict,
    state: dict,
    model: DropoutWorldModel,
    optimizer: torch.optim.Optimizer | None,
    generators: dict,
    save: Any,
) -> None:
    """Fit segment by segment up to every epoch mark (one Adam, one generator), evaluate there.

    Each finished segment extends ``state`` (losses, tables, fans, times) and is checkpointed by
    ``save(optimizer)``; segments already in ``state`` (a resumed run) are skipped.
    """
    kwargs, marks = fit_kwargs(cfg), settings["epoch_marks"]
    for end in segments(marks, settings["epochs"]):
        if end <= state["done"]:
            continue
        t0 = time.perf_counter()
        fit = fit_world_model(
            model,
            state["train"],
            epochs=end - state["done"],
            holdout_data=state["holdout"],
            holdout_fraction=0.0,
            optimizer=optimizer,
            generator=generators["fit"],
            progress=bool(cfg.progress),
            **kwargs,
        )
        state["fit_s"] += time.perf_counter() - t0
        optimizer, state["done"] = fit.optimizer, end
        state["train_loss"] += fit.train_loss
        state["holdout_loss"] += fit.holdout_loss
        state["samples_per_second"].append(fit.samples_per_second)
        message = f"epoch {end}: train loss {fit.train_loss[-1]:.4g}"
        if fit.holdout_loss:
            message += f", holdout loss {fit.holdout_loss[-1]:.4g}"
        if end in marks:
            table, fan, val_s, fan_s = evaluate(
                cfg, model, state, settings, generators["validation"]
            )
            state["tables"][str(end)], state["fans"][str(end)] = table, fan
            state["validation_s"] += val_s
            state["fan_s"] += fan_s
            errors = ", ".join(
                f"h{h} {z:.3g}" for h, z in zip(table["horizons"], table["mse_normalized"])
            )
            errors = errors or "no horizon fits the validation episodes"
            message += f"; multi-step MSE (z-scored, summed over dims): {errors}"
        log.info(message)
        save(optimizer)
