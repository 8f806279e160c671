"""End-of-run plots of a RAMCO run: learning curve and return histogram (paper Fig. 8-10, 9).

All functions draw with Matplotlib's non-interactive ``Agg`` backend into a file and return
its path, so they work on headless machines and inside Hydra multiruns.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plot_learning_curve", "plot_return_histogram"]

#: Legend label, marker and colour of each episode phase of ``RAMCOTrainer.episodes``.
_PHASE_STYLE = {
    "warmup": ("warm-up agent", "o", "C0"),
    "ramco": ("RAMCO (planner)", "^", "C1"),
    "update": ("PPO update (own rollouts)", "s", "C2"),
}


def plot_learning_curve(
    steps: Sequence[float],
    returns: Sequence[float],
    path: str | os.PathLike,
    *,
    warmup_steps: float | None = None,
    baselines: Mapping[str, float] | None = None,
    title: str = "RAMCO learning curve",
    phases: Sequence[str] | None = None,
) -> Path:
    """Real episode return against real environment steps (as the paper's Fig. 8, 10-12).

    Args:
        steps: ``(num_episodes,)`` real steps (transitions in D) at the end of each episode.
        returns: ``(num_episodes,)`` undiscounted real episode returns.
        path: output image file (``.png``, ``.pdf``, ...).
        warmup_steps: if given, the warm-up phase ``[0, warmup_steps]`` is shaded.
        baselines: ``{name: mean return}`` of reference controllers (random, zero action, the
            planner on the true dynamics, ...): one dashed horizontal line each, named in the
            legend. NaN values are skipped.
        title: figure title.
        phases: ``(num_episodes,)`` the phase of each episode (``"warmup"``, ``"ramco"``,
            ``"update"``: PPO's own update rollouts, or any name); each phase gets its own
            marker, colour and legend entry, on a thin line through all episodes in order.

    Returns:
        The written path.

    Examples:
        >>> import tempfile
        >>> p = plot_learning_curve([100, 200, 300], [1.0, 2.0, 4.0],
        ...                         f"{tempfile.mkdtemp()}/curve.png", warmup_steps=200,
        ...                         phases=["warmup", "warmup", "ramco"],
        ...                         baselines={"random": 0.5, "zero": 3.0})
        >>> p.is_file()
        True
    """
    if len(steps) != len(returns):
        raise ValueError(f"steps ({len(steps)}) and returns ({len(returns)}) differ in length")
    if phases is not None and len(phases) != len(steps):
        raise ValueError(f"phases ({len(phases)}) and steps ({len(steps)}) differ in length")
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    if warmup_steps is not None and warmup_steps > 0:
        ax.axvspan(0, warmup_steps, color="0.85", label="warm-up phase")
    if phases is None:
        ax.plot(steps, returns, marker="o", markersize=3, linewidth=1.2, label="episode return")
    else:
        ax.plot(steps, returns, color="0.6", linewidth=0.8, zorder=1)
        for k, phase in enumerate(dict.fromkeys(phases)):
            label, marker, color = _PHASE_STYLE.get(phase, (phase, "o", f"C{4 + k}"))
            idx = [i for i, p in enumerate(phases) if p == phase]
            ax.scatter(
                [steps[i] for i in idx],
                [returns[i] for i in idx],
                marker=marker,
                s=16,
                color=color,
                label=label,
                zorder=2,
            )
    styles = ("--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)))
    for k, (name, value) in enumerate((baselines or {}).items()):
        if not math.isnan(value):
            ax.axhline(
                value, color=f"C{(3 + k) % 10}", linestyle=styles[k % len(styles)], label=name
            )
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
