"""The data side of a world-model fit: reading, checking, splitting and weighting transitions.

:func:`~torchrl_ramco.fitting.fit.fit_world_model` reads its data with :func:`read_transitions`
(a replay buffer or a tensordict, every key and shape checked against the model), splits off a
holdout (:func:`split_rows`), repeats the aggregated rows of Algorithm 1's D to a share of each
epoch (:func:`balance`) and perturbs the inputs (:func:`input_noise_std`, :func:`add_input_noise`).
"""

from __future__ import annotations

from typing import Union

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import ReplayBuffer

from torchrl_ramco._checks import check_float, check_int, check_optional_int
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel

__all__ = [
    "AGGREGATED",
    "REWARD",
    "TRANSITION_INPUTS",
    "WorldModel",
    "add_input_noise",
    "balance",
    "check_fit_args",
    "generator_device",
    "input_noise_std",
    "read_transitions",
    "split_rows",
]

#: The world models a fit accepts.
WorldModel = Union[DropoutWorldModel, GaussianEnsembleWorldModel]
#: Keys every fit reads; with a reward head also :data:`REWARD`.
TRANSITION_INPUTS: tuple = ("observation", "action", ("next", "observation"))
REWARD = ("next", "reward")
#: Boolean column marking the aggregated rows of D during a fit (removed before training).
AGGREGATED = "_aggregated"


def check_fit_args(
    epochs: int,
    batch_size: int,
    holdout_fraction: float,
    patience: int | None | str,
    input_noise: float,
) -> None:
    """Check the scalar arguments of a fit (``ValueError`` naming the argument)."""
    check_int("epochs", epochs, minimum=1)
    check_int("batch_size", batch_size, minimum=1)
    check_float("holdout_fraction", holdout_fraction, 0.0, 1.0, high_open=True)
    if not (isinstance(patience, str) and patience == "auto"):
        try:
            check_optional_int("early_stopping_patience", patience, minimum=1)
        except ValueError:
            raise ValueError(
                f"early_stopping_patience must be 'auto', None or an int >= 1, got {patience!r}"
            ) from None
    check_float("input_noise", input_noise, 0.0)


def generator_device(generator: torch.Generator | None) -> torch.device:
    """The device a generator draws on (CPU without one)."""
    return generator.device if generator is not None else torch.device("cpu")


def split_rows(
    rows: TensorDict, holdout_fraction: float, generator: torch.Generator | None
) -> tuple[TensorDict, TensorDict]:
    """Random ``(train, holdout)`` split of the rows."""
    n = rows.shape[0]
    num_holdout = int(round(n * holdout_fraction))
    if holdout_fraction > 0:
        num_holdout = max(num_holdout, 1)
    if n - num_holdout < 1:
        raise ValueError(
            f"data: {n} rows leave no training rows with holdout_fraction={holdout_fraction}"
        )
    gen_device = generator_device(generator)
    perm = torch.randperm(n, generator=generator, device=gen_device).to(rows.device)
    return rows[perm[num_holdout:]], rows[perm[:num_holdout]]


def balance(train: TensorDict, fraction: float) -> TensorDict:
    """``train`` with its aggregated rows repeated to about ``fraction`` of all rows.

    Repeats are whole copies (``k = round(f / (1 - f) * n_warm / n_agg)``, at least 1), so
    every aggregated row weighs the same.
    """
    flag = train.get(AGGREGATED)
    train = train.exclude(AGGREGATED)
    n_agg = int(flag.sum())
    n_warm = flag.numel() - n_agg
    if n_agg == 0 or n_warm == 0:
        return train
    copies = max(1, round(fraction / (1 - fraction) * n_warm / n_agg))
    return torch.cat([train[~flag], *([train[flag]] * copies)], 0)


def read_transitions(
    data: ReplayBuffer | TensorDictBase, model: WorldModel, name: str = "data"
) -> TensorDict:
    """All transitions of ``data`` as a flat ``(N,)`` tensordict, checked."""
    if isinstance(data, ReplayBuffer):
        if len(data) == 0:
            raise ValueError(f"{name}: the replay buffer is empty; collect transitions first")
        td = data[:]
    elif isinstance(data, TensorDictBase):
        td = data
    else:
        raise ValueError(
            f"{name} must be a torchrl ReplayBuffer or a TensorDict, got {type(data).__name__}"
        )
    if td.numel() == 0:
        raise ValueError(f"{name}: no transitions (empty tensordict)")
    needed = (*TRANSITION_INPUTS, REWARD) if model.reward_head else TRANSITION_INPUTS
    keys = td.keys(include_nested=True)
    for key in needed:
        if key not in keys:
            raise ValueError(f"{name}: missing key {key!r}; expected keys {list(needed)}")
    td = td.select(*needed).reshape(-1)
    expected = {
        "observation": model.observation_dim,
        "action": model.action_dim,
        ("next", "observation"): model.observation_dim,
    }
    if model.reward_head:
        expected[REWARD] = 1
    for key, dim in expected.items():
        value = td.get(key)
        if value.ndim != 2 or value.shape[-1] != dim:
            raise ValueError(
                f"{name}: {key!r} has shape {tuple(value.shape)} after flattening the batch "
                f"dims; the model expects (N, {dim})"
            )
        bad = ~torch.isfinite(value).all(-1)
        if bad.any():
            raise ValueError(
                f"{name}: {int(bad.sum())} of {bad.numel()} rows of {key!r} hold non-finite "
                f"values (first at row {int(bad.nonzero()[0])})"
            )
    return td.to_tensordict() if not isinstance(td, TensorDict) else td


def input_noise_std(train: TensorDict, input_noise: float, scale: str) -> dict | None:
    """Per-column noise std of the inputs ``(s, a)`` computed on the training split."""
    if input_noise == 0.0:
        return None
    out = {}
    for key in ("observation", "action"):
        x = train.get(key)
        ref = x.std(0) if scale == "std" else x.mean(0).abs()
        out[key] = input_noise * ref.nan_to_num(0.0)
    return out


def add_input_noise(batch: TensorDict, std: dict, generator: torch.Generator | None) -> TensorDict:
    """Perturb ``s`` and ``a``; ``s'`` moves with ``s`` so the target ``s' - s`` is unchanged."""
    obs, act = batch.get("observation"), batch.get("action")
    gen_device = generator_device(generator)
    e_obs = torch.randn(obs.shape, generator=generator, device=gen_device, dtype=obs.dtype)
    e_act = torch.randn(act.shape, generator=generator, device=gen_device, dtype=act.dtype)
    e_obs = e_obs.to(obs.device) * std["observation"]
    e_act = e_act.to(act.device) * std["action"]
    noisy = batch.clone()
    noisy.set("observation", obs + e_obs)
    noisy.set("action", act + e_act)
    noisy.set(("next", "observation"), batch.get(("next", "observation")) + e_obs)
    return noisy
