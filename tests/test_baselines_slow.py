"""Learning checks of the model-based baselines on gymnasium Pendulum-v1 (issue 10, slow).

Each test states its budget and threshold; each must finish within 15 minutes on 2 CPU cores.
"""

from __future__ import annotations

import time

import pytest
import torch

from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.trainers.mbpo import MBPOTrainer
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
    trainer = MBPOTrainer(
        env,
        model,
        agent,
        total_frames=total,
        reward_fn=env.reward_fn,
        model_train_freq=250,
        model_rollouts_per_step=100,
        updates_per_step=10,
        fit_kwargs={"epochs": 50, "batch_size": 256, "holdout_fraction": 0.2},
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
