"""Running a recipe in a subprocess and reading its run folder, for the recipe tests."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch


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


def resume_after_sigkill(recipe, tmp_path, common, real_steps):
    """Run ``recipe`` ``common`` twice, the second killed after its first checkpoint, resumed.

    The uninterrupted run must end after ``real_steps``; the killed one is continued with
    ``resume=true`` and must give the same results: returns, phases and every episode row but
    its wall time. Returns ``(full_dir, killed_dir, killed_counters)``, the counters those of
    the checkpoint the kill left.
    """
    name = ",".join(sorted(common))
    run_recipe(recipe, common, tmp_path)
    full_dir, killed_dir = tmp_path / "outputs" / name, tmp_path / "outputs" / f"{name},run=2"
    full = results(full_dir)
    assert full["real_steps"] == real_steps

    proc = subprocess.Popen(
        [sys.executable, str(recipe), *common],
        cwd=tmp_path,
        env=recipe_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    checkpoint = killed_dir / "checkpoint.pt"
    deadline = time.monotonic() + 240
    while not checkpoint.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed_dir / "results.json").exists(), "run finished before the kill"
    killed = torch.load(checkpoint, weights_only=False)["counters"]
    assert killed["real_steps"] < real_steps

    run_recipe(recipe, [*common, "resume=true"], tmp_path)
    resumed = results(killed_dir)
    assert resumed["returns"] == full["returns"] and resumed["phases"] == full["phases"]
    without_wall = [{k: v for k, v in r.items() if k != "wall_s"} for r in episodes(killed_dir)]
    assert without_wall == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in episodes(full_dir)
    ]
    return full_dir, killed_dir, killed


def equal(a, b) -> bool:
    """Nested dicts / lists / tensors / tensordicts / scalars equal, tensors bit for bit."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.shape == b.shape and torch.equal(a, b)
    if hasattr(a, "batch_size") and hasattr(a, "keys"):  # a tensordict
        return a.batch_size == b.batch_size and equal(a.to_dict(), b.to_dict())
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
