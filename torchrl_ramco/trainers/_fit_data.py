"""The transition data of :func:`~torchrl_ramco.trainers.world_model_fit.fit_world_model`.

Reading and checking the rows a model is fitted on (from a TorchRL ``ReplayBuffer`` or a
tensordict, flattened to ``(N,)``), the random train / holdout split, and the optional
Gaussian input noise of paper sec. 4.2.1 (``s'`` moves with ``s``, so the Eq. 4 target
``s' - s`` is unchanged). The epoch loop itself stays in ``world_model_fit``.
"""

from __future__ import annotations

from typing import Union

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import ReplayBuffer

from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel

WorldModel = Union[DropoutWorldModel, GaussianEnsembleWorldModel]

_KEYS: tuple = ("observation", "action", ("next", "observation"))
_REWARD = ("next", "reward")


def _generator_device(generator: torch.Generator | None) -> torch.device:
    return generator.device if generator is not None else torch.device("cpu")


def _split(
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
    gen_device = _generator_device(generator)
    perm = torch.randperm(n, generator=generator, device=gen_device).to(rows.device)
    return rows[perm[num_holdout:]], rows[perm[:num_holdout]]


def _read_transitions(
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
    needed = (*_KEYS, _REWARD) if model.reward_head else _KEYS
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
        expected[_REWARD] = 1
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


def _noise_std(train: TensorDict, input_noise: float, scale: str) -> dict | None:
    """Per-column noise std of the inputs ``(s, a)`` computed on the training split."""
    if input_noise == 0.0:
        return None
    out = {}
    for key in ("observation", "action"):
        x = train.get(key)
        ref = x.std(0) if scale == "std" else x.mean(0).abs()
        out[key] = input_noise * ref.nan_to_num(0.0)
    return out


def _add_input_noise(batch: TensorDict, std: dict, generator: torch.Generator | None) -> TensorDict:
    """Perturb ``s`` and ``a``; ``s'`` moves with ``s`` so the target ``s' - s`` is unchanged."""
    obs, act = batch.get("observation"), batch.get("action")
    gen_device = _generator_device(generator)
    e_obs = torch.randn(obs.shape, generator=generator, device=gen_device, dtype=obs.dtype)
    e_act = torch.randn(act.shape, generator=generator, device=gen_device, dtype=act.dtype)
    e_obs = e_obs.to(obs.device) * std["observation"]
    e_act = e_act.to(act.device) * std["action"]
    noisy = batch.clone()
    noisy.set("observation", obs + e_obs)
    noisy.set("action", act + e_act)
    noisy.set(("next", "observation"), batch.get(("next", "observation")) + e_obs)
    return noisy
