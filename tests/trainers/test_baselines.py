"""Baseline controllers of a RAMCO run: trivial policies, forward displacement, the trainer."""

import math

import pytest
import torch
from support import T, make_trainer
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_ramco.envs.oracle import EidosOracleEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy, forward_displacement
from torchrl_ramco.trainers.checkpoint import load_checkpoint


def test_forward_displacement_of_a_hand_made_trajectory():
    # Two episodes of 4 steps; x is observation[..., 0], the other entry is noise.
    x = torch.tensor([[0.0, 0.2, 0.5, 0.4], [1.0, 0.5, 0.0, -0.5]])
    x_next = torch.tensor([[0.2, 0.5, 0.4, 0.9], [0.5, 0.0, -0.5, -1.5]])
    td = TensorDict(
        {
            "observation": torch.stack([x, torch.randn(2, 4)], -1),
            ("next", "observation"): torch.stack([x_next, torch.randn(2, 4)], -1),
        },
        batch_size=[2, 4],
    )
    # last x (next observation of the last step) minus first x: 0.9 - 0 and -1.5 - 1.
    assert torch.allclose(forward_displacement(td), torch.tensor([0.9, -2.5]))
    assert torch.allclose(
        forward_displacement(td, index=1),
        td["next", "observation"][:, -1, 1] - td["observation"][:, 0, 1],
    )


def test_trivial_policies_stay_in_the_box():
    spec = Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 2.0]), shape=(2,))
    td = TensorDict({"observation": torch.zeros(500, 3)}, batch_size=[500])
    action = UniformPolicy(spec, torch.Generator().manual_seed(0))(td)["action"]
    assert action.shape == (500, 2) and bool(spec.is_in(action))
    assert action[:, 1].mean().item() == pytest.approx(1.0, abs=0.1)
    assert torch.equal(ZeroPolicy(spec)(td)["action"], torch.zeros(500, 2))
    with pytest.raises(ValueError, match="zero action lies outside"):
        ZeroPolicy(Bounded(0.5, 1.0, shape=(2,)))


def _oracle_planner(env, horizon, seed=5):
    return CVaRPlanner(
        EidosOracleEnv(env),
        planning_horizon=horizon,
        optim_steps=1,
        num_candidates=8,
        num_particles=2,
        generator=torch.Generator().manual_seed(seed),
    )


def _with_baselines(**kwargs):
    # make_trainer builds the same Eidos world every call: the oracles plan on the trainer's.
    env = make_trainer(iterations=1).env
    baselines = {
        "random": UniformPolicy(env.action_spec, torch.Generator().manual_seed(1)),
        "zero": ZeroPolicy(env.action_spec),
        "greedy_h1": _oracle_planner(env, 1),
        "oracle": _oracle_planner(env, 2),
    }
    return make_trainer(**{"iterations": 1, "baselines": baselines, **kwargs})


def test_baselines_run_are_recorded_by_name_and_stay_out_of_d():
    trainer = _with_baselines(baseline_episodes=2)
    summary = trainer.train()
    assert trainer.dataset.shape == (40 + T,)  # warm-up + C = 1 episode: no baseline frame
    names = ["random", "zero", "greedy_h1", "oracle"]
    rows = [e for e in trainer.episodes if e["phase"] == "eval"]
    assert [e["algorithm"] for e in rows] == [n for n in names for _ in range(2)]
    assert [e["episode"] for e in rows] == list(range(8))  # counted over the run's rows
    assert all(e["real_steps_end"] == 0 and e["iteration"] == -1 for e in rows)
    assert {e["algorithm"] for e in trainer.episodes if e["phase"] != "eval"} == {"ramco"}
    assert list(summary["eval"]) == names
    for name in names:
        b = summary["eval"][name]
        assert len(b["returns"]) == 2 and all(math.isfinite(r) for r in b["returns"])
        assert math.isnan(b["forward_m"])  # no forward_displacement given
    ms = summary["details"]["baseline_ms_per_step"]
    assert list(ms) == names and ms["zero"] < ms["oracle"]


def test_forward_displacement_of_every_real_episode_matches_d():
    trainer = make_trainer(iterations=1, forward_displacement=forward_displacement)
    trainer.train()
    d = trainer.dataset
    start = 0
    for e in trainer.episodes:
        if e["phase"] == "eval":
            assert math.isfinite(e["forward_m"])
            continue
        # Warm-up and RAMCO episodes are contiguous in D, ending at e["real_steps_end"].
        end = e["real_steps_end"]
        assert e["length"] == end - start
        if e["phase"] == "control":
            start = end - T
        expected = d["next", "observation"][end - 1, 0] - d["observation"][start, 0]
        assert e["forward_m"] == pytest.approx(float(expected), abs=1e-6), e
        start = end


def test_batched_warmup_data_get_no_forward_displacement():
    trainer = make_trainer(
        batch=(2,),
        iterations=1,
        rollouts_per_iteration=2,
        forward_displacement=forward_displacement,
    )
    trainer.train()
    warmup = [e["forward_m"] for e in trainer.episodes if e["phase"] == "warmup"]
    ramco = [e["forward_m"] for e in trainer.episodes if e["phase"] == "control"]
    assert warmup and all(math.isnan(f) for f in warmup)
    assert len(ramco) == 2 and all(math.isfinite(f) for f in ramco)
    # Lengths likewise: unknown in the interleaved warm-up data, T for each controlled episode.
    lengths = {e["phase"]: set() for e in trainer.episodes}
    for e in trainer.episodes:
        lengths[e["phase"]].add(e["length"])
    assert lengths == {"eval": {T}, "warmup": {-1}, "control": {T}}


def test_reserved_name_is_refused():
    base = make_trainer(iterations=1)
    with pytest.raises(ValueError, match="baselines"):
        make_trainer(baselines={"ramco": ZeroPolicy(base.env.action_spec)})


def test_resume_keeps_the_baselines(tmp_path):
    full = _with_baselines()
    full.train()
    first = _with_baselines(checkpoint_path=tmp_path / "ckpt.pt")
    first.num_iterations = 0  # stop right after the warm-up checkpoint
    first.train()
    resumed = _with_baselines()
    resumed.load_state_dict(load_checkpoint(tmp_path / "ckpt.pt"))
    calls = []
    resumed.baselines = {n: (lambda td, n=n: calls.append(n)) for n in resumed.baselines}
    resumed.train()
    assert calls == []  # the baselines are not run again on resume
    returns = {n: b["returns"] for n, b in full.summary()["eval"].items()}
    assert {n: b["returns"] for n, b in resumed.summary()["eval"].items()} == returns
    assert [e["return"] for e in resumed.episodes] == [e["return"] for e in full.episodes]


def test_learning_curve_draws_each_baseline(tmp_path):
    from torchrl_ramco.plots import plot_learning_curve

    path = plot_learning_curve(
        [10, 20],
        [1.0, 2.0],
        tmp_path / "c.png",
        phases=["warmup", "control"],
        baselines={"random": 0.1, "zero": 1.5, "oracle": float("nan")},
    )
    assert path.stat().st_size > 0
