"""Validation of a dropout world model: one-step (Eq. 6) and multi-step (Eq. 7-8) errors.

Also the sampled open-loop predictions behind the paper's prediction fan (Fig. 6). The two
plots, error per horizon (Fig. 7) and the fan, are drawn by :mod:`torchrl_ramco.plots`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from torchrl_ramco._checks import check_int, check_int_sequence
from torchrl_ramco.results.transitions import VALID_KEY, episode_lengths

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
            ``t`` with ``t + T_val <= T`` of every trajectory (``T`` its real length).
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


def _real_lengths(trajectories: TensorDictBase) -> torch.Tensor | None:
    """Real length of each ``(num_traj, T)`` trajectory, or ``None`` if every step is real."""
    mask = trajectories.get(VALID_KEY, None)
    if mask is None or bool(mask.all()):
        return None
    lengths = episode_lengths(trajectories)
    prefix = torch.arange(mask.shape[-1], device=mask.device) < lengths.unsqueeze(-1)
    if not torch.equal(mask, prefix) or not bool((lengths > 0).all()):
        raise ValueError(
            f"trajectories: {VALID_KEY!r} must mark a non-empty prefix of every trajectory"
        )
    return lengths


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
        model: a ``DropoutWorldModel`` or a ``GaussianEnsembleWorldModel`` (any model with
            ``predict(obs, act, num_samples=K, generator=g) -> (mean, std)`` and a
            ``normalizer``); for the ensemble the ``K`` samples are draws from uniformly drawn
            elites' Gaussians.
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
    check_int("num_samples", num_samples, minimum=1)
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
        model: a ``DropoutWorldModel`` or a ``GaussianEnsembleWorldModel`` (any model with
            ``predict(obs, act, num_samples=K, generator=g) -> (mean, std)`` and a
            ``normalizer``); for the ensemble the ``K`` samples are draws from uniformly drawn
            elites' Gaussians.
        trajectories: tensordict of batch shape ``(num_traj, T)`` (or ``(*num_traj, T)``,
            flattened) with ``"observation"``, ``"action"`` and ``("next", "observation")``,
            consecutive in time along the last batch dim (no resets inside a trajectory).
            Trajectories that ended early are padded after their end, their real steps marked
            by :data:`~torchrl_ramco.results.transitions.VALID_KEY` (bool ``(num_traj, T)``, a
            prefix of each row; as :func:`~torchrl_ramco.trainers.rollout.
            controlled_rollouts` returns them): a window lies inside the real steps.
        horizons: the ``T_val`` to report; those greater than the longest trajectory's real
            length are skipped with a warning.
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
    check_int("num_samples", num_samples, minimum=1)
    horizons = check_int_sequence("horizons", horizons, minimum=1)
    if not horizons:
        raise ValueError("horizons must be a non-empty sequence of ints >= 1, got ()")
    num_traj, T = trajectories.batch_size
    lengths = _real_lengths(trajectories)
    longest = T if lengths is None else int(lengths.max())
    kept = sorted({int(h) for h in horizons if int(h) <= longest})
    skipped = sorted({int(h) for h in horizons if int(h) > longest})
    if skipped:
        warnings.warn(
            f"multi_step_validation: horizons {skipped} exceed the trajectory length "
            f"{longest}; skipped",
            stacklevel=2,
        )
    if not kept:
        raise ValueError(
            f"horizons: none of {list(horizons)} fits trajectories of length {longest}"
        )

    trajectories = trajectories.to(model.device)
    obs = trajectories.get("observation")
    actions = trajectories.get("action")
    targets = trajectories.get(("next", "observation"))
    std = _observation_std(model, obs)
    max_h = kept[-1]
    # err[k][:, t] is the error at step k + 1 of the rollout started at t. At step k only the
    # starts t <= T - h of the shortest horizon h > k are still needed: a prefix of starts.
    if lengths is not None:
        lengths = lengths.to(model.device).unsqueeze(-1)  # (num_traj, 1)
        start = torch.arange(T, device=model.device)
    state = obs
    err_raw, err_norm = [], []
    for k in range(max_h):
        needed = T - next(h for h in kept if h > k) + 1
        state = state[:, :needed]
        if lengths is not None:
            # A rollout started at t whose step k would leave the real steps (t + k >= length)
            # is in no window from now on: restart it from its first state, so that it never
            # runs open loop on padding (its errors are dropped below).
            inside = (start[:needed] + k < lengths).unsqueeze(-1)
            state = torch.where(inside, state, obs[:, :needed])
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
        if lengths is None:
            mse_raw.append(raw.mean().item())
            mse_norm.append(norm.mean().item())
            windows.append(num_traj * starts)
        else:  # only the windows inside the real steps: t + h <= length
            window = start[:starts] + h <= lengths
            mse_raw.append(raw[window].mean().item())
            mse_norm.append(norm[window].mean().item())
            windows.append(int(window.sum()))
    return ValidationTable(
        horizons=kept,
        mse_raw=mse_raw,
        mse_normalized=mse_norm,
        num_windows=windows,
        num_samples=num_samples,
        observation_dim=obs.shape[-1],
    )


@torch.no_grad()
def open_loop_samples(
    model: torch.nn.Module,
    trajectory: TensorDictBase,
    num_samples: int = 20,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sampled open-loop predictions of one trajectory and its ground truth (paper Fig. 6).

    From the first observation of ``trajectory`` the model is rolled out ``num_samples`` times
    with the recorded actions, fresh dropout masks at every step (each sample is an independent
    draw of the MC-dropout predictive process). Unlike Eq. 8, the samples are not averaged
    between steps: their spread is the model's predictive uncertainty.
    :func:`torchrl_ramco.plots.plot_prediction_fan` draws the result.

    Args:
        model: a ``DropoutWorldModel``.
        trajectory: tensordict of batch shape ``(T,)`` with ``"observation"``, ``"action"`` and
            ``("next", "observation")``.
        num_samples: number of sampled rollouts.
        generator: for the dropout masks.

    Returns:
        ``(samples, truth)`` on the CPU: ``samples (num_samples, T + 1, observation_dim)``
        starting with the shared first observation, ``truth (T + 1, observation_dim)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_ramco.modules.world_model import DropoutWorldModel
        >>> model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        >>> obs = torch.randn(11, 3)
        >>> td = TensorDict({"observation": obs[:-1], "action": torch.zeros(10, 2),
        ...                  ("next", "observation"): obs[1:]}, batch_size=[10])
        >>> samples, truth = open_loop_samples(model, td, num_samples=4,
        ...                                    generator=torch.Generator().manual_seed(0))
        >>> tuple(samples.shape), tuple(truth.shape)
        ((4, 11, 3), (11, 3))
    """
    if trajectory.batch_dims != 1:
        raise ValueError(
            f"trajectory must have batch dims (T,), got {tuple(trajectory.batch_size)}"
        )
    _check_trajectories(model, trajectory)
    check_int("num_samples", num_samples, minimum=1)
    trajectory = trajectory.to(model.device)
    obs = trajectory.get("observation")
    actions = trajectory.get("action")
    truth = torch.cat([obs[:1], trajectory.get(("next", "observation"))])
    state = obs[0].expand(num_samples, -1)
    samples = [state]
    for k in range(actions.shape[0]):
        state = model(state, actions[k].expand(num_samples, -1), mode="fresh", generator=generator)
        samples.append(state)
    return torch.stack(samples, 1).cpu(), truth.cpu()
