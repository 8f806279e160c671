"""Figs 5-7: ``recipes/model_study.py`` end to end, and the figures on hand-made run folders."""

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from support.recipe_runs import episodes, recipe_env, results, run_recipe

from torchrl_ramco.figures.model_errors import draw_fig7
from torchrl_ramco.figures.model_fans import draw_fig6
from torchrl_ramco.figures.model_loss import draw_fig5
from torchrl_ramco.results.rows import episode_row, write_episodes_csv
from torchrl_ramco.results.summary import results_summary

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "model_study.py"
SMOKE = "model_study_experiment=smoke"
DETAILS = {
    "warmup",
    "env_label",
    "world_model",
    "hidden_sizes",
    "epochs",
    "epoch_marks",
    "train_loss",
    "holdout_loss",
    "validation",
    "fan",
    "warmup_frames",
    "warmup_episodes",
    "warmup_return_mean",
    "num_train",
    "num_holdout",
    "validation_episodes",
    "validation_lengths",
    "validation_transitions",
    "fit_samples_per_second",
    "units",
    "wall_s",
}


def run(args, cwd, check=True, timeout=300):
    return run_recipe(RECIPE, args, cwd, timeout=timeout, check=check)


def folder(cwd, *overrides):
    return Path(cwd) / "outputs" / "model_study" / ",".join(sorted(overrides))


def run_in(tmp_path, name, args):
    """Run the recipe with ``args`` into ``tmp_path / name``; its ``results.json``."""
    run([*args, f"hydra.run.dir={tmp_path / name}"], tmp_path)
    return results(tmp_path / name)


# ------------------------------------------------------------------------------ the recipe
def test_smoke_run_on_eidos_writes_the_documented_results(tmp_path):
    run([SMOKE], tmp_path)
    run_dir = folder(tmp_path, SMOKE)
    r = results(run_dir)
    assert r["algorithm"] == "model_study" and r["env"] == "eidos" and r["seed"] == 0
    assert r["real_steps"] == 200 and set(r["phases"]) == {"warmup"}
    d = r["details"]
    assert set(d) == DETAILS
    assert d["warmup"] == "random" and d["env_label"] == "Eidos-10" and d["epochs"] == 3
    assert d["epoch_marks"] == [1, 2, 3] and len(d["train_loss"]) == len(d["holdout_loss"]) == 3
    assert d["num_train"] + d["num_holdout"] == 200 and d["num_holdout"] == 20
    assert all(math.isfinite(x) and x > 0 for x in d["train_loss"] + d["holdout_loss"])
    for mark in ("1", "2", "3"):
        table = d["validation"][mark]
        assert table["horizons"] == [1, 5] and table["observation_dim"] == 10
        assert table["skipped_horizons"] == [] and table["num_windows"] == [40, 32]
        fan = d["fan"][mark]
        assert fan["steps"] == 11 and fan["num_samples"] == 10 and fan["observation_dim"] == 10
        assert len(fan["truth"]) == len(fan["mean"]) == 11 and len(fan["lines"]) == 3
        assert list(fan["percentiles"]) == ["p5", "p25", "p50", "p75", "p95"]
        p5, p95 = fan["percentiles"]["p5"], fan["percentiles"]["p95"]
        assert all(a <= m <= b for a, m, b in zip(p5, fan["percentiles"]["p50"], p95))
        assert fan["truth"][0] == pytest.approx(fan["mean"][0])  # the shared first state
    assert d["validation"]["1"] != d["validation"]["3"]  # training went on between the marks
    assert set(d["wall_s"]) == {
        "warmup_s",
        "validation_data_s",
        "fit_s",
        "validation_s",
        "fan_s",
        "total_s",
    }
    rows = episodes(run_dir)
    warm = [x for x in rows if x["phase"] == "warmup"]
    val = [x for x in rows if x["phase"] == "eval"]
    assert sum(int(x["length"]) for x in warm) == 200 and len(warm) == r["episodes"] == 10
    assert [x["algorithm"] for x in val] == ["random", "random"]
    assert r["eval"]["random"]["episodes"] == 2
    assert not (run_dir / "model_study_checkpoint.pt").exists()

    # A finished run: resume=true skips it, resume=false refuses it (exit 2), nothing changes.
    before = (run_dir / "results.json").read_bytes()
    proc = run([SMOKE, "resume=true"], tmp_path)
    assert "nothing to do" in proc.stdout + proc.stderr
    proc = run([SMOKE], tmp_path, check=False)
    assert proc.returncode == 2 and "already holds a finished run" in proc.stderr
    assert (run_dir / "results.json").read_bytes() == before
    # The same seed gives the same numbers in a new folder.
    again_dir = tmp_path / "again"
    run([SMOKE, f"hydra.run.dir={again_dir}"], tmp_path)
    again = results(again_dir)["details"]
    assert again["train_loss"] == d["train_loss"] and again["validation"] == d["validation"]
    assert again["fan"] == d["fan"]
    # Another config in a finished run's folder is refused with resume=true too.
    other = [SMOKE, "resume=true", f"hydra.run.dir={again_dir}", "study.fan_samples=4"]
    proc = run(other, tmp_path, check=False)
    assert proc.returncode == 2 and "keys ['study.fan_samples'] differ" in proc.stderr


def test_smoke_run_on_a_gym_env_with_a_learning_warmup(tmp_path):
    args = [
        SMOKE,
        "env=gym",
        "env.id=Hopper-v5",
        "warmup=sac",
        "warmup.init_random_frames=100",
        "warmup.frames_per_batch=50",
        "warmup.batch_size=32",
        "warmup.hidden_sizes=[32,32]",
    ]
    r = run_in(tmp_path, "hopper", args)
    d = r["details"]
    assert r["env"] == "Hopper-v5" and d["env_label"] == "Hopper-v5" and d["warmup"] == "sac"
    assert d["validation"]["3"]["observation_dim"] == 11 and len(d["train_loss"]) == 3
    lengths = d["validation_lengths"]
    assert d["validation"]["3"]["skipped_horizons"] == ([5] if max(lengths) < 5 else [])


def test_bad_values_exit_2_naming_the_key_and_leave_no_folder(tmp_path):
    proc = run([SMOKE, "study.epoch_marks=[2,1]"], tmp_path, check=False)
    assert proc.returncode == 2 and "study.epoch_marks" in proc.stderr
    assert "strictly increasing" in proc.stderr
    assert not (tmp_path / "outputs").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("study.epoch_marks=[]", "study.epoch_marks must be a non-empty"),
        ("study.epoch_marks=[1,5]", "the last mark 5 exceeds world_model.fit.epochs (3)"),
        ("study.epoch_marks=[0,1]", "study.epoch_marks must be a sequence of ints >= 1"),
        ("study.warmup_frames=0", "study.warmup_frames must be an int >= 1"),
        ("study.fan_percentiles=[50,5]", "study.fan_percentiles must be a non-empty"),
        ("study.fan_lines=11", "study.fan_lines (11) exceeds study.fan_samples (10)"),
        ("world_model.fit.restore_best=true", "world_model.fit.restore_best must be false"),
        ("world_model.fit.early_stopping_patience=3", "early_stopping_patience must be null"),
        ("world_model=ensemble", "world_model.name must be dropout"),
        ("world_model.validation.horizons=[0]", "world_model.validation.horizons must be"),
    ],
)
def test_check_study_names_the_bad_key(override, message):
    from torchrl_ramco_recipes import model_study

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("model_study", overrides=[SMOKE, override])
    with pytest.raises(model_study.ConfigError, match=None) as err:
        model_study.check_study(cfg)
    assert message in str(err.value)


def test_fit_values_are_checked_before_any_work():
    from torchrl_ramco_recipes import model_study_stages as stages

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("model_study", overrides=[SMOKE, "world_model.fit.batch_size=0"])
    model = stages.DropoutWorldModel(3, 2, hidden_sizes=(8, 8))
    with pytest.raises(stages.ConfigError, match="world_model.fit.batch_size"):
        stages.dry_fit(model, stages.fit_kwargs(cfg))


def test_resume_after_a_kill_gives_the_uninterrupted_numbers(tmp_path):
    args = [
        SMOKE,
        "study.warmup_frames=2000",
        "world_model.hidden_sizes=[128,128]",
        "world_model.fit.epochs=25",
        "study.epoch_marks=[1,25]",
    ]
    full = run_in(tmp_path, "full", args)

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(RECIPE), *args, f"hydra.run.dir={killed}"],
        cwd=tmp_path,
        env=recipe_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    checkpoint, done = killed / "model_study_checkpoint.pt", 0
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline and done < 1:
        try:
            done = torch.load(checkpoint, weights_only=False)["done"]
        except (FileNotFoundError, EOFError, RuntimeError):
            time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert done == 1 and not (killed / "results.json").exists(), "not killed after mark 1"

    proc = run([*args, f"hydra.run.dir={killed}", "resume=true"], tmp_path)
    assert "resuming" in proc.stdout + proc.stderr
    resumed = results(killed)
    for key in ("train_loss", "holdout_loss", "validation", "fan"):
        assert resumed["details"][key] == full["details"][key], key
    assert resumed["returns"] == full["returns"]


# ------------------------------------------------------------------------------ the figures
def fake_run(
    root,
    name,
    *,
    env="Eidos-10",
    warmup="random",
    seed=0,
    train=(2.0, 1.0),
    holdout=(1.5, 0.5),
    validation=None,
    fan=None,
):
    """A model-study run folder with known numbers, in the results format."""
    run_dir = Path(root) / name
    run_dir.mkdir(parents=True)
    rows = [
        episode_row(
            algorithm="model_study",
            phase="warmup",
            episode=0,
            real_steps_end=100,
            episode_return=1.0,
            wall_s=1.0,
            length=100,
            env="eidos",
            seed=seed,
        )
    ]
    details = {
        "warmup": warmup,
        "env_label": env,
        "warmup_frames": 100,
        "train_loss": list(train),
        "holdout_loss": list(holdout),
        "validation": validation or {},
        "fan": fan or {},
    }
    summary = results_summary(
        rows,
        algorithm="model_study",
        env="eidos",
        seed=seed,
        real_steps=100,
        wall_s=1.0,
        details=details,
    )
    write_episodes_csv(rows, run_dir / "episodes.csv")
    (run_dir / "results.json").write_text(json.dumps(summary))
    return run_dir


def table(horizons, z, raw, skipped=(), dim=10):
    return {
        "horizons": list(horizons),
        "mse_normalized": list(z),
        "mse_raw": list(raw),
        "num_windows": [10] * len(horizons),
        "num_samples": 5,
        "observation_dim": dim,
        "skipped_horizons": list(skipped),
    }


def read_csv(path):
    import csv

    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_fig5_means_and_sample_std_over_seeds(tmp_path):
    dirs = [
        fake_run(tmp_path, "a", seed=0, train=(2.0, 1.0), holdout=(1.0, 1.0)),
        fake_run(tmp_path, "b", seed=1, train=(4.0, 3.0), holdout=(3.0, 2.0)),
        fake_run(tmp_path, "c", seed=0, warmup="sac", train=(1.0, 0.5), holdout=()),
        fake_run(tmp_path, "d", seed=0, env="AntX", train=(9.0, 8.0, 7.0)),
    ]
    out = draw_fig5(dirs, tmp_path / "fig")
    assert all(p.is_file() for p in out.values()) and out["png"].read_bytes()[1:4] == b"PNG"
    rows = read_csv(out["csv"])
    random = [r for r in rows if r["env"] == "Eidos-10" and r["warmup"] == "random"]
    assert [float(r["train_loss_mean"]) for r in random] == [3.0, 2.0]
    assert [float(r["train_loss_std"]) for r in random] == pytest.approx([2**0.5, 2**0.5])
    assert [float(r["holdout_loss_mean"]) for r in random] == [2.0, 1.5]
    assert [r["seeds"] for r in random] == ["2", "2"]
    sac = [r for r in rows if r["warmup"] == "sac"]
    assert [float(r["train_loss_mean"]) for r in sac] == [1.0, 0.5]
    assert sac[0]["train_loss_std"] == "" and sac[0]["holdout_loss_mean"] == ""  # one seed
    assert [r["env"] for r in rows][:3] == ["AntX"] * 3  # the paper's panel order
    assert "| Eidos-10 | random |" in out["md"].read_text()


def test_fig7_cells_are_seed_means_and_missing_horizons_are_na(tmp_path):
    v0 = {
        "20": table([1, 5], [1.0, 3.0], [0.1, 0.3], skipped=[10]),
        "60": table([1, 5], [0.5, 1.0], [0.05, 0.1], skipped=[10]),
    }
    v1 = {
        "20": table([1, 5], [3.0, 5.0], [0.3, 0.5], skipped=[10]),
        "60": table([1, 5], [0.5, 2.0], [0.05, 0.2], skipped=[10]),
    }
    v2 = {"20": table([1, 5, 10], [10.0, 20.0, 30.0], [1.0, 2.0, 3.0], dim=29)}
    dirs = [
        fake_run(tmp_path, "a", seed=0, validation=v0),
        fake_run(tmp_path, "b", seed=1, validation=v1),
        fake_run(tmp_path, "c", seed=0, env="AntX", validation=v2),
        fake_run(tmp_path, "d", seed=0, warmup="sac", validation=v2),
    ]  # not drawn: sac
    out = draw_fig7(dirs, tmp_path / "fig")
    rows = {(r["env"], r["epochs"], r["horizon"]): r for r in read_csv(out["csv"])}
    cell = rows[("Eidos-10", "20", "5")]
    assert float(cell["mse_normalized_mean"]) == 4.0 and float(cell["mse_raw_mean"]) == 0.4
    assert float(cell["mse_normalized_std"]) == pytest.approx(2**0.5) and cell["seeds"] == "2"
    assert rows[("Eidos-10", "20", "10")]["seeds"] == "0"
    assert rows[("Eidos-10", "20", "10")]["mse_normalized_mean"] == ""
    assert float(rows[("AntX", "20", "10")]["mse_normalized_mean"]) == 30.0
    assert rows[("AntX", "20", "10")]["observation_dim"] == "29"
    assert ("AntX", "60", "1") not in rows  # AntX has no 60-epoch table
    md = out["md"].read_text()
    assert "| Eidos-10 | 10 | 2 ± 1.414 (2) | 4 ± 1.414 (2) | n/a |" in md
    assert "z-scored" in md and "summed over" in md
    with pytest.raises(ValueError, match="no model-study run with warm-up 'ppo'"):
        draw_fig7(dirs, tmp_path / "fig", warmup="ppo")


def test_fig6_draws_the_lowest_seed_and_tabulates_its_fan(tmp_path):
    def fan(truth, avg):
        n = len(truth)
        return {
            "episode": 0,
            "steps": n,
            "observation_dim": 3,
            "num_samples": 4,
            "non_finite_samples": 1,
            "truth": truth,
            "mean": avg,
            "std": [0.1] * n,
            "percentiles": {"p5": [a - 1 for a in avg], "p50": avg, "p95": [a + 1 for a in avg]},
            "lines": [avg, avg],
        }

    f0 = {"20": fan([0.0, 1.0, 2.0], [0.0, 1.5, 4.0]), "200": fan([0.0, 1.0, 2.0], [0.0, 1.0, 2.5])}
    f1 = {"20": fan([9.0, 9.0, 9.0], [9.0, 9.0, 9.0])}
    dirs = [fake_run(tmp_path, "a", seed=0, fan=f0), fake_run(tmp_path, "b", seed=1, fan=f1)]
    out = draw_fig6(dirs, tmp_path / "fig")
    rows = read_csv(out["csv"])
    assert {r["seed"] for r in rows} == {"0"} and len(rows) == 6
    assert list(rows[0]) == [
        "env",
        "seed",
        "epochs",
        "step",
        "truth",
        "mean",
        "std",
        "p5",
        "p50",
        "p95",
    ]
    assert [float(r["p95"]) for r in rows if r["epochs"] == "20"] == [1.0, 2.5, 5.0]
    md = out["md"].read_text()
    # mean |gap| over steps 1..2: (0.5 + 2) / 2 at 20 epochs; truth inside p5-p95: 1 of 2 steps
    assert "| Eidos-10 | 0 | 20 | 2 | 4 | 1.25 | 50% (5-95th) | 1 |" in md
    assert "| Eidos-10 | 0 | 200 | 2 | 4 | 0.25 | 100% (5-95th) | 1 |" in md
    assert draw_fig6(dirs, tmp_path / "fig1", seed=1)["csv"].read_text().count("\n") == 4


def test_figures_refuse_folders_without_a_model_study_run(tmp_path):
    rows = [
        episode_row(
            algorithm="pets",
            phase="control",
            episode=0,
            real_steps_end=10,
            episode_return=1.0,
            wall_s=1.0,
        )
    ]
    run_dir = tmp_path / "pets"
    run_dir.mkdir()
    write_episodes_csv(rows, run_dir / "episodes.csv")
    summary = results_summary(
        rows, algorithm="pets", env=None, seed=None, real_steps=10, wall_s=1.0
    )
    (run_dir / "results.json").write_text(json.dumps(summary))
    for draw in (draw_fig5, draw_fig6, draw_fig7):
        with pytest.raises(ValueError, match="no model-study run"):
            draw([run_dir], tmp_path / "fig")
