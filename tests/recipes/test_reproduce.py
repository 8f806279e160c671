"""recipes/reproduce.py: the plans, the skip / resume logic and its command line (no runs here).

The end-to-end smoke runs of every figure are in tests/recipes/test_reproduce_smoke.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from support.recipe_runs import run_recipe

from torchrl_ramco_recipes import reproduce

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("scale", reproduce.SCALES)
@pytest.mark.parametrize("figure", reproduce.FIGURE_NAMES)
def test_every_figure_has_a_plan_at_every_scale(figure, scale):
    groups = reproduce.plan(figure, scale)
    assert groups
    for group in groups:
        assert group.recipe in ("ramco", "baselines", "model_study")
        assert (REPO / "recipes" / f"{group.recipe}.py").is_file() or group.recipe == "model_study"
        jobs = group.jobs()
        assert jobs and len(set(jobs)) == len(jobs)
        for job in jobs:
            assert any(o.startswith("seed=") for o in job), job


def test_seeds_per_scale_as_the_issue_asks():
    """3 seeds at quick (the paper's trials), 5 for the alpha study, >= 20 control episodes."""
    groups = reproduce.plan("10", "quick")
    seeds = {o for g in groups for job in g.jobs() for o in job if o.startswith("seed=")}
    assert seeds == {"seed=0", "seed=1", "seed=2"}
    labels = {o for job in groups[0].jobs() for o in job if o.startswith("warmup=")}
    assert labels == {"warmup=random", "warmup=sac", "warmup=ppo"}
    algos = {o for g in groups for job in g.jobs() for o in job if o.startswith("algo=")}
    assert algos == {f"algo={a}" for a in ("pets", "mbmf", "mbpo", "sac", "ddpg", "ppo")}
    alpha = reproduce.plan("alpha", "quick")
    assert [g.name for g in alpha] == ["alpha_antx", "alpha_eidos", "alpha_eidos_hazard"]
    for group in alpha:
        jobs = group.jobs()
        assert len(jobs) == 4 * 5
        assert "trainer.num_iterations=10" in group.fixed  # C = 2: 20 controlled episodes


def test_figures_share_their_runs():
    """Fig. 9 reads Fig. 8's runs; Figs 6 and 7 the random warm-ups of Fig. 5's."""
    assert reproduce.plan("9", "quick") == reproduce.plan("8", "quick")
    fig5 = {(g.name, j) for g in reproduce.plan("5", "quick") for j in g.jobs()}
    fig7 = {(g.name, j) for g in reproduce.plan("7", "quick") for j in g.jobs()}
    assert fig7 < fig5


def test_split_values_keeps_lists():
    assert reproduce._split_values("a,[b,c],d") == ["a", "[b,c]", "d"]


def _fake_job(sweep_dir: Path, name: str, overrides, finished: bool) -> Path:
    folder = sweep_dir / name
    (folder / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(list(overrides)), folder / ".hydra" / "overrides.yaml")
    if finished:
        (folder / "results.json").write_text(json.dumps({"wall_s": 10.0, "real_steps": 100}))
    return folder


def _group():
    return reproduce.RunGroup(
        "g", "ramco", ("env=eidos",), ("warmup=random,sac", "seed=0,1"), steps_per_run=100
    )


def test_finished_jobs_are_skipped_and_started_ones_resumed(tmp_path):
    group = _group()
    sweep = tmp_path / "quick" / "g"
    # Hydra's own overrides.yaml lists the flags too; they do not name the job.
    _fake_job(sweep, "a", ["env=eidos", "warmup=random", "seed=0", "resume=true"], True)
    _fake_job(sweep, "b", ["env=eidos", "warmup=random", "seed=1"], False)
    state = reproduce.group_state(group, tmp_path, "quick", ())
    assert len(state.finished) == 1 and len(state.pending) == 3
    assert [f.name for f in state.started] == ["b"]
    commands = reproduce.launch_commands(state, "local", 2, ())
    # One multirun per combination of the other values with pending seeds, resume=true.
    swept = sorted(tuple(o for o in c if o.startswith(("warmup=", "seed="))) for c in commands)
    assert swept == [("warmup=random", "seed=1"), ("warmup=sac", "seed=0,1")]
    for command in commands:
        assert "resume=true" in command and "-m" in command
        assert f"hydra.sweep.dir={sweep}" in command
        assert "hydra.launcher.n_jobs=2" in command


def test_a_fresh_group_is_one_multirun_and_slurm_has_no_n_jobs(tmp_path):
    state = reproduce.group_state(_group(), tmp_path, "quick", ())
    (command,) = reproduce.launch_commands(state, "slurm", 2, ("world_model.dtype=float64",))
    assert "warmup=random,sac" in command and "seed=0,1" in command
    assert "hydra/launcher=slurm" in command
    assert not any(c.startswith("hydra.launcher.n_jobs") for c in command)
    assert command[-1] == "world_model.dtype=float64"


def test_extra_overrides_name_other_runs(tmp_path):
    """A run with world_model.dtype=float64 is not the float32 run of the same job."""
    group = _group()
    sweep = tmp_path / "quick" / "g"
    for k, (w, s) in enumerate([("random", 0), ("random", 1), ("sac", 0), ("sac", 1)]):
        _fake_job(sweep, str(k), ["env=eidos", f"warmup={w}", f"seed={s}"], True)
    assert not reproduce.group_state(group, tmp_path, "quick", ()).pending
    other = reproduce.group_state(group, tmp_path, "quick", ("world_model.dtype=float64",))
    assert len(other.pending) == 4


def test_a_finished_sweep_starts_no_new_run(tmp_path, monkeypatch, capsys):
    """Rerunning reproduce.py on a finished sweep launches nothing (the issue's check)."""
    calls = []
    monkeypatch.setattr(reproduce.subprocess, "call", lambda *a, **k: calls.append(a) or 0)
    for group in reproduce.plan("ablation", "smoke"):
        sweep = tmp_path / "smoke" / group.name
        for k, job in enumerate(group.jobs()):
            _fake_job(sweep, str(k), job, True)
    code = reproduce.run(["figure=ablation", "scale=smoke", f"root={tmp_path}", "draw=false"])
    assert code == 0 and calls == []
    out = capsys.readouterr().out
    assert "none launched" in out and "0.00 CPU hours" in out
    # Unfinished: it launches (and says so).
    (next((tmp_path / "smoke").glob("ablation_eidos_h1/0")) / "results.json").unlink()
    code = reproduce.run(["figure=ablation", "scale=smoke", f"root={tmp_path}", "draw=false"])
    assert code == 0 and len(calls) == 1
    assert "seed=0" in calls[0][0]


def test_estimate_uses_measured_rates(tmp_path):
    group = _group()
    sweep = tmp_path / "quick" / "g"
    _fake_job(sweep, "a", ["env=eidos", "warmup=random", "seed=0"], True)  # 0.1 s per step
    state = reproduce.group_state(group, tmp_path, "quick", ())
    (row,) = reproduce.estimate([state], "quick", tmp_path)
    assert row["source"] == "measured" and row["s_per_step"] == pytest.approx(0.1)
    assert row["cpu_hours"] == pytest.approx(3 * 100 * 0.1 / 3600)


def test_estimate_counts_each_pending_job_at_its_configurations_rate(tmp_path):
    """PETS and MBMF share a group at different speeds: a pending PETS seed costs a PETS run."""
    group = _group()  # warmup=random,sac x seed=0,1: 4 jobs of 100 steps
    sweep = tmp_path / "quick" / "g"
    _fake_job(sweep, "a", ["env=eidos", "warmup=random", "seed=0"], True)  # 0.1 s per step
    slow = _fake_job(sweep, "b", ["env=eidos", "warmup=sac", "seed=0"], True)
    (slow / "results.json").write_text(json.dumps({"wall_s": 50.0, "real_steps": 100}))
    state = reproduce.group_state(group, tmp_path, "quick", ())
    (row,) = reproduce.estimate([state], "quick", tmp_path)
    # random seed 1 takes 10 s, sac seed 1 50 s (the group's mean rate would say 30 s each)
    assert row["cpu_hours"] == pytest.approx((10 + 50) / 3600)
    assert row["s_per_step"] == pytest.approx(0.3) and row["source"] == "measured"
    # A configuration's wall time counts, not its steps (a PPO warm-up adds update steps).
    (slow / "results.json").write_text(json.dumps({"wall_s": 50.0, "real_steps": 150}))
    state = reproduce.group_state(group, tmp_path, "quick", ())
    (row,) = reproduce.estimate([state], "quick", tmp_path)
    assert row["cpu_hours"] == pytest.approx((10 + 50) / 3600)
    (slow / "results.json").unlink()  # no finished sac seed: the group's rate
    state = reproduce.group_state(group, tmp_path, "quick", ())
    (row,) = reproduce.estimate([state], "quick", tmp_path)
    assert row["cpu_hours"] == pytest.approx(3 * 100 * 0.1 / 3600)


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "figure=... is required"),
        (["figure=13"], "figure='13'"),
        (["figure=10", "scale=huge"], "scale='huge'"),
        (["figure=10", "launcher=pbs"], "launcher='pbs'"),
        (["figure=10", "jobs=0"], "jobs='0'"),
        (["figure=10", "10"], "arguments are key=value"),
    ],
)
def test_bad_arguments_exit_2(args, message):
    result = run_recipe(REPO / "recipes" / "reproduce.py", args, REPO, check=False)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr


def test_dry_run_prints_the_plan_and_launches_nothing(tmp_path):
    result = run_recipe(REPO / "recipes" / "reproduce.py",
                        ["figure=10", "scale=paper", f"root={tmp_path}", "dry_run=true"],
                        REPO, check=False)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "CPU hours" in result.stdout and "experiment=paper_eidos10" in result.stdout
    assert "total_frames=80000" in result.stdout
    assert not (tmp_path / "paper").exists()


def test_only_launches_the_named_groups(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(reproduce.subprocess, "call", lambda *a, **k: calls.append(a) or 0)
    args = ["figure=alpha", "scale=smoke", f"root={tmp_path}", "draw=false"]
    assert reproduce.run([*args, "only=alpha_eidos_hazard"]) == 0
    assert len(calls) == 1 and "env=eidos_hazard" in calls[0][0]
    assert reproduce.run([*args, "only=nope"]) == 2
    assert "['nope'] not among this figure's groups" in capsys.readouterr().err


def test_a_partial_launch_draws_under_its_own_stem(tmp_path):
    """``only=`` with other groups pending never overwrites the whole figure's files."""
    groups = reproduce.plan("5", "smoke")
    for k, job in enumerate(groups[0].jobs()):
        _fake_job(tmp_path / "smoke" / groups[0].name, str(k), job, True)
    states = [reproduce.group_state(g, tmp_path, "smoke", ()) for g in groups]
    folders, stem = reproduce.drawing_plan("5", states, [groups[0].name])
    assert stem == f"fig5_{groups[0].name}" and len(folders) == len(groups[0].jobs())
    with pytest.raises(reproduce.UsageError, match="not finished"):
        reproduce.drawing_plan("5", states)  # the whole figure: the other groups are missing
    for group in groups[1:]:
        for k, job in enumerate(group.jobs()):
            _fake_job(tmp_path / "smoke" / group.name, str(k), job, True)
    states = [reproduce.group_state(g, tmp_path, "smoke", ()) for g in groups]
    folders, stem = reproduce.drawing_plan("5", states, [groups[0].name])
    assert stem == "fig5" and len(folders) == sum(len(g.jobs()) for g in groups)


def test_paper_estimate_falls_back_on_the_quick_runs_of_the_same_group(tmp_path):
    """At paper scale a quick rate is a lower bound: the larger of it and the prior is used."""
    quick = reproduce.plan("10", "quick")
    group = quick[0]
    paper = reproduce.plan("10", "paper")
    prior = paper[0].seconds_per_step
    folder = _fake_job(tmp_path / "quick" / group.name, "a", group.jobs()[0], True)
    # 10 s over 100 steps (0.1 s per step, below the prior), then over 1 step (10 s, above).
    for steps, rate, source in (
        (100, prior, "prior (quick runs: 0.1)"),
        (1, 10.0, "quick runs (lower bound)"),
    ):
        (folder / "results.json").write_text(json.dumps({"wall_s": 10.0, "real_steps": steps}))
        states = [reproduce.group_state(g, tmp_path, "paper", ()) for g in paper]
        rows = reproduce.estimate(states, "paper", tmp_path, quick)
        assert rows[0]["source"] == source
        assert rows[0]["s_per_step"] == pytest.approx(rate)
        assert rows[0]["cpu_hours"] == pytest.approx(9 * 80000 * rate / 3600)
    assert rows[1]["source"] == "prior"  # no quick run of the model-based group
