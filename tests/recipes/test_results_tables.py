"""recipes/results_tables.py: the docs' results tables come from run folders, never by hand."""

from __future__ import annotations

import json
from pathlib import Path

from support.recipe_runs import run_recipe

from torchrl_ramco.results.rows import episode_row
from torchrl_ramco.results.summary import results_summary
from torchrl_ramco_recipes import results_tables

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "recipes" / "results_tables.py"


def _run_folder(folder: Path, seed: int, last: float, random: float) -> None:
    rows = [
        episode_row(algorithm="random", phase="eval", episode=0, real_steps_end=0,
                    episode_return=random, wall_s=0.0, env="eidos", seed=seed),
        episode_row(algorithm="ramco", phase="control", episode=1, real_steps_end=100,
                    episode_return=last, wall_s=1.0, env="eidos", seed=seed, iteration=0),
    ]  # fmt: skip
    details = {"iterations": [{"iteration": 0, "return_mean": last}]}
    result = results_summary(rows, algorithm="ramco", env="eidos", seed=seed, real_steps=100,
                             wall_s=10.0 + seed, details=details)  # fmt: skip
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(result))


def _doc(tmp_path: Path, spec: str) -> Path:
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Results\n\n<!-- results-table: {spec} -->\nold, typed by hand\n"
                   "<!-- /results-table -->\n\ntext after\n")  # fmt: skip
    return doc


def test_table_is_the_mean_and_std_over_the_matched_runs(tmp_path):
    for seed, last in enumerate((1.0, 2.0, 3.0)):  # mean 2, sample std 1
        _run_folder(tmp_path / "runs" / f"seed={seed}", seed, last, random=-last)
    doc = _doc(tmp_path, '[{"label": "three seeds", "runs": "runs/seed=*"}]')
    cmd = ["--root", tmp_path, doc]

    def status(*extra):
        return run_recipe(SCRIPT, [*cmd, *extra], tmp_path, check=False).returncode

    assert status("--check") == 1  # stale
    assert status() == 0
    text = doc.read_text()
    assert "old, typed by hand" not in text and text.endswith("text after\n")
    assert "| three seeds | 3 | 100 | 11.0 | -2.0 ± 1.0 | **2.0 ± 1.0** |" in text
    assert "| run | runs | real steps | wall s | random | final return |" in text
    assert status("--check") == 0  # fresh


def test_a_row_without_runs_is_an_error_naming_it(tmp_path):
    doc = _doc(tmp_path, '[{"label": "demo", "runs": "outputs/nothing"}]')
    proc = run_recipe(SCRIPT, ["--root", tmp_path, doc], tmp_path, check=False)
    assert proc.returncode == 2
    assert "'outputs/nothing' (row 'demo') matches no run folder" in proc.stderr
    assert "old, typed by hand" in doc.read_text()  # untouched


def test_the_repo_docs_have_tables_from_run_folders():
    """README.md, docs/recipes.md, docs/reproduction.md mark their results tables for it."""
    for name in results_tables.FILES:
        text = (REPO / name).read_text()
        specs = results_tables.OPEN.findall(text)
        assert specs or results_tables.INCLUDE.findall(text), name
        for spec in specs:
            for row in json.loads(spec):
                assert set(row) == {"label", "runs"}


def test_include_copies_a_figure_table(tmp_path):
    (tmp_path / "fig.md").write_text("| a | b |\n|---|---|\n| 1 | 2 |\n")
    doc = tmp_path / "doc.md"
    doc.write_text("x\n<!-- include: fig.md -->\nstale\n<!-- /include -->\ny\n")
    assert results_tables.main(["--root", str(tmp_path), str(doc)]) == 0
    assert (
        doc.read_text() == "x\n<!-- include: fig.md -->\n| a | b |\n|---|---|\n| 1 | 2 |\n"
        "<!-- /include -->\ny\n"
    )
    assert results_tables.main(["--root", str(tmp_path), "--check", str(doc)]) == 0
    (tmp_path / "fig.md").unlink()
    assert results_tables.main(["--root", str(tmp_path), str(doc)]) == 2
