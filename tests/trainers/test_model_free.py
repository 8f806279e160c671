"""ModelFreeTrainer (SAC, PPO, DDPG): rows, evaluations, exact resume, checks, baselines, logger."""

from __future__ import annotations

import math
import shutil

import pytest
import torch
from support import model_free_trainer
from torchrl.record.loggers import CSVLogger

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.results.rows import EPISODE_COLUMNS
from torchrl_ramco.results.summary import RESULTS_KEYS
from torchrl_ramco.trainers.baselines import ZeroPolicy
from torchrl_ramco.trainers.context import SettingsError
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco.trainers.settings import ModelFreeSettings
from torchrl_ramco.warmup.base import make_warmup_agent
from torchrl_ramco.warmup.random_agent import RandomWarmup

OFF_POLICY = {"hidden_sizes": [16], "batch_size": 16, "init_random_frames": 20,
              "frames_per_batch": 20}  # fmt: skip
TINY = {
    "sac": OFF_POLICY,
    "ppo": {"hidden_sizes": [16], "frames_per_batch": 40, "num_epochs": 2, "minibatch_size": 20},
    "ddpg": OFF_POLICY,
}
ALGORITHMS = list(TINY)


def _eidos(seed: int = 0, **kw) -> EidosEnv:
    torch.manual_seed(seed)  # the env's noise generator is seeded from the global RNG
    return EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10, **kw)


def _agent(name, env):
    return make_warmup_agent(name, env, seed=0, **TINY[name])


def _build(name, env=None, *, cls=ModelFreeTrainer, evaluations=None, **kw):
    """A trainer on a fresh env and agent; ``evaluations=(every, episodes)`` adds an eval env."""
    env = env if env is not None else _eidos()
    settings = {"algorithm": name, "env_name": "eidos", "seed": 0, "progress": False}
    if evaluations is not None:
        every, episodes = evaluations
        settings.update(eval_env=_eidos(1), eval_every=every, eval_episodes=episodes)
    settings.update(kw)
    return model_free_trainer(env, _agent(name, env), cls=cls, **settings)


def _rows(rows, drop=("wall_s",)):
    """Rows without ``drop``, NaN as a string (NaN != NaN would fail every comparison)."""
    return [
        {k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
         for k, v in row.items() if k not in drop}
        for row in rows
    ]  # fmt: skip


def _same_state(a, b):
    """Whether two state dicts of tensors hold equal tensors under the same names."""
    return list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)


class _CopyingTrainer(ModelFreeTrainer):
    """Records the real-step count of every save and copies the checkpoint of ``copy_at``."""

    copy_at: int = -1
    copy_to = None

    def save(self):
        path = super().save()
        self.saved = [*getattr(self, "saved", []), self.real_steps]
        if self.real_steps == self.copy_at:
            shutil.copy(path, self.copy_to)
        return path


# episodes end at 10, 20, ..., 80; (phase, iteration) of each: SAC / DDPG take 20 random
# frames and learn every 20 frames after, PPO learns on batches of 40 frames from the start
PHASES = {
    "sac": (["warmup"] * 2 + ["train"] * 6, [-1, -1, 0, 0, 1, 1, 2, 2]),
    "ppo": (["train"] * 8, [0, 0, 0, 0, 1, 1, 1, 1]),
    "ddpg": (["warmup"] * 2 + ["train"] * 6, [-1, -1, 0, 0, 1, 1, 2, 2]),
}
# gradient steps after 85 frames: SAC / DDPG 20 after each of the bursts at 20, 40, 60, 80;
# PPO 2 epochs x 2 minibatches on each of the batches ending at 40 and 80
UPDATES = {"sac": 80, "ppo": 8, "ddpg": 80}
LOSSES = {"sac": "loss_qvalue", "ppo": "loss_objective", "ddpg": "loss_value"}


@pytest.mark.parametrize("name", ALGORITHMS)
def test_rows_phases_iterations_and_summary(name):
    trainer = _build(name, total_frames=85)
    summary = trainer.train()
    assert list(summary) == list(RESULTS_KEYS)
    assert summary["real_steps"] == 85 == trainer.agent.frames
    assert (summary["algorithm"], summary["env"], summary["seed"]) == (name, "eidos", 0)
    rows = trainer.episodes
    assert len(rows) == 8  # the unfinished last episode (steps 81-85) has no row
    for k, row in enumerate(rows):
        assert tuple(row) == EPISODE_COLUMNS
        assert (row["algorithm"], row["env"], row["seed"]) == (name, "eidos", 0)
        assert (row["episode"], row["real_steps_end"], row["length"]) == (k, 10 * (k + 1), 10)
        assert math.isnan(row["forward_m"]) and math.isfinite(row["return"])
    phases, iterations = PHASES[name]
    assert [r["phase"] for r in rows] == phases == summary["phases"]
    assert [r["iteration"] for r in rows] == iterations
    assert summary["episodes"] == 8 and summary["returns"] == [r["return"] for r in rows]
    assert summary["real_steps_end"] == [10 * k for k in range(1, 9)]
    assert summary["eval"] == {}
    details = summary["details"]
    assert list(details) == ["updates", "evaluations", "eval_return_last", "last_losses"]
    assert details["updates"] == UPDATES[name] == trainer.agent.num_updates
    assert details["evaluations"] == 0 and math.isnan(details["eval_return_last"])
    assert LOSSES[name] in details["last_losses"]
    assert details["last_losses"] == trainer.agent.last_losses
    assert not trainer.agent.stream_open  # closed at the end: no state left in the collector


@pytest.mark.parametrize("name", ALGORITHMS)
def test_evaluations_at_multiples_take_no_step_and_leave_training_alone(name):
    plain = _build(name, total_frames=60)
    plain.train()
    trainer = _build(name, total_frames=60, evaluations=(25, 2))
    summary = trainer.train()
    rows = trainer.episodes
    # recorded in order: the evaluation at 25 between the episodes ending at 20 and 30
    assert [(r["phase"] == "eval", r["real_steps_end"]) for r in rows] == [
        (False, 10), (False, 20), (True, 25), (True, 25), (False, 30), (False, 40),
        (False, 50), (True, 50), (True, 50), (False, 60),
    ]  # fmt: skip
    evals = [r for r in rows if r["phase"] == "eval"]
    assert all(r["algorithm"] == name for r in rows)
    assert all((r["length"], r["iteration"]) == (10, -1) for r in evals)
    assert [r["episode"] for r in rows] == list(range(10))
    # the evaluations take no real step and change nothing of the training episodes (only
    # their place in the run's rows, ``episode``, and the clock)
    train = [r for r in rows if r["phase"] != "eval"]
    assert _rows(train, drop=("wall_s", "episode")) == _rows(plain.episodes, ("wall_s", "episode"))
    assert trainer.real_steps == 60 and trainer.agent.frames == 60
    assert trainer.agent.num_updates == plain.agent.num_updates
    assert _same_state(trainer.agent.loss_module.state_dict(), plain.agent.loss_module.state_dict())
    # both evaluations start from the same states (eval_seed); the policy has learned between
    returns = [r["return"] for r in evals]
    assert returns[0] != returns[1] and returns[:2] != returns[2:]
    assert summary["eval"][name]["real_steps_end"] == [25, 25, 50, 50]
    assert summary["eval"][name]["returns"] == returns and summary["episodes"] == 6
    details = summary["details"]
    assert details["evaluations"] == 2 == trainer.evaluations
    assert details["eval_return_last"] == pytest.approx(sum(returns[2:]) / 2)

    # an unchanged policy evaluates identically: eval_env is reseeded every time
    first, second = trainer.evaluate(), trainer.evaluate()
    assert [r["return"] for r in first] == [r["return"] for r in second]
    assert [r["real_steps_end"] for r in first + second] == [60] * 4
    assert trainer.evaluations == 4 and len(trainer.episodes) == 14 and trainer.real_steps == 60


@pytest.mark.parametrize("name", ALGORITHMS)
def test_resume_from_a_checkpoint_continues_exactly(name, tmp_path):
    settings = {"total_frames": 90, "checkpoint_every": 25, "evaluations": (30, 1)}
    reference = _build(name, **settings)
    reference.train()
    assert len(reference.episodes) == 12  # 9 training episodes, evaluations at 30, 60, 90

    killed = _build(name, cls=_CopyingTrainer, checkpoint_path=tmp_path / "ckpt.pt", **settings)
    killed.copy_at, killed.copy_to = 50, tmp_path / "at50.pt"
    killed.train()
    # due at 25 and 75 (mid-episode), written at the next episode ends; and at the end
    assert killed.saved == [30, 50, 80, 90]
    assert _rows(killed.episodes) == _rows(reference.episodes)  # checkpoints change no data

    state = torch.load(tmp_path / "at50.pt", weights_only=False)
    assert state["counters"]["real_steps"] == 50 and state["counters"]["evaluations"] == 1
    if name == "ppo":  # inside the on-policy batch of frames 41-80
        assert state["agent"]["pending"].numel() == 10
    else:  # 10 frames of the next burst's 20 already in
        assert state["agent"]["frames_to_learn"] == 10
    # a fresh process rebuilds everything the same way and continues from it
    resumed = _build(name, checkpoint_path=tmp_path / "resumed.pt", **settings)
    resumed.load_state_dict(state)
    assert len(resumed.episodes) == 6 and resumed.real_steps == 50
    summary = resumed.train()
    assert _rows(resumed.episodes) == _rows(reference.episodes)
    assert resumed.agent.num_updates == reference.agent.num_updates > 0
    assert _same_state(
        resumed.agent.loss_module.state_dict(), reference.agent.loss_module.state_dict()
    )
    assert summary["details"]["evaluations"] == 3 and summary["real_steps"] == 90


def test_bad_arguments_name_the_argument():
    env = _eidos()
    agent = _agent("sac", env)
    for setting, match in [
        ({"total_frames": 0}, "total_frames must be an int >= 1"),
        ({"eval_every": 0}, "eval_every must be None or an int >= 1"),
        ({"eval_episodes": 0}, "eval_episodes must be an int >= 1"),
        ({"checkpoint_every": 0}, "checkpoint_every must be None or an int >= 1"),
        ({"eval_every": 10}, "eval_env must be a torchrl EnvBase when eval_every is set"),
        ({"eval_every": 10, "eval_env": env}, "eval_env must be another env than env"),
        ({"baselines": {"sac": ZeroPolicy(env.action_spec)}, "baseline_episodes": 1},
         r"baselines: names must be non-empty strings other than the algorithm's \('sac'\)"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            model_free_trainer(env, agent, **{"total_frames": 10, **setting})
    with pytest.raises(ValueError, match="agent must be a learning WarmupAgent .* RandomWarmup"):
        model_free_trainer(env, RandomWarmup(env, seed=0), total_frames=10)
    with pytest.raises(ValueError, match="agent must act on env"):
        model_free_trainer(env, _agent("sac", _eidos()), total_frames=10)
    used = _agent("ppo", env)
    used.collect(10, progress=False)
    with pytest.raises(ValueError, match="agent must be fresh .* got 10 frames"):
        model_free_trainer(env, used, total_frames=10, algorithm="ppo")
    batched = _eidos(batch_size=(2,))
    with pytest.raises(ValueError, match=r"env must be unbatched \(batch_size \(\)\), got \(2,\)"):
        model_free_trainer(batched, _agent("sac", batched), total_frames=10)
    # the settings alone, before anything is built
    with pytest.raises(SettingsError, match="eval_episodes must be an int >= 1") as err:
        ModelFreeSettings(total_frames=10, eval_episodes=0)
    assert err.value.field == "eval_episodes"
    ok = model_free_trainer(env, agent, total_frames=10, checkpoint_every=None)
    assert ok.settings.checkpoint_every is None and ok.eval_seed == 0


def test_baselines_run_first_once_and_not_again_on_resume(tmp_path):
    def build(**kw):
        env = _eidos()
        return _build("sac", env, total_frames=50, checkpoint_every=20,
                      baselines={"zero": ZeroPolicy(env.action_spec)}, baseline_episodes=2,
                      **kw)  # fmt: skip

    reference = build()
    summary = reference.train()
    rows = reference.episodes
    assert [(r["algorithm"], r["phase"], r["real_steps_end"]) for r in rows[:2]] == [
        ("zero", "eval", 0), ("zero", "eval", 0),
    ]  # fmt: skip
    assert all(r["length"] == 10 for r in rows[:2]) and rows[0]["return"] != rows[1]["return"]
    assert [(r["algorithm"], r["real_steps_end"]) for r in rows[2:]] == [
        ("sac", 10 * k) for k in range(1, 6)
    ]
    assert [r["episode"] for r in rows] == list(range(7)) and reference.real_steps == 50
    assert list(summary["eval"]) == ["zero"] and summary["episodes"] == 5

    killed = build(cls=_CopyingTrainer, checkpoint_path=tmp_path / "ckpt.pt")
    killed.copy_at, killed.copy_to = 20, tmp_path / "at20.pt"
    killed.train()
    assert _rows(killed.episodes) == _rows(rows)
    state = torch.load(tmp_path / "at20.pt", weights_only=False)
    assert state["counters"]["baselines_done"] is True
    resumed = build(checkpoint_path=tmp_path / "resumed.pt")
    resumed.load_state_dict(state)
    resumed.train()  # the baselines are not run again
    assert _rows(resumed.episodes) == _rows(rows)
    assert [r["algorithm"] for r in resumed.episodes].count("zero") == 2


def _scalars(path):
    lines = path.read_text().splitlines()
    return [(int(step), float(value)) for step, value in (line.split(",") for line in lines)]


def test_logger_gets_episode_loss_and_evaluation_scalars(tmp_path):
    logger = CSVLogger("run", log_dir=str(tmp_path))
    trainer = _build("sac", total_frames=40, evaluations=(20, 1), logger=logger)
    trainer.train()
    scalars = tmp_path / "run" / "scalars"
    train = [r for r in trainer.episodes if r["phase"] != "eval"]
    evals = [r for r in trainer.episodes if r["phase"] == "eval"]
    assert _scalars(scalars / "train" / "episode_return.csv") == [
        (r["real_steps_end"], r["return"]) for r in train
    ]
    lengths = _scalars(scalars / "train" / "episode_length.csv")
    assert lengths == [(s, 10.0) for s in (10, 20, 30, 40)]
    assert _scalars(scalars / "eval" / "return_mean.csv") == [
        (r["real_steps_end"], r["return"]) for r in evals
    ]
    assert [r["real_steps_end"] for r in evals] == [20, 40]
    # the agent's losses at every episode end once it has learned (first burst at step 20)
    assert [s for s, _ in _scalars(scalars / "sac" / "loss_qvalue.csv")] == [20, 30, 40]
