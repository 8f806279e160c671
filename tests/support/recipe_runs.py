"""Running a recipe (in this process, or in a subprocess) and reading its run folder.

:func:`run_recipe` runs a recipe's ``main`` in the test process by default: the same command
line through ``runpy`` (Hydra parses ``sys.argv`` as on the shell), its output captured, the
exit status returned as a subprocess's would be. That saves the 5-8 s a new Python process
spends importing torch, torchrl, MuJoCo and Hydra, which is most of a tiny run. What a run
changes in the process is put back afterwards: the working directory, ``sys.argv``, the
environment, every global RNG, torch's thread count and the logging handlers Hydra installs.
Multiruns of the joblib or submitit launchers, the killed runs of the kill-and-resume tests
and anything given ``subprocess_=True`` run in a real subprocess.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import random
import runpy
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch


def recipe_env() -> dict[str, str]:
    """The subprocess environment: one thread per process (several share a small CPU here)."""
    return {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "WANDB_MODE": "offline",
    }


def run_recipe(recipe, args, cwd, timeout=300, check=True, subprocess_=None):
    """``python <recipe> <args>`` in ``cwd``; with ``check``, a failure raises with its output.

    Returns a :class:`subprocess.CompletedProcess` (``returncode``, ``stdout``, ``stderr``)
    either way. ``subprocess_``: ``None`` runs multiruns (``-m``) of a launcher with worker
    processes (joblib, submitit) in a subprocess and every other command line, Hydra's
    ``basic`` launcher's multiruns included, in this process; ``True`` / ``False`` force one or
    the other.
    """
    args = [str(a) for a in args]
    if subprocess_ is None:
        multirun = "-m" in args or "--multirun" in args
        subprocess_ = multirun and "hydra/launcher=basic" not in args
    if subprocess_:
        proc = subprocess.run(
            [sys.executable, str(recipe), *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=recipe_env(),
        )
    else:
        proc = _run_in_process(recipe, args, cwd)
    if check and proc.returncode != 0:
        raise AssertionError(f"recipe failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def _run_in_process(recipe, args, cwd) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    loggers = {name: (list(lg.handlers), lg.level, lg.propagate, lg.disabled)
               for name, lg in logging.Logger.manager.loggerDict.items()
               if isinstance(lg, logging.Logger)}  # fmt: skip
    states = (random.getstate(), np.random.get_state(), torch.get_num_threads())
    saved_env = {k: os.environ.get(k) for k in ("WANDB_MODE", "OMP_NUM_THREADS")}
    saved_argv, saved_cwd = sys.argv, os.getcwd()
    code = 0
    try:
        os.environ.update(WANDB_MODE="offline", OMP_NUM_THREADS="1")
        os.chdir(cwd)
        sys.argv = [str(recipe), *args]
        with (
            torch.random.fork_rng(devices=[]),
            warnings.catch_warnings(),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            try:
                runpy.run_path(str(recipe), run_name="__main__")
            except SystemExit as exit_:
                code = (
                    exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
                )
                if not isinstance(exit_.code, int) and exit_.code is not None:
                    print(exit_.code, file=err)
    finally:
        logging.captureWarnings(False)
        for handler in root.handlers:
            if handler not in handlers:
                handler.close()
        root.handlers[:], root.level = handlers, level
        for name, (hs, lvl, prop, off) in loggers.items():
            lg = logging.getLogger(name)
            lg.handlers[:], lg.level, lg.propagate, lg.disabled = hs, lvl, prop, off
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_num_threads(states[2])
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        sys.argv = saved_argv
        os.chdir(saved_cwd)
    return subprocess.CompletedProcess([str(recipe), *args], code, out.getvalue(), err.getvalue())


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
