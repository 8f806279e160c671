"""Figure files out: the numbers and files every figure of the package writes.

:func:`format_number` and :func:`format_mean_std` print a table cell, :func:`figure_grid`
makes a bare Matplotlib figure, :func:`integer_ticks` puts integer ticks on a count axis,
:func:`write_figure` writes a drawn figure's PNG and its table, and :func:`write_table` the
table alone, as CSV (exact floats) and markdown. What the figures read is in
:mod:`torchrl_ramco.figures.runs`.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_ramco._io import atomic_write
from torchrl_ramco.plots import save_figure

__all__ = [
    "figure_grid",
    "format_mean_std",
    "format_number",
    "integer_ticks",
    "write_figure",
    "write_table",
]


def format_number(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; ``"n/a"`` for NaN or ``None``.

    Examples:
        >>> format_number(2.0), format_number(float("nan"))
        ('2.000', 'n/a')
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def format_mean_std(m: float, s: float, number: Callable[[float], str] = format_number) -> str:
    """``"m ± s"`` with ``number`` (:func:`format_number`); ``"m"`` where ``s`` is NaN (one seed).

    Examples:
        >>> format_mean_std(2.0, 1.0), format_mean_std(2.0, float("nan"))
        ('2.000 ± 1.000', '2.000')
        >>> format_mean_std(1234.5, 0.5, number=lambda v: f"{v:.4g}")
        '1234 ± 0.5'
    """
    if m is None or math.isnan(m):
        return "n/a"
    return number(m) + ("" if s is None or math.isnan(s) else f" ± {number(s)}")


def figure_grid(width: float, height: float, rows: int, cols: int = 1, **kwargs: Any) -> Any:
    """A bare Matplotlib ``Figure`` (no pyplot) and its ``(rows, cols)`` array of axes.

    ``layout="constrained"`` keeps legends placed outside an axes inside the image;
    ``kwargs`` go to ``Figure.subplots`` (``sharex``, ``gridspec_kw``, ...).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False, **kwargs)


def integer_ticks(axis: Any, nbins: str | int = "auto") -> None:
    """Integer ticks only on a count axis (episodes, steps)."""
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(nbins=nbins, integer=True))


def write_figure(
    fig: Any,
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    out_dir: Path,
    stem: str,
    *,
    markdown: str,
) -> dict[str, Path]:
    """Write a drawn figure and its table: ``<stem>.png``, then :func:`write_table`'s files.

    Returns:
        ``{"png", "csv", "md"}``: the written paths (what every ``draw_*`` returns).
    """
    png = save_figure(fig, Path(out_dir) / f"{stem}.png")
    csv_path, md_path = write_table(rows, columns, Path(out_dir), stem, markdown=markdown)
    return {"png": png, "csv": csv_path, "md": md_path}


def _csv_cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return repr(value)  # exact: a reader gets the computed float back
    return str(value)


def write_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    out_dir: Path,
    stem: str,
    *,
    markdown: str,
) -> tuple[Path, Path]:
    """Write a figure's table: ``<stem>.csv`` (every column, exact floats) and ``<stem>.md``.

    Args:
        rows: the table's rows, each a mapping with (at least) ``columns``.
        columns: CSV header, in order.
        out_dir: output folder (created).
        stem: file name without suffix.
        markdown: the markdown text (the figure's own layout of the same numbers).

    Returns:
        ``(csv path, md path)``; both written atomically. NaN and ``None`` are empty CSV cells.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_cell(row[c]) for c in columns])
    csv_path, md_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.md"
    with atomic_write(csv_path, "w") as handle:
        handle.write(buffer.getvalue())
    with atomic_write(md_path, "w") as handle:
        handle.write(markdown.rstrip("\n") + "\n")
    return csv_path, md_path
