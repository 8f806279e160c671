"""MBPOTrainer (Janner et al. 2019): the loop, branched rollouts, the data mix, resume."""

from __future__ import annotations

import shutil

import pytest
import torch
from support import mbpo_trainer

from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.results.rows import EPISODE_COLUMNS
from torchrl_ramco.results.summary import RESULTS_KEYS
from torchrl_ramco.trainers.branched_rollouts import _chronological_rows, rollout_length_at
from torchrl_ramco.trainers.checkpoint import load_checkpoint
from torchrl_ramco.trainers.context import SettingsError
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.settings import MBPOSettings
from torchrl_ramco.warmup.random_agent import RandomWarmup
from torchrl_ramco.warmup.sac import SACWarmup


def _eidos(max_steps: int = 10) -> EidosEnv:
    torch.manual_seed(0)  # the env's world is drawn from the global RNG
    return EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=max_steps)


def _build(env=None, *, init=20, seed=0, checkpoint_path=None, cls=None, **kw):
    env = env if env is not None else _eidos()
    obs_dim = env.observation_spec_unbatched["observation"].shape[-1]
    act_dim = env.action_spec_unbatched.shape[-1]
    agent = SACWarmup(env, hidden_sizes=[16], batch_size=16, init_random_frames=init, seed=seed)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        model = GaussianEnsembleWorldModel(
            obs_dim, act_dim, ensemble_size=3, num_elites=2, hidden_sizes=(16,)
        )
    settings = {
        "total_frames": 60,
        "reward_fn": env.reward_fn,
        "model_train_freq": 20,
        "model_rollouts_per_step": 2,
        "updates_per_step": 2,
        "epoch_length": 20,
        "fit": {"epochs": 2, "batch_size": 16},
        "progress": False,
        "generator": torch.Generator().manual_seed(seed),
        "checkpoint_path": checkpoint_path,
        "env_name": "eidos",
        "seed": seed,
    }
    settings.update(kw)
    return mbpo_trainer(env, model, agent, cls=cls or MBPOTrainer, **settings)


def _returns(trainer):
    return [row["return"] for row in trainer.episodes]


def _rows_in(rows: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """For each row of ``rows`` (n, d), whether it equals some row of ``table`` (m, d)."""
    return (rows[:, None, :] == table[None, :, :]).all(-1).any(-1)


def test_smoke_eidos_rows_counts_and_summary():
    trainer = _build(total_frames=60)
    summary = trainer.train()
    assert list(summary) == list(RESULTS_KEYS)
    assert summary["real_steps"] == 60 and summary["algorithm"] == "mbpo"
    assert len(trainer.episodes) == 6
    for k, row in enumerate(trainer.episodes):
        assert tuple(row) == EPISODE_COLUMNS
        phase = "warmup" if k < 2 else "train"  # the 20 random exploration steps
        assert (row["phase"], row["length"], row["episode"]) == (phase, 10, k)
        assert row["real_steps_end"] == 10 * (k + 1)
        assert (row["env"], row["seed"]) == ("eidos", 0)
    # exploration ends at 20: refits at loop steps 0 and 20, epochs of 20 steps; a row's
    # iteration is the epoch of its last step
    assert [r["iteration"] for r in trainer.episodes] == [-1, -1, 0, 0, 1, 1]
    assert trainer.model_fits == 2
    assert trainer.agent.num_updates == 2 * (60 - 20)
    assert len(trainer.agent.replay_buffer) == 60
    # rollouts every model_train_freq steps: 2 batches of 20 * 2 rows; capacity 1 * 20 * 2
    assert trainer.rollouts.batches == 2 and trainer.rollouts.rows_added == 80
    assert len(trainer.rollouts.buffer) == 40
    assert summary["details"]["sac_updates"] == 80
    assert all(torch.isfinite(torch.tensor(_returns(trainer))))
    assert not trainer.agent.stream_open


def test_smoke_antx():
    env = AntXEnv(max_steps=10)
    trainer = _build(env, init=10, total_frames=30, model_train_freq=10, epoch_length=10,
                     env_name="antx")  # fmt: skip
    summary = trainer.train()
    assert summary["episodes"] == 3 and summary["real_steps"] == 30
    assert trainer.model_fits == 2 and len(trainer.rollouts.buffer) > 0
    assert all(row["length"] == 10 for row in trainer.episodes)


def test_branched_rollouts_start_at_real_states_and_use_elites():
    trainer = _build(total_frames=20)  # exploration only: D_env filled, model not yet fitted
    trainer.train()
    trainer._fit_model()
    trainer.model.elite_indices.copy_(torch.tensor([0, 2]))
    seen = []

    def hook(module, args, kwargs, output):
        seen.append(kwargs["members"].clone())

    handle = trainer.model.register_forward_hook(hook, with_kwargs=True)
    trainer.rollouts.set_length(3)  # D_model is empty: a new one of the capacity for 3
    added = trainer.rollouts.generate(40)  # 120 rows: the buffer's capacity 20 * 2 * 3
    handle.remove()
    assert added == 120 and len(seen) == 3
    members = torch.cat(seen)
    assert set(members.tolist()) == {0, 2}  # elites only, both drawn
    rows = _chronological_rows(trainer.rollouts.buffer)
    real = trainer.agent.replay_buffer.storage.get(slice(0, 20))["observation"]
    first, second, third = rows[:40], rows[40:80], rows[80:]
    assert bool(_rows_in(first["observation"], real).all())
    # later steps continue from the model's own next states, not from real ones
    assert torch.equal(second["observation"], first["next", "observation"])
    assert torch.equal(third["observation"], second["next", "observation"])
    assert not bool(_rows_in(second["observation"], real).any())
    # rewards of the known reward function of the row's transition
    expected = trainer.env.reward_fn(
        rows["observation"], rows["action"], rows["next", "observation"]
    )
    assert torch.allclose(rows["next", "reward"], expected)
    assert not bool(rows["next", "done"].any())


def test_termination_fn_stops_rows():
    trainer = _build(total_frames=20)
    trainer.train()
    trainer._fit_model()
    trainer.rollouts.termination_fn = lambda obs, act, nxt: nxt[..., :1] > 0  # about half
    trainer.rollouts.set_length(2)
    added = trainer.rollouts.generate(40)
    rows = _chronological_rows(trainer.rollouts.buffer)
    first = rows[:40]
    terminated = first["next", "terminated"].squeeze(-1)
    assert 0 < int(terminated.sum()) < 40
    assert torch.equal(first["next", "done"], first["next", "terminated"])
    assert added == 40 + int((~terminated).sum())
    # the second step continues exactly the rows that did not terminate
    assert torch.equal(rows[40:]["observation"], first["next", "observation"][~terminated])


def test_sample_batch_mixes_real_and_model_rows():
    trainer = _build(total_frames=30, real_ratio=0.25)
    trainer.train()
    batch = trainer.rollouts.sample_batch()
    assert batch.shape == (16,)
    n_real = int(16 * 0.25)
    real = trainer.agent.replay_buffer.storage.get(slice(0, 30))
    model = _chronological_rows(trainer.rollouts.buffer)

    def key(td):
        return torch.cat([td["observation"], td["action"], td["next", "observation"]], -1)

    in_real = _rows_in(key(batch), key(real))
    in_model = _rows_in(key(batch), key(model))
    assert bool(in_real[:n_real].all()) and not bool(in_model[:n_real].any())
    assert bool(in_model[n_real:].all()) and not bool(in_real[n_real:].any())
    # all real while D_model is empty
    trainer.rollouts.buffer.empty()
    assert bool(_rows_in(key(trainer.rollouts.sample_batch()), key(real)).all())


def test_rollout_length_schedule_and_buffer_resize():
    assert [rollout_length_at(e, 1, (1, 3, 1, 3)) for e in range(5)] == [1, 1, 2, 3, 3]
    lengths = []
    trainer = _build(total_frames=90, rollout_schedule=(1, 3, 1, 3), epoch_length=10,
                     model_train_freq=10, rollout_freq=10)  # fmt: skip
    original = trainer.rollouts.generate

    def spy(n):
        lengths.append((trainer.rollouts.length, trainer.rollouts.buffer._storage.max_size))
        return original(n)

    trainer.rollouts.generate = spy
    trainer.train()
    # epochs 0..6 after 20 exploration steps; capacity 1 * 10 * 2 * length
    assert lengths == [(1, 20), (1, 20), (2, 40), (3, 60), (3, 60), (3, 60), (3, 60)]
    assert len(trainer.rollouts.buffer) == 60


def test_model_buffer_keeps_the_last_retain_epochs():
    batches = []
    trainer = _build(total_frames=80, retain_epochs=2, epoch_length=10, model_train_freq=10,
                     rollout_freq=5)  # fmt: skip
    original = trainer.rollouts.generate

    def spy(n):
        added = original(n)
        batches.append(_chronological_rows(trainer.rollouts.buffer)[-added:])
        return added

    trainer.rollouts.generate = spy
    trainer.train()
    # 12 batches of 5 * 2 rows; capacity 2 epochs * 10 steps * 2 rollouts = the last 4 batches
    assert len(batches) == 12 and all(b.shape == (10,) for b in batches)
    kept = _chronological_rows(trainer.rollouts.buffer)
    assert kept.shape == (40,)
    expected = torch.cat(batches[-4:])
    assert torch.equal(kept["observation"], expected["observation"])
    assert torch.equal(kept["next", "observation"], expected["next", "observation"])


class _CopyingTrainer(MBPOTrainer):
    """Keeps a copy of the checkpoint written at ``copy_at`` real steps (a kill after it)."""

    copy_at = 0
    copy_to = None

    def save(self):
        path = super().save()
        if self.real_steps == self.copy_at:
            shutil.copy(path, self.copy_to)
        return path


def _param_vector(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def test_resume_continues_identically(tmp_path):
    reference = _build(total_frames=70)
    reference.train()
    assert len(reference.episodes) == 7

    # refits at 20 and 40 (before the step that starts an episode): the checkpoints they make
    # due wait for the episode ends at 30 and 50; the one at 50 survives a kill ...
    _CopyingTrainer.copy_at, _CopyingTrainer.copy_to = 50, tmp_path / "at50.pt"
    killed = _build(total_frames=70, checkpoint_path=tmp_path / "ckpt.pt", cls=_CopyingTrainer)
    killed.train()
    assert _returns(killed) == _returns(reference)  # checkpoints do not change the data

    # ... a fresh process rebuilds everything and continues from it
    resumed = _build(total_frames=70, checkpoint_path=tmp_path / "resumed.pt")
    state = load_checkpoint(tmp_path / "at50.pt")
    assert state["counters"]["real_steps"] == 50
    resumed.load_state_dict(state)
    assert len(resumed.episodes) == 5
    resumed.train()
    assert _returns(resumed) == _returns(reference)
    assert [r["real_steps_end"] for r in resumed.episodes] == [10 * k for k in range(1, 8)]
    assert torch.equal(_param_vector(resumed.model), _param_vector(reference.model))
    assert torch.equal(
        _param_vector(resumed.agent.loss_module), _param_vector(reference.agent.loss_module)
    )
    assert resumed.agent.num_updates == reference.agent.num_updates
    assert len(resumed.rollouts.buffer) == len(reference.rollouts.buffer)


def test_bad_arguments_name_the_argument():
    env = _eidos()
    model = GaussianEnsembleWorldModel(3, 2, ensemble_size=2, hidden_sizes=(8,))
    with pytest.raises(SettingsError, match="agent must be a SACWarmup"):
        MBPOTrainer.check_components(env, model, RandomWarmup(env, seed=0), env.reward_fn)
    agent = SACWarmup(env, hidden_sizes=[16], init_random_frames=5, seed=0)
    for values, match in [
        ({"fit": {}}, "fit must set 'epochs'"),
        ({"real_ratio": 1.5, "fit": {"epochs": 1}}, "real_ratio"),
        ({"rollout_schedule": (5, 5, 1, 2), "fit": {"epochs": 1}}, "rollout_schedule"),
        ({"fit": {"epochs": 1, "lr_": 1}}, "fit: unknown keys"),
        ({"fit": {"epochs": 0}}, "fit.epochs must be an int >= 1"),
    ]:
        with pytest.raises(SettingsError, match=match):
            MBPOSettings(total_frames=10, **values)
    no_random = SACWarmup(env, hidden_sizes=[16], init_random_frames=0, seed=0)
    with pytest.raises(SettingsError, match="agent.init_random_frames") as err:
        MBPOTrainer.check_components(env, model, no_random, env.reward_fn)
    assert err.value.field == "agent.init_random_frames"
    with pytest.raises(ValueError, match="reward_fn is None"):
        mbpo_trainer(env, model, agent, total_frames=10, fit={"epochs": 1})
    other = SACWarmup(_eidos(), hidden_sizes=[16], init_random_frames=5, seed=0)
    with pytest.raises(ValueError, match="agent must act on env"):
        mbpo_trainer(env, model, other, total_frames=10, reward_fn=env.reward_fn,
                    fit={"epochs": 1})  # fmt: skip
    wrong = GaussianEnsembleWorldModel(4, 2, ensemble_size=2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="model has observation_dim=4"):
        mbpo_trainer(env, wrong, agent, total_frames=10, reward_fn=env.reward_fn,
                    fit={"epochs": 1})  # fmt: skip
    batched = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10, batch_size=(2,))
    agent_b = SACWarmup(batched, hidden_sizes=[16], init_random_frames=5, seed=0)
    with pytest.raises(ValueError, match="env must be unbatched"):
        mbpo_trainer(batched, model, agent_b, total_frames=10, reward_fn=env.reward_fn,
                    fit={"epochs": 1})  # fmt: skip


def test_stream_continues_episodes_and_refuses_checkpoints_while_open():
    env = _eidos()
    agent = SACWarmup(env, hidden_sizes=[16], batch_size=8, init_random_frames=5, seed=0)
    data = torch.cat([agent.stream(1, learn=False) for _ in range(25)])
    # one episode of 10 steps runs over ten calls: each observation follows the last
    follows = (data["observation"][1:] == data["next", "observation"][:-1]).all(-1)
    assert follows.tolist() == [k % 10 != 9 for k in range(24)]
    assert len(agent.episode_returns) == 2 and agent.num_updates == 0
    assert len(agent.replay_buffer) == 25
    with pytest.raises(RuntimeError, match="close_stream"):
        agent.state_dict()
    with agent.rng_scope(), pytest.raises(RuntimeError, match="rng_scope"):
        agent.state_dict()
    agent.close_stream()
    assert agent.state_dict()["frames"] == 25
    losses = agent.gradient_steps(3)
    assert agent.num_updates == 3 and set(losses) >= {"loss_actor", "loss_qvalue"}


def test_baselines_run_first_as_eval_rows_and_not_again_on_resume(tmp_path):
    from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy

    def build(**kw):
        env = _eidos()
        gen = torch.Generator().manual_seed(3)
        baselines = {"random": UniformPolicy(env.action_spec, gen),
                     "zero": ZeroPolicy(env.action_spec)}  # fmt: skip
        return _build(env, total_frames=70, baselines=baselines, baseline_episodes=2,
                      generators={"random": gen}, **kw)  # fmt: skip

    reference = build()
    reference.train()
    rows = reference.episodes
    assert [r["phase"] for r in rows[:4]] == ["eval"] * 4
    assert [r["algorithm"] for r in rows] == ["random"] * 2 + ["zero"] * 2 + ["mbpo"] * 7
    assert [r["real_steps_end"] for r in rows] == [0] * 4 + [10 * k for k in range(1, 8)]
    assert [r["episode"] for r in rows] == list(range(11))
    assert reference.real_steps == 70 and len(reference.agent.replay_buffer) == 70
    summary = reference.summary()
    assert list(summary["eval"]) == ["random", "zero"] and summary["episodes"] == 7

    _CopyingTrainer.copy_at, _CopyingTrainer.copy_to = 50, tmp_path / "at50.pt"
    killed = build(checkpoint_path=tmp_path / "ckpt.pt", cls=_CopyingTrainer)
    killed.train()
    assert _returns(killed) == _returns(reference)
    resumed = build(checkpoint_path=tmp_path / "resumed.pt")
    resumed.load_state_dict(load_checkpoint(tmp_path / "at50.pt"))
    resumed.train()  # the baselines are not run again
    assert _returns(resumed) == _returns(reference)
    assert [r["algorithm"] for r in resumed.episodes] == [r["algorithm"] for r in rows]
    assert torch.equal(_param_vector(resumed.model), _param_vector(reference.model))

    with pytest.raises(ValueError, match="baselines: names must be non-empty strings"):
        _build(baselines={"mbpo": ZeroPolicy(_eidos().action_spec)}, baseline_episodes=1)
    with pytest.raises(ValueError, match="baseline_episodes must be an int >= 0"):
        _build(baseline_episodes=-1)
