"""Statistics over seeds for the figures: mean, std, CVaR, bootstrap CIs and binned curves.

The unit of replication is the *seed* (one run): the paper averages three runs per curve
(Figs 8, 10-12), so every spread reported here is the spread over seeds, never the spread of a
pooled population of episodes (pooling the episodes of all seeds makes one lucky seed look
like low variance). Conventions:

* :func:`seed_std` is the sample standard deviation over seeds, ``ddof=1`` (NaN for one seed).
* :func:`cvar` of returns is the mean of the worst ``ceil(alpha * n)`` returns, the lower
  tail of a reward (higher is better); ``cvar(x, 1.0)`` is the mean.
* :func:`bootstrap_ci` resamples in two stages, as the data were made: seeds with
  replacement, then episodes with replacement inside each drawn seed (Davison & Hinkley 1997,
  Sec. 3.8, "two-stage" resampling of a hierarchical sample), ``B = 2000`` resamples, the
  95 % percentile interval, a fixed generator seed so a table reads the same every time.
* :func:`binned_curve` puts one run's returns on a common real-step grid, so that runs whose
  episodes end at different steps (AntX's 1000-step episodes against Eidos' 100) can be
  averaged over seeds at equal real steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from torchrl_ramco._checks import check_choice, check_float, check_int

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "STATISTICS",
    "binned_curve",
    "bootstrap_ci",
    "catastrophic_flags",
    "cvar",
    "mean",
    "seed_mean_std",
    "seed_std",
    "statistic",
    "step_grid",
]

#: Default number of bootstrap resamples.
BOOTSTRAP_RESAMPLES = 2000
#: Statistics :func:`bootstrap_ci` and :func:`statistic` know (see :func:`statistic`).
STATISTICS = ("mean", "seed_std", "cvar", "fraction")


def mean(values: Sequence[float]) -> float:
    """Arithmetic mean; NaN for no values.

    Examples:
        >>> mean([1.0, 2.0, 6.0]), math.isnan(mean([]))
        (3.0, True)
    """
    values = np.asarray(values, dtype=float)
    return float(values.mean()) if values.size else math.nan


def seed_std(values: Sequence[float]) -> float:
    """Sample standard deviation (``ddof=1``) of per-seed values; NaN for fewer than two.

    Examples:
        >>> seed_std([1.0, 2.0, 3.0]), math.isnan(seed_std([5.0]))
        (1.0, True)
    """
    values = np.asarray(values, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else math.nan


def seed_mean_std(groups: Sequence[Sequence[float]]) -> tuple[float, float, int]:
    """Mean and sample std (``ddof=1``) over seeds of the per-seed means, and the seed count.

    Args:
        groups: one sequence of episode returns per seed; empty ones are left out.

    Returns:
        ``(mean over seeds, std over seeds, seeds)``; NaNs for no seed, NaN std for one.

    Examples:
        >>> seed_mean_std([[1.0, 1.0], [2.0], [3.0, 3.0, 3.0], []])
        (2.0, 1.0, 3)
    """
    means = [mean(g) for g in groups if len(g)]
    return mean(means), seed_std(means), len(means)


def cvar(values: Sequence[float], alpha: float) -> float:
    """CVaR of a sample of returns: the mean of its worst ``ceil(alpha * n)`` values.

    Sign convention: ``values`` are rewards (higher is better), so the tail is the *lowest*
    values and a higher CVaR is better; ``alpha = 1`` gives the mean.

    Args:
        values: ``(n,)`` returns.
        alpha: tail fraction in ``(0, 1]``.

    Returns:
        The CVaR; NaN for no values.

    Examples:
        >>> cvar([5.0, -1.0, 3.0, 0.0, 10.0], 0.4)  # worst ceil(2.0) = 2: -1 and 0
        -0.5
        >>> cvar([5.0, -1.0, 3.0, 0.0, 10.0], 0.1)  # ceil(0.5) = 1: the minimum
        -1.0
    """
    alpha = check_float("alpha", alpha, low=0.0, high=1.0, low_open=True)
    values = np.sort(np.asarray(values, dtype=float))
    if not values.size:
        return math.nan
    k = math.ceil(alpha * values.size - 1e-12)  # 0.1 * 10 is 1.0000000000000002 in floats
    return float(values[: max(k, 1)].mean())


def catastrophic_flags(
    returns: Sequence[float],
    hazard_steps: Sequence[float] | None = None,
    threshold: float = math.nan,
) -> np.ndarray:
    """Which episodes were catastrophic: entered the hazard, or returned below ``threshold``.

    Args:
        returns: ``(n,)`` episode returns.
        hazard_steps: ``(n,)`` steps of each episode spent in the env's hazard region
            (``episodes.csv``'s ``hazard_steps``); NaN or ``None``: no hazard information.
        threshold: a return below it is catastrophic (the alpha study: the 5th percentile of
            the random policy's returns); NaN: no return criterion.

    Returns:
        ``(n,)`` float array of 0 / 1.

    Examples:
        >>> catastrophic_flags([5.0, -3.0, 2.0], [0.0, 0.0, 4.0], threshold=-1.0).tolist()
        [0.0, 1.0, 1.0]
        >>> catastrophic_flags([5.0, -3.0], [float("nan"), float("nan")]).tolist()
        [0.0, 0.0]
    """
    returns = np.asarray(returns, dtype=float)
    flags = returns < threshold if not math.isnan(threshold) else np.zeros(returns.shape, bool)
    if hazard_steps is not None:
        hazard = np.asarray(hazard_steps, dtype=float)
        if hazard.shape != returns.shape:
            raise ValueError(
                f"hazard_steps {hazard.shape} and returns {returns.shape} differ in shape"
            )
        flags |= np.nan_to_num(hazard, nan=0.0) > 0
    return flags.astype(float)


def _check_statistic(name: str, alpha: float | None) -> None:
    check_choice("statistic", name, STATISTICS)
    if name == "cvar" and alpha is None:
        raise ValueError("statistic 'cvar' needs its alpha")


def _batched(name: str, values: np.ndarray, mask: np.ndarray, alpha: float | None) -> np.ndarray:
    """One statistic per resample of ``(B, S, n_max)`` values with a validity mask.

    Slot ``(b, s)`` holds the episodes of the ``s``-th drawn seed of resample ``b``, padded to
    ``n_max``; ``mask`` marks the real ones (every slot has at least one).
    """
    counts = mask.sum(-1)  # (B, S)
    if name in ("mean", "seed_std"):
        seed_means = np.where(mask, values, 0.0).sum(-1) / counts  # (B, S)
        if name == "mean":
            return seed_means.mean(-1)
        if seed_means.shape[-1] < 2:
            return np.full(seed_means.shape[0], math.nan)
        return seed_means.std(-1, ddof=1)
    total = counts.sum(-1)  # (B,)
    if name == "fraction":
        return np.where(mask, values, 0.0).sum((-2, -1)) / total
    # The padding sorts last (+inf) and is never inside a tail of k <= total values.
    flat = np.where(mask, values, np.inf).reshape(values.shape[0], -1)  # (B, S * n_max)
    k = np.maximum(np.ceil(alpha * total - 1e-12), 1).astype(int)  # (B,) tail sizes
    ordered = np.sort(flat, axis=-1)
    ordered = np.where(np.arange(ordered.shape[-1])[None, :] < total[:, None], ordered, 0.0)
    tail = np.take_along_axis(np.cumsum(ordered, axis=-1), (k - 1)[:, None], axis=-1)[:, 0]
    return tail / k


def _padded(groups: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    sizes = np.array([g.size for g in groups])
    values = np.zeros((len(groups), sizes.max()))
    for s, g in enumerate(groups):
        values[s, : g.size] = g
    return values, np.arange(sizes.max())[None, :] < sizes[:, None]


def _groups(groups: Sequence[Sequence[float]]) -> list[np.ndarray]:
    out = [np.asarray(g, dtype=float).ravel() for g in groups]
    return [g for g in out if g.size]


def statistic(name: str, groups: Sequence[Sequence[float]], *, alpha: float | None = None) -> float:
    """A statistic of a hierarchical sample (episodes per seed), as :func:`bootstrap_ci` uses it.

    Args:
        name: one of :data:`STATISTICS`: ``"mean"`` (mean over seeds of the per-seed means),
            ``"seed_std"`` (their sample std, ``ddof=1``), ``"cvar"`` (:func:`cvar` of all
            episodes pooled, at ``alpha``), ``"fraction"`` (mean of 0 / 1 values pooled: the
            fraction of flagged episodes).
        groups: one sequence of values per seed (empty ones are left out).
        alpha: the CVaR's tail fraction (``"cvar"`` only).

    Returns:
        The statistic; NaN for no values (and ``"seed_std"`` of one seed).

    Examples:
        >>> statistic("mean", [[1.0, 3.0], [4.0]])  # (2 + 4) / 2: seeds weigh the same
        3.0
        >>> statistic("cvar", [[1.0, 3.0], [4.0, -2.0]], alpha=0.5)
        -0.5
    """
    _check_statistic(name, alpha)
    groups = _groups(groups)
    if not groups:
        return math.nan
    values, mask = _padded(groups)
    return float(_batched(name, values[None], mask[None], alpha)[0])


def bootstrap_ci(
    groups: Sequence[Sequence[float]],
    name: str = "mean",
    *,
    alpha: float | None = None,
    num_resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Two-stage bootstrap percentile interval of :func:`statistic` over seeds and episodes.

    Each of the ``num_resamples`` resamples draws as many seeds as there are, with
    replacement, then, inside every drawn seed, as many of its episodes as it has, with
    replacement, and computes the statistic on that resample; the interval is the
    ``(1 - level) / 2`` and ``(1 + level) / 2`` percentiles of the resampled statistics.
    With one seed only the episodes are resampled (the interval then ignores the variation
    between seeds: read it with the table's seed count).

    Args:
        groups: one sequence of values per seed (empty ones are left out).
        name: one of :data:`STATISTICS`.
        alpha: the CVaR's tail fraction (``name="cvar"``).
        num_resamples: ``B``.
        level: coverage of the interval, in ``(0, 1)``.
        seed: seed of the resampling generator (same data, same seed: the same interval).

    Returns:
        ``(low, high)``; NaNs where the statistic is undefined (no values; ``"seed_std"`` of
        one seed).

    Examples:
        >>> low, high = bootstrap_ci([[1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [0.0, 2.0, 2.0]])
        >>> bool(low < 2.1 < high), (low, high) == bootstrap_ci([[1.0, 2.0, 3.0],
        ...     [2.0, 3.0, 4.0], [0.0, 2.0, 2.0]])
        (True, True)
    """
    _check_statistic(name, alpha)
    num_resamples = check_int("num_resamples", num_resamples, minimum=1)
    level = check_float("level", level, low=0.0, high=1.0, low_open=True, high_open=True)
    groups = _groups(groups)
    if not groups or (name == "seed_std" and len(groups) < 2):
        return math.nan, math.nan
    values, mask = _padded(groups)  # (S, n_max)
    sizes = mask.sum(-1)  # (S,)
    rng = np.random.default_rng(seed)
    num_seeds = len(groups)
    drawn = rng.integers(num_seeds, size=(num_resamples, num_seeds))  # (B, S) seed indices
    n_max = values.shape[-1]
    # Episode k of slot (b, s) is episode floor(u * n) of the drawn seed (n its episodes).
    u = rng.random((num_resamples, num_seeds, n_max))
    n = sizes[drawn][..., None]  # (B, S, 1)
    episode = np.minimum((u * n).astype(int), n - 1)
    resampled = values[drawn[..., None], episode]  # (B, S, n_max)
    resampled_mask = np.arange(n_max)[None, None, :] < n
    stats = _batched(name, resampled, resampled_mask, alpha)
    low, high = np.percentile(stats, [50 * (1 - level), 50 * (1 + level)])
    return float(low), float(high)


def step_grid(
    run_steps: Sequence[Sequence[int]], num_bins: int = 40, *, span: int | None = None
) -> np.ndarray:
    """Bin edges of a common real-step grid for runs' learning curves.

    The grid covers ``[0, span]`` (default: the largest ``real_steps_end`` of any run) in
    ``num_bins`` bins of equal integer width, widened where needed so that no bin is
    narrower than the largest median spacing between the consecutive episode ends of any
    run (a bin then holds about one episode or more of every run, and a mean over seeds at
    a bin compares like with like).

    Args:
        run_steps: per run, its training episodes' ``real_steps_end``.
        num_bins: bins wanted (fewer where episodes are long).
        span: last step the grid covers.

    Returns:
        ``(num_edges,)`` integer edges, ``edges[0] = 0``; a bin is ``(edges[j], edges[j+1]]``.

    Examples:
        >>> step_grid([[100, 200, 300, 400], [50, 100, 150, 200]], num_bins=8).tolist()
        [0, 100, 200, 300, 400]
    """
    num_bins = check_int("num_bins", num_bins, minimum=1)
    ends = [np.sort(np.asarray(s, dtype=float)) for s in run_steps if len(s)]
    if span is None:
        span = int(max((e[-1] for e in ends), default=0))
    span = max(int(span), 1)
    spacing = [float(np.median(np.diff(np.concatenate([[0.0], e])))) for e in ends]
    width = max(math.ceil(span / num_bins), math.ceil(max(spacing, default=1.0)), 1)
    count = math.ceil(span / width)
    return np.arange(count + 1, dtype=int) * width


def binned_curve(
    steps: Sequence[float], returns: Sequence[float], edges: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """One run's mean return per bin of a real-step grid.

    Args:
        steps: ``(n,)`` the episodes' ``real_steps_end``.
        returns: ``(n,)`` their returns.
        edges: ``(num_bins + 1,)`` increasing bin edges (:func:`step_grid`); bin ``j`` is
            ``(edges[j], edges[j + 1]]`` (the first also takes ``edges[0]`` itself).

    Returns:
        ``(means, counts)``: ``(num_bins,)`` mean return of the episodes ending in each bin
        (NaN where none) and how many there are. Episodes outside the grid are dropped.

    Examples:
        >>> means, counts = binned_curve([10, 20, 120, 300], [1.0, 3.0, 5.0, 9.0], [0, 100, 200])
        >>> means.tolist(), counts.tolist()
        ([2.0, 5.0], [2, 1])
    """
    steps = np.asarray(steps, dtype=float)
    returns = np.asarray(returns, dtype=float)
    edges = np.asarray(edges, dtype=float)
    if steps.shape != returns.shape:
        raise ValueError(f"steps {steps.shape} and returns {returns.shape} differ in shape")
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"edges must be an increasing 1-D grid of >= 2 edges, got {edges}")
    index = np.searchsorted(edges, steps, side="left") - 1  # (e_j, e_j+1] -> j
    index[steps == edges[0]] = 0
    inside = (index >= 0) & (index < edges.size - 1)
    num_bins = edges.size - 1
    counts = np.bincount(index[inside], minlength=num_bins)
    sums = np.bincount(index[inside], weights=returns[inside], minlength=num_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return means, counts
