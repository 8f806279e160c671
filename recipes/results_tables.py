"""Write the results tables of README.md and docs/recipes.md from run folders (none typed by hand).

    python recipes/results_tables.py                 # rewrite every table from its run folders
    python recipes/results_tables.py --check         # exit 1 if a table differs from its folders

A table lives between two markers in a Markdown file; the opening marker names its rows, one
JSON list of ``{"label": ..., "runs": <glob>}``, globs relative to ``--root`` (default: the repo;
a glob may match several seeds' run folders, each a folder holding ``results.json``)::

    <!-- results-table: [{"label": "`make demo`", "runs": "outputs/default"}] -->
    ... (generated) ...
    <!-- /results-table -->

A figure's own Markdown table (what ``recipes/reproduce.py`` / ``recipes/figures.py`` wrote next
to its PNG) is included the same way, from its file under ``--root``::

    <!-- include: reproduce/quick/figures/fig10.md -->
    ... (the file's text) ...
    <!-- /include -->

Each row is computed from the matched runs' ``results.json`` only: runs (seeds), real steps,
wall seconds, the baseline controllers' means (``random``, ``zero``, ``greedy_h1``, ``oracle``,
``untrained``: the same planner on the untrained model), and the final return (the RAMCO loop's
last iteration, ``details.iterations``; else the last ``last_k`` training episodes), as mean ±
sample std over the runs (one run: its own value). A row whose glob matches no run folder is an
error that names the glob: produce the runs (the label says how), then rerun this script.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from torchrl_ramco.figures.output import format_mean_std
from torchrl_ramco.figures.stats import mean, seed_std

REPO = Path(__file__).resolve().parent.parent
FILES = ("README.md", "docs/recipes.md", "docs/reproduction.md")
OPEN = re.compile(r"<!-- results-table: (?P<spec>\[.*?\]) -->\n", re.S)
CLOSE = "<!-- /results-table -->"
INCLUDE = re.compile(r"<!-- include: (?P<path>[^ ]+) -->\n")
INCLUDE_CLOSE = "<!-- /include -->"
BASELINES = (
    ("random", "random"),
    ("zero", "zero action"),
    ("greedy_h1", "greedy H = 1"),
    ("untrained", "planner, untrained model"),
    ("oracle", "planner, true dynamics"),
)


class TableError(ValueError):
    """A table spec or its run folders cannot make a table."""


def last_value(result: dict) -> float:
    """The run's final performance: RAMCO loop's last iteration, else its last episodes."""
    iterations = result["details"].get("iterations")
    if iterations:
        return float(iterations[-1]["return_mean"])
    return float(result["return_mean_last"])


def _cell(values: Sequence[float | None]) -> str:
    """``mean ± sample std`` of the finite values (one value: itself; none: empty)."""
    values = [v for v in values if v is not None and math.isfinite(v)]
    if not values:
        return ""
    return format_mean_std(mean(values), seed_std(values), number=lambda v: f"{v:.1f}")


def table(rows: Sequence[dict], root: Path) -> str:
    """The Markdown table of ``rows`` (``{"label", "runs"}``) from the run folders under root."""
    results = []
    for row in rows:
        if not isinstance(row, dict) or set(row) != {"label", "runs"}:
            raise TableError(f"each row must be {{'label': ..., 'runs': <glob>}}, got {row!r}")
        paths = sorted(glob.glob(str(root / row["runs"] / "results.json")))
        if not paths:
            raise TableError(
                f"{row['runs']!r} (row {row['label']!r}) matches no run folder under {root}"
            )
        results.append([json.loads(Path(p).read_text()) for p in paths])
    present = [
        (k, name) for k, name in BASELINES if any(k in r["eval"] for rs in results for r in rs)
    ]
    head = ["run", "runs", "real steps", "wall s", *[name for _, name in present], "final return"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "--:|" * (len(head) - 1)]
    for row, runs in zip(rows, results):
        steps = sorted({int(r["real_steps"]) for r in runs})
        cells = [
            row["label"],
            str(len(runs)),
            "-".join(str(s) for s in (steps[0], steps[-1])) if len(steps) > 1 else str(steps[0]),
            f"{mean([float(r['wall_s']) for r in runs]):.1f}",
            *[
                _cell([r["eval"][k]["return_mean"] if k in r["eval"] else None for r in runs])
                for k, _ in present
            ],
            "**" + _cell([last_value(r) for r in runs]) + "**",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def include(text: str, root: Path) -> str:
    """``text`` with every ``include`` block replaced by its file's current text."""
    out, pos = [], 0
    for match in INCLUDE.finditer(text):
        end = text.find(INCLUDE_CLOSE, match.end())
        if end < 0:
            raise TableError(f"an include marker at offset {match.start()} is never closed")
        path = root / match.group("path")
        if not path.is_file():
            raise TableError(f"include: {match.group('path')!r} is not a file under {root}")
        body = path.read_text()
        out += [text[pos : match.end()], body if body.endswith("\n") else body + "\n"]
        pos = end
    out.append(text[pos:])
    return "".join(out)


def rewrite(text: str, root: Path) -> str:
    """``text`` with every marked table regenerated and every include refreshed."""
    text = include(text, root)
    out, pos = [], 0
    for match in OPEN.finditer(text):
        end = text.find(CLOSE, match.end())
        if end < 0:
            raise TableError(f"a results-table marker at offset {match.start()} is never closed")
        try:
            rows = json.loads(match.group("spec"))
        except json.JSONDecodeError as err:
            raise TableError(f"bad results-table spec {match.group('spec')!r}: {err}") from err
        out += [text[pos : match.end()], table(rows, root)]
        pos = end
    out.append(text[pos:])
    return "".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=Path, default=REPO, help="where the run globs start")
    parser.add_argument("--check", action="store_true", help="exit 1 if a table is stale")
    parser.add_argument("files", nargs="*", type=Path, help=f"default: {', '.join(FILES)}")
    args = parser.parse_args(argv)
    files = args.files or [REPO / f for f in FILES]
    stale = []
    for path in files:
        text = path.read_text()
        try:
            new = rewrite(text, args.root)
        except TableError as err:
            print(f"error: {path}: {err}", file=sys.stderr)
            return 2
        if new != text:
            stale.append(path)
            if not args.check:
                path.write_text(new)
    for path in stale:
        print(f"{'stale' if args.check else 'rewrote'}: {path}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
