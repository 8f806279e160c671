"""The baselines recipe as users run it: ``python recipes/baselines.py algo=... ...``.

Subprocesses for what a user sees (runs, sweeps, exit statuses, resume after SIGKILL); the
composed configs and built components in-process, where they are checked against the papers'
values (PETS: Chua et al. 2018; MBMF: Nagabandi et al. 2018; MBPO: Janner et al. 2019).
"""

import csv
import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from support import build_loop, plan_values
from support.recipe_runs import episodes, equal, results, resume_after_sigkill, run_recipe

from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives import GaussianCVaR, Mean
from torchrl_ramco.optimizers import CEM, RandomShooting
from torchrl_ramco.results.rows import EPISODE_COLUMNS
from torchrl_ramco.results.summary import RESULTS_KEYS
from torchrl_ramco.warmup.sac import SACWarmup
from torchrl_ramco_recipes import components, utils
from torchrl_ramco_recipes.baselines import ALGORITHMS, build_mbpo

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "baselines.py"
#: Algorithms run through RAMCOTrainer (planner episodes, warm-up, iterations).
ALGOS = ("pets", "mbmf")
#: Every algorithm of the recipe.
ALL_ALGOS = (*ALGOS, "mbpo")
SMOKE = ["experiment=smoke", "logger=none"]
#: ``results.json`` details of an MBPO run (MBPOTrainer.summary).
MBPO_DETAILS = ("model_fits", "rollout_batches", "model_rows_added", "model_buffer_rows",
                "rollout_length", "sac_updates", "last_fit", "last_losses",
                "env_label")  # fmt: skip


def run(args, cwd, recipe=RECIPE, timeout=300, check=True):
    return run_recipe(recipe, args, cwd, timeout, check)


def header(folder):
    with open(Path(folder) / "episodes.csv", newline="") as handle:
        return next(csv.reader(handle))


def _compose(overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("baselines", overrides=overrides)


def _build(overrides):
    cfg = _compose(overrides)
    utils.check_config(cfg)
    return cfg, plan_values(components.build_components(cfg))


# ----------------------------------------------------------------------------- runs
def test_every_algorithm_on_a_gymnasium_env_with_a_learned_reward_and_termination(tmp_path):
    # env=gym for every model-based algorithm: InvertedDoublePendulum-v5 has
    # no known reward (the world model learns a reward head) and a known termination rule
    # (its episodes end early under random actions: padded rollouts, shorter episodes).
    sweep = tmp_path / "sweep"
    run(
        ["-m", "hydra/launcher=basic", f"hydra.sweep.dir={sweep}", "algo=pets,mbmf,mbpo"]
        + ["env=gym", "env.id=InvertedDoublePendulum-v5", *SMOKE],
        tmp_path,
    )
    for algo in ALL_ALGOS:
        folder = (
            sweep / f"algo={algo},env.id=InvertedDoublePendulum-v5,env=gym,{SMOKE[0]},{SMOKE[1]}"
        )
        res = results(folder)
        assert (res["algorithm"], res["env"]) == (algo, "InvertedDoublePendulum-v5")
        rows = [r for r in episodes(folder) if r["phase"] != "eval"]
        lengths = [int(r["length"]) for r in rows]
        assert rows and all(1 <= n for n in lengths) and min(lengths) < 20, lengths
        assert all(math.isfinite(float(r["return"])) for r in rows)
        assert res["real_steps"] >= sum(lengths[:-1])


def test_every_algorithm_on_antx_and_the_results_format_of_ramco(tmp_path):
    # One process for the AntX sweep (Hydra's basic launcher), one RAMCO smoke run: the files
    # of every algorithm have the same columns and summary keys as RAMCO's.
    sweep = tmp_path / "sweep"
    run(
        ["-m", "hydra/launcher=basic", f"hydra.sweep.dir={sweep}", "algo=pets,mbmf,mbpo"]
        + ["env=antx", *SMOKE],
        tmp_path,
    )
    run([*SMOKE, "hydra.run.dir=ramco"], tmp_path, recipe=ROOT / "recipes" / "ramco.py")
    ramco = tmp_path / "ramco"
    assert header(ramco) == list(EPISODE_COLUMNS)
    assert list(results(ramco)) == list(RESULTS_KEYS)
    for algo in ALGOS:
        folder = sweep / f"algo={algo},env=antx,experiment=smoke,logger=none"
        assert header(folder) == list(EPISODE_COLUMNS)
        res = results(folder)
        assert list(res) == list(RESULTS_KEYS)
        assert (res["algorithm"], res["env"], res["seed"]) == (algo, "antx", 0)
        rows = episodes(folder)
        # AntX's default baselines, then the smoke warm-up (200 random steps) and one MPC
        # episode of 20 steps (experiment=smoke: one iteration).
        assert [r["algorithm"] for r in rows if r["phase"] == "eval"] == ["random", "zero"]
        training = [r for r in rows if r["phase"] != "eval"]
        assert {r["algorithm"] for r in training} == {algo}
        assert [r["phase"] for r in training].count("control") == 1
        assert training[-1]["real_steps_end"] == "220" and res["real_steps"] == 220
        assert all(math.isfinite(float(r["forward_m"])) for r in rows if r["phase"] != "warmup")
        # AntX's catastrophe count (steps flipped) in every row, Eidos' hazard column empty
        assert all(float(r["flip_steps"]) >= 0 for r in rows if r["phase"] != "warmup")
        assert all(r["hazard_steps"] == "" for r in rows)
        assert math.isfinite(res["final_return"])
        assert (folder / "baselines_config.yaml").is_file() and (folder / "baselines.log").is_file()
    # MBPO (its own loop): the same files; 100 real steps of 20-step training episodes
    # (algo_experiment/mbpo_smoke.yaml), the first 40 random (iteration -1), epochs of 40.
    folder = sweep / "algo=mbpo,env=antx,experiment=smoke,logger=none"
    assert header(folder) == list(EPISODE_COLUMNS)
    res = results(folder)
    assert list(res) == list(RESULTS_KEYS) and list(res["details"]) == list(MBPO_DETAILS)
    assert (res["algorithm"], res["env"], res["seed"], res["real_steps"]) == (
        "mbpo",
        "antx",
        0,
        100,
    )
    rows = episodes(folder)
    # AntX's trivial baselines first (one episode each, no real training step), then the 40
    # random steps of MBPO's warm-up (iteration -1) and its training episodes
    assert [r["phase"] for r in rows] == ["eval"] * 2 + ["warmup"] * 2 + ["train"] * 3
    assert [r["algorithm"] for r in rows] == ["random", "zero"] + ["mbpo"] * 5
    assert [int(r["real_steps_end"]) for r in rows] == [0, 0, 20, 40, 60, 80, 100]
    assert [int(r["iteration"]) for r in rows] == [-1, -1, -1, -1, 0, 0, 1]
    assert all(math.isfinite(float(r["forward_m"])) for r in rows)
    assert res["details"]["model_fits"] == 3 and res["details"]["sac_updates"] == 2 * 60
    assert list(res["eval"]) == ["random", "zero"] and math.isfinite(res["final_return"])


def test_sweep_over_algorithms_and_seeds(tmp_path):
    # The sweep (-m algo=... seed=...) with the default launcher (joblib, 2 jobs).
    sweep = tmp_path / "sweep"
    run(["-m", f"hydra.sweep.dir={sweep}", "algo=pets,mbmf,mbpo", "seed=0,1", *SMOKE], tmp_path)
    found = sorted(p.parent.name for p in sweep.glob("*/results.json"))
    assert found == sorted(
        f"algo={a},experiment=smoke,logger=none,seed={s}" for a in ALL_ALGOS for s in (0, 1)
    )
    for algo in ALL_ALGOS:
        by_seed = [
            results(sweep / f"algo={algo},experiment=smoke,logger=none,seed={s}") for s in (0, 1)
        ]
        assert [r["seed"] for r in by_seed] == [0, 1] and {r["env"] for r in by_seed} == {"eidos"}
        assert by_seed[0]["returns"] != by_seed[1]["returns"]  # the seed reaches every component


def test_summary_table_and_log_name_the_algorithm(tmp_path):
    proc = run(["algo=mbmf", *SMOKE], tmp_path)
    folder = tmp_path / "outputs" / "algo=mbmf,experiment=smoke,logger=none"
    assert "| MBMF iteration 0 |" in proc.stdout and "| oracle (baseline) |" in proc.stdout
    log = (folder / "baselines.log").read_text()
    assert f"[baselines][INFO] - mbmf on eidos, 80000 real steps: run folder {folder}" in log
    curve = folder / "learning_curve.png"
    assert log.rstrip().endswith(f"run folder: {folder}\nlearning curve: {curve}")


def test_mbpo_summary_table_plots_and_log(tmp_path):
    # MBPO on Eidos: no planner, the trivial baseline controllers (random, zero); a row per
    # (phase, epoch) and the last 3 episodes, the verdict on those vs the best trivial one;
    # the learning curve and histogram of its episodes.
    proc = run(["algo=mbpo", *SMOKE], tmp_path)
    folder = tmp_path / "outputs" / "algo=mbpo,experiment=smoke,logger=none"
    assert "MBPO on eidos: 100 real steps, " in proc.stdout
    assert "| controller | return mean | return std | episodes |\n" in proc.stdout
    for label in ("warmup (before the loop)", "train, iteration 0", "train, iteration 1"):
        assert f"| MBPO {label} |" in proc.stdout
    res = results(folder)
    last = f"| MBPO last 3 episodes | {res['return_mean_last']:.3f} | "
    assert last in proc.stdout
    assert list(res["eval"]) == ["random", "zero"]
    best = max(res["eval"], key=lambda n: res["eval"][n]["return_mean"])
    for name in ("random", "zero"):
        assert f"| {name} (baseline) | {res['eval'][name]['return_mean']:.3f} | " in proc.stdout
    assert (
        f"verdict: MBPO (last 3 episodes) vs best trivial controller ({best}): "
        f"{res['return_mean_last']:.1f} vs {res['eval'][best]['return_mean']:.1f}" in proc.stdout
    )
    assert (folder / "learning_curve.png").is_file() and (folder / "return_histogram.png").is_file()
    assert not (folder / "multi_step_error.png").exists()  # MBPO validates no model
    log = (folder / "baselines.log").read_text()
    assert f"[baselines][INFO] - mbpo on eidos, 100 real steps: run folder {folder}" in log
    assert "MBPO real step 40: model fit 1" in log


# ------------------------------------------------------------------------- bad values
@pytest.mark.parametrize(
    "args, message",
    [
        (["algo=nope"], "algo: unknown option 'nope': valid choices are 'ddpg', 'mbmf', 'mbpo'"),
        (["algo=mbpo", "mbpo.real_ratio=2"], "mbpo.real_ratio must be a float in [0, 1], got 2"),
        (["algo=mbpo", "total_frames=0"], "total_frames must be an int >= 1, got 0"),
        (["-m", "algo=pets,nope"], "algo: unknown option 'nope'"),
        (["total_frames=0"], "total_frames must be None or an int >= 1, got 0"),
        (["planner.num_candidates=0"], "planner.num_candidates must be an int >= 1, got 0"),
    ],
)
def test_bad_value_exits_2_before_any_work(tmp_path, args, message):
    proc = run(args, tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert f"error: invalid configuration: {message}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(tmp_path.iterdir()) == []  # no run folder left behind
    assert proc.stdout == ""  # nothing started: no run line, no baseline or warm-up episode


@pytest.mark.parametrize(
    "override, key",
    [
        (
            "algorithm=foo",
            "algorithm: unknown algorithm 'foo': valid choices are 'pets', 'mbmf', 'mbpo', 'sac'",
        ),
        ("world_model.name=gp", "world_model.name: unknown world model 'gp'"),
        ("world_model.ensemble_size=0", "world_model.ensemble_size must be an int >= 1"),
        ("world_model.model_env.propagation=ts2", "world_model.model_env.propagation must be"),
        ("planner.num_particles=0", "planner.num_particles must be an int >= 1"),
        ("trainer.rollouts_per_iteration=0", "trainer.rollouts_per_iteration must be"),
    ],
)
def test_invalid_config_names_the_key(override, key):
    cfg = _compose(["algo=pets", override])
    with pytest.raises(utils.ConfigError, match=f"^invalid configuration: .*{key}"):
        utils.check_config(cfg)
        utils.build("algorithm", ALGORITHMS.get, cfg.get("algorithm"))
        components.build_components(cfg)


@pytest.mark.parametrize(
    "override, key",
    [
        ("mbpo.updates_per_step=-1", "mbpo.updates_per_step must be an int >= 0, got -1"),
        ("mbpo.rollout_schedule=[5,5,1,2]", r"mbpo.rollout_schedule\[1\] \(max_epoch\) must be"),
        ("mbpo.model_train_freq=0", "mbpo.model_train_freq must be an int >= 1, got 0"),
        ("+mbpo.foo=1", r"mbpo: unknown keys \['foo'\]"),
        ("world_model.fit.epochs=0", "world_model.fit.epochs must be an int >= 1, got 0"),
        ("warmup.init_random_frames=0", "warmup.init_random_frames must be an int >= 1, got 0"),
        ("env.batch_size=[2]", r"env.batch_size must be unbatched \(batch_size \(\)\)"),
        ("warmup=ppo", "warmup: unknown hyperparameter"),
    ],
)
def test_invalid_mbpo_config_names_the_key(override, key):
    cfg = _compose(["algo=mbpo", override])
    with pytest.raises(utils.ConfigError, match=f"^invalid configuration: {key}"):
        utils.check_config(cfg)
        build_mbpo(cfg)


# ---------------------------------------------------------------- paper values, built
def test_pets_is_built_with_its_paper_values():
    cfg, args = _build(["algo=pets"])
    model, planner = args["world_model"], args["planner"]
    assert isinstance(model, GaussianEnsembleWorldModel)
    assert (model.ensemble_size, model.num_elites) == (5, 5)
    assert isinstance(planner.env, EnsembleModelEnv) and planner.env.propagation == "tsinf"
    assert (planner.num_candidates, planner.num_particles, planner.optim_steps) == (500, 20, 5)
    assert planner.planning_horizon == 10 and planner.discount == 1.0 and planner.shift_warm_start
    assert isinstance(planner.optimizer, CEM) and planner.optimizer.elite_fraction == 0.1
    assert planner.optimizer.box_handling == "project"
    assert isinstance(planner.risk_measure, Mean)
    # One random episode first, then one episode per iteration until 8e4 real steps.
    assert (args["warmup_frames"], args["rollouts_per_iteration"]) == (100, 1)
    assert (args["num_iterations"], args["total_frames"]) == (None, 80000)
    assert args["policy_updates"] == 0 and args["algorithm"] == "pets"
    # AntX: horizon 30 (conf/algo_env/pets_antx.yaml), the rest unchanged.
    _, antx = _build(["algo=pets", "env=antx"])
    assert antx["planner"].planning_horizon == 30 and antx["planner"].num_candidates == 500


def test_mbmf_is_built_with_its_paper_values():
    _, args = _build(["algo=mbmf"])
    model, planner = args["world_model"], args["planner"]
    assert isinstance(model, DropoutWorldModel) and set(model.dropout) == {0.0}
    assert model.hidden_sizes == (500, 500)
    assert isinstance(planner.env, DropoutModelEnv) and planner.env.mode == "mean"
    assert isinstance(planner.optimizer, RandomShooting)
    assert (planner.num_candidates, planner.planning_horizon) == (1000, 10)
    assert (planner.optim_steps, planner.num_particles, planner.discount) == (1, 1, 1.0)
    assert isinstance(planner.risk_measure, Mean)
    fit = args["fit"]
    assert (fit["epochs"], fit["batch_size"], fit["weight_decay_l2"]) == (60, 512, 0.0)


def test_mbpo_is_built_with_its_paper_values():
    # Janner et al. 2019 (appendix C) and their configs: 7 members / 5 elites of 4 x 200 SiLU,
    # SAC 2 x 256 (lr 3e-4, batch 256) after 5000 random steps, refit every 250 steps, 400
    # rollouts of length 1 per step, 20 updates per step, 5 % real data, epochs of 1000 steps.
    cfg = _compose(["algo=mbpo"])
    plan = build_mbpo(cfg)
    args = plan_values(plan)
    model, agent = args["model"], args["agent"]
    assert isinstance(model, GaussianEnsembleWorldModel)
    assert (model.ensemble_size, model.num_elites, model.hidden_sizes) == (7, 5, (200,) * 4)
    assert model.activation == "silu" and not model.reward_head
    assert isinstance(agent, SACWarmup) and agent.env is args["env"]
    assert (agent.batch_size, agent.init_random_frames) == (256, 5000)
    assert agent.optimizer.param_groups[0]["lr"] == 3e-4
    assert agent.replay_buffer.storage.max_size == 80000 == args["total_frames"]
    expected = dict(model_train_freq=250, rollout_freq=250, model_rollouts_per_step=400,
                    rollout_length=1, rollout_schedule=None, epoch_length=1000,
                    retain_epochs=1, updates_per_step=20, real_ratio=0.05)  # fmt: skip
    assert {k: args[k] for k in expected} == expected
    fit = args["fit"]
    assert (fit["batch_size"], fit["lr"], fit["holdout_fraction"]) == (256, 1e-3, 0.2)
    assert fit["early_stopping_patience"] == 5 and fit["weight_decay_l2"] is None
    assert args["reward_fn"] == args["env"].reward_fn and args["termination_fn"] is None
    assert (args["algorithm"], args["env_name"], args["seed"]) == ("mbpo", "eidos", 0)
    trainer = build_loop(plan)
    assert trainer.settings.rollout_freq == 250 and trainer.rollouts.capacity(1) == 400_000
    # The optional schedule: MBPO's Hopper values, one override.
    sched = build_mbpo(_compose(["algo=mbpo", "mbpo.rollout_schedule=[20,100,1,15]"]))
    assert build_loop(sched).settings.rollout_schedule == (20, 100, 1, 15)


def test_ramco_on_the_ensemble_is_one_override():
    _, pets = _build(["algo=pets"])
    cfg, cvar = _build(["algo=pets", "planner/risk_measure=gaussian_cvar"])
    risk = cvar["planner"].risk_measure
    assert isinstance(risk, GaussianCVaR) and risk.alpha == 0.05 == cfg.planner.alpha
    # Everything else is PETS': the same ensemble, model env, optimiser and sizes.
    for name in ("world_model", "planner"):
        assert type(cvar[name]) is type(pets[name])
    assert isinstance(cvar["planner"].env, EnsembleModelEnv)
    assert cvar["planner"].num_particles == 20 and isinstance(cvar["planner"].optimizer, CEM)
    _, level = _build(["algo=pets", "planner/risk_measure=gaussian_cvar", "planner.alpha=0.2"])
    assert level["planner"].risk_measure.alpha == 0.2


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env", ["eidos", "antx"])
@pytest.mark.parametrize("experiment", ["smoke", "quick"])
def test_presets_compose_and_build(algo, env, experiment):
    cfg, args = _build([f"algo={algo}", f"env={env}", f"experiment={experiment}"])
    assert args["algorithm"] == algo and args["env_name"] == env
    if experiment == "quick":  # each algorithm's CPU-sized deviations (algo_experiment/)
        assert args["total_frames"] == 1000 and list(cfg.baselines) == ["random", "zero"]
        assert args["planner"].num_candidates == {"pets": 100, "mbmf": 1000}[algo]


@pytest.mark.parametrize("env", ["eidos", "antx"])
@pytest.mark.parametrize("experiment", ["smoke", "quick"])
def test_mbpo_presets_compose_and_build(env, experiment):
    args = plan_values(
        build_mbpo(_compose(["algo=mbpo", f"env={env}", f"experiment={experiment}"]))
    )
    assert args["algorithm"] == "mbpo" and args["env_name"] == env
    model, agent = args["model"], args["agent"]
    if experiment == "quick":  # the CPU deviations of algo_experiment/mbpo_quick.yaml
        assert args["total_frames"] == 1000 and agent.init_random_frames == 200
        assert (args["model_rollouts_per_step"], args["updates_per_step"]) == (100, 10)
        assert (model.ensemble_size, model.num_elites, model.hidden_sizes) == (7, 5, (128,) * 3)
        assert args["fit"]["epochs"] == 50
        assert args["real_ratio"] == 0.05 and args["model_train_freq"] == 250
    else:
        assert args["total_frames"] == 100 and args["model_train_freq"] == 20
    assert (args["forward_displacement"] is None) == (env == "eidos")


# ------------------------------------------------------------------------------ resume
@pytest.mark.parametrize("algo", ALGOS)
def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path, algo):
    # PETS and MBMF (RAMCOTrainer), as RAMCO's test: 200 warm-up steps, then 3 iterations of
    # one 20-step episode (total_frames), killed after the warm-up's or an iteration's
    # checkpoint.
    common = [f"algo={algo}", "experiment=smoke", "total_frames=260"]
    common += ["trainer.num_iterations=null", "logger=csv", "world_model.fit.epochs=2"]
    full_dir, killed_dir, killed = resume_after_sigkill(RECIPE, tmp_path, common, 260)
    assert killed["iteration"] < 3
    s_full = torch.load(full_dir / "checkpoint.pt", weights_only=False)
    s_resumed = torch.load(killed_dir / "checkpoint.pt", weights_only=False)
    assert (
        s_resumed["dataset"].shape == (260,) and (s_resumed["dataset"] == s_full["dataset"]).all()
    )
    # The model (the ensemble's weights, elites and normaliser; MBMF's MLP) ends where the
    # uninterrupted one ends.
    assert equal(s_full["world_model"], s_resumed["world_model"])
    log = (killed_dir / "baselines.log").read_text()
    assert f"resuming {killed_dir} after " in log


def test_mbpo_resume_after_sigkill_equals_uninterrupted_run(tmp_path):
    # MBPO's smoke run (100 real steps, checkpoints at 60, 80 and 100), killed after its first
    # checkpoint.
    common = ["algo=mbpo", "experiment=smoke", "logger=csv"]
    full_dir, killed_dir, killed = resume_after_sigkill(RECIPE, tmp_path, common, 100)
    full, resumed = results(full_dir), results(killed_dir)
    for res in (full, resumed):  # a timing, not a result
        res["details"]["last_fit"].pop("samples_per_second")
    assert resumed["details"] == full["details"]
    s_full = torch.load(full_dir / "checkpoint.pt", weights_only=False)
    s_resumed = torch.load(killed_dir / "checkpoint.pt", weights_only=False)
    # D_env, D_model, the ensemble and SAC's networks end where the uninterrupted run's end.
    for part in ("model", "model_optimizer"):
        assert equal(s_full[part], s_resumed[part]), part
    assert equal(s_full["model_buffer"]["_storage"], s_resumed["model_buffer"]["_storage"])
    assert equal(s_full["agent"], s_resumed["agent"])
    log = (killed_dir / "baselines.log").read_text()
    assert f"resuming {killed_dir} after {killed['real_steps']} real steps" in log
