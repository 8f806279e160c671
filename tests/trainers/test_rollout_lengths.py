"""Real episodes of different lengths (early termination) through rollouts, logs and the loop.

``InvertedPendulum-v5`` terminates within a few steps under random or poorly planned actions,
so its episodes differ in length: they are padded to a common ``T`` and ``VALID_KEY`` marks
their real steps (trainers/rollout.py); every consumer counts those only.
"""

import math
from pathlib import Path

import pytest
import torch
from support import ramco_trainer
from support.recipe_runs import run_recipe
from support.rollout_data import random_rollouts as system_rollouts
from tensordict import TensorDict
from torchrl.envs import SerialEnv

from torchrl_ramco.envs.gym import GymTaskEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.fitting.validation import multi_step_validation
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.results.episode_log import EpisodeLog, rollout_returns, rollout_values
from torchrl_ramco.results.rows import read_episodes_csv
from torchrl_ramco.results.transitions import (
    TRANSITION_KEYS,
    VALID_KEY,
    episode_lengths,
    valid_mask,
    valid_steps,
)
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.trainers.rollout import controlled_rollouts, random_rollouts
from torchrl_ramco.warmup.random_agent import RandomWarmup

ROOT = Path(__file__).resolve().parents[2]
ENV_ID = "InvertedPendulum-v5"


def _pendulum(seed=0):
    env = GymTaskEnv(ENV_ID)
    env.set_seed(seed)
    return env


def _done_lengths(rollouts):
    """Steps up to and including each row's first done flag (the row's length if none)."""
    done = rollouts.get(("next", "done")).squeeze(-1)
    return [int(row.nonzero()[0]) + 1 if row.any() else row.numel() for row in done]


def _check_padded(rollouts):
    mask = valid_mask(rollouts)
    lengths = episode_lengths(rollouts)
    # The real steps are a prefix of each row and end at its done flag.
    assert torch.equal(mask, torch.arange(rollouts.shape[-1]) < lengths.unsqueeze(-1))
    assert lengths.tolist() == _done_lengths(rollouts)
    assert int(lengths.max()) == rollouts.shape[-1]
    flat = valid_steps(rollouts)
    assert flat.shape == (int(lengths.sum()),)
    # Episode by episode, in time order, padding dropped.
    pieces = [rollouts[k, :n] for k, n in enumerate(lengths.tolist())]
    assert torch.equal(flat["observation"], torch.cat([p["observation"] for p in pieces]))
    assert int(flat.get(("next", "done")).sum()) == sum(
        bool(p.get(("next", "done"))[-1]) for p in pieces
    )


# ----------------------------------------------------------------------------- rollouts
def test_controlled_rollouts_of_different_lengths_are_padded_and_masked():
    env = _pendulum()
    policy = UniformPolicy(env.action_spec, torch.Generator().manual_seed(0))
    rollouts, planner_policy = controlled_rollouts(env, policy, 3, max_steps=1000, progress=False)
    lengths = episode_lengths(rollouts).tolist()
    assert rollouts.shape == (3, max(lengths))
    assert len(set(lengths)) > 1  # the case that crashed in torch.cat
    assert all(n < 1000 for n in lengths)  # all terminated
    _check_padded(rollouts)
    # One policy call per real step, none for the padding.
    assert len(planner_policy.planning_ms) == sum(lengths)
    # Padding is zeros and never done.
    pad = ~valid_mask(rollouts)
    assert not bool(rollouts.get(("next", "done")).squeeze(-1)[pad].any())
    assert bool((rollouts.get(("next", "reward")).squeeze(-1)[pad] == 0).all())


def test_random_rollouts_are_padded_the_same_way():
    rollouts = random_rollouts(_pendulum(1), 4, max_steps=1000, generator=torch.Generator())
    assert rollouts.shape[0] == 4
    _check_padded(rollouts)


def test_fixed_length_rollouts_are_all_valid():
    env = GymTaskEnv("Pendulum-v1", max_steps=7)  # never terminates: truncated at 7
    env.set_seed(0)
    rollouts = random_rollouts(env, 2, max_steps=7, generator=torch.Generator().manual_seed(0))
    assert rollouts.shape == (2, 7)
    assert bool(valid_mask(rollouts).all())
    assert torch.equal(valid_steps(rollouts)["action"], rollouts.reshape(-1)["action"])


def test_batched_env_rows_end_at_their_own_done_flags():
    env = SerialEnv(2, lambda: GymTaskEnv(ENV_ID))
    env.set_seed(0)
    policy = UniformPolicy(env.action_spec, torch.Generator().manual_seed(0))
    rollouts, planner_policy = controlled_rollouts(env, policy, 4, max_steps=1000, progress=False)
    assert rollouts.shape[0] == 4
    _check_padded(rollouts)
    lengths = episode_lengths(rollouts).tolist()
    # Every row ran to its own termination (none was cut when its neighbour fell) ...
    assert all(
        bool(d)
        for d in rollouts.get(("next", "done")).squeeze(-1)[
            torch.arange(4), episode_lengths(rollouts) - 1
        ]
    )
    assert lengths[0] != lengths[1] or lengths[2] != lengths[3]
    # ... and a batched rollout took as many planner calls as its longest row.
    assert len(planner_policy.planning_ms) == max(lengths[:2]) + max(lengths[2:])
    env.close()


# ------------------------------------------------------------------------ episode log
def _padded(lengths, T, *, reward=None, batch=None):
    n = len(lengths)
    mask = torch.arange(T) < torch.tensor(lengths).unsqueeze(-1)
    reward = (
        torch.rand(n, T, 1, generator=torch.Generator().manual_seed(0))
        if reward is None
        else reward
    )
    x = torch.cumsum(torch.ones(n, T, 1), 1)  # position t + 1 after step t
    return TensorDict(
        {
            "observation": x - 1,
            ("next", "observation"): x,
            ("next", "reward"): torch.where(mask.unsqueeze(-1), reward, torch.zeros_like(reward)),
            ("next", "done"): (
                torch.arange(T) == torch.tensor(lengths).unsqueeze(-1) - 1
            ).unsqueeze(-1),
            VALID_KEY: mask,
        },
        batch_size=[n, T],
    )


def test_record_rollouts_counts_real_steps_of_batched_rollouts():
    # B = 2: rollouts (rows 0, 1) and (rows 2, 3), real lengths 5, 2 | 3, 1.
    rollouts = _padded([5, 2, 3, 1], 5)
    log = EpisodeLog(
        algorithm="pets",
        batch_size=(2,),
        forward_displacement=lambda td: (
            td.get(("next", "observation"))[..., -1, 0] - td.get("observation")[..., 0, 0]
        ),
    )
    rows = log.record_rollouts("control", rollouts, real_steps=100, t0=0.0, t1=2.0, iteration=3)
    assert [r["length"] for r in rows] == [5, 2, 3, 1]
    # A rollout's episodes end with it: after 7 real steps, then 7 + 4.
    assert [r["real_steps_end"] for r in rows] == [107, 107, 111, 111]
    assert [r["wall_s"] for r in rows] == [1.0, 1.0, 2.0, 2.0]
    reward = rollouts.get(("next", "reward")).squeeze(-1)
    expected = [float(reward[k, :n].sum()) for k, n in enumerate([5, 2, 3, 1])]
    assert [r["return"] for r in rows] == pytest.approx(expected, rel=1e-6)
    # Forward displacement up to the last real step: its length.
    assert [r["forward_m"] for r in rows] == [5.0, 2.0, 3.0, 1.0]
    ev = log.record_rollouts("eval", rollouts, real_steps=111, t0=2.0, t1=3.0, algorithm="zero")
    assert [r["real_steps_end"] for r in ev] == [111] * 4
    assert [r["length"] for r in ev] == [5, 2, 3, 1]


def test_returns_and_forward_ignore_the_padding_values():
    rollouts = _padded([4, 2], 4)
    garbage = rollouts.clone()
    pad = ~garbage[VALID_KEY]
    for key in [("next", "reward"), "observation", ("next", "observation")]:
        value = garbage.get(key)
        value[pad] = 1e6
    fwd = lambda td: td.get(("next", "observation"))[..., -1, 0] - td.get("observation")[..., 0, 0]  # noqa: E731
    assert rollout_returns(garbage) == rollout_returns(rollouts)
    assert rollout_values(fwd, garbage) == rollout_values(fwd, rollouts) == [4.0, 2.0]


def test_valid_key_must_match_the_batch():
    td = TensorDict({VALID_KEY: torch.ones(2, 3)}, batch_size=[2, 3])  # float, not bool
    with pytest.raises(ValueError, match=r"^rollouts: .*bool"):
        valid_mask(td)


# ----------------------------------------------------------------------- validation
def _linear(s, a):
    return 0.9 * s + 0.1 * a[..., :1]


def test_multi_step_validation_uses_only_windows_inside_the_real_steps():
    # A deterministic model (no dropout): the padded batch gives the window-weighted mean of
    # the trajectories validated one by one.
    torch.manual_seed(0)
    model = DropoutWorldModel(3, 2, hidden_sizes=(8, 8), dropout=0.0)
    traj = system_rollouts(_linear, 2, 12, torch.Generator().manual_seed(1), clamp_s0=False)
    lengths = [12, 7]
    padded = traj.clone()
    padded[VALID_KEY] = torch.arange(12) < torch.tensor(lengths).unsqueeze(-1)
    for key in ["observation", "action", ("next", "observation")]:
        value = padded.get(key)
        value[~padded[VALID_KEY]] = 0.0  # what controlled_rollouts pads with
    horizons = (1, 5, 10)
    table = multi_step_validation(model, padded, horizons=horizons, num_samples=1)
    full = multi_step_validation(model, traj[:1], horizons=horizons, num_samples=1)
    with pytest.warns(UserWarning, match="exceed the trajectory length 7"):
        short = multi_step_validation(model, traj[1:, :7], horizons=horizons, num_samples=1)
    assert table.horizons == [1, 5, 10]
    assert table.num_windows == [12 + 7, 8 + 3, 3]
    assert short.horizons == [1, 5]
    for i, h in enumerate(horizons):
        if h <= 7:
            w1, w2 = full.num_windows[i], short.num_windows[i]
            expected = (w1 * full.mse_raw[i] + w2 * short.mse_raw[i]) / (w1 + w2)
        else:
            expected = full.mse_raw[i]
        assert table.mse_raw[i] == pytest.approx(expected, rel=1e-5)


def test_multi_step_validation_skips_horizons_longer_than_every_episode():
    model = DropoutWorldModel(3, 2, hidden_sizes=(8, 8), dropout=0.0)
    traj = system_rollouts(_linear, 2, 10, torch.Generator().manual_seed(1))
    traj[VALID_KEY] = torch.arange(10) < torch.tensor([[4], [6]])
    with pytest.warns(UserWarning, match=r"horizons \[10\] exceed the trajectory length 6"):
        table = multi_step_validation(model, traj, horizons=(1, 5, 10), num_samples=1)
    assert table.horizons == [1, 5]
    assert table.num_windows == [10, 2]
    with pytest.raises(ValueError, match="^trajectories: .*prefix"):
        traj[VALID_KEY] = torch.tensor([[True, False, True] + [False] * 7] * 2)
        multi_step_validation(model, traj, horizons=(1,), num_samples=1)


# ---------------------------------------------------------------------------- the loop
def test_ramco_loop_on_an_env_that_terminates_early():
    torch.manual_seed(0)
    env = _pendulum()
    gens = {n: torch.Generator().manual_seed(k) for k, n in enumerate(["fit", "plan", "m", "b"])}
    model = DropoutWorldModel(4, 1, hidden_sizes=(16, 16))
    planner = CVaRPlanner(
        DropoutModelEnv.from_env(env, model, generator=gens["m"]),
        planning_horizon=2,
        optim_steps=1,
        num_candidates=8,
        num_particles=2,
        generator=gens["plan"],
    )
    calls = []

    class CountingUniform(UniformPolicy):
        def __call__(self, td):
            calls.append(td.batch_size)
            return super().__call__(td)

    trainer = ramco_trainer(
        env,
        model,
        planner,
        RandomWarmup(env, frames_per_batch=30, seed=0),
        warmup_frames=30,
        num_iterations=2,
        max_episode_steps=1000,
        rollouts_per_iteration=2,
        baseline_episodes=2,
        baselines={"random": CountingUniform(env.action_spec, gens["b"])},
        fit={"epochs": 2, "batch_size": 16},
        validation={"horizons": (1, 5, 1000), "num_samples": 2},
        generator=gens["fit"],
        generators=gens,
        env_name=ENV_ID,
        seed=0,
        progress=False,
    )
    with pytest.warns(UserWarning, match="exceed the trajectory length"):
        summary = trainer.train()

    rows = trainer.episodes
    evals = [r for r in rows if r["phase"] == "eval"]
    control = [r for r in rows if r["phase"] == "control"]
    assert len(evals) == 2 and len(control) == 4
    # Baseline episodes: their lengths are the real steps the controller was asked for.
    assert sum(r["length"] for r in evals) == len(calls)
    assert all(r["real_steps_end"] == 0 for r in evals)
    # Reward 1 per step that does not end the episode (all of them terminated).
    assert all(r["return"] == r["length"] - 1 for r in evals)

    # D: the warm-up, then each control episode's real steps only, in order.
    lengths = [r["length"] for r in control]
    assert all(0 < n < 1000 for n in lengths)
    assert len(set(lengths + [r["length"] for r in evals])) > 1  # different lengths
    assert trainer.dataset.shape == (30 + sum(lengths),)
    assert summary["real_steps"] == trainer.real_steps == 30 + sum(lengths)
    assert set(trainer.dataset.keys(include_nested=True, leaves_only=True)) == set(TRANSITION_KEYS)
    control_data = trainer.dataset[30:]
    ends = control_data.get(("next", "done")).squeeze(-1).nonzero().squeeze(-1) + 1
    assert ends.tolist() == list(torch.tensor(lengths).cumsum(0))  # one done per episode, last
    assert [r["real_steps_end"] for r in control] == (30 + torch.tensor(lengths).cumsum(0)).tolist()
    starts = [0, *ends.tolist()[:-1]]
    reward = control_data.get(("next", "reward")).squeeze(-1)
    returns = [float(reward[a:b].sum()) for a, b in zip(starts, ends.tolist())]
    assert [r["return"] for r in control] == pytest.approx(returns)
    assert [r["return"] for r in control] == [float(n - 1) for n in lengths]
    # Validation windows only inside the real steps of the last iteration's two episodes.
    assert trainer.validation.horizons[0] == 1
    assert trainer.validation.num_windows[0] == sum(lengths[2:])
    assert 1000 not in trainer.validation.horizons
    assert math.isfinite(summary["details"]["iterations"][-1]["return_mean"])


def test_pets_recipe_smoke_on_a_terminating_env(tmp_path):
    out = tmp_path / "run"
    cmd = [
        str(ROOT / "recipes" / "baselines.py"),
        "algo=pets",
        "env=gym",
        f"env.id={ENV_ID}",
        "experiment=smoke",
        "trainer.rollouts_per_iteration=2",
        "trainer.baseline_episodes=2",
        f"hydra.run.dir={out}",
    ]
    proc = run_recipe(cmd[0], cmd[1:], tmp_path, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_episodes_csv(out / "episodes.csv")
    control = [r for r in rows if r["phase"] == "control"]
    assert control and all(0 < r["length"] < 1000 for r in control)
