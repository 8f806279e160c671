"""Planner benchmark: ms per real action of CVaRPlanner vs TorchRL's CEMPlanner vs the GEMM floor.

Paper configuration (RAMCO, AntX): N = 500 candidates, G = 5 generations, H = 5, M = 10
particles, K = 1, observation 29, action 8, a 37 -> 500 -> 500 -> 29 MC-dropout MLP.
One real action costs G * H * N * M = 125,000 network rows, i.e. ~70.8 GFLOP of fp32 matmul.

Rows (all on the same DropoutModelEnv, timed interleaved, median of ``--repeats``):

* ``cvar_fast``: CVaRPlanner's pure-tensor path.
* ``cvar_generic``: CVaRPlanner through ``env.rollout`` (the path any TorchRL model env gets).
* ``cem_torchrl``: ``torchrl.modules.CEMPlanner`` on our DropoutModelEnv, doing equal work
  (num_candidates = N * M, optim_steps = G, horizon H, top_k = 10 %).
* ``cem_torchrl_plain``: what a TorchRL user would write instead of our stack: the same
  ``CEMPlanner`` on a model env around a plain ``nn.Sequential`` MLP with ``nn.Dropout`` layers in
  train mode (same sizes, same reward), :class:`PlainDropoutModelEnv` below.
* ``gemm_floor``: time of the network's matmuls alone (``torch.mm`` on the same shapes, timed
  interleaved with the planners), the lower bound for any planner that evaluates that many rows.
* ``batch16_one_call`` / ``batch16_single_calls``: 16 states planned in one batched call vs 16
  calls (fast path), per action.

Usage::

    python benchmarks/planner.py [--device cpu] [--threads 2] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.data import Bounded, Composite, Unbounded  # noqa: E402
from torchrl.envs.model_based import ModelBasedEnvBase  # noqa: E402
from torchrl.modules import CEMPlanner  # noqa: E402

from torchrl_ramco._io import write_json  # noqa: E402
from torchrl_ramco.envs.model_based import DropoutModelEnv  # noqa: E402
from torchrl_ramco.modules.planners.cvar import CVaRPlanner  # noqa: E402
from torchrl_ramco.modules.world_model import DropoutWorldModel  # noqa: E402
from torchrl_ramco.objectives import GaussianCVaR  # noqa: E402

OBS, ACT, HIDDEN, DT = 29, 8, 500, 0.2


def antx_like_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """AntX's planning reward: forward velocity + 1 (alive) - 0.5 |a|^2, shape ``(..., 1)``."""
    fwd = (next_obs[..., :1] - obs[..., :1]) / DT
    return fwd + 1.0 - 0.5 * act.pow(2).sum(-1, keepdim=True)


class PlainDropoutModelEnv(ModelBasedEnvBase):
    """A model env as a TorchRL user would write it: ``s' = s + mlp(s, a)``, ``nn.Dropout`` on.

    Batch-unlocked with ``batch_size=()``; fresh dropout per row and step (``nn.Dropout``), no
    normalisation, the same reward as the DropoutModelEnv rows.
    """

    def __init__(self, device: torch.device) -> None:
        mlp = nn.Sequential(
            nn.Dropout(0.1), nn.Linear(OBS + ACT, HIDDEN), nn.ReLU(),
            nn.Dropout(0.1), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(),
            nn.Dropout(0.1), nn.Linear(HIDDEN, OBS),
        ).to(device).train()  # fmt: skip
        super().__init__(mlp, device=device, batch_size=torch.Size([]))
        self.observation_spec = Composite(observation=Unbounded((OBS,), device=device))
        self.action_spec = Bounded(-1.0, 1.0, shape=(ACT,), device=device)
        self.reward_spec = Unbounded((1,), device=device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        return tensordict.select("observation").clone()

    def _step(self, tensordict: TensorDict) -> TensorDict:
        obs, act = tensordict["observation"], tensordict["action"]
        next_obs = obs + self.world_model(torch.cat([obs, act], -1))
        reward = antx_like_reward(obs, act, next_obs)
        done = torch.zeros(*tensordict.batch_size, 1, dtype=torch.bool, device=obs.device)
        return TensorDict(
            {"observation": next_obs, "reward": reward, "done": done, "terminated": done},
            batch_size=tensordict.batch_size,
        )


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device) -> float:
    sync(device)
    t0 = time.perf_counter()
    fn()
    sync(device)
    return 1e3 * (time.perf_counter() - t0)


def gemm_case(rows: int, calls: int, device: torch.device):
    """``calls`` matmul-only forwards of ``rows`` rows through the 3 layers, and their FLOPs."""
    shapes = [(OBS + ACT, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, OBS)]
    xs = [torch.randn(rows, i, device=device) for i, _ in shapes]
    ws = [torch.randn(i, o, device=device) for i, o in shapes]
    flops = 2 * rows * sum(i * o for i, o in shapes) * calls

    def run():
        for _ in range(calls):
            for x, w in zip(xs, ws):
                torch.mm(x, w)

    return run, flops


def square_gflops(device: torch.device) -> float:
    a = torch.randn(2048, 2048, device=device)
    torch.mm(a, a)
    ms = statistics.median(timed(lambda: torch.mm(a, a), device) for _ in range(5))
    return 2 * 2048**3 / ms / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="small setting to check the script")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "planner.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    n, g, h, m = (100, 2, 5, 4) if args.quick else (500, 5, 5, 10)
    repeats = args.repeats or (2 if args.quick else 3)
    batch = 4 if args.quick else 16

    gen = torch.Generator(device=device).manual_seed(0)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(0)
        model = DropoutWorldModel(OBS, ACT, hidden_sizes=(HIDDEN, HIDDEN), device=device)
    env = DropoutModelEnv(
        model,
        action_spec=Bounded(-1.0, 1.0, shape=(ACT,), device=device),
        observation_spec=Unbounded((OBS,), device=device),
        reward_fn=antx_like_reward,
        generator=torch.Generator(device=device).manual_seed(1),
    )
    kw = dict(planning_horizon=h, optim_steps=g, num_candidates=n, num_particles=m)
    risk = GaussianCVaR(alpha=0.05)
    fast = CVaRPlanner(env, risk_measure=risk, generator=gen, shift_warm_start=False, **kw)
    generic = CVaRPlanner(
        env, risk_measure=risk, generator=gen, shift_warm_start=False, fast_path=False, **kw
    )
    cem = CEMPlanner(env, h, g, n * m, top_k=max(1, n * m // 10))
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(0)
        plain_env = PlainDropoutModelEnv(device)
    cem_plain = CEMPlanner(plain_env, h, g, n * m, top_k=max(1, n * m // 10))
    obs = torch.randn(OBS, device=device, generator=gen)
    td1 = TensorDict({"observation": obs}, batch_size=[], device=device)
    tdb = TensorDict(
        {"observation": torch.randn(batch, OBS, device=device, generator=gen)},
        batch_size=[batch],
        device=device,
    )

    def single_calls():
        for i in range(batch):
            fast.planning(tdb[i])

    gemm, flops = gemm_case(n * m, g * h, device)
    cases = {
        "gemm_floor": (gemm, 1),
        "cvar_fast": (lambda: fast.planning(td1), 1),
        "cvar_generic": (lambda: generic.planning(td1), 1),
        "cem_torchrl": (lambda: cem.planning(td1.clone()), 1),
        "cem_torchrl_plain": (lambda: cem_plain.planning(td1.clone()), 1),
        f"batch{batch}_one_call": (lambda: fast.planning(tdb), batch),
        f"batch{batch}_single_calls": (single_calls, batch),
    }
    for fn, _ in cases.values():  # warm-up
        fn()
    times: dict[str, list[float]] = {k: [] for k in cases}
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None
    for _ in range(repeats):  # interleaved: machine load hits all cases alike
        for name, (fn, per) in cases.items():
            times[name].append(timed(fn, device) / per)
    load_after = os.getloadavg() if hasattr(os, "getloadavg") else None
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}  # least disturbed by other load
    floor = {
        "ms": med["gemm_floor"],
        "gflop_per_action": flops / 1e9,
        "gflops_layer_shapes": flops / med["gemm_floor"] / 1e6,
        "gflops_square_2048": square_gflops(device),
    }
    rows = [
        ("cvar_fast", "CVaRPlanner, fast path"),
        ("cvar_generic", "CVaRPlanner, generic env.rollout path"),
        ("cem_torchrl", f"torchrl CEMPlanner on our model env ({n * m} candidates)"),
        ("cem_torchrl_plain", "torchrl CEMPlanner on a plain nn.Dropout MLP env"),
        ("gemm_floor", f"fp32 matmul floor ({floor['gflop_per_action']:.1f} GFLOP)"),
        (f"batch{batch}_one_call", f"fast path, batch {batch} in one call (per action)"),
        (f"batch{batch}_single_calls", f"fast path, {batch} single calls (per action)"),
    ]
    print(
        f"\nN={n} G={g} H={h} M={m} K=1, obs {OBS}, act {ACT}, {HIDDEN}x{HIDDEN}; "
        f"device {device}, {args.threads} threads, {repeats} interleaved repeats (median)"
    )
    print(f"{'case':<56}{'median ms':>11}{'x floor':>9}{'min ms':>10}{'x floor':>9}")
    for key, label in rows:
        r_med, r_min = med[key] / med["gemm_floor"], best[key] / best["gemm_floor"]
        print(f"{label:<56}{med[key]:>11.1f}{r_med:>9.2f}{best[key]:>10.1f}{r_min:>9.2f}")
    speedup = med["cem_torchrl"] / med["cvar_fast"]
    speedup_plain = med["cem_torchrl_plain"] / med["cvar_fast"]
    print(
        f"fast path vs CEMPlanner at equal work: {speedup:.2f}x faster on our model env, "
        f"{speedup_plain:.2f}x vs the plain nn.Dropout env (median); "
        f"{best['cem_torchrl_plain'] / best['cvar_fast']:.2f}x (min)"
    )
    print(
        f"GEMM rate: {floor['gflops_layer_shapes']:.1f} GFLOP/s on the layer shapes, "
        f"{floor['gflops_square_2048']:.1f} GFLOP/s on 2048^2; load {load_before} -> {load_after}"
    )

    result = {
        "config": dict(
            N=n, G=g, H=h, M=m, K=1, obs=OBS, act=ACT, hidden=HIDDEN, batch=batch, quick=args.quick
        ),
        "device": str(device),
        "threads": args.threads,
        "repeats": repeats,
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "loadavg_before_after": [load_before, load_after],
        "ms_per_action_median": med,
        "ms_per_action_min": best,
        "ms_per_action_all": times,
        "gemm": floor,
        "speedup_fast_vs_cem": speedup,
        "speedup_fast_vs_cem_plain": speedup_plain,
        "fast_over_floor": med["cvar_fast"] / floor["ms"],
        "fast_over_floor_min": best["cvar_fast"] / best["gemm_floor"],
    }
    out = Path(args.out)
    write_json(out, result)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
