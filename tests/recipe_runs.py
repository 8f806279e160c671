"""Running a recipe in a subprocess and reading its run folder, for the recipe tests."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path


def recipe_env() -> dict[str, str]:
    """The subprocess environment: one thread per process (several share a small CPU here)."""
    return {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "WANDB_MODE": "offline",
    }


def run_recipe(recipe, args, cwd, timeout=300, check=True):
    """``python <recipe> <args>`` in ``cwd``; with ``check``, a failure raises with its output."""
    proc = subprocess.run(
        [sys.executable, str(recipe), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=recipe_env(),
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"recipe failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def results(folder):
    """A run folder's ``results.json``."""
    return json.loads((Path(folder) / "results.json").read_text())


def episodes(folder):
    """A run folder's ``episodes.csv`` rows (strings, as written)."""
    with open(Path(folder) / "episodes.csv", newline="") as handle:
        return list(csv.DictReader(handle))
