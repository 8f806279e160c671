"""End-of-run plots of a RAMCO run: learning curve and return histogram (paper Fig. 8-10, 9).

All functions draw with Matplotlib's non-interactive ``Agg`` backend into a file and return
its path, so they work on headless machines and inside Hydra multiruns.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plot_learning_curve", "plot_return_histogram"]


def plot_learning_curve(
    steps: Sequence[float],
    returns: Sequence[float],
    path: str | os.PathLike,
    *,
    warmup_steps: float | None = None,
    baseline_return: float | None = None,
    title: str = "RAMCO learning curve",
) -> Path:
    """Real episode return against real environment steps (as the paper's Fig. 8, 10-12).

    Args:
        steps: ``(num_episodes,)`` real steps (transitions in D) at the end of each episode.
        returns: ``(num_episodes,)`` undiscounted real episode returns.
        path: output image file (``.png``, ``.pdf``, ...).
        warmup_steps: if given, the warm-up phase ``[0, warmup_steps]`` is shaded.
        baseline_return: if given, a horizontal line (e.g. the random policy's mean return).
        title: figure title.

    Returns:
        The written path.

    Examples:
        >>> import tempfile
        >>> p = plot_learning_curve([100, 200, 300], [1.0, 2.0, 4.0],
        ...                         f"{tempfile.mkdtemp()}/curve.png", warmup_steps=200)
        >>> p.is_file()
        True
    """
    if len(steps) != len(returns):
        raise ValueError(f"steps ({len(steps)}) and returns ({len(returns)}) differ in length")
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    if warmup_steps is not None and warmup_steps > 0:
        ax.axvspan(0, warmup_steps, color="0.85", label="warm-up")
    ax.plot(steps, returns, marker="o", markersize=3, linewidth=1.2, label="episode return")
    if baseline_return is not None:
        ax.axhline(baseline_return, color="C3", linestyle="--", label="random policy")
    ax.set_xlabel("real environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_return_histogram(
    returns: Sequence[float],
    path: str | os.PathLike,
    *,
    bins: int = 20,
    title: str = "Episode returns after warm-up",
) -> Path:
    """Histogram of the real episode returns after the warm-up phase (paper Fig. 9).

    The paper drops the warm-up episodes and compares the remaining returns' mean *and*
    spread across methods; a narrow histogram is the risk-aware controller's selling point.

    Args:
        returns: ``(num_episodes,)`` real returns of the controlled rollouts.
        path: output image file.
        bins: number of histogram bins.
        title: figure title.

    Returns:
        The written path.

    Examples:
        >>> import tempfile
        >>> plot_return_histogram([1.0, 2.0, 2.5], f"{tempfile.mkdtemp()}/h.png").is_file()
        True
    """
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    values = [float(r) for r in returns]
    if values:
        ax.hist(values, bins=bins, color="C0", alpha=0.8, edgecolor="white")
        mean = sum(values) / len(values)
        ax.axvline(mean, color="C3", linestyle="--", label=f"mean {mean:.3g}")
        ax.legend(loc="best")
    ax.set_xlabel("episode return")
    ax.set_ylabel("episodes")
    ax.set_title(title)
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
