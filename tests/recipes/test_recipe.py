"""The Hydra recipe as users run it: subprocesses of ``python recipes/ramco.py ...``."""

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

from torchrl_ramco.results.rows import read_episodes_csv
from torchrl_ramco.results.summary import phase_returns
from torchrl_ramco_recipes import components, controllers, folders, resume, utils

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "ramco.py"

ENVS = "eidos,eidos100,eidos1000,antx"
# Tiny agents so that every warm-up learns within the 200 smoke frames.
WARMUP_OVERRIDES = {
    "random": ["warmup.frames_per_batch=100"],
    "sac": [
        "warmup.init_random_frames=100",
        "warmup.frames_per_batch=100",
        "warmup.batch_size=32",
        "warmup.hidden_sizes=[32,32]",
        "warmup.utd_ratio=0.25",
    ],
    "ppo": ["warmup.frames_per_batch=100", "warmup.minibatch_size=50", "warmup.update_frames=20"],
    "ddpg": [
        "warmup.init_random_frames=100",
        "warmup.frames_per_batch=100",
        "warmup.batch_size=32",
        "warmup.hidden_sizes=[32,32]",
        "warmup.utd_ratio=0.25",
    ],
}


def run(args, cwd, timeout=300, check=True):
    return run_recipe(RECIPE, args, cwd, timeout, check)


def _without_wall(rows):
    # Wall seconds differ between two runs of the same command; every other column is equal.
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.parametrize("warmup", ["random", "sac", "ppo", "ddpg"])
def test_every_env_with_every_warmup(tmp_path, warmup):
    sweep = tmp_path / "sweep"
    run(
        [
            "-m",
            "hydra/launcher=basic",
            f"hydra.sweep.dir={sweep}",
            "experiment=smoke",
            f"env={ENVS}",
            f"warmup={warmup}",
            "logger=csv",
            *WARMUP_OVERRIDES[warmup],
        ],
        tmp_path,
    )
    folders = sorted(p.parent for p in sweep.glob("*/results.json"))
    assert len(folders) == 4, folders
    for folder in folders:
        res = results(folder)
        extra = 20 if warmup == "ppo" else 0  # PPO's own update frames join D
        assert res["real_steps"] == 200 + 20 + extra
        control = phase_returns(res, "control")
        assert len(control) == 1 and math.isfinite(control[0])
        assert math.isfinite(res["eval"]["random"]["return_mean"])
        # The env's default baselines, one smoke episode each; Eidos has no position.
        antx = res["env"] == "antx"
        names = (
            ["random", "zero"] if antx else ["random", "zero", "greedy_h1", "oracle", "untrained"]
        )
        assert list(res["eval"]) == names and res["seed"] == 0
        assert res["algorithm"] == "ramco" and res["details"]["warmup"] == warmup
        rows = episodes(folder)
        assert [r["algorithm"] for r in rows if r["phase"] == "eval"] == names
        assert {r["algorithm"] for r in rows if r["phase"] != "eval"} == {"ramco"}
        assert [r["phase"] for r in rows].count("control") == 1
        assert {(r["env"], r["seed"]) for r in rows} == {(res["env"], "0")}
        # The typed reader gives the same rows, and the summary's returns are theirs.
        typed = read_episodes_csv(folder / "episodes.csv")
        assert res["returns"] == [r["return"] for r in typed if r["phase"] != "eval"]
        assert all(r["forward_m"] != "" for r in rows if r["phase"] != "warmup") == antx
        assert all(r["forward_m"] == "" for r in rows) == (not antx)
        for plot in ("learning_curve.png", "return_histogram.png", "multi_step_error.png"):
            assert (folder / plot).stat().st_size > 0
        scalars = next(folder.glob("RAMCO_*/scalars"))
        assert (scalars / "rollout" / "episode_return.csv").is_file()
        assert (scalars / "planner" / "ms_per_step.csv").is_file()
        assert (scalars / "validation" / "mse_norm_h1.csv").is_file()


def test_default_folder_and_summary_table(tmp_path):
    proc = run(["experiment=smoke", "logger=wandb"], tmp_path)
    folder = tmp_path / "outputs" / "experiment=smoke,logger=wandb"
    for name in ("random", "zero", "greedy_h1", "oracle"):
        assert f"| {name} (baseline) |" in proc.stdout
    # The demo says what it shows: the same planner on the untrained model is a row, and the
    # verdict says what the learned model adds over it.
    assert "| planner on the untrained model (baseline) |" in proc.stdout
    assert "| RAMCO iteration 0 |" in proc.stdout
    res = results(folder)
    best = max(("random", "zero", "greedy_h1"), key=lambda n: res["eval"][n]["return_mean"])
    assert f"verdict: RAMCO (last iteration) vs best trivial controller ({best}): " in proc.stdout
    untrained = res["eval"]["untrained"]["return_mean"]
    last = res["details"]["iterations"][-1]["return_mean"]
    assert f"the same planner on the untrained model: {untrained:.1f}" in proc.stdout
    assert f"({last - untrained:+.1f})" in proc.stdout
    assert res["details"]["env_label"] == "Eidos-10"
    assert res["details"]["world_model"] == "dropout"
    assert res["details"]["risk_measure"] == "gaussian_cvar"
    assert (folder / "results.json").is_file()
    assert list((folder / "wandb").glob("offline-run-*"))  # wandb stayed offline
    # ramco.log holds the run's log lines, with time and source (the console has them plain).
    log = (folder / "ramco.log").read_text()
    assert f"[ramco][INFO] - run folder: {folder}" in log
    assert "[torchrl_ramco.trainers.ramco][INFO] - baseline oracle: return " in log
    assert "[torchrl_ramco.trainers.ramco][INFO] - warm-up: 200 real transitions" in log
    assert "[torchrl_ramco.trainers.ramco][INFO] - iteration 1/1: return " in log
    curve = folder / "learning_curve.png"  # printed last: the one thing to open
    assert "| RAMCO iteration 0 |" in log
    assert log.rstrip().endswith(f"run folder: {folder}\nlearning curve: {curve}")
    assert "iteration 1/1: return " in proc.stdout and "[INFO]" not in proc.stdout


def test_joblib_multirun_and_sweep_collection(tmp_path):
    # Two jobs in parallel (the default launcher: joblib, n_jobs=2): the sweep over
    # planner.alpha, at the paper's alpha and risk-neutral (alpha = 1); folders named by it.
    sweep = tmp_path / "sweep"
    run(
        [
            "-m",
            f"hydra.sweep.dir={sweep}",
            "experiment=smoke",
            "logger=none",
            "planner.alpha=0.05,1.0",
        ],
        tmp_path,
    )
    names = sorted(p.parent.name for p in sweep.glob("*/results.json"))
    assert names == [
        "experiment=smoke,logger=none,planner.alpha=0.05",
        "experiment=smoke,logger=none,planner.alpha=1.0",
    ]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "collect_sweep.py"), str(sweep)],
        capture_output=True,
        text=True,
        timeout=120,
        env=recipe_env(),
        check=True,
    )
    rows = json.loads((sweep / "sweep_results.json").read_text())
    assert [r["alpha"] for r in rows] == [0.05, 1.0]
    assert (sweep / "sweep_results.png").stat().st_size > 0
    assert "| 0.05 | 2 | 1 | 1 |" in proc.stdout


def test_submitit_local_launcher(tmp_path):
    sweep = tmp_path / "sweep"
    run(
        [
            "-m",
            "hydra/launcher=submitit_local",
            f"hydra.sweep.dir={sweep}",
            "experiment=smoke",
            "logger=none",
            "hydra.launcher.timeout_min=10",
        ],
        tmp_path,
    )
    assert len(list(sweep.glob("*/results.json"))) == 1


def _compose(overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=True)


def test_slurm_launcher_config_composes():
    cfg = _compose(["hydra/launcher=slurm"])
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert cfg.hydra.launcher.cpus_per_task == 8


@pytest.mark.parametrize(
    "preset", ["paper_antx", "paper_eidos10", "paper_eidos100", "paper_eidos1000"]
)
def test_paper_presets_compose_and_build(preset):
    cfg = _compose([f"experiment={preset}"])
    arguments = _check(cfg)
    assert cfg.planner.num_candidates == 500 and cfg.world_model.hidden_sizes == [500, 500]
    assert arguments.settings.num_iterations == cfg.trainer.num_iterations


def test_model_env_termination_fn_by_name():
    # A planning prior named in the config: AntX's imagined particles end at a flip.
    from torchrl_ramco.envs.antx import antx_flip_termination

    cfg = _compose(["env=antx", "world_model.model_env.termination_fn=antx_flip"])
    model_env = _check(cfg).components["planner"].env
    assert model_env.termination_fn is antx_flip_termination
    assert _check(_compose(["env=antx"])).components["planner"].env.termination_fn is None


def _check(cfg):
    """What the recipe does before it writes anything: check_config, then build everything."""
    utils.check_config(cfg)
    return components.build_components(cfg)


@pytest.mark.parametrize(
    "override, key",
    [
        # alpha is the risk measure's (conf/planner/cvar.yaml interpolates planner.alpha)
        ("planner.alpha=0", r"planner.risk_measure: alpha must be a float in \(0, 1\]"),
        ("planner.alpha=1.5", r"planner.risk_measure: alpha must be a float in \(0, 1\]"),
        ("planner.planning_horizon=0", "planner.planning_horizon must be an int >= 1"),
        ("planner.num_candidates=0", "planner.num_candidates must be an int >= 1"),
        ("trainer.warmup_frames=0", "trainer.warmup_frames must be an int >= 1"),
        ("trainer.rollouts_per_iteration=0", "trainer.rollouts_per_iteration must be"),
        ("trainer.num_iterations=0", "trainer.num_iterations must be None or an int >= 1"),
        ("trainer.baseline_episodes=-1", "trainer.baseline_episodes must be an int >= 0"),
        ("trainer.max_episode_steps=0", "trainer.max_episode_steps must be None or an int >= 1"),
        ("world_model.fit.epochs=0", "world_model.fit.epochs must be an int >= 1"),
        ("+world_model.fit.epoch=2", r"world_model.fit: unknown keys \['epoch'\]"),
        ("device=banana", "device 'banana' is not usable here"),
        ("device=cuda:0", "device .*cuda.* is not usable here"),
        ("num_threads=0", "num_threads must be None or an int >= 1"),
        ("seed=-1", "seed must be an int >= 0"),
        ("progress=maybe", "progress must be true or false"),
        ("env.name=ant", "env.name: unknown env 'ant': valid choices are 'eidos', 'antx'"),
        ("env.state_dim=0", "env.state_dim must be"),
        ("warmup.name=td3", "warmup.name: unknown warm-up agent 'td3': valid choices are"),
        ("warmup.frames_per_batch=0", "warmup.frames_per_batch must be an int >= 1"),
        ("world_model.dtype=bad", "world_model.dtype must name a torch dtype"),
        (
            "world_model.model_env.termination_fn=nope",
            "world_model.model_env.termination_fn: unknown termination function 'nope'",
        ),
        # inline constructor checks (ArgumentError), not the check_* helpers
        ("world_model.dropout=[0.1,0.1,0.1,0.1]", "world_model.dropout must be one value or"),
        ("env.observation_dim=99", r"env.observation_dim \(99\) must not exceed state_dim"),
        ("logger.backend=tensorboard", "logger.backend must be one of"),
        ("+logger.bad_key=1", r"logger: unknown keys \['bad_key'\] for the csv backend"),
        ("baselines=[random,banana]", "baselines must be null or a list of distinct names"),
        ("baselines=[zero,zero]", "baselines must be null or a list of distinct names"),
    ],
)
def test_invalid_config_names_the_key(override, key):
    # Each value is checked once, by the constructor that takes it (or by check_config when no
    # constructor sees it), before the recipe writes anything.
    if override == "device=cuda:0" and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(utils.ConfigError, match=f"^invalid configuration: .*{key}"):
        _check(_compose([override]))


def test_ppo_with_policy_updates_is_rejected_before_any_work():
    with pytest.raises(utils.ConfigError, match="trainer.policy_updates: num_updates must be None"):
        _check(_compose(["warmup=ppo", "trainer.policy_updates=5"]))
    _check(_compose(["warmup=ppo", "trainer.policy_updates=0"]))
    _check(_compose(["warmup=sac", "trainer.policy_updates=5"]))


def test_constructor_errors_become_config_errors():
    cfg = _compose(["warmup=sac", "warmup.lr=-1"])
    utils.check_config(cfg)  # not a key the config check knows: the constructor names it
    with pytest.raises(utils.ConfigError, match="warmup.lr must be a float > 0, got -1"):
        components.build_components(cfg)


def test_existing_run_folder_is_not_overwritten(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    cfg = _compose([])
    with pytest.raises(utils.ConfigError, match="resume=true .* overwrite=true"):
        resume.resolve_resume(cfg, str(tmp_path))
    with pytest.warns(UserWarning, match="overwrite=true"):
        _, run_dir, state = resume.resolve_resume(_compose(["overwrite=true"]), str(tmp_path))
    assert run_dir == tmp_path and state is None
    _, _, state = resume.resolve_resume(cfg, str(tmp_path / "fresh"))
    assert state is None


def test_constructor_error_fails_before_any_file(tmp_path):
    # Raised by a constructor while every component is built (check_config does not know
    # warmup.lr): exit status 2, one line, and no run file (config, logger folder, checkpoint);
    # the folder Hydra made for the run (.hydra/, ramco.log) is removed again.
    proc = run(["warmup=sac", "warmup.lr=-1", "hydra.run.dir=run"], tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "error: invalid configuration: warmup.lr must be a float > 0, got -1" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_invalid_config_leaves_no_stub_folder(tmp_path):
    # The default folder naming: Hydra created outputs/planner.alpha=2.0/; nothing is left.
    proc = run(["planner.alpha=2.0"], tmp_path, check=False)
    assert proc.returncode == 2
    assert "invalid configuration: planner." in proc.stderr
    assert "alpha must be a float in (0, 1], got 2.0" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_unknown_names_exit_2_with_the_valid_names(tmp_path):
    proc = run(["baselines=[random,banana]", "hydra.run.dir=run"], tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "['random', 'zero', 'greedy_h1', 'oracle', 'untrained']" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = run(["env.name=ant"], tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "env.name: unknown env 'ant': valid choices are 'eidos', 'antx'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_config_error_keeps_a_folder_that_holds_a_run(tmp_path):
    # A run folder with a run in it is never removed, whatever the error.
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"")
    proc = run(["hydra.run.dir=run"], tmp_path, check=False)
    assert proc.returncode == 2 and "already holds a run" in proc.stderr, proc.stderr
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        ".hydra",
        "checkpoint.pt",
        "ramco.log",
    ]


def test_partially_observed_eidos_drops_the_oracle_baselines_unless_named(tmp_path):
    # A POMDP has no oracle: the defaults go without greedy_h1/oracle, naming one exits 2.
    pomdp = ["experiment=smoke", "logger=none", "env.state_dim=6", "env.observation_dim=4"]
    run([*pomdp, "hydra.run.dir=default"], tmp_path)
    # The planner on the untrained model needs no oracle: it stays.
    assert sorted(results(tmp_path / "default")["eval"]) == ["random", "untrained", "zero"]
    proc = run([*pomdp, "baselines=[oracle]", "hydra.run.dir=named"], tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "every state dim observed" in proc.stderr and "Traceback" not in proc.stderr


def test_antx_planner_baselines_are_opt_in(tmp_path):
    # AntX's MuJoCo oracle is off by default (see conf/config.yaml); named, it runs.
    run(
        [
            "experiment=smoke",
            "env=antx",
            "logger=none",
            "baselines=[zero,greedy_h1,oracle]",
            "hydra.run.dir=run",
        ],
        tmp_path,
    )
    rows = [r for r in episodes(tmp_path / "run") if r["phase"] == "eval"]
    assert [r["algorithm"] for r in rows] == ["zero", "greedy_h1", "oracle"]
    assert all(math.isfinite(float(r["forward_m"])) for r in rows)


def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path):
    # The same command line twice, as a user would: the first run completes in outputs/<name>,
    # the second (outputs/<name>,run=2) is killed, and `resume=true` continues it: the latest
    # run of the command line.
    common = [
        "experiment=smoke",
        "trainer.num_iterations=3",
        "logger=csv",
        "world_model.fit.epochs=3",
    ]
    name = ",".join(sorted(common))  # Hydra sorts the overrides in the folder name
    run(common, tmp_path)
    full_dir, killed_dir = tmp_path / "outputs" / name, tmp_path / "outputs" / f"{name},run=2"
    full = results(full_dir)

    cmd = [sys.executable, str(RECIPE), *common]
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=recipe_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    checkpoint = killed_dir / "checkpoint.pt"
    deadline = time.monotonic() + 240
    while not checkpoint.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed_dir / "results.json").exists(), "run finished before the kill"
    killed_at = torch.load(checkpoint, weights_only=False)["counters"]["iteration"]
    assert killed_at < 3

    run([*common, "resume=true"], tmp_path)
    assert sorted(p.name for p in (tmp_path / "outputs").iterdir()) == [name, f"{name},run=2"]
    resumed = results(killed_dir)
    assert resumed["returns"] == full["returns"] and resumed["phases"] == full["phases"]
    for key, baseline in full["eval"].items():
        assert resumed["eval"][key]["returns"] == baseline["returns"]
    assert _without_wall(episodes(killed_dir)) == _without_wall(episodes(full_dir))
    assert resumed["details"]["validation"] == full["details"]["validation"]
    # No transition lost or duplicated: D of the resumed run is D of the uninterrupted one.
    d_full = torch.load(full_dir / "checkpoint.pt", weights_only=False)["dataset"]
    d_resumed = torch.load(checkpoint, weights_only=False)["dataset"]
    assert d_resumed.shape == (200 + 3 * 20,)
    assert (d_resumed == d_full).all()
    # The CSV log holds each controlled episode once despite the kill.
    csv = next(killed_dir.glob("RAMCO_*/scalars/rollout/episode_return.csv"))
    assert len(csv.read_text().splitlines()) == 3
    assert (
        f"resuming {killed_dir} after iteration {killed_at}"
        in (killed_dir / "ramco.log").read_text()
    )


@pytest.mark.slow
def test_demo_shows_what_the_learned_model_adds(tmp_path):
    """`make demo` (`experiment=demo`: Eidos-100) against the controllers that learn nothing.

    The planner knows Eidos' reward network, so it plans without any model: greedily
    (``greedy_h1``, 43.2 here) or at H = 5 on the untrained model (``untrained``, 44.3); on
    Eidos-100 the model is what lifts it to the true dynamics' 61.8 (``oracle``). Measured:
    RAMCO's last iteration 59.3 (seed 0; with the 200 x 5 planner 62.3, and 62.7 +- 0.7 over 3
    seeds at the quick scale, docs/reproduction.md, Fig. 11), where the two no-model
    controllers' seed spread is under 7.
    The bar: the last iteration beats both by 10 or more and reaches 90 % of the oracle; the
    verdict line says what the model adds and the learning curve's path is printed last.
    """
    proc = run(["experiment=demo", "hydra.run.dir=demo", "progress=false"], tmp_path)
    res = results(tmp_path / "demo")
    base = res["eval"]
    last = res["details"]["iterations"][-1]["return_mean"]
    for name in ("greedy_h1", "untrained"):
        assert last >= base[name]["return_mean"] + 10.0, (name, proc.stdout)
    assert last >= 0.9 * base["oracle"]["return_mean"], proc.stdout
    untrained = base["untrained"]["return_mean"]
    assert f"so the learned model adds ({last - untrained:+.1f})" in proc.stdout
    curve = tmp_path / "demo" / "learning_curve.png"
    assert proc.stdout.rstrip().endswith(f"learning curve: {curve}") and curve.is_file()


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,  # only the bar itself may fail: a crash of the run is an error
    reason="not reached: the learned model does not yet plan a gait (docs/antx.md: the "
    "heading-frame loop peaks at 134 per episode and 10 m); remove this mark when it passes",
)
def test_antx_walks_after_the_paper_warmup(tmp_path):
    """RAMCO on AntX with the paper's 2e4 random warm-up walks, over 3 seeds.

    Margin: a zero-action policy scores 99.9 per 100-step episode (alive bonus, no control
    cost) and stays within 0.2 m; the planner on the true dynamics scores 771 and 148 m. Every
    seed's last-iteration mean must reach 150 per episode and 6 m forward, which standing
    still cannot reach and a walking gait must. Budget: 10 iterations of C = 2 episodes after
    2e4 warm-up steps, the rest of the env=antx defaults (heading frame, alpha 1). Measured
    (docs/antx.md): the raw-frame model's last iterations 102.3, 102.2, 97.5 per episode;
    the heading frame at alpha 1 (seed 0) 106.5-134.1 per iteration, 122.8 at the tenth. The
    8e4-step warm-up that comes closer to walking is measured by benchmarks/antx_learning.py,
    not here: one run costs over 20 minutes.
    """
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "env=antx",
        "seed=0,1,2",
        "trainer.warmup_frames=20000",
        "trainer.num_iterations=10",
        "trainer.baseline_episodes=1",
        "progress=false",
        f"hydra.sweep.dir={sweep}",
    ]
    proc = run(args, tmp_path, timeout=1500, check=False)
    folders = [p.parent for p in sweep.glob("*/results.json")]
    if proc.returncode != 0 or len(folders) != 3:  # not the bar: must not count as the xfail
        raise RuntimeError(f"sweep failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    for folder in folders:
        res = results(folder)
        last = res["details"]["iterations"][-1]
        assert last["return_mean"] >= 150, (folder.name, last)
        assert last["forward_m"] >= 6, (folder.name, last)


def test_the_same_command_runs_again_in_a_numbered_folder_and_resumes_the_latest(tmp_path):
    # `make demo` twice: the second run is a new run next to the first, not an error; resume=true
    # continues the latest one (here complete: it reports its stored results, runs nothing).
    args = ["experiment=smoke", "logger=none", "progress=false"]
    first = run(args, tmp_path)
    second = run(args, tmp_path)
    outputs = tmp_path / "outputs"
    name = "experiment=smoke,logger=none"
    assert sorted(p.name for p in outputs.iterdir()) == [name, f"{name},run=2"]
    assert f"run folder: {outputs / name}\n" in first.stdout
    assert f"run folder: {outputs / name},run=2\n" in second.stdout
    a, b = results(outputs / name), results(outputs / f"{name},run=2")
    assert a["returns"] == b["returns"] and a["real_steps"] == b["real_steps"]
    again = run([*args, "resume=true"], tmp_path)
    assert f"resuming {outputs / name},run=2 after iteration 1" in again.stdout
    assert "| RAMCO iteration 0 |" in again.stdout
    assert sorted(p.name for p in outputs.iterdir()) == [name, f"{name},run=2"]


def test_run_folder_policy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    default = Path("outputs/default")
    assert folders.run_folder("", False) == str(default)  # the README command, first time
    assert folders.run_folder("", True) == str(default)  # nothing to resume: a new run there
    assert (default / folders.CLAIM).is_file()  # claimed by this process on resolution
    (default / ".hydra").mkdir()
    assert folders.run_folder("", False) == str(default)  # Hydra's files only: not a run
    (default / "checkpoint.pt").write_bytes(b"")
    second = "outputs/default,run=2"
    assert folders.run_folder("", False) == second
    assert folders.run_folder("", "false") == second
    assert folders.run_folder("", True) == folders.run_folder("", "true") == str(default)
    assert Path(second).is_dir()
    assert folders.run_folder("", False) == second  # resolved again while Hydra starts it
    (Path(second) / "results.json").write_text("{}")
    assert folders.run_folder("", False) == "outputs/default,run=3"
    assert folders.run_folder("", True) == folders.run_folder("", False, True) == second
    assert folders.run_folder("", "outputs/default") == "outputs/default"
    # Names with glob characters, and another command line's folders, are kept apart.
    Path("outputs/baselines=[zero]").mkdir()
    (Path("outputs/baselines=[zero]") / "results.json").write_text("{}")
    assert folders.run_folder("baselines=[zero]", False) == "outputs/baselines=[zero],run=2"
    third = Path("outputs/default,run=3")  # claimed above, still a stub
    assert folders.runs_of("default") == [default, Path(second), third]


def test_remove_stub_removes_only_hydra_files(tmp_path):
    stub = tmp_path / "outputs" / "x"
    (stub / ".hydra").mkdir(parents=True)
    (stub / "ramco.log").write_text("")
    assert folders.remove_stub(stub, root=tmp_path)
    assert sorted(tmp_path.iterdir()) == []  # outputs/ was empty too
    run_dir = tmp_path / "run"
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / "ramco_config.yaml").write_text("")
    assert not folders.remove_stub(run_dir, root=tmp_path) and run_dir.is_dir()


def test_recipes_are_an_installed_package_and_the_library_imports_no_hydra():
    import ast

    import setuptools
    from setuptools.config.pyprojecttoml import read_configuration

    # Every subpackage of the library is packaged (setuptools' list is explicit: see pyproject).
    listed = read_configuration(ROOT / "pyproject.toml")["tool"]["setuptools"]
    found = setuptools.find_packages(str(ROOT), include=["torchrl_ramco", "torchrl_ramco.*"])
    missing = sorted(set(found) - set(listed["packages"]))
    assert not missing, f"add {missing} to [tool.setuptools] packages in pyproject.toml"
    assert listed["package-dir"] == {"torchrl_ramco_recipes": "recipes"}
    assert Path(utils.__file__).resolve() == ROOT / "recipes" / "utils.py"
    for path in (ROOT / "recipes").glob("*.py"):
        text = path.read_text()
        assert "sys.path" not in text and "PYTHONPATH" not in text, path
    for path in (ROOT / "torchrl_ramco").rglob("*.py"):
        tree = ast.parse(path.read_text())
        imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        imported += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not [m for m in imported if m.split(".")[0] in ("hydra", "omegaconf")], path


def test_resume_by_run_folder_uses_its_own_config(tmp_path):
    run(["experiment=smoke", "logger=none", "planner.alpha=0.5", "hydra.run.dir=first"], tmp_path)
    first = results(tmp_path / "first")
    # Another command line pointing at the folder: the run's saved config wins (alpha 0.5) and
    # no other folder is created.
    run([f"resume='{tmp_path / 'first'}'"], tmp_path)
    again = results(tmp_path / "first")
    assert again["details"]["alpha"] == 0.5 and again["returns"] == first["returns"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first"]


def test_sweep_collection_keeps_unlike_runs_apart(tmp_path):
    from torchrl_ramco_recipes import collect_sweep

    jobs = [("env=antx,seed=0", [1.0]), ("env=antx,seed=1", [3.0]), ("env=eidos,seed=0", [10.0])]
    for k, (overrides, returns) in enumerate(jobs):
        job = tmp_path / str(k)
        (job / ".hydra").mkdir(parents=True)
        items = [*overrides.split(","), "planner.alpha=0.05", "hydra.job.chdir=false"]
        (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in items))
        result = {
            "returns": [-1.0, *returns],  # a warm-up episode, then the controlled ones
            "phases": ["warmup"] + ["control"] * len(returns),
            "details": {"alpha": 0.05, "planning_horizon": 5},
        }
        (job / "results.json").write_text(json.dumps(result))
    rows = collect_sweep.collect(tmp_path)
    # Seeds pooled, envs apart: one AntX row over 2 runs, one Eidos row.
    assert [(r["group"], r["runs"], r["return_mean"]) for r in rows] == [
        ("env=antx", 2, 2.0),
        ("env=eidos", 1, 10.0),
    ]
    assert "| 0.05 | 5 | 2 | 2 |" in collect_sweep.to_markdown(rows)


def test_env_names_come_from_the_registry():
    from torchrl_ramco.envs import ENVS, ORACLE_ENVS, AntXEnv, EidosEnv

    assert ENVS.names() == ("eidos", "antx", "gym")  # gym: any gymnasium id, no oracle
    assert ORACLE_ENVS.names() == ("eidos", "antx")
    assert ENVS.get("eidos") is EidosEnv and ENVS.get("antx") is AntXEnv
    with pytest.raises(ValueError, match="unknown env 'Eidos': valid choices are 'eidos', 'antx'"):
        ENVS.get("Eidos")  # no quiet fall-through to AntX
    with pytest.raises(utils.ConfigError, match="env.name: unknown env 'Eidos'"):
        utils.make_env(_compose(["env.name=Eidos"]).env, "cpu")


def test_untrained_baseline_is_the_planner_on_a_copy_of_the_initial_model():
    """``untrained``: the run's planner on a deep copy of its world model as built (no data)."""
    from omegaconf import OmegaConf

    from torchrl_ramco_recipes import components, utils

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["env.hidden_dim=16", "world_model.hidden_sizes=[8]"])
    generators, env, agent, world_model = components.build_base(cfg)
    baselines = controllers.make_baselines(cfg, env, agent, generators, world_model)
    assert list(baselines) == ["random", "zero", "greedy_h1", "oracle", "untrained"]
    model = baselines["untrained"].env.world_model
    assert model is not world_model
    for a, b in zip(model.parameters(), world_model.parameters()):
        assert torch.equal(a, b)
    with torch.no_grad():
        next(world_model.parameters()).add_(1.0)  # fitting the run's model leaves the copy
    assert not torch.equal(next(model.parameters()), next(world_model.parameters()))
    # Without a world model (MBPO's and the model-free loops' baselines) it is left out of the
    # defaults and refused when named.
    assert "untrained" not in controllers.make_baselines(cfg, env, agent, generators)
    OmegaConf.set_struct(cfg, False)
    cfg.baselines = ["random", "untrained"]
    with pytest.raises(utils.ConfigError, match="'untrained' needs the run's world model"):
        controllers.make_baselines(cfg, env, agent, generators)
