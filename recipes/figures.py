"""Draw a figure of the paper (5-12), the alpha study or the ablation from any run folders.

    python recipes/figures.py multirun/2026-01-01_12-00-00 --figure alpha --out figures/
    python recipes/figures.py reproduce/10/quick runs/extra_seed --figure 10 --out figs --title T

Every folder holding a ``results.json`` under the given folders is a run (its
``episodes.csv`` beside it); ``torchrl_ramco.figures.FIGURES[figure]`` draws them into
``--out`` as ``<stem>.png``, ``<stem>.csv`` and ``<stem>.md`` (stem: ``fig<figure>``, or
``alpha`` / ``ablation``), prints the markdown table and the written paths. Exit status 2,
with a message, when a folder is missing, no run is found, the figure is unknown or a run
lacks a file; 1 when the runs hold nothing the figure can draw (e.g. the alpha study on runs
without an alpha).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from torchrl_ramco.figures import FIGURES, figure_function
from torchrl_ramco.figures.runs import find_run_dirs

# matplotlib's font manager logs every missing math font at WARNING while it builds its cache
logging.getLogger("matplotlib.font_manager").setLevel(logging.ERROR)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="folders to search for runs")
    parser.add_argument("--figure", required=True, help=f"one of {', '.join(FIGURES)}")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--title", default=None, help="the figure's title")
    args = parser.parse_args(argv)
    if args.figure not in FIGURES:
        print(
            f"error: unknown figure {args.figure!r}; valid figures: {', '.join(FIGURES)}",
            file=sys.stderr,
        )
        return 2
    try:
        run_dirs = find_run_dirs(args.folders)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not run_dirs:
        folders = ", ".join(str(f) for f in args.folders)
        print(
            f"error: no run folder (a folder holding results.json) under {folders}", file=sys.stderr
        )
        return 2
    stem = f"fig{args.figure}" if args.figure.isdigit() else args.figure
    options = {"stem": stem} if args.title is None else {"stem": stem, "title": args.title}
    try:
        draw = figure_function(FIGURES[args.figure])
    except ImportError as err:
        print(
            f"error: figure {args.figure} ({FIGURES[args.figure]}) cannot be imported: {err}",
            file=sys.stderr,
        )
        return 2
    try:
        paths = draw(run_dirs, args.out, **options)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"error: figure {args.figure}: {err}", file=sys.stderr)
        return 1
    print(Path(paths["md"]).read_text().rstrip("\n"))
    print(f"{len(run_dirs)} runs under {', '.join(str(f) for f in args.folders)}")
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
