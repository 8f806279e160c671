"""torchrl_ramco.figures and recipes/figures.py on hand-made run folders with known numbers.

Every run folder here is written by the package's own writers (``episode_row``,
``write_episodes_csv``, ``results_summary``) from rows whose returns are chosen so that the
mean and std over seeds are known in advance (e.g. 3 seeds returning 1, 2 and 3 at every
step: mean 2, sample std 1), and the tests read them back from the CSV tables the figures
write.
"""

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from support.recipe_runs import run_recipe

from torchrl_ramco._io import write_json
from torchrl_ramco.figures import FIGURES, draw_figure, figure_function
from torchrl_ramco.figures.runs import env_label, find_run_dirs, load_run, run_label, seeds_text
from torchrl_ramco.figures.stats import (
    binned_curve,
    bootstrap_ci,
    catastrophic_flags,
    cvar,
    statistic,
    step_grid,
)
from torchrl_ramco.results.rows import EPISODE_COLUMNS, episode_row, write_episodes_csv
from torchrl_ramco.results.summary import results_summary

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


def write_run(
    folder, algorithm, seed, training, *, evals=None, details=None, env="eidos", length=100
):
    """A run folder from ``training``: ``(phase, iteration, return[, hazard[, flips]])`` rows.

    Each training episode takes ``length`` real steps; ``evals``: ``{controller: returns}``
    rows first (``eval`` phase, no real step).
    """
    rows, steps = [], 0
    for name, returns in (evals or {}).items():
        for ret in returns:
            rows.append(
                episode_row(
                    algorithm=name,
                    phase="eval",
                    episode=len(rows),
                    real_steps_end=0,
                    episode_return=float(ret),
                    wall_s=0.0,
                    length=length,
                    env=env,
                    seed=seed,
                )
            )
    for phase, iteration, ret, *counts in training:
        steps += length
        extra = dict(zip(("hazard_steps", "flip_steps"), counts))
        rows.append(
            episode_row(
                algorithm=algorithm,
                phase=phase,
                episode=len(rows),
                real_steps_end=steps,
                episode_return=float(ret),
                wall_s=steps / 1000,
                length=length,
                env=env,
                seed=seed,
                iteration=iteration,
                **extra,
            )
        )
    folder = Path(folder)
    folder.mkdir(parents=True)
    write_episodes_csv(rows, folder / "episodes.csv")
    summary = results_summary(
        rows,
        algorithm=algorithm,
        env=env,
        seed=seed,
        real_steps=steps,
        wall_s=steps / 1000,
        details=details,
    )
    write_json(folder / "results.json", summary)
    return folder


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def num(cell):
    return float(cell) if cell != "" else math.nan


def ramco_details(
    warmup="random",
    alpha=0.05,
    horizon=10,
    world_model="dropout",
    risk="gaussian_cvar",
    label="Eidos-10",
):
    return {
        "warmup": warmup,
        "alpha": alpha,
        "planning_horizon": horizon,
        "world_model": world_model,
        "risk_measure": risk,
        "env_label": label,
    }


@pytest.fixture
def curve_runs(tmp_path):
    """3 seeds of RAMCO (ppo) and of PETS; seed k returns known constants per phase.

    RAMCO (ppo): 4 warm-up episodes returning 10 (k + 1), then 3 iterations of 2 control
    episodes returning k + 1 and 1 PPO update episode returning -(k + 1) * 100. PETS: 4 warm-up
    episodes returning 0, then 9 control episodes returning 3 (k + 1). Random controller:
    per seed [k, k + 2] (mean k + 1). 100 steps per episode.
    """
    root = tmp_path / "runs"
    for k in range(3):
        ramco = [("warmup", -1, 10.0 * (k + 1))] * 4
        for it in range(3):
            ramco += [("control", it, k + 1.0)] * 2 + [("update", it, -(k + 1) * 100.0)]
        write_run(
            root / f"ramco_ppo_{k}",
            "ramco",
            k,
            ramco,
            evals={"random": [k, k + 2.0], "oracle": [50.0 + k]},
            details=ramco_details(warmup="ppo"),
        )
        pets = [("warmup", -1, 0.0)] * 4 + [("control", i // 3, 3.0 * (k + 1)) for i in range(9)]
        write_run(
            root / f"pets_{k}",
            "pets",
            k,
            pets,
            evals={"random": [k, k + 2.0]},
            details={"env_label": "Eidos-10", "warmup": "random"},
        )
    return root


# ------------------------------------------------------------------------------ statistics
def test_cvar_of_a_known_sample():
    x = [4.0, -2.0, 7.0, 1.0, 0.0, 3.0, 9.0, -5.0, 2.0, 6.0]
    assert cvar(x, 0.1) == -5.0  # ceil(1.0) = 1 worst
    assert cvar(x, 0.2) == -3.5  # (-5 - 2) / 2
    assert cvar(x, 0.25) == pytest.approx(-7.0 / 3)  # ceil(2.5) = 3: -5, -2, 0
    assert cvar(x, 1.0) == pytest.approx(np.mean(x))
    assert math.isnan(cvar([], 0.1))
    with pytest.raises(ValueError, match="alpha"):
        cvar(x, 0.0)
    # The pooled statistic is the same CVaR over every seed's episodes.
    assert statistic("cvar", [x[:4], x[4:]], alpha=0.2) == -3.5


def test_mean_weighs_seeds_equally_and_seed_std_is_the_sample_std():
    groups = [[1.0], [2.0, 2.0, 2.0, 2.0], [3.0, 3.0]]
    assert statistic("mean", groups) == 2.0  # the pooled mean would be 2.143
    assert statistic("seed_std", groups) == 1.0  # ddof=1 over the 3 seed means
    assert math.isnan(statistic("seed_std", [[1.0, 5.0]]))


def test_catastrophic_flags_of_a_known_case():
    returns = [5.0, -3.0, 2.0, -0.5, 8.0]
    hazard = [0.0, 0.0, 4.0, math.nan, 1.0]
    flags = catastrophic_flags(returns, hazard, threshold=-1.0)
    assert flags.tolist() == [0.0, 1.0, 1.0, 0.0, 1.0]  # return < -1; hazard > 0 (NaN: none)
    assert catastrophic_flags(returns).tolist() == [0.0] * 5  # no criterion at all
    assert statistic("fraction", [flags[:2].tolist(), flags[2:].tolist()]) == 0.6


def test_bootstrap_ci_contains_the_value_and_is_reproducible():
    rng = np.random.default_rng(3)
    groups = [rng.normal(2.0, 1.0, 20).tolist() for _ in range(5)]
    point = statistic("mean", groups)
    low, high = bootstrap_ci(groups, "mean")
    assert low < point < high
    assert (low, high) == bootstrap_ci(groups, "mean")  # fixed seed: the same interval
    assert (low, high) != bootstrap_ci(groups, "mean", seed=1)
    for name, extra in (("cvar", {"alpha": 0.1}), ("seed_std", {}), ("fraction", {})):
        data = groups if name != "fraction" else [(np.array(g) < 1.0).tolist() for g in groups]
        lo, hi = bootstrap_ci(data, name, **extra)
        assert lo <= statistic(name, data, **extra) <= hi, name
    # Constant data: the interval is the value.
    assert bootstrap_ci([[1.5, 1.5], [1.5]], "mean") == (1.5, 1.5)
    assert all(math.isnan(v) for v in bootstrap_ci([[1.0, 2.0]], "seed_std"))  # one seed


def test_bootstrap_ci_covers_the_true_mean_about_95_percent_of_the_time():
    # 200 synthetic studies of 5 seeds x 20 episodes, seed effect sd 1, episode noise sd 2:
    # the two-stage percentile interval should hold the true mean 0 in roughly 95 % of them
    # (percentile intervals undercover a little with 5 seeds: accept 0.82-0.99).
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(200):
        groups = [(rng.normal() + rng.normal(0, 2, 20)).tolist() for _ in range(5)]
        low, high = bootstrap_ci(groups, "mean", num_resamples=500)
        hits += low <= 0.0 <= high
    assert 0.82 <= hits / 200 <= 0.99, hits


def test_binned_curve_and_grid():
    means, counts = binned_curve([100, 200, 250, 400], [1.0, 2.0, 4.0, 8.0], [0, 200, 400])
    assert means.tolist() == [1.5, 6.0] and counts.tolist() == [2, 2]
    means, counts = binned_curve([50], [1.0], [100, 200])
    assert np.isnan(means).all() and counts.tolist() == [0]
    # Bins are at least as wide as the longest episodes' spacing (AntX 1000 vs Eidos 100).
    edges = step_grid([[1000, 2000, 3000], [100 * i for i in range(1, 31)]], num_bins=30)
    assert edges.tolist() == [0, 1000, 2000, 3000]
    with pytest.raises(ValueError, match="increasing"):
        binned_curve([1], [1.0], [0, 0])


# ------------------------------------------------------------------------------ run folders
def test_labels_and_run_discovery(curve_runs, tmp_path):
    assert run_label({"algorithm": "ramco", "details": {"warmup": "sac"}}) == "RAMCO (sac)"
    assert run_label({"algorithm": "mbpo", "details": {}}) == "MBPO"
    assert env_label({"env": "eidos", "details": {}}) == "eidos"
    dirs = find_run_dirs([curve_runs, curve_runs / "pets_0"])  # found once each
    assert len(dirs) == 6
    run = load_run(curve_runs / "ramco_ppo_1")
    assert (run.label, run.env_label, run.seed, run.warmup_end) == (
        "RAMCO (ppo)",
        "Eidos-10",
        1,
        400,
    )
    assert run.eval_returns() == {"random": [1.0, 3.0], "oracle": [51.0]}
    assert seeds_text([run, load_run(curve_runs / "ramco_ppo_2")]) == "2 seeds"
    assert seeds_text([run, run]) == "2 runs (1 seed)"
    # Rows written without a hazard value carry no hazard information (NaN, not 0).
    from torchrl_ramco.figures.runs import hazard_of

    assert "hazard_steps" in EPISODE_COLUMNS
    assert run.rows and all(math.isnan(hazard_of(r)) for r in run.rows)


def test_figures_registry_names_every_figure():
    assert list(FIGURES) == ["5", "6", "7", "8", "9", "10", "11", "12", "alpha", "ablation"]
    assert FIGURES["5"] == "torchrl_ramco.figures.model_loss:draw_fig5"
    assert figure_function("8").__name__ == "draw_fig8"
    with pytest.raises(ValueError, match="valid figures are 5, 6, 7"):
        figure_function("13")


# ------------------------------------------------------------------------------ the figures
def test_learning_curves_give_the_mean_and_std_over_seeds(curve_runs, tmp_path):
    paths = draw_figure("10", find_run_dirs([curve_runs]), tmp_path / "out")
    assert {k: p.name for k, p in paths.items()} == {
        "png": "fig10.png",
        "csv": "fig10.csv",
        "md": "fig10.md",
    }
    assert paths["png"].read_bytes()[:8] == PNG
    rows = read_csv(paths["csv"])

    def points(label, phase):
        return [r for r in rows if r["label"] == label and r["phase"] == phase]

    # Phases apart: RAMCO's warm-up, control and PPO-update points are separate series.
    for phase, m, s in (("warmup", 20.0, 10.0), ("control", 2.0, 1.0), ("update", -200.0, 100.0)):
        pts = points("RAMCO (ppo)", phase)
        assert pts, phase
        assert {(num(p["mean"]), num(p["std"]), int(p["seeds"])) for p in pts} == {(m, s, 3)}
    assert {(num(p["mean"]), num(p["std"])) for p in points("PETS", "control")} == {(6.0, 3.0)}
    assert {num(p["mean"]) for p in points("PETS", "warmup")} == {0.0}
    # Each control point's bin holds episodes of every seed (100-step bins here).
    assert sum(int(p["episodes"]) for p in points("RAMCO (ppo)", "control")) == 18
    # Baseline controllers: per-run mean of random is k + 1 -> 2 ± 1 over seeds (the same
    # seed measured by two runs counts once).
    (random,) = [r for r in rows if r["phase"] == "eval" and r["label"] == "random"]
    assert (num(random["mean"]), num(random["std"]), int(random["seeds"])) == (2.0, 1.0, 3)
    (oracle,) = [r for r in rows if r["phase"] == "eval" and r["label"] == "oracle"]
    assert (num(oracle["mean"]), num(oracle["std"])) == (51.0, 1.0)
    md = paths["md"].read_text()
    assert "| RAMCO (ppo) | control | 3 | 18 |" in md and "2.000 ± 1.000" in md
    assert "RAMCO warm-up: RAMCO (ppo): 400 steps." in md


def test_learning_curves_add_a_zoom_panel_when_the_top_is_crowded(
    curve_runs, tmp_path, monkeypatch
):
    """Values closer than the axis resolves get a second panel (Eidos-10: 61.9-62.9 on 0-63)."""
    from PIL import Image

    from torchrl_ramco.figures import curves

    rows = [{"label": a, "phase": "control", "step": 10, "mean": m}
            for a, m in (("A", 62.5), ("B", 62.9), ("C", 0.0))]  # fmt: skip
    assert curves.zoom_band(rows, {"oracle": {"mean": 62.7}}) == (62.3, 63.1)
    assert curves.zoom_band(rows, {"oracle": {"mean": 30.0}}) == (62.3, 63.1)  # 30: not top
    assert curves.zoom_band(rows[1:], {"oracle": {"mean": 40.0}}) is None  # B alone at the top
    dirs = find_run_dirs([curve_runs])
    plain = Image.open(draw_figure("10", dirs, tmp_path / "a")["png"]).size
    monkeypatch.setattr(curves, "zoom_band", lambda rows, controllers: (1.0, 3.0))
    zoomed = Image.open(draw_figure("10", dirs, tmp_path / "b")["png"]).size
    assert zoomed[1] > 1.4 * plain[1]


def test_final_returns_after_ramco_warmup_with_seed_statistics(tmp_path):
    root = tmp_path / "runs"
    for k in range(3):
        # RAMCO (random): warm-up until 300 steps, then control returns 10 + k.
        write_run(
            root / f"ramco_{k}",
            "ramco",
            k,
            [("warmup", -1, -50.0)] * 3 + [("control", 0, 10.0 + k)] * 4,
            details=ramco_details(),
        )
        # SAC: episodes up to 300 steps return 100 (dropped: before RAMCO's warm-up end),
        # after it k and k + 2 (seed mean k + 1, within-seed std sqrt(2)).
        write_run(
            root / f"sac_{k}",
            "sac",
            k,
            [
                ("warmup", -1, 100.0),
                ("train", 0, 100.0),
                ("train", 0, 100.0),
                ("train", 1, float(k)),
                ("train", 1, k + 2.0),
            ],
            details={"env_label": "Eidos-10"},
        )
    paths = draw_figure("9", find_run_dirs([root]), tmp_path / "out")
    assert paths["png"].read_bytes()[:8] == PNG
    rows = {r["label"]: r for r in read_csv(paths["csv"])}
    assert set(rows) == {"RAMCO (random)", "SAC"}
    sac = rows["SAC"]
    assert (int(sac["after_steps"]), int(sac["episodes"]), int(sac["seeds"])) == (300, 6, 3)
    assert (num(sac["mean"]), num(sac["std"])) == (2.0, 1.0)
    assert num(sac["within_seed_std"]) == pytest.approx(math.sqrt(2.0))
    assert (num(sac["min"]), num(sac["max"])) == (0.0, 4.0)
    ramco = rows["RAMCO (random)"]
    assert (num(ramco["mean"]), num(ramco["std"]), int(ramco["episodes"])) == (11.0, 1.0, 12)
    assert num(ramco["within_seed_std"]) == 0.0


def test_final_returns_keep_ppo_update_episodes_apart(curve_runs, tmp_path):
    paths = draw_figure("9", find_run_dirs([curve_runs]), tmp_path / "out")
    rows = {r["label"]: r for r in read_csv(paths["csv"])}
    assert rows["RAMCO (ppo)"]["phases"] == "control"
    assert (num(rows["RAMCO (ppo)"]["mean"]), num(rows["RAMCO (ppo)"]["std"])) == (2.0, 1.0)
    update = rows["RAMCO (ppo), PPO update"]
    assert (update["phases"], num(update["mean"]), int(update["episodes"])) == ("update", -200.0, 9)


@pytest.fixture
def alpha_runs(tmp_path):
    """RAMCO at alpha 0.05 and 1.0, 3 seeds each; random controller returns 0 and 10.

    alpha 0.05, seed k: control returns [k, k + 1, k + 2, k + 3] (seed means 1.5, 2.5, 3.5).
    alpha 1.0, seed k: [10 k - 6, 10 k, 10 k, 10 k] (seed means 10 k - 1.5; seed 0 returns
    -6, below the random controller's 5th percentile 0: 1 catastrophe in 12 episodes).
    """
    root = tmp_path / "alpha"
    for alpha in (0.05, 1.0):
        for k in range(3):
            if alpha == 0.05:
                control = [k + i for i in range(4)]
            else:
                control = [10.0 * k - 6.0] + [10.0 * k] * 3
            training = [("warmup", -1, 0.0)] * 2 + [
                ("control", i // 2, float(r)) for i, r in enumerate(control)
            ]
            write_run(
                root / f"a{alpha}_s{k}",
                "ramco",
                k,
                training,
                evals={"random": [0.0, 10.0]},
                details=ramco_details(alpha=alpha),
            )
    return root


def test_alpha_study_numbers(alpha_runs, tmp_path):
    paths = draw_figure("alpha", find_run_dirs([alpha_runs]), tmp_path / "out")
    assert paths["png"].read_bytes()[:8] == PNG
    rows = {float(r["alpha"]): r for r in read_csv(paths["csv"])}
    low, high = rows[0.05], rows[1.0]
    assert (int(low["runs"]), int(low["seeds"]), int(low["episodes"])) == (3, 3, 12)
    assert (num(low["mean"]), num(low["seed_std"])) == (2.5, 1.0)
    assert num(low["cvar"]) == 0.5  # worst ceil(1.2) = 2 of 0,1,1,2,2,2,3,3,3,4,4,5: 0 and 1
    assert num(low["catastrophic"]) == 0.0
    assert (num(high["mean"]), num(high["seed_std"])) == (8.5, 10.0)
    assert num(high["cvar"]) == -3.0  # worst 2: -6 and 0
    assert num(high["catastrophic"]) == pytest.approx(1 / 12)
    assert (num(high["random_threshold"]), int(high["random_episodes"])) == (0.0, 12)
    for row in (low, high):
        for name in ("mean", "seed_std", "cvar", "catastrophic"):
            assert num(row[f"{name}_low"]) <= num(row[name]) <= num(row[f"{name}_high"]), name
    # Reproducible: the same folders give the same table, bit for bit.
    again = draw_figure("alpha", find_run_dirs([alpha_runs]), tmp_path / "again")
    assert again["csv"].read_text() == paths["csv"].read_text()
    md = paths["md"].read_text()
    config = "RAMCO (random): dropout model, gaussian_cvar, H=10"
    assert f"| Eidos-10 | {config} | 1 | 3 | 3 | 12 | 8.500 [" in md
    # These runs record no hazard entries: both rows say so instead of claiming 0 entries.
    assert md.count("| no hazard or flip info |") == 2


def test_alpha_study_keeps_planner_configurations_apart(alpha_runs, tmp_path):
    # The same alpha with another warm-up (or horizon) is another row, never merged.
    write_run(
        alpha_runs / "ppo",
        "ramco",
        0,
        [("control", 0, 100.0)],
        details=ramco_details(warmup="ppo", alpha=0.05),
    )
    write_run(
        alpha_runs / "h1",
        "ramco",
        0,
        [("control", 0, -100.0)],
        details=ramco_details(alpha=0.05, horizon=1),
    )
    paths = draw_figure("alpha", find_run_dirs([alpha_runs]), tmp_path / "out")
    rows = [(r["config"], float(r["alpha"]), num(r["mean"])) for r in read_csv(paths["csv"])]
    assert rows == [
        ("RAMCO (random): dropout model, gaussian_cvar, H=1", 0.05, -100.0),
        ("RAMCO (random): dropout model, gaussian_cvar, H=10", 0.05, 2.5),
        ("RAMCO (random): dropout model, gaussian_cvar, H=10", 1.0, 8.5),
        ("RAMCO (ppo): dropout model, gaussian_cvar, H=10", 0.05, 100.0),
    ]


def test_alpha_study_counts_hazard_entries(tmp_path):
    root = tmp_path / "hazard"
    for k in range(2):
        # Returns well above the random threshold: only the hazard makes a catastrophe.
        training = [("control", 0, 50.0, float(h)) for h in (0, 3, 0, 0)]
        write_run(
            root / f"s{k}",
            "ramco",
            k,
            training,
            evals={"random": [0.0]},
            details=ramco_details(alpha=0.2, label="Eidos-10 hazard"),
        )
    paths = draw_figure("alpha", find_run_dirs([root]), tmp_path / "out")
    (row,) = read_csv(paths["csv"])
    assert (num(row["catastrophic"]), num(row["hazard_fraction"])) == (0.25, 0.25)
    assert int(row["hazard_episodes"]) == 8


def test_alpha_study_takes_pets_runs_and_counts_flips(tmp_path):
    # PETS' runs carry the same details: their own rows beside RAMCO's; an AntX episode that
    # flipped (flip_steps > 0, no hazard column value) is catastrophic too.
    root = tmp_path / "pets"
    for k in range(2):
        write_run(root / f"pets_mean_{k}", "pets", k,
                  [("control", 0, 50.0, math.nan, float(f)) for f in (0, 0, 2, 0)],
                  evals={"random": [0.0]},
                  details=ramco_details(alpha=1.0, world_model="ensemble", risk="mean",
                                        label="AntX"))  # fmt: skip
        write_run(root / f"ramco_{k}", "ramco", k,
                  [("control", 0, 60.0, math.nan, 0.0)] * 4, evals={"random": [0.0]},
                  details=ramco_details(alpha=0.05, label="AntX"))  # fmt: skip
    paths = draw_figure("alpha", find_run_dirs([root]), tmp_path / "out")
    rows = {r["config"]: r for r in read_csv(paths["csv"])}
    pets = rows["PETS: ensemble model, mean, H=10"]
    assert (float(pets["alpha"]), num(pets["catastrophic"]), int(pets["seeds"])) == (1.0, 0.25, 2)
    ramco = rows["RAMCO (random): dropout model, gaussian_cvar, H=10"]
    assert (num(ramco["catastrophic"]), num(ramco["mean"])) == (0.0, 60.0)
    assert "| 0.250 of 8 |" in paths["md"].read_text()  # entered hazard / flipped


def test_ablation_rows(tmp_path):
    root = tmp_path / "ablation"
    for world_model, base in (("dropout", 10.0), ("ensemble", 20.0)):
        for k in range(3):
            # Iteration 0 returns base, iteration 1 base + 2 + k: all 4 episodes' seed mean
            # base + 1 + k / 2, last iteration's base + 2 + k.
            training = (
                [("warmup", -1, 0.0)]
                + [("control", 0, base)] * 2
                + [("control", 1, base + 2 + k)] * 2
            )
            write_run(
                root / f"{world_model}_{k}",
                "ramco",
                k,
                training,
                evals={"random": [float(k)], "untrained": [base - 5 + k]},
                details=ramco_details(world_model=world_model, risk="mean"),
            )
    paths = draw_figure("ablation", find_run_dirs([root]), tmp_path / "out")
    assert paths["png"].read_bytes()[:8] == PNG
    rows = {r["row"]: r for r in read_csv(paths["csv"])}
    dropout = rows["RAMCO (random): dropout model, mean, H=10"]
    assert (num(dropout["mean"]), num(dropout["std"])) == (11.5, 0.5)
    assert (num(dropout["last_mean"]), num(dropout["last_std"])) == (13.0, 1.0)
    assert (dropout["last_iteration"], int(dropout["last_episodes"])) == ("1", 6)
    untrained = rows["RAMCO (random): ensemble model, mean, H=10: planner on the untrained model"]
    assert (num(untrained["mean"]), num(untrained["std"])) == (16.0, 1.0)
    # random: one row for the env, each seed once although 2 runs measured it.
    random = rows["random: random actions"]
    assert (num(random["mean"]), num(random["std"]), int(random["seeds"])) == (1.0, 1.0, 3)


def test_every_owned_figure_writes_png_csv_md(curve_runs, tmp_path):
    for figure in ("8", "9", "10", "11", "12", "alpha", "ablation"):
        paths = draw_figure(
            figure, find_run_dirs([curve_runs]), tmp_path / figure, title=f"figure {figure}"
        )
        assert sorted(paths) == ["csv", "md", "png"]
        assert paths["png"].read_bytes()[:8] == PNG
        assert read_csv(paths["csv"]), figure
        assert paths["md"].read_text().startswith(f"# figure {figure}\n")


def test_alpha_study_refuses_runs_without_alpha(tmp_path):
    write_run(tmp_path / "sac", "sac", 0, [("train", 0, 1.0)])
    with pytest.raises(ValueError, match="alpha study needs"):
        draw_figure("alpha", find_run_dirs([tmp_path]), tmp_path / "out")


# ------------------------------------------------------------------------------ the CLI
def cli(*args):
    return run_recipe(ROOT / "recipes" / "figures.py", args, ROOT, check=False)


def test_cli_draws_from_folders_end_to_end(curve_runs, tmp_path):
    out = tmp_path / "figs"
    proc = cli(curve_runs, "--figure", "11", "--out", out, "--title", "my title")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("# my title\n")
    assert "| PETS | control | 3 | 27 |" in proc.stdout and "6.000 ± 3.000" in proc.stdout
    assert f"png: {out / 'fig11.png'}" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["fig11.csv", "fig11.md", "fig11.png"]
    rows = [
        r
        for r in read_csv(out / "fig11.csv")
        if r["label"] == "RAMCO (ppo)" and r["phase"] == "control"
    ]
    assert {(num(r["mean"]), num(r["std"])) for r in rows} == {(2.0, 1.0)}


def test_cli_errors_exit_2(curve_runs, tmp_path, capsys):
    from torchrl_ramco_recipes.figures import main

    def error(*args):
        code = main([str(a) for a in args])
        return code, capsys.readouterr().err

    empty = tmp_path / "empty"
    empty.mkdir()
    code, err = error(empty, "--figure", "8", "--out", tmp_path / "o")
    assert code == 2 and "no run folder (a folder holding results.json) under" in err
    code, err = error(curve_runs, "--figure", "13", "--out", tmp_path / "o")
    assert code == 2 and "unknown figure '13'; valid figures: 5, 6, 7, 8" in err
    code, err = error(tmp_path / "nowhere", "--figure", "8", "--out", tmp_path / "o")
    assert code == 2 and "nowhere: no such folder" in err
    (curve_runs / "pets_1" / "episodes.csv").unlink()
    code, err = error(curve_runs, "--figure", "8", "--out", tmp_path / "o")
    assert code == 2 and "pets_1: no episodes.csv" in err
    assert not (tmp_path / "o").exists()
    # Runs the figure cannot use: exit 1, with the reason.
    write_run(tmp_path / "sac", "sac", 0, [("train", 0, 1.0)])
    code, err = error(tmp_path / "sac", "--figure", "alpha", "--out", tmp_path / "o")
    assert code == 1 and "alpha study needs" in err


def test_planner_controllers_come_from_the_ramco_runs(tmp_path):
    """PETS' oracle is its CEM on the true dynamics, not RAMCO's planner: kept out of the lines."""
    from torchrl_ramco.figures.controllers import controller_means

    runs = []
    for k in range(2):
        runs.append(write_run(tmp_path / f"ramco_{k}", "ramco", k, [("control", 0, 1.0)],
                              evals={"random": [0.0], "oracle": [60.0 + k]},
                              details=ramco_details(warmup="random")))  # fmt: skip
        runs.append(write_run(tmp_path / f"pets_{k}", "pets", k, [("control", 0, 1.0)],
                              evals={"random": [2.0], "oracle": [30.0]},
                              details={"env_label": "Eidos-10"}))  # fmt: skip
    means = controller_means([load_run(r) for r in runs])
    assert means["oracle"]["mean"] == pytest.approx(60.5) and means["oracle"]["runs"] == 2
    assert means["random"]["mean"] == pytest.approx(1.0) and means["random"]["runs"] == 4
    # Without a RAMCO run, every run's own planner counts.
    pets_only = controller_means([load_run(r) for r in runs if "pets" in r.name])
    assert pets_only["oracle"]["mean"] == pytest.approx(30.0)


def test_alpha_study_draws_an_estimate_outside_its_interval(tmp_path):
    """Equal seed means (std over seeds 0) with spread inside the seeds: the bootstrap's
    episode resampling puts the std's interval above 0, and the figure still draws (its error
    bar is clipped at the estimate)."""
    for k in range(4):
        control = [("control", i // 2, r) for i, r in enumerate([0.0, 10.0, 0.0, 10.0])]
        write_run(tmp_path / f"s{k}", "ramco", k, [("warmup", -1, 0.0), *control],
                  evals={"random": [0.0, 1.0]}, details=ramco_details())  # fmt: skip
    paths = figure_function(FIGURES["alpha"])(find_run_dirs([tmp_path]), tmp_path / "out")
    rows = read_csv(paths["csv"])
    assert num(rows[0]["seed_std"]) == pytest.approx(0.0)
    assert num(rows[0]["seed_std_low"]) > 0.0
    assert paths["png"].stat().st_size > 0
