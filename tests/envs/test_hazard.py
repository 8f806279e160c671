"""The hazard Eidos: EidosEnv's hazard_* option, its reward, its count in episodes.csv, and risk.

The hazard is a half-space of the state (torchrl_ramco/envs/_eidos_world.py: EidosHazard) drawn
from the world seed; a step whose next state lies in it costs ``hazard_penalty``. docs/envs.md
("Hazard") describes it.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from support import model_free_trainer
from support.recipe_runs import episodes, results, run_recipe
from tensordict import TensorDict

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.envs.oracle import EidosOracleEnv
from torchrl_ramco.modules.planners.cvar import CVaRPlanner
from torchrl_ramco.objectives.risk import GaussianCVaR
from torchrl_ramco.optimizers import CMAES
from torchrl_ramco.results.episode_log import EpisodeLog
from torchrl_ramco.results.rows import EPISODE_COLUMNS
from torchrl_ramco.results.transitions import VALID_KEY
from torchrl_ramco.trainers.rollout import controlled_rollouts
from torchrl_ramco.warmup.base import make_warmup_agent

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"state_dim": 6, "action_dim": 3, "hidden_dim": 32}
#: A hazard random actions enter often (its boundary a fifth of the way to the greedy point).
LOW = {"hazard_dims": 2, "hazard_offset": 0.2, "hazard_penalty": 10.0}


def _hazard_env(**kw) -> EidosEnv:
    torch.manual_seed(0)  # the episode RNG is seeded from the global RNG
    return EidosEnv(**{**SMALL, "observation_snr_db": None, **LOW, **kw})


def _random_rollout(env: EidosEnv, steps: int, seed: int = 0) -> TensorDict:
    """``steps`` steps of uniform random actions, batch ``(*env.batch_size, steps)``."""
    env.set_seed(seed)
    g = torch.Generator().manual_seed(seed)
    shape = (*env.batch_size, env.action_dim)
    td, out = env.reset(), []
    for _ in range(steps):
        td["action"] = torch.rand(shape, generator=g) * 2 - 1
        td = env.step(td)
        out.append(td.clone())
        td = td["next"].exclude("reward")
    return torch.stack(out, dim=len(env.batch_size))


def test_reward_fn_equals_the_env_reward_with_the_hazard():
    # State noise keeps it exact (the noisy state is observed as it is); no observation noise.
    env = _hazard_env(state_snr_db=30.0, batch_size=(32,))
    assert env.reward_fn_is_exact
    td = _random_rollout(env, 15)
    inside = env.in_hazard(td["next", "observation"])
    assert 0 < int(inside.sum()) < inside.numel()  # both kinds of steps occur
    # Step by step (the env's batch shape): the same bits, penalty included.
    for t in range(td.shape[1]):
        step = td[:, t]
        r = env.reward_fn(step["observation"], step["action"], step["next", "observation"])
        assert torch.equal(r, step["next", "reward"])
    # Over the whole rollout at once (another GEMM shape): equal to float32 rounding.
    r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
    assert torch.allclose(r, td["next", "reward"], atol=1e-6)
    # The penalty is what separates it from the reward network alone.
    plain = env.world.reward(env.world.unobserve(td["observation"]), td["action"].clamp(-1, 1))
    gap = (plain - td["next", "reward"]).squeeze(-1)
    assert torch.allclose(gap[inside], torch.full_like(gap[inside], 10.0), atol=1e-5)
    assert torch.allclose(gap[~inside], torch.zeros_like(gap[~inside]), atol=1e-6)


def test_oracle_model_env_charges_the_penalty():
    env = _hazard_env(batch_size=(32,))
    td = _random_rollout(env, 10)
    oracle = EidosOracleEnv(env)
    flat = td.reshape(-1)
    start = oracle.reset(flat.select("observation"))
    imagined = oracle.step(start.set("action", flat["action"]))["next"]
    assert torch.allclose(imagined["observation"], flat["next", "observation"], atol=1e-5)
    assert torch.allclose(imagined["reward"], flat["next", "reward"], atol=1e-5)
    assert bool(env.in_hazard(flat["next", "observation"]).any())


def test_same_world_seed_same_hazard_other_seed_other_hazard():
    a, b = _hazard_env(world_seed=3), _hazard_env(world_seed=3)
    c = _hazard_env(world_seed=4)
    for name in ("dims", "normal", "threshold", "greedy_point"):
        assert torch.equal(getattr(a.hazard, name), getattr(b.hazard, name)), name
    assert not torch.equal(a.hazard.greedy_point, c.hazard.greedy_point)
    assert not torch.equal(a.hazard.normal, c.hazard.normal)
    # The hazard has a generator of its own: the world's networks are those without a hazard.
    plain = EidosEnv(**SMALL, world_seed=3)
    for name, buffer in plain.world.state_dict().items():
        assert torch.equal(buffer, a.world.state_dict()[name]), name
    # Its normal is a unit vector in hazard_dims dims, its boundary between origin and point.
    assert a.hazard.dims.shape == (2,) and float(a.hazard.normal.norm()) == pytest.approx(1.0)
    distance = torch.linalg.vector_norm(a.hazard.greedy_point[a.hazard.dims])
    assert float(a.hazard.threshold) == pytest.approx(0.2 * float(distance), rel=1e-6)
    assert not bool(a.hazard.contains(torch.zeros(6)))
    assert bool(a.hazard.contains(a.hazard.greedy_point))


def test_default_world_is_unchanged_bit_for_bit():
    # Pinned from the code before the hazard option existed (commit 5f9d3f7): the same world,
    # observations and rewards for the same seeds.
    torch.manual_seed(0)
    env = EidosEnv(**SMALL, batch_size=(4,))
    assert env.hazard is None and env.hazard_dims == 0
    td = _random_rollout(env, 20)
    assert env.world.obs_index.tolist() == [3, 1, 4, 5, 0, 2]
    assert float(env.world.dynamics_w1.sum()) == pytest.approx(-0.8787569999694824, rel=1e-6)
    assert float(td["next", "reward"].sum()) == pytest.approx(0.9423426389694214, rel=1e-5)
    observed = float(td["next", "observation"].abs().sum())
    assert observed == pytest.approx(91.97297668457031, rel=1e-6)
    # A hazard changes the rewards only: same states from the same seeds, reward minus penalty.
    torch.manual_seed(0)
    hazard = EidosEnv(**SMALL, batch_size=(4,), **LOW)
    other = _random_rollout(hazard, 20)
    assert torch.equal(other["next", "observation"], td["next", "observation"])
    inside = hazard.hazard.contains(hazard.world.unobserve(td["next", "observation"]))
    penalty = 10.0 * inside.unsqueeze(-1).float()
    assert torch.equal(other["next", "reward"], td["next", "reward"] - penalty)


def test_hazard_steps_on_a_hand_built_rollout():
    env = _hazard_env()
    hazard = env.hazard
    # States along the hazard's normal at multiples of its threshold: inside above 1.
    scale = torch.tensor([[0.0, 0.5, 1.5, 2.0, 0.9], [3.0, 3.0, -1.0, 1.2, 0.99]])
    state = torch.zeros(2, 5, 6)
    state[..., hazard.dims] = scale.unsqueeze(-1) * hazard.threshold * hazard.normal
    obs = env.world.observe(state)
    rollouts = TensorDict({("next", "observation"): obs}, batch_size=[2, 5])
    assert env.in_hazard(obs).tolist() == (scale > 1).tolist()
    assert env.hazard_steps(rollouts).tolist() == [2.0, 3.0]
    # Through the episode log: a padded episode counts its real steps only.
    rollouts[VALID_KEY] = torch.tensor([[True] * 5, [True, True, False, False, False]])
    rollouts["next", "reward"] = torch.zeros(2, 5, 1)
    rollouts["next", "done"] = torch.zeros(2, 5, 1, dtype=torch.bool)
    log = EpisodeLog(algorithm="ramco", hazard_steps=env.hazard_steps)
    rows = log.record_rollouts("control", rollouts, real_steps=0, t0=0.0, t1=1.0)
    assert [r["hazard_steps"] for r in rows] == [2.0, 2.0]
    # Flat data of an unbatched agent, episodes delimited by done flags.
    flat = rollouts.exclude(VALID_KEY).reshape(-1)
    flat["next", "done"][[4, 9]] = True
    rows = log.record_segment("warmup", flat, [0.0, 0.0], start=0, t0=0.0, t1=1.0)
    assert [r["hazard_steps"] for r in rows] == [2.0, 3.0]
    # No hazard: NaN, and the functions refuse to count one.
    assert math.isnan(EpisodeLog(algorithm="ramco").record_rollouts(
        "control", rollouts, real_steps=0, t0=0.0, t1=1.0)[0]["hazard_steps"])  # fmt: skip
    with pytest.raises(ValueError, match="no hazard"):
        EidosEnv(**SMALL).in_hazard(obs)
    with pytest.raises(NotImplementedError, match="observes 4 of 6"):
        EidosEnv(**SMALL, observation_dim=4, **LOW).in_hazard(torch.zeros(4))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"hazard_dims": -1}, "hazard_dims"), ({"hazard_dims": 7}, "hazard_dims"),
     ({"hazard_dims": 2, "hazard_offset": 0.0}, "hazard_offset"),
     ({"hazard_dims": 2, "hazard_penalty": -1.0}, "hazard_penalty")],
)  # fmt: skip
def test_bad_hazard_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        EidosEnv(**SMALL, **kwargs)


def test_streamed_loop_rows_count_the_hazard_and_old_checkpoints_load():
    # A penalty of 1000 makes each row's count readable off its return (|r| < 1 per step).
    def build():
        torch.manual_seed(0)
        env = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8, max_steps=10,
                       observation_snr_db=None, hazard_dims=2, hazard_offset=0.2,
                       hazard_penalty=1000.0)  # fmt: skip
        agent = make_warmup_agent("ppo", env, seed=0, hidden_sizes=[16], frames_per_batch=20,
                                  num_epochs=1, minibatch_size=20)  # fmt: skip
        return model_free_trainer(env, agent, total_frames=40, algorithm="ppo", env_name="eidos",
                                seed=0, progress=False, hazard_steps=env.hazard_steps)  # fmt: skip

    trainer = build()
    trainer.train()
    counts = [row["hazard_steps"] for row in trainer.episodes]
    assert len(counts) == 4 and sum(counts) > 0
    assert counts == [float(round(-row["return"] / 1000.0)) for row in trainer.episodes]
    # A checkpoint from before the hazard and flip columns (rows without them) loads, NaN there.
    state = trainer.state_dict()
    for row in state["episodes"]:
        del row["hazard_steps"], row["flip_steps"]
    again = build()
    again.load_state_dict(state)
    assert all(tuple(r) == EPISODE_COLUMNS and math.isnan(r["hazard_steps"])
               for r in again.episodes)  # fmt: skip
    assert again.summary()["returns"] == [r["return"] for r in trainer.episodes]


def test_recipe_writes_hazard_steps_end_to_end(tmp_path):
    # The preset, with a penalty of 1000 so that each row's count shows in its return (|r| < 1
    # per step, 20 steps), and the boundary low enough that random actions cross it.
    args = ["experiment=smoke", "env=eidos_hazard", "logger=none", "env.hazard_penalty=1000",
            "env.hazard_offset=0.3"]  # fmt: skip
    run_recipe(ROOT / "recipes" / "ramco.py", args, tmp_path)
    folder = next(p.parent for p in (tmp_path / "outputs").rglob("episodes.csv"))
    rows = episodes(folder)
    assert list(rows[0]) == list(EPISODE_COLUMNS)
    assert {"random", "zero", "greedy_h1", "oracle"} <= {
        r["algorithm"] for r in rows if r["phase"] == "eval"}  # fmt: skip
    assert {r["phase"] for r in rows} == {"eval", "warmup", "control"}
    counts = [float(r["hazard_steps"]) for r in rows]  # none empty: every row has a count
    assert counts == [float(round(-float(r["return"]) / 1000.0)) for r in rows]
    assert sum(counts) > 0
    evaluations = results(folder)["eval"]
    random_rows = [c for c, r in zip(counts, rows) if r["algorithm"] == "random"]
    assert evaluations["random"]["hazard_steps"] == sum(random_rows) / len(random_rows)


class _NoisyEidosModel(EidosOracleEnv):
    """The true Eidos dynamics with the real env's process noise: a correct stochastic model.

    Each imagined step draws ``s' = f(s, a) + noise`` as :class:`EidosEnv` does at
    ``state_snr_db`` (std ``RMS(s') 10^(-SNR/20)`` per dim) and charges the hazard's penalty on
    the noisy ``s'``, with its own generator.
    """

    def __init__(self, env: EidosEnv, generator: torch.Generator) -> None:
        super().__init__(env)
        self.factor = 10.0 ** (-env.state_snr_db / 20.0) / math.sqrt(env.state_dim)
        self.generator = generator

    def _next(self, observation, action):
        world = self.world_model
        next_state, reward = world.step(world.unobserve(observation), action.clamp(-1.0, 1.0))
        std = torch.linalg.vector_norm(next_state, dim=-1, keepdim=True) * self.factor
        noise = torch.randn(next_state.shape, generator=self.generator)
        next_state = next_state + std * noise
        return world.observe(next_state), self.hazard.penalise(reward, next_state)


def _hazard_run(alpha: float) -> tuple[float, float]:
    """Hazard steps (sum) and mean late projection of 16 planner episodes at CVaR level alpha."""
    torch.manual_seed(0)
    env = EidosEnv(state_dim=4, action_dim=2, hidden_dim=16, state_snr_db=20.0,
                   observation_snr_db=None, max_steps=20, hazard_dims=2, hazard_offset=0.9,
                   hazard_penalty=0.3, batch_size=(16,))  # fmt: skip
    env.set_seed(0)
    model = _NoisyEidosModel(env, torch.Generator().manual_seed(1))
    planner = CVaRPlanner(model, planning_horizon=2, optim_steps=3, num_candidates=32,
                          num_particles=16, optimizer=CMAES(box_handling="squash", solution="mean"),
                          risk_measure=GaussianCVaR(alpha=alpha),
                          generator=torch.Generator().manual_seed(2))  # fmt: skip
    rollouts, _ = controlled_rollouts(env, planner, 16, max_steps=20, progress=False)
    projection = env.hazard.projection(env.world.unobserve(rollouts["next", "observation"]))
    return float(env.hazard_steps(rollouts).sum()), float(projection[:, 10:].mean())


def test_cvar_planner_enters_the_hazard_less_than_the_risk_neutral_one():
    """Gaussian CVaR at alpha = 0.05 enters less than alpha = 1 (the mean) under a true model.

    Why the answer is known. The real env is a hazard Eidos with process noise (20 dB: a std
    of 10 % of the state's RMS) and the planner's model env is the same stochastic dynamics
    (:class:`_NoisyEidosModel`), so the particles are draws of the real next states. The
    penalty (0.3 per step) is below what the reward gains by going in, and the greedy point lies
    inside (boundary at 0.9 of the way to it): without the hazard the planner settles inside.
    Near the boundary a particle crosses with some probability ``p``; its return then loses
    the penalty ``P``. The risk-neutral planner maximises ``mean = V - P p``, so it goes as close
    as the marginal reward pays for the marginal ``p``. Gaussian CVaR at 0.05 minimises
    ``-mean + 2.06 std``, whose ``std`` of about ``P sqrt(p (1 - p))`` grows with ``p`` (``p``
    < 1/2): the same trade with an extra cost on ``p``, so its optimum keeps a larger margin
    and, the real noise being the model's, crosses less often. The same generators in both
    runs make it deterministic. Measured (16 episodes of 20 steps; 4 seeds of the env and
    generators): alpha 1.0 18-24 hazard steps, alpha 0.05 0-4; mean projection in the second
    half 0.68 against 0.63 (threshold 0.75).
    """
    neutral_steps, neutral_projection = _hazard_run(1.0)
    averse_steps, averse_projection = _hazard_run(0.05)
    assert neutral_steps >= 10  # the risk-neutral plan does cross (the case is not empty)
    assert averse_steps < neutral_steps / 2
    assert averse_projection < neutral_projection  # it keeps further from the boundary
