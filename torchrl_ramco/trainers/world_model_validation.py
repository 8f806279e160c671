"""Validation of a dropout world model: one-step (Eq. 6) and multi-step (Eq. 7-8) errors.

Also the two plots of the paper: error per horizon (Fig. 7) and a prediction fan against the
ground truth (Fig. 6).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase

_KEYS: tuple = ("observation", "action", ("next", "observation"))


@dataclass
class ValidationTable:
    """Multi-step validation errors per horizon (paper Eq. 7, Fig. 7).

    Every error is the squared Euclidean norm of ``s - E[s_hat]`` summed over the state dims
    (as in Eq. 6-7), averaged over the ``T_val`` steps of a window and over all windows.

    Attributes:
        horizons: the evaluated ``T_val`` (those longer than the trajectories are dropped).
        mse_raw: the error in the raw units of the observation.
        mse_normalized: the same error on z-scored observations, ``(s - s_hat) / std_s`` per
            dim with the model normaliser's observation std: comparable across dims and envs.
        num_windows: number of ``(trajectory, start)`` windows averaged per horizon: every start
            ``t`` with ``t + T_val <= T`` of every trajectory.
        num_samples: ``K``, the dropout samples of the Monte Carlo expectation (Eq. 8).
        observation_dim: state dims summed over (divide by it for a per-dim error).
    """

    horizons: list[int]
    mse_raw: list[float]
    mse_normalized: list[float]
    num_windows: list[int]
    num_samples: int
    observation_dim: int

    def __str__(self) -> str:
        lines = [
            f"multi-step MSE (Eq. 7), K={self.num_samples}, summed over "
            f"{self.observation_dim} state dims",
            "| horizon | windows | MSE raw | MSE normalised |",
            "|--:|--:|--:|--:|",
        ]
        for h, w, r, z in zip(self.horizons, self.num_windows, self.mse_raw, self.mse_normalized):
            lines.append(f"| {h} | {w} | {r:.4g} | {z:.4g} |")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, float]:
        """Flat scalars for a logger: ``mse_raw_h{T_val}`` and ``mse_norm_h{T_val}``."""
        out = {}
        for h, r, z in zip(self.horizons, self.mse_raw, self.mse_normalized):
            out[f"mse_raw_h{h}"] = r
            out[f"mse_norm_h{h}"] = z
        return out


def _observation_std(model: torch.nn.Module, like: torch.Tensor) -> torch.Tensor:
    std = model.normalizer.std("observation")
    return std.to(device=like.device, dtype=like.dtype)


def _check_trajectories(model: torch.nn.Module, trajectories: TensorDictBase) -> None:
    if not isinstance(trajectories, TensorDictBase):
        raise ValueError(f"trajectories must be a TensorDict, got {type(trajectories).__name__}")
    keys = trajectories.keys(include_nested=True)
    for key in _KEYS:
        if key not in keys:
            raise ValueError(f"trajectories: missing key {key!r}; expected {list(_KEYS)}")
    for key, dim in zip(_KEYS, (model.observation_dim, model.action_dim, model.observation_dim)):
        value = trajectories.get(key)
        if value.shape[-1] != dim:
            raise ValueError(
                f"trajectories: {key!r} has last dim {value.shape[-1]}, the model expects {dim}"
            )
        if not torch.isfinite(value).all():
            raise ValueError(f"trajectories: {key!r} holds non-finite values")


@torch.no_grad()
def one_step_mse(
    model: torch.nn.Module,
    transitions: TensorDictBase,
    num_samples: int = 5,
    generator: torch.Generator | None = None,
) -> tuple[float, float]:
    """One-step validation error of Eq. 6: ``mean_n || s'_n - E[s_hat'_n] ||^2``.

    The expectation is the mean of ``num_samples`` dropout samples (fresh masks), as in the
    paper's Monte Carlo estimate.

    Args:
        model: a ``DropoutWorldModel``.
        transitions: tensordict of any batch shape with ``"observation"``, ``"action"`` and
            ``("next", "observation")``.
        num_samples: K, dropout samples per transition.
        generator: for the dropout masks.

    Returns:
        ``(mse_raw, mse_normalized)``: summed over state dims, averaged over transitions; raw
        units, then z-scored with the model normaliser's observation std.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        >>> td = TensorDict({"observation": torch.randn(4, 10, 3), "action": torch.zeros(4, 10, 2),
        ...                  ("next", "observation"): torch.randn(4, 10, 3)}, batch_size=[4, 10])
        >>> raw, norm = one_step_mse(model, td, generator=torch.Generator().manual_seed(0))
        >>> raw > 0 and norm > 0
        True
    """
    _check_trajectories(model, transitions)
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    transitions = transitions.to(model.device)
    obs = transitions.get("observation")
    target = transitions.get(("next", "observation"))
    mean, _ = model.predict(
        obs, transitions.get("action"), num_samples=num_samples, generator=generator
    )
    err = target - mean
    std = _observation_std(model, err)
    return err.pow(2).sum(-1).mean().item(), (err / std).pow(2).sum(-1).mean().item()


@torch.no_grad()
def multi_step_validation(
    model: torch.nn.Module,
    trajectories: TensorDictBase,
    horizons: Sequence[int] = (1, 5, 10, 50, 100),
    num_samples: int = 5,
    generator: torch.Generator | None = None,
) -> ValidationTable:
    """Open-loop multi-step validation error of Eq. 7-8 for several horizons ``T_val``.

    From every ground-truth state ``s_t`` of every held-out trajectory (every start with
    ``t + T_val <= T``) the model is propagated open loop with the recorded actions
    ``a_t, ..., a_{t+T_val-1}``. Each step averages ``K = num_samples`` dropout samples and feeds
    the average to the next step (Eq. 8: ``E[s_hat_{t'}] = 1/K sum_k E[s_hat_{t'-1}] +
    f_k(E[s_hat_{t'-1}], a_{t'-1})``); the error of a window is
    ``1/T_val sum_{t'} || s_{t+t'} - E[s_hat_{t+t'}] ||^2`` (Eq. 7), then averaged over windows.
    All starts roll out in one batch, so horizon 1 is exactly the one-step error of Eq. 6
    (:func:`one_step_mse` with the same generator state), and a shorter horizon's windows are
    prefixes of the same rollouts as a longer one's.

    Args:
        model: a ``DropoutWorldModel``.
        trajectories: tensordict of batch shape ``(num_traj, T)`` (or ``(*num_traj, T)``,
            flattened) with ``"observation"``, ``"action"`` and ``("next", "observation")``,
            consecutive in time along the last batch dim (no resets inside a trajectory).
        horizons: the ``T_val`` to report; those greater than ``T`` are skipped with a warning.
        num_samples: K, dropout samples per step (the original used 5 for validation).
        generator: for the dropout masks.

    Returns:
        A :class:`ValidationTable` (raw and normalised units).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        >>> obs = torch.randn(2, 21, 3)
        >>> td = TensorDict({"observation": obs[:, :-1], "action": torch.zeros(2, 20, 2),
        ...                  ("next", "observation"): obs[:, 1:]}, batch_size=[2, 20])
        >>> table = multi_step_validation(model, td, horizons=(1, 5, 20),
        ...                               generator=torch.Generator().manual_seed(0))
        >>> table.horizons, table.num_windows
        ([1, 5, 20], [40, 32, 2])
        >>> sorted(table.to_dict())[:2]
        ['mse_norm_h1', 'mse_norm_h20']
    """
    _check_trajectories(model, trajectories)
    if trajectories.batch_dims < 2:
        raise ValueError(
            "trajectories must have batch dims (num_traj, T) (or (*num_traj, T)), got batch "
            f"size {tuple(trajectories.batch_size)}"
        )
    trajectories = trajectories.reshape(-1, trajectories.batch_size[-1])
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    if len(horizons) == 0 or any(int(h) < 1 for h in horizons):
        raise ValueError(f"horizons must be a non-empty sequence of ints >= 1, got {horizons}")
    num_traj, T = trajectories.batch_size
    kept = sorted({int(h) for h in horizons if int(h) <= T})
    skipped = sorted({int(h) for h in horizons if int(h) > T})
    if skipped:
        warnings.warn(
            f"multi_step_validation: horizons {skipped} exceed the trajectory length {T}; skipped",
            stacklevel=2,
        )
    if not kept:
        raise ValueError(f"horizons: none of {list(horizons)} fits trajectories of length {T}")

    trajectories = trajectories.to(model.device)
    obs = trajectories.get("observation")
    actions = trajectories.get("action")
    targets = trajectories.get(("next", "observation"))
    std = _observation_std(model, obs)
    max_h = kept[-1]
    # err[k][:, t] is the error at step k + 1 of the rollout started at t. At step k only the
    # starts t <= T - h of the shortest horizon h > k are still needed: a prefix of starts.
    state = obs
    err_raw, err_norm = [], []
    for k in range(max_h):
        needed = T - next(h for h in kept if h > k) + 1
        state = state[:, :needed]
        state, _ = model.predict(
            state, actions[:, k : k + needed], num_samples=num_samples, generator=generator
        )
        diff = targets[:, k : k + needed] - state
        err_raw.append(diff.pow(2).sum(-1))
        err_norm.append((diff / std).pow(2).sum(-1))

    mse_raw, mse_norm, windows = [], [], []
    for h in kept:
        starts = T - h + 1
        # Windows of horizon h: the first h steps of the rollouts started at t < starts.
        raw = torch.stack([e[:, :starts] for e in err_raw[:h]]).mean(0)
        norm = torch.stack([e[:, :starts] for e in err_norm[:h]]).mean(0)
        mse_raw.append(raw.mean().item())
        mse_norm.append(norm.mean().item())
        windows.append(num_traj * starts)
    return ValidationTable(
        horizons=kept,
        mse_raw=mse_raw,
        mse_normalized=mse_norm,
        num_windows=windows,
        num_samples=num_samples,
        observation_dim=obs.shape[-1],
    )


def plot_multi_step_error(
    table: ValidationTable | Mapping[str, ValidationTable],
    path: str | Path,
    *,
    normalized: bool = True,
) -> Path:
    """Plot the multi-step error against the horizon, like paper Fig. 7, as a PNG.

    Args:
        table: one table, or several by label (e.g. ``{"20 epochs": t20, "200 epochs": t200}``,
            the paper's comparison), one line each.
        path: output PNG file; parent folders are created.
        normalized: plot the normalised error (default) or the raw one.

    Returns:
        The path written.
    """
    tables = {"model": table} if isinstance(table, ValidationTable) else dict(table)
    fig, ax = _figure(4.5, 3.2)
    for label, t in tables.items():
        values = t.mse_normalized if normalized else t.mse_raw
        ax.plot(t.horizons, values, marker="o", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    first = next(iter(tables.values()))
    ax.set_xticks(first.horizons, [str(h) for h in first.horizons])
    ax.set_xlabel("prediction horizon $T_{val}$ (steps)")
    units = "normalised" if normalized else "raw"
    ax.set_ylabel(f"multi-step MSE, Eq. 7 ({units})")
    ax.grid(True, which="both", alpha=0.3)
    if len(tables) > 1:
        ax.legend()
    return _save(fig, path)


@torch.no_grad()
def plot_prediction_fan(
    model: torch.nn.Module,
    trajectory: TensorDictBase,
    path: str | Path,
    num_samples: int = 20,
    generator: torch.Generator | None = None,
) -> Path:
    """Plot sampled open-loop predictions against the ground truth, like paper Fig. 6, as a PNG.

    From the first observation of ``trajectory`` the model is rolled out ``num_samples`` times
    with the recorded actions, fresh dropout masks at every step (each sample is an independent
    draw of the MC-dropout predictive process). The state is averaged over its dims to a scalar;
    each sampled prediction is drawn light, their mean dark, the ground truth as dots.

    Args:
        model: a ``DropoutWorldModel``.
        trajectory: tensordict of batch shape ``(T,)`` with ``"observation"``, ``"action"`` and
            ``("next", "observation")``.
        path: output PNG file; parent folders are created.
        num_samples: number of sampled rollouts.
        generator: for the dropout masks.

    Returns:
        The path written.
    """
    if trajectory.batch_dims != 1:
        raise ValueError(
            f"trajectory must have batch dims (T,), got {tuple(trajectory.batch_size)}"
        )
    _check_trajectories(model, trajectory)
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    trajectory = trajectory.to(model.device)
    obs = trajectory.get("observation")
    actions = trajectory.get("action")
    truth = torch.cat([obs[:1], trajectory.get(("next", "observation"))]).mean(-1)
    state = obs[0].expand(num_samples, -1)
    preds = [state.mean(-1)]
    for k in range(actions.shape[0]):
        state = model(state, actions[k].expand(num_samples, -1), mode="fresh", generator=generator)
        preds.append(state.mean(-1))
    preds = torch.stack(preds, -1).cpu()  # (num_samples, T + 1)

    fig, ax = _figure(5.0, 3.2)
    steps = torch.arange(preds.shape[-1])
    for p in preds:
        ax.plot(steps, p, color="tab:blue", alpha=0.15, linewidth=0.8)
    ax.plot(steps, preds.mean(0), color="navy", linewidth=1.8, label="mean prediction")
    ax.plot(steps, truth.cpu(), ".", color="black", markersize=3, label="ground truth")
    ax.set_xlabel("step")
    ax.set_ylabel("state averaged over dims")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _figure(width: float, height: float):
    # A bare Figure renders with the Agg canvas and leaves pyplot's global backend alone.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    return fig, fig.subplots()


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path
