import logging
import math
from pathlib import Path

import pytest
import torch
from support import T, make_trainer, ramco_trainer
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.modules.world_model import DropoutWorldModel, NonFinitePredictionError
from torchrl_ramco.results.rows import EPISODE_COLUMNS, read_episodes_csv, write_episodes_csv
from torchrl_ramco.trainers.checkpoint import load_checkpoint
from torchrl_ramco.trainers.context import RunContext, SettingsError
from torchrl_ramco.trainers.protocols import PlannerProtocol, WarmupAgentProtocol
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.rollout import PlannerPolicy, random_rollouts
from torchrl_ramco.trainers.settings import RAMCOSettings


def test_algorithm_1_fills_dataset_and_reports():
    trainer = make_trainer()
    summary = trainer.train()
    # Warm-up frames plus C episodes of T steps per iteration, nothing lost, nothing extra
    # (the random baseline episodes are not part of D).
    assert trainer.dataset.shape == (40 + 2 * T,)
    assert summary["real_steps"] == 40 + 2 * T
    assert len(summary["details"]["iterations"]) == 2
    assert [e["phase"] for e in trainer.episodes].count("control") == 2
    assert [e["phase"] for e in trainer.episodes].count("eval") == 1
    actions = trainer.dataset["action"]
    assert bool(((actions >= -1) & (actions <= 1)).all())
    assert trainer.validation.horizons == [1, 5]
    for row in summary["details"]["iterations"]:
        assert row["planner_ms_per_step"] > 0
        assert row["fallbacks"] == 0


def test_same_seed_same_run():
    a, b = make_trainer(seed=3), make_trainer(seed=3)
    a.train()
    b.train()
    assert torch.equal(a.dataset["action"], b.dataset["action"])
    assert [e["return"] for e in a.episodes] == [e["return"] for e in b.episodes]
    c = make_trainer(seed=4)
    c.train()
    assert not torch.equal(a.dataset["action"], c.dataset["action"])


def test_resume_from_checkpoint_equals_uninterrupted(tmp_path):
    full = make_trainer(iterations=2)
    full.train()
    first = make_trainer(iterations=1, checkpoint_path=tmp_path / "ckpt.pt")
    first.train()
    # A fresh process: everything rebuilt (consuming the global RNG differently), then restored.
    torch.rand(100)
    resumed = make_trainer(iterations=2)
    resumed.load_state_dict(load_checkpoint(tmp_path / "ckpt.pt"))
    assert resumed.iteration == 1
    resumed.train()
    assert (resumed.dataset == full.dataset).all()
    assert [e["return"] for e in resumed.episodes] == [e["return"] for e in full.episodes]


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "forward_m")} for r in rows]


def test_rows_follow_the_results_format(tmp_path):
    trainer = make_trainer(seed=7, algorithm="pets", env_name="eidos")
    summary = trainer.train()
    rows = trainer.episodes
    assert all(tuple(r) == EPISODE_COLUMNS for r in rows)
    assert [r["episode"] for r in rows] == list(range(7))
    assert [r["phase"] for r in rows] == ["eval"] + ["warmup"] * 4 + ["control"] * 2
    assert [r["algorithm"] for r in rows] == ["random"] + ["pets"] * 6
    assert {(r["env"], r["seed"]) for r in rows} == {("eidos", 7)}
    assert [r["length"] for r in rows] == [T] * 7
    # The baseline takes no training step; warm-up and control episodes end where D does.
    assert [r["real_steps_end"] for r in rows] == [0, 10, 20, 30, 40, 50, 60]
    assert [r["iteration"] for r in rows] == [-1] * 5 + [0, 1]
    walls = [r["wall_s"] for r in rows]
    assert walls == sorted(walls) and 0 < walls[-1] <= summary["wall_s"]
    assert all(math.isnan(r["forward_m"]) for r in rows)
    assert summary["algorithm"] == "pets" and list(summary["eval"]) == ["random"]
    assert summary["returns"] == [r["return"] for r in rows[1:]]
    back = read_episodes_csv(write_episodes_csv(rows, tmp_path / "episodes.csv"))
    assert [{k: v for k, v in r.items() if k != "forward_m"} for r in back] == [
        {k: v for k, v in r.items() if k != "forward_m"} for r in rows
    ]


def test_total_frames_ends_the_run_after_a_whole_iteration(caplog):
    # 40 warm-up steps, then T per iteration: 50 < 51 after the first, so a second one runs.
    with caplog.at_level(logging.INFO, logger="torchrl_ramco.trainers.ramco"):
        summary = make_trainer(iterations=None, total_frames=40 + T + 1).train()
    assert summary["real_steps"] == 40 + 2 * T and len(summary["details"]["iterations"]) == 2
    assert any(r.getMessage().startswith("iteration 2: return ") for r in caplog.records)
    # With both, the first reached ends the run.
    assert make_trainer(iterations=5, total_frames=45).train()["real_steps"] == 40 + T
    assert make_trainer(iterations=1, total_frames=500).train()["real_steps"] == 40 + T
    with pytest.raises(ValueError, match="num_iterations and total_frames are both None"):
        make_trainer(iterations=None)
    with pytest.raises(ValueError, match="total_frames must be >= warmup_frames"):
        make_trainer(total_frames=39)
    with pytest.raises(ValueError, match="algorithm must be None or a non-empty string"):
        make_trainer(algorithm="")


def test_resume_under_a_real_step_budget_equals_uninterrupted(tmp_path):
    full = make_trainer(iterations=None, total_frames=40 + 2 * T)
    full.train()
    first = make_trainer(iterations=None, total_frames=40 + 2 * T, checkpoint_path=tmp_path / "c")
    first.num_iterations = 1  # stop after the first iteration's checkpoint
    first.train()
    resumed = make_trainer(iterations=None, total_frames=40 + 2 * T)
    resumed.load_state_dict(load_checkpoint(tmp_path / "c"))
    resumed.train()
    assert resumed.iteration == 2 and (resumed.dataset == full.dataset).all()
    assert _without_wall(resumed.episodes) == _without_wall(full.episodes)
    # Wall time continues across the resume.
    assert resumed.episodes[-1]["wall_s"] >= first.episodes[-1]["wall_s"]


def test_load_state_dict_leaves_global_rng_to_the_application(tmp_path):
    trainer = make_trainer(
        iterations=1,
        checkpoint_path=tmp_path / "ckpt.pt",
        extra_state=lambda: {"saved_by": "the application"},
    )
    trainer.train()
    state = load_checkpoint(tmp_path / "ckpt.pt")
    assert state["extra"] == {"saved_by": "the application"}
    assert set(state["rng"]) == {"generators"}
    fresh = make_trainer(iterations=1)  # (seeds and draws the global RNG itself)
    torch.manual_seed(11)
    expected = torch.rand(3)
    torch.manual_seed(11)
    fresh.load_state_dict(state)
    assert torch.equal(torch.rand(3), expected)  # not rewound to the checkpoint's global state


class _CountingPlanner:
    """A planner around another one, recording the batch size of every call."""

    def __init__(self, planner):
        self.planner, self.calls = planner, []

    def __call__(self, td):
        self.calls.append(td.batch_size)
        return self.planner(td)

    def __getattr__(self, name):  # reset, num_fallbacks, last_info, state_dict, ...
        return getattr(self.planner, name)


def test_batched_env_plans_all_rows_in_one_call():
    trainer = make_trainer(
        batch=(2,), iterations=1, rollouts_per_iteration=2, wrap_planner=_CountingPlanner
    )
    calls = trainer.planner.calls
    trainer.train()
    # C = 2 episodes on B = 2 envs: one batched rollout, one planner call per real step.
    assert calls == [torch.Size([2])] * T
    assert trainer.dataset.shape == (40 + 2 * T,)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"warmup_frames": 0}, "warmup_frames"),
        ({"rollouts_per_iteration": 0}, "rollouts_per_iteration"),
        ({"num_iterations": 0}, "num_iterations"),
        ({"fit": {"epochs": 1, "epoch": 2}}, "fit"),
        ({"fit": {"batch_size": 4}}, "fit"),
        ({"fit": {"epochs": 0}}, "fit.epochs"),
        ({"baseline_episodes": -1}, "baseline_episodes"),
        ({"policy_updates": 1.5}, "policy_updates"),
        ({"validation": {"horizon": [1]}}, "validation"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"exploration_noise": -0.5}, "exploration_noise"),
    ],
)
def test_invalid_arguments_name_the_field(kwargs, field):
    with pytest.raises(SettingsError, match=field) as err:
        make_trainer(**kwargs)
    assert err.value.field == field and str(err.value).startswith(field)


def test_ppo_policy_updates_rejected_at_construction():
    # PPO's update takes no gradient-step count: refused before any real step, not after C
    # rollouts (the agent validates the value through ``check_num_updates``).
    from torchrl_ramco.warmup.ppo import PPOWarmup

    base = make_trainer()
    ppo = PPOWarmup(base.env, hidden_sizes=[8], frames_per_batch=40, minibatch_size=20, seed=0)
    kwargs = dict(
        warmup_frames=40,
        num_iterations=1,
        max_episode_steps=T,
        fit={"epochs": 1},
        progress=False,
    )
    with pytest.raises(ValueError, match="policy_updates: num_updates must be None"):
        ramco_trainer(base.env, base.world_model, base.planner, ppo, policy_updates=5, **kwargs)
    trainer = ramco_trainer(base.env, base.world_model, base.planner, ppo, **kwargs)
    assert trainer.real_steps == 0 and trainer.settings.policy_updates is None


class _FallbackPolicy:
    def __call__(self, td):
        return td.set("action", torch.full((*td.batch_size, 2), 0.25))


def test_planner_failure_falls_back_to_warmup_policy():
    spec = Bounded(-1.0, 1.0, shape=(2,))

    def diverged(td):
        raise NonFinitePredictionError("model diverged")

    policy = PlannerPolicy(diverged, spec, fallback_policy=_FallbackPolicy())
    td = policy(TensorDict({"observation": torch.zeros(3, 4)}, batch_size=[3]))
    assert torch.equal(td["action"], torch.full((3, 2), 0.25))
    assert policy.num_fallbacks == 3


def test_executed_actions_are_projected_onto_the_spec():
    spec = Bounded(-1.0, 1.0, shape=(2,))

    def wild(td):
        return td.set("action", torch.tensor([[5.0, -7.0], [0.5, float("nan")]]))

    policy = PlannerPolicy(wild, spec)
    td = policy(TensorDict({"observation": torch.zeros(2, 4)}, batch_size=[2]))
    assert torch.equal(td["action"], torch.tensor([[1.0, -1.0], [0.0, 0.0]]))
    assert policy.num_fallbacks == 1


def test_learning_curve_marks_each_phase(tmp_path):
    from torchrl_ramco.plots import plot_learning_curve

    path = plot_learning_curve(
        [10, 20, 30], [1.0, 2.0, 3.0], tmp_path / "c.png", phases=["warmup", "control", "update"]
    )
    assert path.stat().st_size > 0
    with pytest.raises(ValueError, match="phases"):
        plot_learning_curve([10, 20], [1.0, 2.0], tmp_path / "d.png", phases=["warmup"])


# ------------------------------------------------------------------ the trainer's contracts
class _FakeAgent:
    """The smallest warm-up agent: uniform actions, no learning; only WarmupAgentProtocol."""

    has_policy = False
    last_losses = {}
    last_update_transitions = None

    def __init__(self, env):
        self.env, self.episode_returns, self.calls = env, [], []
        self.generator = torch.Generator().manual_seed(0)
        self.policy = None  # never used: has_policy is False

    def collect(self, num_frames, *, progress=True):
        self.calls.append(("collect", num_frames))
        data = random_rollouts(
            self.env, num_frames // T, max_steps=T, generator=self.generator
        ).reshape(-1)
        self.episode_returns += [float(r) for r in data["next", "reward"].view(-1, T).sum(-1)]
        return data

    def update(self, data, *, num_updates=None, progress=True):
        self.calls.append(("update", data.numel(), num_updates))
        return {"fake_loss": 1.0}

    def check_num_updates(self, num_updates):
        if num_updates not in (None, 3):
            raise ValueError(f"num_updates must be None or 3, got {num_updates!r}")

    def state_dict(self):
        return {"episode_returns": list(self.episode_returns)}

    def load_state_dict(self, state_dict):
        self.episode_returns = list(state_dict["episode_returns"])


class _FakePlanner:
    """The smallest planner: the mid-box action, one fallback counted per call."""

    def __init__(self):
        self.num_fallbacks, self.last_info, self.resets = 0, {}, 0

    def __call__(self, td):
        self.num_fallbacks += 1
        self.last_info = {"fake_info": 2.0}
        return td.set("action", torch.full((*td.batch_size, 2), 0.5))

    def reset(self):
        self.resets += 1

    def state_dict(self):
        return {"num_fallbacks": self.num_fallbacks}

    def load_state_dict(self, state_dict):
        self.num_fallbacks = state_dict["num_fallbacks"]


def _fake_trainer(agent=None, planner=None, **kwargs):
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, max_steps=T)
    defaults = dict(
        warmup_frames=2 * T,
        num_iterations=2,
        max_episode_steps=T,
        rollouts_per_iteration=1,
        baseline_episodes=0,
        policy_updates=3,
        fit={"epochs": 1, "batch_size": 8},
        validation={"horizons": (1,), "num_samples": 2},
        generator=torch.Generator().manual_seed(0),
        progress=False,
    )
    defaults.update(kwargs)
    model = DropoutWorldModel(4, 2, hidden_sizes=(8, 8))
    return ramco_trainer(
        env, model, planner or _FakePlanner(), agent or _FakeAgent(env), **defaults
    )


def test_protocol_fakes_drive_the_trainer(tmp_path):
    # No WarmupAgent subclass, no CVaRPlanner: only what the Protocols name.
    trainer = _fake_trainer(checkpoint_path=tmp_path / "ckpt.pt")
    assert isinstance(trainer.agent, WarmupAgentProtocol)
    assert isinstance(trainer.planner, PlannerProtocol)
    assert trainer.agent.calls == []  # construction is cheap: no real step
    assert trainer.planner.num_fallbacks == 0
    summary = trainer.train()
    assert trainer.agent.calls == [("collect", 2 * T), ("update", T, 3), ("update", T, 3)]
    assert trainer.planner.resets == 2  # one per controlled episode
    # Every planner call counted as a fallback by the fake: T per iteration.
    assert [row["fallbacks"] for row in summary["details"]["iterations"]] == [T, T]
    assert summary["details"]["fallbacks"] == 2 * T and summary["real_steps"] == 4 * T
    assert load_checkpoint(tmp_path / "ckpt.pt")["planner"] == {"num_fallbacks": 2 * T}


def test_a_part_missing_a_protocol_member_is_named_at_construction():
    def bare_planner(td):  # a plain callable: no reset, counters, diagnostics or state
        return td

    message = (
        "planner must implement PlannerProtocol; function lacks last_info, load_state_dict, "
        "num_fallbacks, reset, state_dict"
    )
    with pytest.raises(TypeError, match=message):
        _fake_trainer(planner=bare_planner)

    class Agent:
        pass

    with pytest.raises(TypeError, match="warmup_agent must implement WarmupAgentProtocol; "):
        _fake_trainer(agent=Agent())
    with pytest.raises(ValueError, match="policy_updates: num_updates must be None or 3"):
        _fake_trainer(policy_updates=2)


def test_the_trainer_probes_nothing():
    # Everything it needs is a Protocol member or a constructor argument.
    import torchrl_ramco.trainers.ramco as module

    source = Path(module.__file__).read_text()
    assert "getattr(" not in source and "hasattr(" not in source


def test_settings_and_component_checks_build_nothing():
    agent = _FakeAgent(EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, max_steps=T))
    settings = RAMCOSettings(warmup_frames=20, num_iterations=1, fit={"epochs": 2})
    assert settings.fit == {"epochs": 2} and settings.validation == {}
    RAMCOTrainer.check_components(_FakePlanner(), agent, settings)
    assert agent.calls == []
    with pytest.raises(SettingsError, match="baselines: names") as err:
        RunContext(algorithm="ramco", baselines={"ramco": None})
    assert err.value.field == "baselines"


def test_each_phase_logs_one_line(caplog):
    with caplog.at_level(logging.INFO, logger="torchrl_ramco.trainers.ramco"):
        _fake_trainer(baseline_episodes=1).train()
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0].startswith("baseline random: return ")
    assert lines[1].startswith("warm-up: 20 real transitions, 2 episodes, return ")
    assert lines[2].startswith("iteration 1/2: return ") and "10 fallbacks" in lines[2]
    assert lines[3].startswith("iteration 2/2: ") and len(lines) == 4


def test_planner_policy_adds_exploration_noise_inside_the_box():
    from tensordict import TensorDict
    from torchrl.data import Bounded

    from torchrl_ramco.trainers.rollout import PlannerPolicy

    spec = Bounded(-1.0, 1.0, shape=(3,))

    def planner(td):
        return td.set("action", torch.full((*td.batch_size, 3), 0.5))

    td = TensorDict({"observation": torch.zeros(2000, 4)}, batch_size=[2000])
    quiet = PlannerPolicy(planner, spec)(td.clone())["action"]
    assert torch.equal(quiet, torch.full((2000, 3), 0.5))
    g = torch.Generator().manual_seed(0)
    noisy = PlannerPolicy(planner, spec, action_noise=0.2, generator=g)(td.clone())["action"]
    assert noisy.abs().max() <= 1.0
    assert abs(float(noisy.mean()) - 0.5) < 0.02  # rarely clipped at 0.5 +- 0.2
    assert abs(float(noisy.std()) - 0.2) < 0.02
    with pytest.raises(ValueError, match="action_noise"):
        PlannerPolicy(planner, spec, action_noise=-0.1)


def test_exploration_noise_changes_the_executed_actions_reproducibly():
    def run(noise):
        trainer = make_trainer(iterations=1, exploration_noise=noise)
        trainer.train()
        return trainer.dataset["action"][40:]  # the controlled rollout after the warm-up

    plain, noisy, again = run(0.0), run(0.3), run(0.3)
    assert torch.equal(noisy, again)
    assert not torch.allclose(plain, noisy, atol=1e-3)
    assert noisy.abs().max() <= 1.0
