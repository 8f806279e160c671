"""Every plot of the package, drawn without pyplot and written atomically.

Learning curve (paper Fig. 8, 10-12), return histogram (Fig. 9), multi-step model error
(Fig. 7) and prediction fan (Fig. 6).

Figures are bare :class:`matplotlib.figure.Figure` objects rendered by the Agg canvas that
``savefig`` picks from the file format: no pyplot, no GUI backend, and the process's backend is
never switched, so the functions work on headless machines, inside Hydra multiruns and next to
a user's own interactive pyplot session. Matplotlib is imported inside the functions only:
importing :mod:`torchrl_ramco` (or this module) does not import it.

Every function writes through :func:`save_figure` (atomic, parent folders created) and returns
the written path.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from torchrl_ramco._checks import check_int
from torchrl_ramco._io import atomic_write

if TYPE_CHECKING:
    import torch
    from matplotlib.axes import Axes
    from matplotlib.axis import Axis
    from matplotlib.figure import Figure
    from tensordict import TensorDictBase

    from torchrl_ramco.fitting.validation import ValidationTable

__all__ = [
    "plot_learning_curve",
    "plot_multi_step_error",
    "plot_prediction_fan",
    "plot_return_histogram",
    "save_figure",
]

#: Legend label, marker and colour of each training phase of the results rows
#: (:data:`torchrl_ramco.results.rows.PHASES`).
_PHASE_STYLE = {
    "warmup": ("warm-up agent", "o", "C0"),
    "control": ("MPC (planner)", "^", "C1"),
    "update": ("PPO update (own rollouts)", "s", "C2"),
    "train": ("training episodes", "D", "C3"),
}


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: float = 120) -> Path:
    """Write ``fig`` to ``path`` atomically, in the format named by the file's suffix.

    The parent folders are created; the image goes through
    :func:`~torchrl_ramco._io.atomic_write`, so a reader (a sweep collector, a browser
    refreshing the run folder) never sees a half-written file.

    Args:
        fig: a Matplotlib figure (a bare ``Figure`` or one from pyplot).
        path: output file; its suffix picks the format (``.png``, ``.pdf``, ``.svg``, ...).
        dpi: resolution of raster formats.

    Returns:
        The written path.

    Raises:
        ValueError: if the suffix is no format Matplotlib writes (``path`` is left untouched).

    Examples:
        >>> import tempfile
        >>> from matplotlib.figure import Figure
        >>> fig = Figure()
        >>> _ = fig.subplots().plot([0, 1], [1, 0])
        >>> save_figure(fig, f"{tempfile.mkdtemp()}/sub/line.png").read_bytes()[1:4]
        b'PNG'
    """
    path = Path(path)
    fmt = path.suffix[1:].lower()
    if fmt not in fig.canvas.get_supported_filetypes():
        raise ValueError(
            f"{path}: unknown image format {fmt!r}; use one of "
            f"{sorted(fig.canvas.get_supported_filetypes())}"
        )
    with atomic_write(path) as handle:
        fig.savefig(handle, format=fmt, dpi=dpi)
    return path


def _integer_ticks(axis: Axis) -> None:
    # Counts (episodes, steps) get integer ticks only: no "2.5 episodes".
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def _figure(width: float, height: float) -> tuple[Figure, Axes]:
    # A bare Figure renders with the canvas of the saved format; pyplot's state is never used.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="tight")
    return fig, fig.subplots()


def plot_learning_curve(
    steps: Sequence[float],
    returns: Sequence[float],
    path: str | os.PathLike,
    *,
    warmup_steps: float | None = None,
    baselines: Mapping[str, float] | None = None,
    title: str = "RAMCO learning curve",
    phases: Sequence[str] | None = None,
    evaluations: Mapping[float, float] | None = None,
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
        phases: ``(num_episodes,)`` the phase of each episode (``"warmup"``, ``"control"``,
            ``"update"``: PPO's own update rollouts, ``"train"``, or any name); each phase gets
            its own line (through its own episodes only, in order), marker, colour and legend
            entry.
        evaluations: ``{real steps: mean return}`` of the algorithm's own deterministic
            evaluations (episodes that take no training step): a black line with square
            markers.

    Returns:
        The written path.

    Examples:
        >>> import tempfile
        >>> p = plot_learning_curve([100, 200, 300], [1.0, 2.0, 4.0],
        ...                         f"{tempfile.mkdtemp()}/curve.png", warmup_steps=200,
        ...                         phases=["warmup", "warmup", "control"],
        ...                         baselines={"random": 0.5, "zero": 3.0})
        >>> p.is_file()
        True
    """
    if len(steps) != len(returns):
        raise ValueError(f"steps ({len(steps)}) and returns ({len(returns)}) differ in length")
    if phases is not None and len(phases) != len(steps):
        raise ValueError(f"phases ({len(phases)}) and steps ({len(steps)}) differ in length")
    fig, ax = _figure(6.4, 4.0)
    if warmup_steps is not None and warmup_steps > 0:
        ax.axvspan(0, warmup_steps, color="0.85", label="warm-up phase")
    if phases is None:
        ax.plot(steps, returns, marker="o", markersize=3, linewidth=1.2, label="episode return")
    else:
        # One line per phase, never one through all: a PPO warm-up's own update episodes sit
        # between the planner's, and a shared line zigzags between the two policies' returns.
        for k, phase in enumerate(dict.fromkeys(phases)):
            label, marker, color = _PHASE_STYLE.get(phase, (phase, "o", f"C{4 + k}"))
            idx = [i for i, p in enumerate(phases) if p == phase]
            ax.plot(
                [steps[i] for i in idx],
                [returns[i] for i in idx],
                marker=marker,
                markersize=4,
                linewidth=0.9,
                color=color,
                label=label,
                zorder=2,
            )
    if evaluations:
        at = sorted(evaluations)
        ax.plot(at, [evaluations[s] for s in at], color="k", marker="s", markersize=4,
                linewidth=1.2, label="evaluation (deterministic policy)", zorder=3)  # fmt: skip
    styles = ("--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)))
    for k, (name, value) in enumerate((baselines or {}).items()):
        if not math.isnan(value):
            ax.axhline(
                value, color=f"C{(3 + k) % 10}", linestyle=styles[k % len(styles)], label=name
            )
    ax.set_xlabel("real environment steps")
    ax.set_ylabel("episode return")
    _integer_ticks(ax.xaxis)
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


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
    check_int("bins", bins, minimum=1)
    fig, ax = _figure(6.4, 4.0)
    values = [float(r) for r in returns]
    if values:
        ax.hist(values, bins=bins, color="C0", alpha=0.8, edgecolor="white")
        mean = sum(values) / len(values)
        ax.axvline(mean, color="C3", linestyle="--", label=f"mean {mean:.3g}")
        ax.legend(loc="best")
    ax.set_xlabel("episode return")
    ax.set_ylabel("episodes")
    _integer_ticks(ax.yaxis)
    ax.set_title(title)
    return save_figure(fig, path)


def plot_multi_step_error(
    table: ValidationTable | Mapping[str, ValidationTable],
    path: str | os.PathLike,
    *,
    normalized: bool = True,
    iteration: int | None = None,
    title: str | None = None,
) -> Path:
    """The multi-step model error against the horizon, like paper Fig. 7.

    The y axis names its units: the error of Eq. 7 is a squared norm *summed* over the
    table's ``observation_dim`` state dims, on z-scored observations (``normalized``) or in
    the observation's raw units, so a 29-dim AntX error is not comparable to a 10-dim Eidos
    one without dividing by the dims.

    Args:
        table: one :class:`~torchrl_ramco.fitting.validation.ValidationTable`, or
            several by label (e.g. ``{"20 epochs": t20, "200 epochs": t200}``, the paper's
            comparison), one line each.
        path: output image file (``.png``, ``.pdf``, ...).
        normalized: plot the normalised error (default) or the raw one.
        iteration: the loop iteration whose model was validated (named in the title).
        title: the title's start (e.g. the run: algorithm, env, alpha, seed); default
            ``"Multi-step model error"``.

    Returns:
        The written path.

    Examples:
        >>> import tempfile
        >>> from torchrl_ramco.fitting.validation import ValidationTable
        >>> t = ValidationTable([1, 5], [0.1, 0.4], [0.2, 0.9], [40, 32], 5, 3)
        >>> plot_multi_step_error(t, f"{tempfile.mkdtemp()}/multi.png", iteration=2).is_file()
        True
    """
    tables = dict(table) if isinstance(table, Mapping) else {"model": table}
    if iteration is not None:
        check_int("iteration", iteration, minimum=0)
    fig, ax = _figure(5.2, 3.6)
    for label, t in tables.items():
        values = t.mse_normalized if normalized else t.mse_raw
        ax.plot(t.horizons, values, marker="o", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    first = next(iter(tables.values()))
    ax.set_xticks(first.horizons, [str(h) for h in first.horizons])
    from matplotlib.ticker import NullLocator

    ax.xaxis.set_minor_locator(NullLocator())  # the horizons are the ticks
    ax.set_xlabel("prediction horizon $T_{val}$ (steps)")
    dims = "/".join(str(d) for d in dict.fromkeys(t.observation_dim for t in tables.values()))
    units = "z-scored" if normalized else "raw units"
    ax.set_ylabel(f"multi-step MSE (Eq. 7)\nsummed over {dims} dims, {units}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    samples = "/".join(str(k) for k in dict.fromkeys(t.num_samples for t in tables.values()))
    text = title or "Multi-step model error"
    if iteration is not None:
        text += f", iteration {iteration}"
    ax.set_title(f"{text}\n(K={samples} model samples per prediction)", fontsize=9)
    if len(tables) > 1:
        ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_prediction_fan(
    model: torch.nn.Module,
    trajectory: TensorDictBase,
    path: str | os.PathLike,
    num_samples: int = 20,
    generator: torch.Generator | None = None,
) -> Path:
    """Sampled open-loop predictions against the ground truth, like paper Fig. 6.

    The samples come from
    :func:`~torchrl_ramco.fitting.validation.open_loop_samples` (fresh dropout
    masks at every step, recorded actions). The state is averaged over its dims to a scalar;
    each sampled prediction is drawn light, their mean dark, the ground truth as dots.

    Args:
        model: a ``DropoutWorldModel``.
        trajectory: tensordict of batch shape ``(T,)`` with ``"observation"``, ``"action"`` and
            ``("next", "observation")``.
        path: output image file (``.png``, ``.pdf``, ...).
        num_samples: number of sampled rollouts.
        generator: for the dropout masks.

    Returns:
        The written path.
    """
    from torchrl_ramco.fitting.validation import open_loop_samples

    samples, truth = open_loop_samples(model, trajectory, num_samples, generator)
    preds, truth = samples.mean(-1), truth.mean(-1)  # (num_samples, T + 1), (T + 1,)
    fig, ax = _figure(5.0, 3.2)
    steps = range(preds.shape[-1])
    for p in preds:
        ax.plot(steps, p, color="tab:blue", alpha=0.15, linewidth=0.8)
    ax.plot(steps, preds.mean(0), color="navy", linewidth=1.8, label="mean prediction")
    ax.plot(steps, truth, ".", color="black", markersize=3, label="ground truth")
    ax.set_xlabel("step")
    ax.set_ylabel("state averaged over dims")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)
