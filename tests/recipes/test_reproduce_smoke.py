"""recipes/reproduce.py end to end at ``scale=smoke``: real multiruns, then the figure.

Fast: Fig. 10 (every algorithm, a rerun that starts nothing, an interrupted run resumed), on Hydra's
basic launcher (no worker processes to start). ``slow``: the alpha study (AntX, Eidos-10 and the
hazard Eidos, 24 runs), Fig. 5 (36 runs, whose random warm-ups Figs 6 and 7 reuse), the ablation
grid, and Figs 8, 9, 11 and 12 (the same code as Fig. 10 on AntX and the 100- and 1000-dimensional
Eidos). Every figure is also drawn from synthetic runs by the fast
tests/figures/test_figures.py and tests/recipes/test_model_study.py. Each run is a
``recipes/*.py -m`` job; the slow figures run on the joblib launcher, two at a time, as a
user's command does.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: One xdist worker runs this module's tests: they share the module-scoped smoke runs.
pytestmark = pytest.mark.xdist_group("reproduce_smoke")
REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "recipes" / "reproduce.py"


def reproduce(
    root: Path, figure: str, timeout: int = 900, launcher: str = "local"
) -> subprocess.CompletedProcess:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    args = [f"figure={figure}", "scale=smoke", f"root={root}", f"launcher={launcher}"]
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *args],
        capture_output=True, text=True, cwd=REPO, env=env, timeout=timeout,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _figure_files(root: Path, figure: str) -> dict[str, Path]:
    out = {k: root / "smoke" / "figures" / f"fig{figure}.{k}" for k in ("png", "csv", "md")}
    for path in out.values():
        assert path.stat().st_size > 0, path
    return out


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("reproduce")


@pytest.fixture(scope="module")
def fig10(root) -> subprocess.CompletedProcess:
    """Fig. 10's smoke runs, once per module: the tests that read them start from here.

    Hydra's basic launcher (the jobs in the multirun's own process): the joblib launcher's
    path is tested by tests/recipes/test_recipe.py::test_joblib_multirun_and_sweep_collection,
    and its two workers per multirun would cost the fast suite their imports.
    """
    return reproduce(root, "10", launcher="basic")


@pytest.mark.slow
def test_fig5_then_figs6_and_7_reuse_its_runs(root):
    proc = reproduce(root, "5")
    _figure_files(root, "5")
    assert "runs to launch" in proc.stdout
    for figure in ("6", "7"):
        again = reproduce(root, figure)
        assert "runs to launch" not in again.stdout, again.stdout  # the random warm-ups of Fig. 5
        _figure_files(root, figure)


def test_fig10_curves_with_every_algorithm_and_a_rerun_starts_nothing(root, fig10):
    assert "runs to launch" in fig10.stdout
    files = _figure_files(root, "10")
    md = files["md"].read_text()
    for label in ("RAMCO (random)", "RAMCO (sac)", "RAMCO (ppo)", "PETS", "MBMF", "MBPO", "SAC",
                  "PPO", "DDPG"):  # fmt: skip
        assert f"| {label} |" in md, label
    assert "untrained" in md
    runs = list((root / "smoke").glob("eidos_*/*/results.json"))
    assert len(runs) == 9  # one seed at smoke
    stamps = {p: p.stat().st_mtime_ns for p in runs}
    again = reproduce(root, "10", launcher="basic")
    assert "runs to launch" not in again.stdout
    assert again.stdout.count("none launched") == 4
    assert {p: p.stat().st_mtime_ns for p in runs} == stamps  # no run was touched


def test_an_interrupted_run_is_resumed(root, fig10):
    """A job without results.json (killed) is launched again with resume=true, alone."""
    runs = sorted((root / "smoke").glob("eidos_ppo/*/results.json"))
    assert runs, fig10.stdout[-2000:]
    runs[0].unlink()
    proc = reproduce(root, "10", launcher="basic")
    assert proc.stdout.count("runs to launch") == 1
    assert "eidos_ppo: 1 runs to launch, 1 resumed" in proc.stdout
    assert runs[0].is_file()


@pytest.mark.slow
def test_alpha_study_reports_every_alpha_and_the_hazard(root):
    reproduce(root, "alpha")
    files = _figure_files(root, "alpha")
    rows = _rows(files["csv"])
    alphas = {float(r["alpha"]) for r in rows}
    assert alphas == {0.05, 0.2, 0.5, 1.0}
    envs = {r["env"] for r in rows}
    assert {"AntX", "Eidos-10", "Eidos-10 hazard"} <= envs, envs
    results = [json.loads(p.read_text()) for p in (root / "smoke").glob("alpha_*/*/results.json")]
    assert len(results) == 3 * 4 * 2


@pytest.mark.slow
def test_ablation_grid_and_untrained_rows(root):
    reproduce(root, "ablation")
    md = _figure_files(root, "ablation")["md"].read_text()
    assert "untrained" in md and "ensemble" in md and "mean" in md
    runs = list((root / "smoke").glob("ablation_*/*/results.json"))
    assert len(runs) == 2 * (4 + 1)


@pytest.mark.slow
@pytest.mark.parametrize("figure", ["8", "11", "12"])
def test_other_learning_curve_figures(root, figure):
    reproduce(root, figure, timeout=1800)
    _figure_files(root, figure)
    if figure == "8":
        again = reproduce(root, "9")  # Fig. 9 is drawn from Fig. 8's runs
        assert "runs to launch" not in again.stdout
        _figure_files(root, "9")
