"""Learning checks of the model-based baselines on gymnasium Pendulum-v1 (slow).

Each test states its budget and threshold; each must finish within 15 minutes on 2 CPU cores.
"""

from __future__ import annotations

import time

import pytest
import torch
from support import mbpo_trainer, ramco_trainer

from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv
from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives import Mean
from torchrl_ramco.optimizers import CEM, RandomShooting
from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy
from torchrl_ramco.warmup.random_agent import RandomWarmup
from torchrl_ramco.warmup.sac import SACWarmup

#: Real steps both MBPO and SAC get on Pendulum-v1 (10 episodes of 200 steps).
MBPO_REAL_STEPS = 2000
#: MBPO's mean return over its last 3 episodes must exceed SAC's by this much ...
MBPO_MARGIN = 300.0
#: ... and reach at least this (a swung-up, balanced pendulum scores about -150).
MBPO_MIN_RETURN = -600.0


@pytest.mark.slow
def test_mbpo_beats_sac_on_pendulum():
    """MBPO beats SAC at the same 2,000 real steps on Pendulum-v1 (Janner et al. 2019, Fig. 2).

    Both run the same SAC (``SACWarmup``: 2 x 128 ReLU, batch 256, 400 random frames). SAC:
    one gradient step per real step. MBPO: 7 members (5 elites) of 3 x 128 SiLU, refit every
    250 steps, 100 rollouts of length 1 per real step, 10 SAC updates per real step, real
    ratio 0.05 (CPU deviations from the paper's 400 rollouts and 20 updates per step).
    Measured (seed 0, shared 2-core machine, load ~2.7): MBPO's episodes 8-10 returned -121,
    -1, -232 (mean -118) in 254 s; SAC's -1755, -1608, -1659 (mean -1674) in 17 s; the
    test took 271 s.
    """
    torch.set_num_threads(1)
    seed, total = 0, MBPO_REAL_STEPS
    sac_kw = {"hidden_sizes": (128, 128), "batch_size": 256, "init_random_frames": 400}

    start = time.perf_counter()
    env = GymTaskEnv("Pendulum-v1")
    sac = SACWarmup(env, frames_per_batch=10, utd_ratio=1.0, seed=seed, **sac_kw)
    sac.collect(total, progress=False)
    sac_returns = list(sac.episode_returns)
    sac_s = time.perf_counter() - start

    start = time.perf_counter()
    env = GymTaskEnv("Pendulum-v1")
    agent = SACWarmup(env, seed=seed, **sac_kw)
    torch.manual_seed(seed)
    model = GaussianEnsembleWorldModel(
        3, 1, ensemble_size=7, num_elites=5, hidden_sizes=(128, 128, 128)
    )
    trainer = mbpo_trainer(
        env,
        model,
        agent,
        total_frames=total,
        reward_fn=env.reward_fn,
        model_train_freq=250,
        model_rollouts_per_step=100,
        updates_per_step=10,
        fit={"epochs": 50, "batch_size": 256, "holdout_fraction": 0.2},
        generator=torch.Generator().manual_seed(seed),
        progress=False,
    )
    summary = trainer.train()
    mbpo_s = time.perf_counter() - start

    mbpo_last = sum(summary["returns"][-3:]) / 3
    sac_last = sum(sac_returns[-3:]) / 3
    print(
        f"MBPO {[round(r) for r in summary['returns']]} ({mbpo_s:.0f} s); "
        f"SAC {[round(r) for r in sac_returns]} ({sac_s:.0f} s)"
    )
    assert len(summary["returns"]) == len(sac_returns) == total // 200
    assert mbpo_last >= MBPO_MIN_RETURN, (mbpo_last, sac_last)
    assert mbpo_last >= sac_last + MBPO_MARGIN, (mbpo_last, sac_last)


#: PETS: the mean return of episodes 13-15 of its first 15 (one random, then 14 planned).
PETS_EPISODES = 15
PETS_MIN_RETURN = -400.0
#: MBMF: episodes after its one random episode; it must beat the best of the random and the
#: zero-action policies by this much.
MBMF_EPISODES = 8
MBMF_MARGIN = 300.0
#: Pendulum-v1's episodes are 200 steps (gymnasium's TimeLimit).
PENDULUM_STEPS = 200


def _mpc_run(algorithm, env, model, planner, fit_kwargs, episodes, seed, baseline_episodes=0):
    """``episodes`` real episodes of RAMCO's loop: one random, then one planned per iteration.

    ``baseline_episodes`` episodes of each trivial controller (uniformly random actions, the
    zero action) are measured first (not in D).
    """
    gen = torch.Generator().manual_seed(seed + 3)
    trivial = {"random": UniformPolicy(env.action_spec, gen), "zero": ZeroPolicy(env.action_spec)}
    trainer = ramco_trainer(
        env,
        model,
        planner,
        RandomWarmup(env, frames_per_batch=PENDULUM_STEPS, seed=seed),
        warmup_frames=PENDULUM_STEPS,
        num_iterations=episodes - 1,
        max_episode_steps=PENDULUM_STEPS,
        rollouts_per_iteration=1,
        baseline_episodes=baseline_episodes,
        baselines=trivial,
        policy_updates=0,
        fit=fit_kwargs,
        validation={"horizons": [1, 10], "num_samples": 2},
        algorithm=algorithm,
        generator=torch.Generator().manual_seed(seed),
        progress=False,
    )
    return trainer.train()


@pytest.mark.slow
def test_pets_swings_up_pendulum():
    """PETS (Chua et al. 2018) on Pendulum-v1: mean return >= -400 over episodes 13-15 of 15.

    The loop of the paper's PETS, CPU-sized: one random episode, then the ensemble (5 members
    of 3 x 64 SiLU, Gaussian NLL, refit on all data after every episode, normaliser refit)
    and TS-inf with 10 particles, CEM (population 100, 10 % elites, 5 iterations, shifted
    warm start) on the undiscounted mean return over 25 steps (1.25 s). The paper's PETS
    uses 4 x 200 members, population 500 and 20 particles: 10x the compute per action. A
    swung-up, balanced pendulum scores about -120 per episode, random actions about -1200.
    Measured (seed 0, 2 shared cores): -1047 (random), -255, -257, -2, then -120 to -129
    except -373 in episode 14; mean of the last 3 -205, 348 s. With a 15-step horizon one
    run failed (-583: one episode spun at -1495).
    """
    torch.set_num_threads(1)
    seed = 0
    torch.manual_seed(seed)
    env = GymTaskEnv("Pendulum-v1")
    model = GaussianEnsembleWorldModel(3, 1, ensemble_size=5, hidden_sizes=(64, 64, 64))
    model_env = EnsembleModelEnv.from_env(
        env, model, propagation="tsinf", generator=torch.Generator().manual_seed(seed + 1)
    )
    planner = CVaRPlanner(
        model_env,
        planning_horizon=25,
        optim_steps=5,
        num_candidates=100,
        num_particles=10,
        optimizer=CEM(elite_fraction=0.1),
        risk_measure=Mean(),
        discount=1.0,
        generator=torch.Generator().manual_seed(seed + 2),
    )
    fit = {"epochs": 50, "batch_size": 32, "holdout_fraction": 0.1, "update_normalizer": True}
    start = time.perf_counter()
    summary = _mpc_run("pets", env, model, planner, fit, PETS_EPISODES, seed)
    returns, phases = summary["returns"], summary["phases"]
    print(f"PETS {[round(r) for r in returns]} ({time.perf_counter() - start:.0f} s)")
    assert phases == ["warmup"] + ["control"] * (PETS_EPISODES - 1)
    last = sum(returns[-3:]) / 3
    assert last >= PETS_MIN_RETURN, returns


@pytest.mark.slow
def test_mbmf_beats_random_on_pendulum():
    """MBMF's model-based part (Nagabandi et al. 2018) beats the trivial controllers on Pendulum.

    A deterministic 2 x 500 ReLU MLP on normalised deltas (``DropoutWorldModel`` with dropout
    0, MSE), random shooting (1000 uniform candidates, horizon 10, the best sequence's first
    action), one random episode, then data aggregation with a refit after every episode. The
    mean return of its last 3 planned episodes must beat the better of 3 episodes of uniformly
    random actions and 3 of the zero action by ``MBMF_MARGIN``. Measured (seed 0, 2 shared
    cores): -1047 (random warm-up), -1155, -1033, -1, -517, -777, -773, -769; last 3 -773
    against zero -1130 and random -1214 (+357), 227 s; with the random baseline drawing from
    the trainer's generator instead of its own the last 3 were -517 (+613).
    """
    torch.set_num_threads(1)
    seed = 0
    torch.manual_seed(seed)
    env = GymTaskEnv("Pendulum-v1")
    model = DropoutWorldModel(3, 1, hidden_sizes=(500, 500), dropout=0.0)
    model_env = DropoutModelEnv.from_env(
        env, model, mode="mean", expected_num_samples=1,
        generator=torch.Generator().manual_seed(seed + 1),
    )  # fmt: skip
    planner = CVaRPlanner(
        model_env,
        planning_horizon=10,
        optim_steps=1,
        num_candidates=1000,
        num_particles=1,
        optimizer=RandomShooting(),
        risk_measure=Mean(),
        discount=1.0,
        generator=torch.Generator().manual_seed(seed + 2),
    )
    fit = {"epochs": 60, "batch_size": 512, "weight_decay_l2": 0.0, "update_normalizer": True}
    start = time.perf_counter()
    summary = _mpc_run("mbmf", env, model, planner, fit, MBMF_EPISODES, seed, baseline_episodes=3)
    returns = summary["returns"]
    trivial = {name: summary["eval"][name]["return_mean"] for name in ("random", "zero")}
    print(
        f"MBMF {[round(r) for r in returns]}, trivial {trivial} "
        f"({time.perf_counter() - start:.0f} s)"
    )
    last = sum(returns[-3:]) / 3
    assert last >= max(trivial.values()) + MBMF_MARGIN, (returns, trivial)
