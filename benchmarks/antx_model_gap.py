"""Why RAMCO does not walk on AntX: where the learned model loses the forward motion.

Diagnosis benchmark (not a test). For DropoutWorldModel variants fitted on random-action AntX
data it measures, on held-out data:

* one-step fit: R^2 of delta x (obs[0]), of the next forward velocity qvel x (obs[15]) and the
  mean normalised MSE of the whole delta (mode="mean", and one dropout sample);
* multi-step: R^2 of the x displacement after 5 and 10 open-loop steps under recorded actions;
* action response: from held-out states, the true delta x of many random actions (copies of the
  sim set to the state) vs the model's: within-state spread and correlation, one step and over
  5-step random sequences; which sequence the model would pick and what it really gives;
* the planner's view: CVaRPlanner's predicted vs realised 5-step return at held-out states, and
  short controlled episodes (return and forward metres vs zero action).

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/antx_model_gap.py \
        --variants base paper --episodes 2

Writes ``benchmarks/results/antx_model_gap.json`` (merging with what is there, per variant).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_ramco._io import write_json  # noqa: E402
from torchrl_ramco.envs.antx import DT, AntXEnv, antx_reward, torso_up  # noqa: E402
from torchrl_ramco.envs.ensemble_model import EnsembleModelEnv  # noqa: E402
from torchrl_ramco.envs.model_based import DropoutModelEnv  # noqa: E402
from torchrl_ramco.fitting.fit import fit_world_model  # noqa: E402
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel  # noqa: E402
from torchrl_ramco.modules.planners import _rollout  # noqa: E402
from torchrl_ramco.modules.planners.cvar import CVaRPlanner  # noqa: E402
from torchrl_ramco.modules.world_model import DropoutWorldModel  # noqa: E402
from torchrl_ramco.objectives import GaussianCVaR  # noqa: E402
from torchrl_ramco.optimizers import CMAES  # noqa: E402

X, VX = 0, 15  # qpos x, qvel x
OUT = Path(__file__).parent / "results" / "antx_model_gap.json"

# name -> (data size, model kwargs, fit kwargs, extra)
BASE_MODEL = {"hidden_sizes": (200, 200), "dropout": 0.1, "dtype": "float32"}
BASE_FIT = {"epochs": 50, "batch_size": 256, "lr": 1e-3, "weight_decay_l2": 0.0}
PAPER_MODEL = {"hidden_sizes": (500, 500), "dropout": 0.1, "dtype": "float64"}
PAPER_FIT = {
    "epochs": 50,
    "batch_size": 512,
    "lr": 1e-3,
    "weight_decay_l2": 0.0,
    "input_noise": 0.01,
    "input_noise_scale": "mean",
}


def _v(size, model=None, fit=None, **extra):
    return {
        "size": size,
        "model": {**BASE_MODEL, **(model or {})},
        "fit": {**BASE_FIT, **(fit or {})},
        **extra,
    }


VARIANTS = {
    # conf/world_model/default.yaml with the paper's 2e4 warm-up
    "base": _v(20000),
    "base_2e3": _v(2000),
    "base_8e4": _v(80000),
    "drop0": _v(20000, {"dropout": 0.0}),
    "drop_in0": _v(20000, {"dropout": (0.0, 0.1, 0.1)}),
    "ep200": _v(20000, fit={"epochs": 200}),
    "f64": _v(20000, {"dtype": "float64"}),
    "w500": _v(20000, {"hidden_sizes": (500, 500)}),
    # inputs x, y blanked (translation invariance), by an infinite-like input std
    "no_xy": _v(20000, blank_inputs=(0, 1)),
    "drop0_no_xy": _v(20000, {"dropout": 0.0}, blank_inputs=(0, 1)),
    "drop0_8e4": _v(80000, {"dropout": 0.0}),
    # loss focused on x and qvel x: the other deltas' std x10 (their loss weight / 100)
    "focus_x": _v(20000, {"dropout": 0.0}, downweight_deltas=10.0),
    "focus_x_8e4": _v(80000, {"dropout": 0.0}, fit={"epochs": 100}, downweight_deltas=10.0),
    "drop0_8e4_ep200": _v(80000, {"dropout": 0.0}, fit={"epochs": 200}),
    "base_8e4_ep200": _v(80000, fit={"epochs": 200}),
    "drop0_ep200": _v(20000, {"dropout": 0.0}, fit={"epochs": 200}),
    # conf/experiment/paper_antx.yaml
    "paper": {"size": 20000, "model": PAPER_MODEL, "fit": PAPER_FIT},
}


# ------------------------------------------------------------------------------------ data
def colored_uniform(shape: tuple[int, int, int], beta: float, g: torch.Generator) -> torch.Tensor:
    """Actions in [-1, 1] with uniform marginals and a 1/f^beta power spectrum along dim 1.

    ``shape = (episodes, steps, action_dim)``. ``beta = 0`` is i.i.d. uniform (white), 1 pink,
    2 red (Brownian-like) noise: Gaussian noise shaped in the frequency domain, standardised per
    sequence, then mapped through the normal CDF so that every action has the uniform marginal
    of the white case and only its temporal correlation changes.
    """
    n, t, d = shape
    if beta == 0:  # step by step, as the rows measured before colouring was added
        return torch.stack(
            [torch.rand(n, d, generator=g, dtype=torch.float64) * 2 - 1 for _ in range(t)], 1
        )
    f = torch.fft.rfftfreq(t, dtype=torch.float64)
    f[0] = f[1]  # keep some power at zero frequency (a finite-length sequence's mean)
    scale = f ** (-beta / 2)
    re = torch.randn(n, d, f.numel(), generator=g, dtype=torch.float64)
    im = torch.randn(n, d, f.numel(), generator=g, dtype=torch.float64)
    z = torch.fft.irfft(torch.complex(re, im) * scale, n=t)
    z = (z - z.mean(-1, keepdim=True)) / z.std(-1, keepdim=True)
    u = torch.special.ndtr(z) * 2 - 1
    return u.transpose(1, 2).contiguous()


def collect(
    num: int, seed: int, beta: float = 0.0, min_scale: float = 1.0, switch: float = 0.0
) -> TensorDict:
    """Random-action AntX episodes of 100 steps, float64, shape ``(num // 100, 100)``.

    ``beta`` colours the actions' noise over time (:func:`colored_uniform`; 0 = i.i.d. uniform).
    ``min_scale < 1`` multiplies each episode's actions by its own scale drawn uniformly from
    ``[min_scale, 1]`` (1: the plain uniform box); with ``switch > 0`` the scale is instead
    re-drawn at every step with probability ``switch`` (a scale process that ignores episodes).
    """
    episodes = max(1, num // 100)
    env = AntXEnv(batch_size=(episodes,), num_threads=1, dtype=torch.float64)
    env.set_seed(seed)
    g = torch.Generator().manual_seed(seed)
    actions = colored_uniform((episodes, 100, 8), beta, g)
    if min_scale < 1.0:
        draw = lambda *shape: min_scale + (1 - min_scale) * torch.rand(*shape, generator=g)  # noqa: E731
        if switch > 0:
            scale = torch.empty(episodes, 100, 1)
            current = draw(episodes, 1)
            for t in range(100):
                redraw = torch.rand(episodes, 1, generator=g) < switch
                current = torch.where(redraw, draw(episodes, 1), current)
                scale[:, t] = current
        else:
            scale = draw(episodes, 1, 1)
        actions = actions * scale.double()
    td = env.reset()
    obs, nxt = [], []
    for i in range(100):
        td["action"] = actions[:, i]
        out = env.step(td)["next"]
        obs.append(td["observation"])
        nxt.append(out["observation"])
        td = out.select("observation")
    return TensorDict(
        {
            "observation": torch.stack(obs, 1),
            "action": actions,
            ("next", "observation"): torch.stack(nxt, 1),
        },
        batch_size=(episodes, 100),
    )


class TrueSim:
    """``n`` AntX sims that can be set to given observations (qpos + qvel) and stepped."""

    def __init__(self, n: int) -> None:
        self.env = AntXEnv(batch_size=(n,), num_threads=1, dtype=torch.float64)
        self.env.set_seed(0)
        self.env.reset()
        self.n = n

    def rollout(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``obs (n, 29)``, ``actions (n, T, 8)`` -> observations ``(n, T + 1, 29)``."""
        env = self.env
        env._batch.reset(None, stage=mujoco.mjtStage.mjSTAGE_NONE)
        o = obs.double().numpy()
        env._qpos[:] = o[:, :15]
        env._qvel[:] = o[:, 15:]
        env._batch.forward(None)
        out = [obs.double()]
        for t in range(actions.shape[1]):
            env._ctrl[:] = actions[:, t].double().numpy()
            env._batch.step(nstep=20)
            out.append(torch.from_numpy(np.concatenate([env._qpos, env._qvel], -1)).clone())
        return torch.stack(out, 1)


def true_rollout(obs: torch.Tensor, actions: torch.Tensor, chunk: int = 4000) -> torch.Tensor:
    sims: dict[int, TrueSim] = {}
    outs = []
    for lo in range(0, obs.shape[0], chunk):
        o, a = obs[lo : lo + chunk], actions[lo : lo + chunk]
        if o.shape[0] not in sims:
            sims[o.shape[0]] = TrueSim(o.shape[0])
        outs.append(sims[o.shape[0]].rollout(o, a))
    return torch.cat(outs)


# ----------------------------------------------------------------------------------- model
def build_and_fit(spec: dict, data: TensorDict, seed: int) -> tuple[DropoutWorldModel, dict]:
    dtype = getattr(torch, spec["model"]["dtype"])
    mk = {**spec["model"], "dtype": dtype}
    torch.manual_seed(seed)
    model = DropoutWorldModel(29, 8, **mk)
    flat = data.reshape(-1)
    g = torch.Generator().manual_seed(seed)
    if spec.get("blank_inputs") or spec.get("downweight_deltas"):
        model.fit_normalizer(flat["observation"], flat["action"], flat["next", "observation"])
        for i in spec.get("blank_inputs", ()):
            model.normalizer.observation_std[i] = 1e12
        if spec.get("downweight_deltas"):
            keep = torch.zeros(29, dtype=torch.bool)
            keep[[X, VX]] = True
            model.normalizer.delta_std[~keep] *= spec["downweight_deltas"]
    t0 = time.perf_counter()
    res = fit_world_model(model, flat, generator=g, progress=False, **spec["fit"])
    info = {
        "fit_s": time.perf_counter() - t0,
        "train_loss": res.train_loss[-1],
        "holdout_loss_best": res.holdout_loss[res.best_epoch],
        "best_epoch": res.best_epoch,
        "delta_std_x": float(model.normalizer.delta_std[X]),
        "delta_mean_x": float(model.normalizer.delta_mean[X]),
        "obs_std_x": float(model.normalizer.observation_std[X]),
        "delta_std_vx": float(model.normalizer.delta_std[VX]),
    }
    return model, info


def predict(model, obs, act, mode="mean", gen=None):
    with torch.no_grad():
        return model(obs.to(model.dtype), act.to(model.dtype), mode=mode, generator=gen).double()


def r2(pred: torch.Tensor, true: torch.Tensor) -> float:
    return float(1 - (pred - true).pow(2).mean() / true.var(correction=0))


def corr(a: torch.Tensor, b: torch.Tensor, dim: int = -1) -> torch.Tensor:
    a = a - a.mean(dim, keepdim=True)
    b = b - b.mean(dim, keepdim=True)
    return (a * b).sum(dim) / (a.pow(2).sum(dim).sqrt() * b.pow(2).sum(dim).sqrt() + 1e-30)


# ----------------------------------------------------------------------------- diagnostics
def one_step(model, test: TensorDict, seed: int) -> dict:
    flat = test.reshape(-1)
    obs, act, nxt = flat["observation"], flat["action"], flat["next", "observation"]
    true_d = nxt - obs
    out = {}
    g = torch.Generator().manual_seed(seed)
    for mode in ("mean", "fresh"):
        pd = predict(model, obs, act, mode, g) - obs
        nmse = ((pd - true_d).pow(2).mean(0) / true_d.var(0, correction=0)).mean()
        out[mode] = {
            "r2_dx": r2(pd[:, X], true_d[:, X]),
            "r2_vx_next": r2(pd[:, VX] + obs[:, VX], nxt[:, VX]),
            "r2_dvx": r2(pd[:, VX], true_d[:, VX]),
            "nmse_delta": float(nmse),
        }
    return out


def multi_step(model, test: TensorDict, horizons=(5, 10)) -> dict:
    """R^2 of the open-loop x displacement under recorded actions (mode="mean")."""
    obs, act = test["observation"], test["action"]
    nxt = test["next", "observation"]
    out = {}
    starts = list(range(0, 100 - max(horizons), 5))
    s = obs[:, starts].reshape(-1, 29)
    pred = s.clone()
    for k in range(1, max(horizons) + 1):
        idx = [t + k - 1 for t in starts]
        a = act[:, idx].reshape(-1, 8)
        pred = predict(model, pred, a)
        if k in horizons:
            true = nxt[:, idx].reshape(-1, 29)
            disp_t, disp_p = true[:, X] - s[:, X], pred[:, X] - s[:, X]
            out[f"r2_disp_x_{k}"] = r2(disp_p, disp_t)
            out[f"rmse_x_{k}"] = float((disp_p - disp_t).pow(2).mean().sqrt())
            out[f"std_true_disp_x_{k}"] = float(disp_t.std())
    return out


def make_probe(test: TensorDict, num_states: int, num_actions: int, horizon: int, seed: int):
    """Held-out states and random action sequences; their true rollouts (computed once)."""
    g = torch.Generator().manual_seed(seed)
    e = torch.randint(0, test.shape[0], (num_states,), generator=g)
    t = torch.randint(0, 100, (num_states,), generator=g)
    states = test["observation"][e, t]
    acts = torch.rand(num_states, num_actions, horizon, 8, generator=g, dtype=torch.float64) * 2 - 1
    obs = states[:, None].expand(-1, num_actions, -1).reshape(-1, 29)
    t0 = time.perf_counter()
    traj = true_rollout(obs, acts.reshape(-1, horizon, 8))
    traj = traj.reshape(num_states, num_actions, horizon + 1, 29)
    # check: the re-simulated recorded step vs the recorded next state
    rec = true_rollout(states, test["action"][e, t][:, None])[:, 1]
    err = float((rec[:, X] - test["next", "observation"][e, t][:, X]).abs().max())
    return {
        "states": states,
        "actions": acts,
        "traj": traj,
        "resim_dx_max_err": err,
        "sim_s": time.perf_counter() - t0,
    }


def seq_return(traj_x: torch.Tensor, acts: torch.Tensor) -> torch.Tensor:
    """Undiscounted return from the x trajectory ``(..., T+1)`` and actions ``(..., T, 8)``."""
    fwd = (traj_x[..., -1] - traj_x[..., 0]) / DT
    return fwd + acts.shape[-2] - 0.5 * acts.pow(2).sum((-1, -2))


def action_response(model, probe: dict, seed: int) -> dict:
    states, acts, traj = probe["states"], probe["actions"], probe["traj"]
    s, n, h = acts.shape[:3]
    obs = states[:, None].expand(-1, n, -1).reshape(-1, 29)
    out = {}
    g = torch.Generator().manual_seed(seed)
    # one step, first action of each sequence
    true_dx = traj[:, :, 1, X] - traj[:, :, 0, X]
    for mode in ("mean", "fresh"):
        pdx = predict(model, obs, acts[:, :, 0].reshape(-1, 8), mode, g)[:, X] - obs[:, X]
        pdx = pdx.reshape(s, n)
        out[f"1step_{mode}"] = {
            "true_spread_dx": float(true_dx.std(1).mean()),
            "pred_spread_dx": float(pdx.std(1).mean()),
            "within_state_corr_dx": float(corr(pdx, true_dx).mean()),
            "within_state_r2_dx": float(
                (1 - (pdx - true_dx).pow(2).mean(1) / true_dx.var(1, correction=0)).mean()
            ),
            "overall_r2_dx": r2(pdx, true_dx),
        }
    true_dvx = traj[:, :, 1, VX] - traj[:, :, 0, VX]
    pdvx = (
        predict(model, obs, acts[:, :, 0].reshape(-1, 8))[:, VX].reshape(s, n) - states[:, None, VX]
    )
    out["1step_mean"]["true_spread_dvx"] = float(true_dvx.std(1).mean())
    out["1step_mean"]["pred_spread_dvx"] = float(pdvx.std(1).mean())
    out["1step_mean"]["within_state_corr_dvx"] = float(corr(pdvx, true_dvx).mean())
    # H steps open loop, mode="mean" and one fixed dropout mask per sequence
    true_disp = traj[:, :, h, X] - traj[:, :, 0, X]
    true_ret = seq_return(traj[..., X], acts)
    for mode in ("mean", "fixed"):
        o = obs.to(model.dtype)
        masks = model.sample_masks((o.shape[0],), generator=g) if mode == "fixed" else None
        x0 = o[:, X].double()
        with torch.no_grad():
            for k in range(h):
                a = acts[:, :, k].reshape(-1, 8).to(model.dtype)
                o = model(o, a, mode=mode, masks=masks)
        pdisp = (o[:, X].double() - x0).reshape(s, n)
        pred_ret = pdisp / DT + h - 0.5 * acts.pow(2).sum((-1, -2))
        pick = pred_ret.argmax(1)
        picked_true = true_ret.gather(1, pick[:, None]).squeeze(1)
        zero_like = None
        out[f"{h}step_{mode}"] = {
            "true_spread_disp": float(true_disp.std(1).mean()),
            "pred_spread_disp": float(pdisp.std(1).mean()),
            "within_state_corr_disp": float(corr(pdisp, true_disp).mean()),
            "within_state_corr_return": float(corr(pred_ret, true_ret).mean()),
            "pred_return_of_pick": float(pred_ret.max(1).values.mean()),
            "true_return_of_pick": float(picked_true.mean()),
            "true_return_best": float(true_ret.max(1).values.mean()),
            "true_return_mean": float(true_ret.mean()),
        }
        del zero_like
    return out


def true_stats(probe: dict) -> dict:
    """Model-free facts of the probe: how much forward motion actions can buy."""
    acts, traj = probe["actions"], probe["traj"]
    h = acts.shape[2]
    true_ret = seq_return(traj[..., X], acts)
    disp = traj[:, :, h, X] - traj[:, :, 0, X]
    zero = true_rollout(probe["states"], torch.zeros(acts.shape[0], h, 8, dtype=torch.float64))
    zero_disp = zero[:, h, X] - zero[:, 0, X]
    # how much of the one-step dx is explained by the state alone (the mean over actions)
    dx1 = traj[:, :, 1, X] - traj[:, :, 0, X]
    return {
        "dx1_action_r2_quadratic_cv": _action_learnability(acts[:, :, 0], dx1, quadratic=True),
        "disp_h_action_r2_linear_cv": _action_learnability(acts.flatten(2), disp, quadratic=False),
        "dvx1_action_r2_quadratic_cv": _action_learnability(
            acts[:, :, 0], traj[:, :, 1, VX] - traj[:, :, 0, VX], quadratic=True
        ),
        "dvx1_within_state_std": float((traj[:, :, 1, VX] - traj[:, :, 0, VX]).std(1).mean()),
        "resim_dx_max_err": probe["resim_dx_max_err"],
        "dx1_total_var": float(dx1.var(correction=0)),
        "dx1_within_state_var_frac": float(dx1.var(1, correction=0).mean() / dx1.var(correction=0)),
        "disp_h_within_state_std": float(disp.std(1).mean()),
        "disp_h_best_minus_mean": float((disp.max(1).values - disp.mean(1)).mean()),
        "return_h_best": float(true_ret.max(1).values.mean()),
        "return_h_mean": float(true_ret.mean()),
        "return_h_zero_action": float((zero_disp / DT + h).mean()),
    }


def _action_learnability(a: torch.Tensor, y: torch.Tensor, quadratic: bool) -> float:
    """Per-state ridge regression of ``y (S, N)`` on action features, R^2 on held-out 25%."""
    s, n = y.shape
    feats = [torch.ones(s, n, 1, dtype=a.dtype), a]
    if quadratic:
        iu = torch.triu_indices(a.shape[-1], a.shape[-1])
        feats.append((a[..., :, None] * a[..., None, :])[..., iu[0], iu[1]])
    f = torch.cat(feats, -1)
    cut = (3 * n) // 4
    out = []
    for i in range(s):
        ftr, ytr, fte, yte = f[i, :cut], y[i, :cut], f[i, cut:], y[i, cut:]
        w = torch.linalg.solve(
            ftr.T @ ftr + 1e-3 * torch.eye(f.shape[-1], dtype=f.dtype), ftr.T @ ytr
        )
        out.append(1 - (fte @ w - yte).pow(2).mean() / yte.var(correction=0))
    return float(torch.stack(out).mean())


def oracle_planner(n: int, g_steps: int, horizon: int, seed: int) -> CVaRPlanner:
    """CVaRPlanner on the true AntX dynamics (float64 AntXOracleEnv), M = 1, alpha = 1."""
    from torchrl_ramco.envs.oracle import AntXOracleEnv

    oracle = AntXOracleEnv(AntXEnv(num_threads=1, dtype=torch.float64), num_threads=1)
    return CVaRPlanner(
        oracle, planning_horizon=horizon, optim_steps=g_steps, num_candidates=n,
        num_particles=1, risk_measure=GaussianCVaR(1.0), discount=1.0,
        generator=torch.Generator().manual_seed(seed),
    )  # fmt: skip


def oracle_plans(states: torch.Tensor, seed: int, n=200, g_steps=5, horizon=5) -> dict:
    """CVaRPlanner on the true dynamics (AntXOracleEnv, M=1, alpha=1) from ``states``."""

    key = f"{seed}_{states.shape[0]}_{float(states.sum()):.6f}_{n}_{g_steps}"
    cache = Path(f"/tmp/antx_oracle_plans_{key}.pt")
    if cache.exists():
        return torch.load(cache)
    planner = oracle_planner(n, g_steps, horizon, seed)
    t0 = time.perf_counter()
    planner(TensorDict({"observation": states}, batch_size=(states.shape[0],)))
    plan = planner._to_action(planner._prev[1]).double()
    traj = true_rollout(states, plan)
    res = {
        "plan": plan,
        "traj": traj,
        "true_return": seq_return(traj[..., X], plan),
        "planner_return": planner.last_info["return_mean"].double(),
        "plan_s": time.perf_counter() - t0,
    }
    torch.save(res, cache)
    return res


def oracle_episode(steps: int, seed: int, n=200, g_steps=5, horizon=5) -> dict:
    """One closed-loop episode of CVaRPlanner on the true dynamics (walking transitions)."""

    cache = Path(f"/tmp/antx_oracle_episode_{seed}_{steps}_{n}_{g_steps}.pt")
    if cache.exists():
        return torch.load(cache)
    env = AntXEnv(batch_size=(1,), num_threads=1, dtype=torch.float64)
    env.set_seed(seed + 123)
    planner = oracle_planner(n, g_steps, horizon, seed)
    td = env.reset()
    obs, act, nxt, rew, plans = [], [], [], [], []
    t0 = time.perf_counter()
    for _ in range(steps):
        td = planner(td)
        plans.append(planner._to_action(planner._prev[1]).double()[0])
        out = env.step(td)["next"]
        obs.append(td["observation"][0])
        act.append(td["action"][0])
        nxt.append(out["observation"][0])
        rew.append(float(out["reward"]))
        td = out.select("observation")
    res = {
        "observation": torch.stack(obs),
        "action": torch.stack(act),
        "next_observation": torch.stack(nxt),
        "reward": rew,
        "plans": torch.stack(plans),
        "s_per_step": (time.perf_counter() - t0) / steps,
    }
    torch.save(res, cache)
    return res


def walking_view(model, ep: dict) -> dict:
    """One-step fit on the oracle's walking transitions; the model's value of its plans."""
    obs, act, nxt = ep["observation"], ep["action"], ep["next_observation"]
    pd = predict(model, obs, act) - obs
    true_d = nxt - obs
    plans = ep["plans"]  # (T, H, A) from each visited state
    o = obs.to(model.dtype)
    with torch.no_grad():
        for k in range(plans.shape[1]):
            o = model(o, plans[:, k].to(model.dtype), mode="mean")
    pdisp = o[:, X].double() - obs[:, X]
    traj = true_rollout(obs, plans)
    tdisp = traj[:, -1, X] - traj[:, 0, X]
    late = slice(len(obs) // 2, None)
    return {
        "r2_dx": r2(pd[:, X], true_d[:, X]),
        "r2_vx_next": r2(pd[:, VX] + obs[:, VX], nxt[:, VX]),
        "dx_pred_mean": float(pd[:, X].mean()),
        "dx_true_mean": float(true_d[:, X].mean()),
        "dx_pred_mean_2nd_half": float(pd[late, X].mean()),
        "dx_true_mean_2nd_half": float(true_d[late, X].mean()),
        "plan_disp_pred_mean": float(pdisp.mean()),
        "plan_disp_true_mean": float(tdisp.mean()),
        "plan_disp_corr": float(corr(pdisp, tdisp)),
    }


def oracle_view(model, orc: dict, seed: int, m: int = 10) -> dict:
    """What the model predicts for the plans the planner finds on the true dynamics."""
    plan, traj = orc["plan"], orc["traj"]
    s, h = plan.shape[:2]
    g = torch.Generator().manual_seed(seed)
    out = {"true_return": float(orc["true_return"].mean())}
    true_disp = traj[:, h, X] - traj[:, 0, X]
    for mode in ("mean", "fixed"):
        o = traj[:, 0].to(model.dtype)[:, None].expand(s, m if mode == "fixed" else 1, 29)
        masks = model.sample_masks((s, o.shape[1]), generator=g) if mode == "fixed" else None
        x0 = o[..., X].double()
        one = []
        with torch.no_grad():
            for k in range(h):
                a = plan[:, k].to(model.dtype)[:, None].expand(s, o.shape[1], 8)
                # one-step prediction from the TRUE state of the walking trajectory
                t_obs = traj[:, k].to(model.dtype)[:, None].expand_as(o)
                one.append(
                    model(t_obs, a, mode=mode, masks=masks)[..., X].double()
                    - t_obs[..., X].double()
                )
                o = model(o, a, mode=mode, masks=masks)
        pdisp = o[..., X].double() - x0
        pred_ret = pdisp / DT + h - 0.5 * plan.pow(2).sum((-1, -2))[:, None]
        true_dx = traj[:, 1:, X] - traj[:, :-1, X]  # (s, h)
        pdx = torch.stack(one, -1).mean(1)  # (s, h)
        out[mode] = {
            "pred_return": float(pred_ret.mean()),
            "pred_disp": float(pdisp.mean()),
            "true_disp": float(true_disp.mean()),
            "one_step_dx_pred_mean": float(pdx.mean()),
            "one_step_dx_true_mean": float(true_dx.mean()),
            "one_step_r2_dx": r2(pdx.flatten(), true_dx.flatten()),
        }
    return out


# --------------------------------------------------------------------------------- planner
def flipped(observation, action, next_observation, threshold=0.0):
    """Imagined termination: the torso's up axis below ``threshold`` (0: upside down)."""
    return (torso_up(next_observation) < threshold).unsqueeze(-1)


def make_planner(
    model, alpha, n, g_steps, m, k, seed, horizon=5, ctrl=0.5, sigma=None, discount=1.0,
    solution="mean", flip_termination=False, flip_threshold=0.0,
):  # fmt: skip
    ref = AntXEnv(num_threads=1)
    gen = torch.Generator().manual_seed(seed)

    def reward_fn(o, a, o2):  # antx_reward with the control weight ``ctrl`` (0.5: the env's)
        return antx_reward(o, a, o2) + (0.5 - ctrl) * a.pow(2).sum(-1, keepdim=True)

    if isinstance(model, GaussianEnsembleWorldModel):  # PETS' TS-inf, sampled members
        menv = EnsembleModelEnv.from_env(
            ref, model, generator=gen, reward_fn=reward_fn if ctrl != 0.5 else None
        )
    else:
        menv = DropoutModelEnv.from_env(
            ref,
            model,
            generator=gen,
            num_samples=k,
            reward_fn=reward_fn if ctrl != 0.5 else None,
            termination_fn=(lambda o, a, o2: flipped(o, a, o2, flip_threshold))
            if flip_termination
            else None,
        )
    return CVaRPlanner(
        menv,
        planning_horizon=horizon,
        optim_steps=g_steps,
        num_candidates=n,
        num_particles=m,
        risk_measure=GaussianCVaR(alpha=alpha),
        discount=discount,
        optimizer=CMAES(sigma=sigma, solution=solution),
        generator=gen,
    )


def planner_view(model, probe: dict, alpha: float, m: int, k: int, seed: int, n=200) -> dict:
    """Predicted (model) vs realised (sim) H=5 return of the plan CVaRPlanner picks."""
    states = probe["states"]
    planner = make_planner(model, alpha, n, 5, m, k, seed)
    td = TensorDict({"observation": states.to(torch.float32)}, batch_size=(states.shape[0],))
    planner(td)
    plan = planner._to_action(planner._prev[1]).double()  # (S, H, A)
    pred = planner.last_info["return_mean"].double()
    traj = true_rollout(states, plan)
    real = seq_return(traj[..., X], plan)
    return {
        "pred_return": float(pred.mean()),
        "real_return": float(real.mean()),
        "plan_action_rms": float(plan.pow(2).mean().sqrt()),
    }


def consistency_check(model, probe: dict, seed: int) -> dict:
    """The env's particle rollout (fast path) vs DropoutModelEnv.rollout, same masks and actions."""
    states = probe["states"][:4].to(torch.float32)
    acts = probe["actions"][:4, :8].to(torch.float32)  # (b, N, H, A)
    b, nc = acts.shape[:2]
    ref = AntXEnv(num_threads=1)
    gen = torch.Generator().manual_seed(seed)
    menv = DropoutModelEnv.from_env(ref, model, generator=gen)
    m = 3
    w = torch.ones(acts.shape[2])
    with torch.no_grad():
        start = TensorDict({"observation": states}, batch_size=(b,))
        particles = menv.particle_rollout(start, m, generator=gen)
        masks = particles.masks
        fast = particles.returns(acts, 1.0)
        base = start.unsqueeze(-1).expand(b, m).to_tensordict().update(particles.state)
        base = base.unsqueeze(1).expand(b, nc, m).to_tensordict()
        slow = _rollout.generic_returns(menv, base, acts, w, ("next", "reward"))
        # by hand: model forward + antx_reward
        o = states[:, None, None].expand(b, nc, m, 29)
        hand = torch.zeros(b, nc, m)
        hm = tuple(mk.unsqueeze(1) for mk in masks)
        for t in range(acts.shape[2]):
            a = acts[:, :, None, t].expand(b, nc, m, 8)
            o2 = model(o, a, mode="fixed", masks=hm).to(torch.float32)
            hand += antx_reward(o, a, o2).squeeze(-1)
            o = o2
    return {
        "fast_vs_env_max_abs": float((fast - slow).abs().max()),
        "fast_vs_hand_max_abs": float((fast - hand).abs().max()),
        "return_scale": float(hand.abs().mean()),
    }


def episodes(
    model, alpha, m, k, num, seed, n=200, g_steps=5, steps=100, ctrl=0.5, horizon=5, **planner
) -> dict:
    """``num`` controlled episodes of ``steps`` in parallel (one planner call per step)."""
    env = AntXEnv(batch_size=(num,), num_threads=1)
    env.set_seed(seed)
    planner = make_planner(
        model, alpha, n, g_steps, m, k, seed, horizon=horizon, ctrl=ctrl, **planner
    )
    td = env.reset()
    x0 = td["observation"][:, X].double().clone()
    ret = torch.zeros(num, dtype=torch.float64)
    flips = torch.zeros(num)
    pred = []
    t0 = time.perf_counter()
    for _ in range(steps):
        td = planner(td)
        pred.append(float(planner.last_info["return_mean"].mean()))
        out = env.step(td)["next"]
        ret += out["reward"].squeeze(-1).double()
        flips += (torso_up(out["observation"]) < 0).float()
        td = out.select("observation")
    fwd = td["observation"][:, X].double() - x0
    return {
        "returns": ret.tolist(),
        "return_mean": float(ret.mean()),
        "forward_m": fwd.tolist(),
        "flip_steps": flips.tolist(),
        "pred_return_mean_over_steps": float(np.mean(pred)),
        "s_per_step": (time.perf_counter() - t0) / steps,
    }


# ------------------------------------------------------------------------------------ main
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--variants", nargs="*", default=["base"], choices=sorted(VARIANTS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--states", type=int, default=20)
    p.add_argument("--actions", type=int, default=200)
    p.add_argument("--plan-states", type=int, default=10)
    p.add_argument("--episodes", type=int, default=0, help="controlled episodes per variant")
    p.add_argument("--episode-steps", type=int, default=100)
    p.add_argument("--episode-alpha", type=float, nargs="+", default=[1.0])
    p.add_argument("--episode-m", type=int, default=10)
    p.add_argument("--episode-k", type=int, default=1)
    p.add_argument(
        "--episode-ctrl",
        type=float,
        nargs="+",
        default=[0.5],
        help="control-cost weight of the PLANNING reward (the env's is 0.5)",
    )
    p.add_argument("--no-planner", action="store_true")
    p.add_argument("--oracle-states", type=int, default=10)
    p.add_argument("--oracle-episode-steps", type=int, default=0)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args()
    torch.set_num_threads(1)

    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    results.setdefault("variants", {})
    t0 = time.perf_counter()
    test = collect(2000, 10_000 + args.seed)
    probe = make_probe(test, args.states, args.actions, 5, args.seed)
    results["truth"] = true_stats(probe)
    results["truth"]["probe_states"] = args.states
    results["truth"]["probe_actions"] = args.actions
    print(f"data/probe {time.perf_counter() - t0:.0f} s; truth: {json.dumps(results['truth'])}")
    orc = None
    if args.oracle_states:
        orc = oracle_plans(probe["states"][: args.oracle_states], args.seed)
        results["oracle"] = {
            "states": args.oracle_states,
            "true_return": float(orc["true_return"].mean()),
            "planner_return": float(orc["planner_return"].mean()),
            "disp_m": float((orc["traj"][:, -1, X] - orc["traj"][:, 0, X]).mean()),
            "action_rms": float(orc["plan"].pow(2).mean().sqrt()),
            "plan_s": orc["plan_s"],
        }
        print(f"oracle plans: {json.dumps(results['oracle'])}")
    walk = None
    if args.oracle_episode_steps:
        walk = oracle_episode(args.oracle_episode_steps, args.seed)
        r = walk["reward"]
        x = walk["next_observation"][:, X] - walk["observation"][0, X]
        results["oracle_episode"] = {
            "steps": len(r),
            "return": float(sum(r)),
            "reward_per_step": [round(v, 3) for v in r],
            "forward_m": float(x[-1]),
            "dx_per_step_max": float((walk["next_observation"] - walk["observation"])[:, X].max()),
            "s_per_step": walk["s_per_step"],
        }
        print(f"oracle episode: {json.dumps(results['oracle_episode'])}")
    if args.episodes:  # the zero-action baseline of the controlled episodes (same env seed)
        env = AntXEnv(batch_size=(args.episodes,), num_threads=1)
        env.set_seed(args.seed + 7)
        td = env.reset()
        x0, ret = td["observation"][:, X].double().clone(), torch.zeros(args.episodes)
        for _ in range(args.episode_steps):
            td["action"] = torch.zeros(args.episodes, 8)
            td = env.step(td)["next"]
            ret += td["reward"].squeeze(-1)
        results["zero_action_episodes"] = {
            "returns": ret.tolist(),
            "forward_m": (td["observation"][:, X].double() - x0).tolist(),
        }
        print(f"zero action: {json.dumps(results['zero_action_episodes'])}")
    data_cache: dict[int, TensorDict] = {}
    for name in args.variants:
        spec = VARIANTS[name]
        if spec["size"] not in data_cache:
            data_cache[spec["size"]] = collect(spec["size"], args.seed)
        model, info = build_and_fit(spec, data_cache[spec["size"]], args.seed)
        row = {"spec": json.loads(json.dumps(spec, default=str)), "fit": info}
        row["one_step"] = one_step(model, test, args.seed)
        row["multi_step"] = multi_step(model, test)
        row["response"] = action_response(model, probe, args.seed)
        row["fast_path_check"] = consistency_check(model, probe, args.seed)
        if orc is not None:
            row["oracle_view"] = oracle_view(model, orc, args.seed)
        if walk is not None:
            row["walking_view"] = walking_view(model, walk)
        if not args.no_planner:
            sub = {
                "states": probe["states"][: args.plan_states],
                "actions": probe["actions"][: args.plan_states],
            }
            row["planner"] = {
                f"alpha{a}_M{mm}_K{kk}": planner_view(model, sub, a, mm, kk, args.seed)
                for a, mm, kk in ((1.0, 10, 1), (0.05, 10, 1))
            }
        if args.episodes:
            row["episodes"] = {}
            for a in args.episode_alpha:
                for c in args.episode_ctrl:
                    key = f"alpha{a}_M{args.episode_m}_K{args.episode_k}"
                    key += "" if c == 0.5 else f"_ctrl{c}"
                    row["episodes"][key] = episodes(
                        model,
                        a,
                        args.episode_m,
                        args.episode_k,
                        args.episodes,
                        args.seed + 7,
                        steps=args.episode_steps,
                        ctrl=c,
                    )
        old = results["variants"].get(name, {})
        if "episodes" in old and "episodes" in row:
            row["episodes"] = {**old["episodes"], **row["episodes"]}
        results["variants"][name] = {**old, **row}
        print_row(name, row)
        write_json(args.out, results, indent=1)
    print_table(results)


def print_row(name: str, row: dict) -> None:
    print(f"\n== {name}: fit {row['fit']['fit_s']:.0f} s, {json.dumps(row['fit'])}")
    for key in (
        "one_step",
        "multi_step",
        "response",
        "fast_path_check",
        "oracle_view",
        "walking_view",
        "planner",
        "episodes",
    ):
        if key in row:
            print(f"  {key}: {json.dumps(row[key])}")


def print_table(results: dict) -> None:
    cols = [
        ("size", lambda r: r["spec"]["size"]),
        ("R2 dx", lambda r: r["one_step"]["mean"]["r2_dx"]),
        ("R2 vx'", lambda r: r["one_step"]["mean"]["r2_vx_next"]),
        ("nMSE d", lambda r: r["one_step"]["mean"]["nmse_delta"]),
        ("R2 dx drop", lambda r: r["one_step"]["fresh"]["r2_dx"]),
        ("R2 x5", lambda r: r["multi_step"]["r2_disp_x_5"]),
        ("R2 x10", lambda r: r["multi_step"]["r2_disp_x_10"]),
        ("corr a->dx", lambda r: r["response"]["1step_mean"]["within_state_corr_dx"]),
        (
            "spread p/t",
            lambda r: (
                r["response"]["1step_mean"]["pred_spread_dx"]
                / r["response"]["1step_mean"]["true_spread_dx"]
            ),
        ),
        ("corr5 disp", lambda r: r["response"]["5step_mean"]["within_state_corr_disp"]),
        ("pick pred", lambda r: r["response"]["5step_mean"]["pred_return_of_pick"]),
        ("pick true", lambda r: r["response"]["5step_mean"]["true_return_of_pick"]),
        ("orc pred", lambda r: r["oracle_view"]["mean"]["pred_return"]),
        ("orc R2 dx", lambda r: r["oracle_view"]["mean"]["one_step_r2_dx"]),
        ("walk R2 dx", lambda r: r["walking_view"]["r2_dx"]),
        (
            "walk plan p/t",
            lambda r: (
                r["walking_view"]["plan_disp_pred_mean"] / r["walking_view"]["plan_disp_true_mean"]
            ),
        ),
        ("plan pred", lambda r: r.get("planner", {}).get("alpha1.0_M10_K1", {}).get("pred_return")),
        ("plan real", lambda r: r.get("planner", {}).get("alpha1.0_M10_K1", {}).get("real_return")),
        ("ep return", lambda r: next(iter(r.get("episodes", {}).values()), {}).get("return_mean")),
    ]
    t = results["truth"]
    print(
        f"\ntruth (5-step random sequences from {t['probe_states']} held-out states): best "
        f"{t['return_h_best']:.2f}, mean {t['return_h_mean']:.2f}, zero action "
        f"{t['return_h_zero_action']:.2f}; within-state share of 1-step dx variance "
        f"{t['dx1_within_state_var_frac']:.2f}"
    )
    print("| variant | " + " | ".join(c for c, _ in cols) + " |")
    print("|---|" + "--:|" * len(cols))
    for name, r in results["variants"].items():
        vals = []
        for _, f in cols:
            try:
                v = f(r)
            except (KeyError, TypeError, StopIteration):
                v = None
            vals.append("" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v)))
        print(f"| {name} | " + " | ".join(vals) + " |")


if __name__ == "__main__":
    main()
