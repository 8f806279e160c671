"""The paper's figures (5-12), the alpha study and the ablations, drawn from run folders.

Every figure is a function ``draw_*(run_dirs, out_dir, **options) -> {"png", "csv", "md"}``
that reads only the run folders' ``results.json`` and ``episodes.csv``, and writes the image,
its numbers as CSV and a markdown table into ``out_dir``. :data:`FIGURES` names them by
dotted path, so that a module is imported only when its figure is drawn (and the registry
names figures whose module another change provides); :func:`figure_function` resolves a
path (or a figure's name), :func:`draw_figure` draws one.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["FIGURES", "draw_figure", "figure_function"]

#: ``{figure: "module:function"}``. ``recipes/figures.py`` and ``recipes/reproduce.py`` take
#: these names.
FIGURES: dict[str, str] = {
    "5": "torchrl_ramco.figures.model_loss:draw_fig5",
    "6": "torchrl_ramco.figures.model_fans:draw_fig6",
    "7": "torchrl_ramco.figures.model_errors:draw_fig7",
    "8": "torchrl_ramco.figures.curves:draw_fig8",
    "9": "torchrl_ramco.figures.final_returns:draw_fig9",
    "10": "torchrl_ramco.figures.curves:draw_fig10",
    "11": "torchrl_ramco.figures.curves:draw_fig11",
    "12": "torchrl_ramco.figures.curves:draw_fig12",
    "alpha": "torchrl_ramco.figures.risk:draw_alpha_study",
    "ablation": "torchrl_ramco.figures.ablation:draw_ablation",
}


def figure_function(path: str) -> Callable[..., dict[str, Path]]:
    """The function behind a ``"module:function"`` path of :data:`FIGURES`, or a figure name.

    Raises:
        ValueError: for an unknown figure name or a malformed path (listing the figures).

    Examples:
        >>> figure_function("alpha").__name__, figure_function(FIGURES["9"]).__name__
        ('draw_alpha_study', 'draw_fig9')
    """
    path = FIGURES.get(path, path)
    module, sep, name = path.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"unknown figure {path!r}: valid figures are {', '.join(FIGURES)}")
    return getattr(importlib.import_module(module), name)


def draw_figure(
    figure: str, run_dirs: Sequence[str | os.PathLike], out_dir: str | os.PathLike, **options: Any
) -> dict[str, Path]:
    """Draw figure ``figure`` (a key of :data:`FIGURES`) from ``run_dirs`` into ``out_dir``.

    Raises:
        ValueError: for an unknown figure (listing the valid ones).
    """
    if figure not in FIGURES:
        raise ValueError(f"unknown figure {figure!r}: valid figures are {', '.join(FIGURES)}")
    return figure_function(FIGURES[figure])([Path(d) for d in run_dirs], Path(out_dir), **options)
