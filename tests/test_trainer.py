import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.model_based import DropoutModelEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.modules.world_model import DropoutWorldModel, NonFinitePredictionError
from torchrl_ramco.trainers.checkpoint import load_checkpoint
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco.trainers.rollout import PlannerPolicy
from torchrl_ramco.warmup.random_agent import RandomWarmup

T = 10  # episode length of the tiny env


def make_trainer(seed=0, batch=(), iterations=2, **kwargs):
    torch.manual_seed(seed)
    gens = {n: torch.Generator().manual_seed(seed + k) for k, n in enumerate(["fit", "plan", "m"])}
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, max_steps=T, batch_size=batch)
    agent = RandomWarmup(env, frames_per_batch=40, seed=seed)
    model = DropoutWorldModel(4, 2, hidden_sizes=(16, 16))
    model_env = DropoutModelEnv.from_env(env, model, generator=gens["m"])
    planner = CVaRPlanner(
        model_env,
        planning_horizon=2,
        optim_steps=1,
        num_candidates=8,
        num_particles=2,
        generator=gens["plan"],
    )
    defaults = dict(
        warmup_frames=40,
        num_iterations=iterations,
        rollouts_per_iteration=1,
        baseline_episodes=1,
        fit_kwargs={"epochs": 2, "batch_size": 16},
        validation_kwargs={"horizons": (1, 5), "num_samples": 2},
        generator=gens["fit"],
        generators=gens,
        progress=False,
    )
    defaults.update(kwargs)
    return RAMCOTrainer(env, model, planner, agent, **defaults)


def test_algorithm_1_fills_dataset_and_reports():
    trainer = make_trainer()
    summary = trainer.train()
    # Warm-up frames plus C episodes of T steps per iteration, nothing lost, nothing extra
    # (the random baseline episodes are not part of D).
    assert trainer.dataset.shape == (40 + 2 * T,)
    assert summary["real_steps"] == 40 + 2 * T
    assert len(summary["iterations"]) == 2
    assert [e["phase"] for e in trainer.episodes].count("ramco") == 2
    assert [e["phase"] for e in trainer.episodes].count("baseline") == 1
    actions = trainer.dataset["action"]
    assert bool(((actions >= -1) & (actions <= 1)).all())
    assert trainer.validation.horizons == [1, 5]
    for row in summary["iterations"]:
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


def test_load_state_dict_leaves_global_rng_to_the_application(tmp_path):
    trainer = make_trainer(iterations=1, checkpoint_path=tmp_path / "ckpt.pt")
    trainer.extra_state = lambda: {"saved_by": "the application"}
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


def test_batched_env_plans_all_rows_in_one_call():
    trainer = make_trainer(batch=(2,), iterations=1, rollouts_per_iteration=2)
    calls = []
    planner = trainer.planner

    def counting(td):
        calls.append(td.batch_size)
        return planner(td)

    trainer.planner = counting
    trainer.train()
    # C = 2 episodes on B = 2 envs: one batched rollout, one planner call per real step.
    assert calls == [torch.Size([2])] * T
    assert trainer.dataset.shape == (40 + 2 * T,)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"warmup_frames": 0}, "warmup_frames"),
        ({"rollouts_per_iteration": 0}, "rollouts_per_iteration"),
        ({"num_iterations": 0}, "num_iterations"),
        ({"fit_kwargs": {"epochs": 1, "epoch": 2}}, "fit_kwargs"),
        ({"fit_kwargs": {"batch_size": 4}}, "epochs"),
        ({"validation_kwargs": {"horizon": [1]}}, "validation_kwargs"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
    ],
)
def test_invalid_arguments_name_the_key(kwargs, key):
    with pytest.raises(ValueError, match=key):
        make_trainer(**kwargs)


def test_ppo_policy_updates_rejected_at_construction():
    # PPO's update takes no gradient-step count: refused before any real step, not after C
    # rollouts (the agent validates the value through ``check_num_updates``).
    from torchrl_ramco.warmup.ppo import PPOWarmup

    base = make_trainer()
    ppo = PPOWarmup(base.env, hidden_sizes=[8], frames_per_batch=40, minibatch_size=20, seed=0)
    kwargs = dict(warmup_frames=40, num_iterations=1, fit_kwargs={"epochs": 1}, progress=False)
    with pytest.raises(ValueError, match="policy_updates: num_updates must be None"):
        RAMCOTrainer(base.env, base.world_model, base.planner, ppo, policy_updates=5, **kwargs)
    trainer = RAMCOTrainer(base.env, base.world_model, base.planner, ppo, **kwargs)
    assert trainer.real_steps == 0 and trainer.policy_updates is None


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
        [10, 20, 30], [1.0, 2.0, 3.0], tmp_path / "c.png", phases=["warmup", "ramco", "update"]
    )
    assert path.stat().st_size > 0
    with pytest.raises(ValueError, match="phases"):
        plot_learning_curve([10, 20], [1.0, 2.0], tmp_path / "d.png", phases=["warmup"])
