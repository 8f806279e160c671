"""Any gymnasium env as a real env (``GymTaskEnv``, ``env=gym``) and the known reward registry."""

import json
import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from support.recipe_runs import run_recipe
from torchrl.envs.utils import check_env_specs

from torchrl_ramco.envs import ENVS, DropoutModelEnv, EidosEnv, EnsembleModelEnv, GymTaskEnv
from torchrl_ramco.envs.antx import antx_reward
from torchrl_ramco.envs.registration import ANTX_ID, EIDOS_ID
from torchrl_ramco.envs.rewards import (
    REWARD_FNS,
    TERMINATION_FNS,
    FromEnv,
    ant_termination,
    hopper_termination,
    inverted_double_pendulum_termination,
    inverted_pendulum_reward,
    inverted_pendulum_termination,
    known_env_fn,
    known_reward_fn,
    known_termination_fn,
    mountain_car_continuous_reward,
    mountain_car_continuous_termination,
    pendulum_reward,
    walker2d_termination,
)
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.results.summary import phase_returns
from torchrl_ramco.trainers.baselines import UniformPolicy
from torchrl_ramco.warmup.base import make_warmup_agent
from torchrl_ramco_recipes.utils import has_reward_fn, make_env, make_world_model

ROOT = Path(__file__).resolve().parents[2]
DRIFT_ID = "test_gym_env/Drift-v0"


class _Drift(gymnasium.Env):
    """A float64-observation env that no registry knows and gymnasium does not time-limit."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def __init__(self, render_mode=None):  # a named argument: GymEnv retries without frameskip
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.normal(size=2)
        return self.x.copy(), {}

    def step(self, action):
        self.x = self.x + np.array([float(action[0]), 0.0])
        return self.x.copy(), -float(np.abs(self.x).sum()), False, False, {}


if DRIFT_ID not in gymnasium.registry:
    gymnasium.register(DRIFT_ID, entry_point=_Drift)


def _wide_uniform(env, seed, scale=2.0):
    """Uniform actions over ``scale`` times the box: the env (and reward_fn) must clip."""
    gen = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    mid, half = (low + high) / 2, (high - low) / 2 * scale

    def policy(td):
        u = torch.rand(low.shape, generator=gen) * 2 - 1
        return td.set("action", mid + half * u)

    return policy


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "MountainCarContinuous-v0", DRIFT_ID])
def test_specs_and_contract(env_id):
    env = GymTaskEnv(env_id, max_steps=10)
    check_env_specs(env, seed=0)
    assert env.batch_size == torch.Size([])
    assert env.observation_spec["observation"].dtype == torch.float32  # Drift gives float64
    assert env.action_spec.space.low.dtype == torch.float32
    td = env.rollout(3, policy=_wide_uniform(env, 0))
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "reward"].shape == (3, 1)


def test_registered_as_gym_env():
    env = ENVS.build("gym", id="Pendulum-v1", device="cpu", max_steps=None)
    assert isinstance(env, GymTaskEnv) and env.max_steps == 200  # the id's max_episode_steps


def test_pendulum_reward_matches_gymnasium_float64():
    genv = gymnasium.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    obs, _ = genv.reset(seed=0)
    errors = []
    for t in range(600):
        action = rng.uniform(-4.0, 4.0, size=1).astype(np.float32)  # half beyond the torque box
        nxt, reward, terminated, truncated, _ = genv.step(action)
        mine = pendulum_reward(
            torch.as_tensor(obs), torch.as_tensor(action), torch.as_tensor(nxt)
        ).item()
        errors.append(abs(mine - reward))
        assert not terminated
        obs = genv.reset(seed=t)[0] if truncated else nxt
    assert max(errors) < 1e-5, max(errors)


def test_pendulum_reward_fn_matches_env_reward():
    env = GymTaskEnv("Pendulum-v1")
    env.set_seed(1)
    td = env.rollout(200, policy=_wide_uniform(env, 1))
    r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
    assert r.shape == (200, 1)
    torch.testing.assert_close(r, td["next", "reward"], atol=1e-5, rtol=0)
    assert known_env_fn(env, "termination_fn") is None  # Pendulum never terminates
    assert known_termination_fn("Pendulum-v1") is None
    with pytest.raises(NotImplementedError, match="no known termination function"):
        env.termination_fn(td["observation"], td["action"], td["next", "observation"])


def test_mountain_car_reward_and_termination_match_gymnasium():
    genv = gymnasium.make("MountainCarContinuous-v0")
    genv.reset(seed=0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(200):
        # start states around the goal (position 0.45), so that half the steps reach it
        state = np.array([rng.uniform(0.40, 0.50), rng.uniform(-0.02, 0.02)], np.float32)
        genv.unwrapped.state = state.copy()
        action = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
        nxt, reward, terminated, _, _ = genv.step(action)
        obs, act, nxt_t = (torch.as_tensor(x) for x in (state, action, nxt))
        assert bool(mountain_car_continuous_termination(obs, act, nxt_t)) == terminated
        mine = mountain_car_continuous_reward(obs, act, nxt_t).item()
        assert abs(mine - reward) < 1e-5
        ends += terminated
    assert 20 < ends < 180, ends
    env = GymTaskEnv("MountainCarContinuous-v0")
    assert known_env_fn(env, "termination_fn") == env.termination_fn
    assert env._termination_fn is mountain_car_continuous_termination


# MuJoCo rules (gymnasium v5), each against the real env's ``terminated`` on random rollouts:
# id, rule, random steps, least episode ends, restart height range (Ant rarely falls at random:
# its episodes restart from a torso height drawn around the healthy range [0.2, 1]).
MUJOCO_RULES = [
    ("InvertedPendulum-v5", inverted_pendulum_termination, 1500, 150, None),
    ("InvertedDoublePendulum-v5", inverted_double_pendulum_termination, 1500, 150, None),
    ("Hopper-v5", hopper_termination, 1500, 40, None),
    ("Walker2d-v5", walker2d_termination, 1500, 40, None),
    ("Ant-v5", ant_termination, 1500, 40, (0.1, 1.1)),
]


def _random_transitions(env_id, steps, restart_z, seed=0):
    """``(obs, act, next_obs, reward, terminated)`` of random steps, float32 as GymTaskEnv's."""
    genv = gymnasium.make(env_id)
    genv.action_space.seed(seed)
    rng = np.random.default_rng(seed)

    def restart(s):
        obs = genv.reset(seed=s)[0]
        if restart_z is None:
            return obs
        inner = genv.unwrapped
        qpos = inner.data.qpos.copy()
        qpos[2] = rng.uniform(*restart_z)  # the torso's height
        inner.set_state(qpos, inner.data.qvel.copy())
        return inner._get_obs()

    rows, obs = [], restart(seed)
    for t in range(steps):
        action = genv.action_space.sample()
        nxt, reward, terminated, truncated, _ = genv.step(action)
        rows.append((obs, action, nxt, reward, terminated))
        restart_now = restart_z is not None and rng.random() < 0.05
        obs = restart(seed + t + 1) if terminated or truncated or restart_now else nxt
    genv.close()
    columns = [np.stack([np.asarray(r[i], np.float64) for r in rows]) for i in range(5)]
    obs, act, nxt, reward, terminated = (torch.as_tensor(c, dtype=torch.float32) for c in columns)
    return obs, act, nxt, reward[:, None], terminated[:, None].bool()


@pytest.mark.parametrize(
    "env_id, rule, steps, min_ends, restart_z", MUJOCO_RULES, ids=[r[0] for r in MUJOCO_RULES]
)
def test_mujoco_termination_matches_gymnasium(env_id, rule, steps, min_ends, restart_z):
    obs, act, nxt, _, terminated = _random_transitions(env_id, steps, restart_z)
    ends = int(terminated.sum())
    assert min_ends <= ends < steps, ends  # both outcomes are well represented
    mine = rule(obs, act, nxt)
    assert mine.shape == (steps, 1) and mine.dtype == torch.bool
    assert torch.equal(mine, terminated), int((mine != terminated).sum())
    # batched over any leading shape, as the model envs call it
    assert torch.equal(rule(obs.view(3, -1, obs.shape[-1]), act.view(3, -1, act.shape[-1]),
                            nxt.view(3, -1, nxt.shape[-1])), terminated.view(3, -1, 1))  # fmt: skip
    # a diverged (nan) prediction ends the particle
    assert rule(obs[:1], act[:1], torch.full_like(nxt[:1], float("nan"))).all()
    assert TERMINATION_FNS.get(env_id) is rule
    with pytest.raises(ValueError, match="next_observation must have shape"):
        rule(obs, act, nxt[..., :-1])


def test_inverted_pendulum_reward_matches_gymnasium():
    obs, act, nxt, reward, terminated = _random_transitions("InvertedPendulum-v5", 500, None)
    assert terminated.any() and (~terminated).any()
    torch.testing.assert_close(inverted_pendulum_reward(obs, act, nxt), reward, rtol=0, atol=0)
    assert REWARD_FNS.get("InvertedPendulum-v5") is inverted_pendulum_reward


def test_model_envs_take_a_mujoco_termination_fn():
    env = GymTaskEnv("Hopper-v5", max_steps=20)
    td = env.rollout(20, break_when_any_done=False)
    mine = env.termination_fn(td["observation"], td["action"], td["next", "observation"])
    assert torch.equal(mine, td["next", "terminated"])
    assert known_env_fn(env, "reward_fn") is None  # the x velocity is not observed
    dropout = DropoutWorldModel(11, 3, hidden_sizes=(8,), reward_head=True)
    ensemble = GaussianEnsembleWorldModel(11, 3, ensemble_size=2, hidden_sizes=(8,),
                                          reward_head=True)  # fmt: skip
    for model_env in (DropoutModelEnv.from_env(env, dropout),
                      EnsembleModelEnv.from_env(env, ensemble)):  # fmt: skip
        assert model_env.termination_fn == env.termination_fn and model_env.reward_fn is None
        assert model_env.alive_key in model_env.state_spec.keys()


def test_max_steps_truncates():
    env = GymTaskEnv("Pendulum-v1", max_steps=7)
    assert env.max_steps == 7
    td = env.rollout(20)
    assert td.batch_size == (7,)
    assert td["next", "truncated"].squeeze(-1).tolist() == [False] * 6 + [True]
    assert not td["next", "terminated"].any()
    with pytest.raises(ValueError, match="max_steps: id 'test_gym_env/Drift-v0' has no"):
        GymTaskEnv(DRIFT_ID)


def test_seeding_reproducible():
    def run(seed):
        env = GymTaskEnv("Pendulum-v1", max_steps=15)
        env.set_seed(seed)
        return env.rollout(15, policy=_wide_uniform(env, 5))["next", "observation"]

    torch.testing.assert_close(run(3), run(3), atol=0, rtol=0)
    assert not torch.equal(run(3), run(4))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"id": "NoSuchEnv-v0"}, "id 'NoSuchEnv-v0' is not a registered gymnasium env"),
        ({"id": ""}, "id must be a gymnasium env id"),
        ({"id": "CartPole-v1"}, "id 'CartPole-v1' must have a bounded continuous"),
        ({"id": "Pendulum-v1", "max_steps": 0}, "max_steps must be None or an int >= 1"),
        ({"id": "Pendulum-v1", "batch_size": (2,)}, "batch_size must be"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GymTaskEnv(**kwargs)


def test_unknown_reward_raises_not_implemented():
    env = GymTaskEnv(DRIFT_ID, max_steps=5)
    td = env.rollout(2)
    with pytest.raises(NotImplementedError, match="no known reward function .*Drift-v0"):
        env.reward_fn(td["observation"], td["action"], td["next", "observation"])
    assert not has_reward_fn(env)
    assert has_reward_fn(GymTaskEnv("Pendulum-v1"))
    # both functions behave alike for an unknown id: they raise, known_env_fn says None
    with pytest.raises(NotImplementedError, match="no known termination function .*Drift-v0"):
        env.termination_fn(td["observation"], td["action"], td["next", "observation"])
    assert known_env_fn(env, "reward_fn") is None and known_env_fn(env, "termination_fn") is None
    with pytest.raises(ValueError, match="name must be one of"):
        known_env_fn(env, "reward")


def test_registry_lookups():
    assert REWARD_FNS.get("Pendulum-v1") is pendulum_reward
    assert REWARD_FNS.get("antx") is antx_reward and REWARD_FNS.get(ANTX_ID) is antx_reward
    assert isinstance(REWARD_FNS.get("eidos"), FromEnv)
    with pytest.raises(ValueError, match="unknown reward function 'Hopper-v5': valid choices"):
        REWARD_FNS.get("Hopper-v5")
    with pytest.raises(ValueError, match="unknown termination function 'antx'"):
        TERMINATION_FNS.get("antx")  # AntX is only ever truncated
    assert known_reward_fn("Hopper-v5") is None  # needs the x velocity: the reward head learns it
    assert known_termination_fn("Hopper-v5") is hopper_termination
    with pytest.raises(ValueError, match="env is needed"):
        known_reward_fn("eidos")
    eidos = EidosEnv(state_dim=3, action_dim=2, hidden_dim=8)
    assert known_reward_fn("eidos", eidos) == eidos.reward_fn
    with pytest.raises(ValueError, match="env must be .*EidosEnv"):
        known_reward_fn("eidos", GymTaskEnv("Pendulum-v1"))


def test_package_ids_through_gym_keep_their_rewards():
    eidos = GymTaskEnv(EIDOS_ID, state_dim=4, action_dim=2, hidden_dim=8, observation_snr_db=None)
    assert eidos.max_steps == 100  # the wrapped EidosEnv's own episode length
    antx = GymTaskEnv(ANTX_ID, max_steps=3)
    for env in (eidos, antx):
        env.set_seed(0)
        td = env.rollout(3)
        r = env.reward_fn(td["observation"], td["action"], td["next", "observation"])
        torch.testing.assert_close(r, td["next", "reward"], atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["random", "sac"])
def test_warmup_agents_collect(name):
    env = GymTaskEnv("Pendulum-v1", max_steps=20)
    tiny = {"frames_per_batch": 20}
    if name == "sac":
        tiny.update(hidden_sizes=[16], batch_size=16, init_random_frames=20, utd_ratio=0.25)
    agent = make_warmup_agent(name, env, seed=0, **tiny)
    data = agent.collect(60, progress=False)
    assert data.batch_size == (60,)
    assert env.action_spec.is_in(data["action"])
    assert len(agent.episode_returns) == 3
    r = env.reward_fn(data["observation"], data["action"], data["next", "observation"])
    torch.testing.assert_close(r, data["next", "reward"], atol=1e-5, rtol=0)
    if name == "sac":  # the policy update RAMCO runs on D after each iteration
        losses = agent.update(data, num_updates=5, progress=False)
        assert losses["num_updates"] == 5
        action = agent.policy(data[:4].select("observation"))["action"]
        assert env.action_spec.is_in(action)
    # the real-rollout baseline of the trainers runs on it
    td = env.rollout(20, policy=UniformPolicy(env.action_spec, torch.Generator().manual_seed(0)))
    assert td.batch_size == (20,)


@pytest.mark.parametrize(
    ("env_id", "learned"),
    [("Pendulum-v1", False), ("InvertedPendulum-v5", False), ("InvertedDoublePendulum-v5", True)],
)
def test_recipe_picks_reward_head_for_unknown_reward(env_id, learned):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["env=gym", f"env.id={env_id}", "experiment=smoke"])
    env = make_env(cfg.env, "cpu")
    assert isinstance(env, GymTaskEnv) and env.env_id == env_id and env.max_steps == 20
    assert make_world_model(cfg.world_model, env, "cpu").reward_head == learned


def test_recipe_smoke_known_and_learned_reward(tmp_path):
    """Pendulum-v1 plans with its known reward; InvertedDoublePendulum-v5 (unknown) learns one."""
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "hydra/launcher=basic",
        f"hydra.sweep.dir={sweep}",
        "experiment=smoke",
        "env=gym",
        "env.id=Pendulum-v1,InvertedDoublePendulum-v5",
        "logger=none",
    ]
    # Hydra's basic launcher runs the jobs one after the other in this process.
    proc = run_recipe(ROOT / "recipes" / "ramco.py", args, tmp_path, check=False, subprocess_=False)
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}"
    summaries = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/results.json"))]
    assert len(summaries) == 2
    # results rows name the gymnasium id, not the config group "gym"
    assert {res["env"] for res in summaries} == {"Pendulum-v1", "InvertedDoublePendulum-v5"}
    for res in summaries:
        control = phase_returns(res, "control")
        assert len(control) == 1 and math.isfinite(control[0])
