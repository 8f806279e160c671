"""The model-free baselines as users run them: ``python recipes/baselines.py algo=sac ...``.

Subprocesses for what a user sees (smoke runs on both envs, the results format shared with
RAMCO, exit statuses, the cluster launcher path, resume after SIGKILL); the composed configs
and built learners in-process, checked against TorchRL's SOTA configs
(``sota-implementations/{sac,ppo,ddpg}``), the defaults ``docs/baselines.md`` lists.
"""

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from support import build_loop, plan_values
from support.recipe_runs import episodes, equal, results, resume_after_sigkill, run_recipe

from torchrl_ramco.results.rows import EPISODE_COLUMNS
from torchrl_ramco.results.summary import RESULTS_KEYS
from torchrl_ramco.warmup import DDPGWarmup, PPOWarmup, SACWarmup
from torchrl_ramco_recipes import utils
from torchrl_ramco_recipes.baselines import build_model_free

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "baselines.py"
MODEL_FREE = ("sac", "ppo", "ddpg")
SMOKE = ["experiment=smoke", "logger=none"]
DETAILS = ["updates", "evaluations", "eval_return_last", "last_losses", "env_label"]


def run(args, cwd, timeout=300, check=True):
    return run_recipe(RECIPE, args, cwd, timeout, check)


def _compose(overrides):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("baselines", overrides=overrides)


def _header(folder):
    return (Path(folder) / "episodes.csv").read_text().splitlines()[0].split(",")


# ----------------------------------------------------------------------------- runs
def test_every_model_free_algorithm_on_eidos_and_antx(tmp_path):
    # One process (Hydra's basic launcher) for the six smoke runs: 100 real steps of 20-step
    # episodes (the first 40 random for SAC and DDPG), two evaluations of 2 episodes.
    sweep = tmp_path / "sweep"
    run(
        ["-m", "hydra/launcher=basic", f"hydra.sweep.dir={sweep}", "algo=sac,ppo,ddpg"]
        + ["env=eidos,antx", *SMOKE],
        tmp_path,
        timeout=600,
    )
    for algo in MODEL_FREE:
        for env in ("eidos", "antx"):
            folder = sweep / f"algo={algo},env={env},{SMOKE[0]},{SMOKE[1]}"
            assert _header(folder) == list(EPISODE_COLUMNS)
            res = results(folder)
            assert list(res) == list(RESULTS_KEYS) and list(res["details"]) == DETAILS
            assert (res["algorithm"], res["env"], res["seed"], res["real_steps"]) == (
                algo,
                env,
                0,
                100,
            )
            rows = episodes(folder)
            baselines = ["random", "zero"]  # the trivial controllers (no planner: no oracle)
            assert [r["algorithm"] for r in rows[:2]] == baselines
            training = [r for r in rows if r["phase"] != "eval"]
            assert [int(r["real_steps_end"]) for r in training] == [20, 40, 60, 80, 100]
            random_phase = ["warmup"] * 2 if algo != "ppo" else []
            assert [r["phase"] for r in training] == random_phase + ["train"] * (
                5 - len(random_phase)
            )
            own = [r for r in rows if r["phase"] == "eval" and r["algorithm"] == algo]
            assert [int(r["real_steps_end"]) for r in own] == [50, 50, 100, 100]
            assert res["details"]["evaluations"] == 2 and res["details"]["updates"] > 0
            forward = [float(r["forward_m"] or "nan") for r in rows]  # empty: no position
            assert all(math.isfinite(f) for f in forward) == (env == "antx")
            assert (folder / "learning_curve.png").is_file()


def test_summary_table_names_the_learner_and_its_evaluation(tmp_path):
    proc = run(["algo=ddpg", *SMOKE], tmp_path)
    folder = tmp_path / "outputs" / "algo=ddpg,experiment=smoke,logger=none"
    res = results(folder)
    assert "DDPG on eidos: 100 real steps, " in proc.stdout
    assert "| DDPG warmup (before the loop) |" in proc.stdout
    assert "| DDPG train, iteration 0 |" in proc.stdout
    last = res["eval"]["ddpg"]["returns"][-2:]
    assert f"| DDPG evaluation at 100 steps (deterministic) | {sum(last) / 2:.3f} |" in proc.stdout
    assert "| ddpg (baseline)" not in proc.stdout  # its evaluations are not a baseline
    assert "verdict: DDPG (last 3 episodes) vs best trivial controller" in proc.stdout
    log = (folder / "baselines.log").read_text()
    assert "ddpg real step 50: eval return" in log


def test_submitit_launcher_sweep_over_algorithms(tmp_path):
    # hydra/launcher=slurm's code path (Hydra's submitit plugin), run locally.
    sweep = tmp_path / "sweep"
    run(
        ["-m", "hydra/launcher=submitit_local", f"hydra.sweep.dir={sweep}", "algo=sac,ppo"]
        + ["hydra.launcher.timeout_min=10", *SMOKE],
        tmp_path,
        timeout=600,
    )
    found = sorted(results(p.parent)["algorithm"] for p in sweep.glob("*/results.json"))
    assert found == ["ppo", "sac"]


def test_slurm_launcher_config_composes_for_the_baselines():
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(
            "baselines", overrides=["algo=sac", "hydra/launcher=slurm"], return_hydra_config=True
        )
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")


# ------------------------------------------------------------------------- bad values
@pytest.mark.parametrize(
    "args, message",
    [
        (["algo=sac", "algo.lr=-1"], "algo.lr must be a float > 0, got -1"),
        (["algo=ppo", "total_frames=0"], "total_frames must be an int >= 1, got 0"),
        (["algo=nope"], "algo: unknown option 'nope': valid choices are 'ddpg', 'mbmf', "),
        (["algo=ddpg", "model_free.eval_every=0"], "model_free.eval_every must be None or an"),
        (["algo=ppo", "+algo.foo=1"], "algo: unknown hyperparameter(s) for warm-up agent 'ppo'"),
    ],
)
def test_bad_value_exits_2_before_any_work(tmp_path, args, message):
    proc = run(args, tmp_path, check=False)
    assert proc.returncode == 2, proc.stderr
    assert f"error: invalid configuration: {message}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(tmp_path.iterdir()) == []  # no run folder left behind
    assert proc.stdout == ""  # nothing started: no run line, no baseline or warm-up episode


# ---------------------------------------------------------------- SOTA values, built
def test_learners_are_built_with_torchrl_sota_values():
    sac = plan_values(build_model_free(_compose(["algo=sac"])))
    agent = sac["agent"]
    assert isinstance(agent, SACWarmup) and sac["algorithm"] == "sac"
    assert (agent.batch_size, agent.init_random_frames, agent.frames_per_batch) == (
        256,
        25000,
        1000,
    )
    assert agent.utd_ratio == 1.0 and agent.optimizer.param_groups[0]["lr"] == 3e-4
    assert agent.replay_buffer.storage.max_size == 80000 == sac["total_frames"]
    assert sac["eval_env"] is None and sac["checkpoint_every"] == 10000

    ppo = build_model_free(_compose(["algo=ppo"])).components["agent"]
    assert isinstance(ppo, PPOWarmup)
    assert (ppo.frames_per_batch, ppo.num_epochs, ppo.max_grad_norm) == (2048, 10, None)
    assert ppo.loss_module.critic_coeff == 0.25
    # anneal_lr: linear to 0 over the run's 39 full batches of 10 epochs of 32 minibatches
    assert ppo.anneal_updates == 39 * 10 * 32

    ddpg = build_model_free(_compose(["algo=ddpg"])).components["agent"]
    assert isinstance(ddpg, DDPGWarmup) and ddpg.init_random_frames == 25000
    groups = ddpg.optimizer.param_groups
    assert [g["lr"] for g in groups] == [3e-4, 3e-4]
    assert {g["weight_decay"] for g in groups} == {1e-4}
    assert float(ddpg.exploration.sigma) == pytest.approx(0.1)


def test_evaluations_run_on_a_second_env_of_the_same_task():
    plan = build_model_free(_compose(["algo=sac", "model_free.eval_every=1000"]))
    env, eval_env = plan.components["env"], plan.components["eval_env"]
    assert eval_env is not None and eval_env is not env
    assert type(eval_env) is type(env) and eval_env.world_seed == env.world_seed
    trainer = build_loop(plan)
    assert trainer.settings.eval_every == 1000 and trainer.eval_seed == 0


@pytest.mark.parametrize("algo", MODEL_FREE)
@pytest.mark.parametrize("env", ["eidos", "antx"])
def test_presets_compose_and_build(algo, env):
    for experiment in ("smoke", "quick"):
        plan = build_model_free(
            _compose([f"algo={algo}", f"env={env}", f"experiment={experiment}"])
        )
        assert plan.context.algorithm == algo and plan.context.env_name == env
        build_loop(plan)  # every component check passes too


# ------------------------------------------------------------------------------ resume
@pytest.mark.parametrize(
    "algo, extra",
    [
        # 300 real steps of SAC, checkpoints at the episode ends after steps 40, 80, ...
        ("sac", []),
        # PPO's on-policy batches of 60 frames: the checkpoint at step 40 falls inside one
        ("ppo", ["algo.frames_per_batch=60", "algo.minibatch_size=30"]),
    ],
)
def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path, algo, extra):
    common = [f"algo={algo}", "experiment=smoke", "total_frames=300", "logger=csv", *extra]
    full_dir, killed_dir, killed = resume_after_sigkill(RECIPE, tmp_path, common, 300)
    assert killed["real_steps"] % 20 == 0  # between episodes
    full, resumed = results(full_dir), results(killed_dir)
    assert resumed["details"] == full["details"]
    s_full = torch.load(full_dir / "checkpoint.pt", weights_only=False)
    s_resumed = torch.load(killed_dir / "checkpoint.pt", weights_only=False)
    # Policy, critics, optimisers, replay buffer / pending batch, counters and RNG.
    assert equal(s_full["agent"], s_resumed["agent"])
    log = (killed_dir / "baselines.log").read_text()
    assert f"resuming {killed_dir} after {killed['real_steps']} real steps" in log


def test_quick_budget_is_stated_per_algorithm():
    for algo in MODEL_FREE:
        cfg = _compose([f"algo={algo}", "experiment=quick"])
        utils.check_config(cfg)
        assert cfg.total_frames == 10000 and list(cfg.baselines) == ["random", "zero"]
