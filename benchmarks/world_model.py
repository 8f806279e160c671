"""Rows/s of DropoutWorldModel at the planner's batch shape, against a plain nn.Dropout MLP.

Forward at ``[candidates, particles] = [500, 10]`` rows (AntX dims: observation 29, action 8,
a 500x500 net) for the three sampling modes (``fresh``: new masks per row; ``fixed``: ``(10,)``
per-particle masks broadcast over the candidates; ``mean``: no dropout), against
``nn.Sequential`` with ``nn.Dropout`` in train mode (fresh masks per row, the usual way) and in
eval mode (no dropout), all under ``torch.no_grad()`` as in planning. Also: Bernoulli mask
sampling alone (ours vs ``torch.rand(...) < keep``), training samples/s (one Adam step on a
batch of 512 with the Eq. 5 loss, vs the plain MLP with an MSE loss), and the machine's fp32
matmul peak (a large ``torch.mm``), from which each mode's fraction of peak is computed.

The ensemble (``--part ensemble``, also part of the default ``all``): a PETS-size
:class:`GaussianEnsembleWorldModel` (5 members of 4x200 SiLU, Chua et al. 2018) at
``[candidates, particles] = [400, 20]`` = 8000 rows per step, TS-inf-like member assignment
(one elite member per particle, as :meth:`sample_elite_members` draws it), against what a user
writes without batched members: ``E`` separate ``nn.Sequential`` of ``nn.Linear`` with the same
weights, a Python loop that indexes each member's rows, runs its stack and scatters back. Rows:
(a) ``model(obs, act, members=...)`` (routed: sort, pad, one ``baddbmm`` per layer, sampling,
de-normalisation) with i.i.d. uniform members per particle, (a2) the same with PETS' balanced
split (a random permutation of the particles dealt evenly over the members), (b) the raw
batched network ``model._layers`` on rows already grouped ``(E, n / E, in)``, (c) the loop
doing what (a) does, (d) the loop on pre-grouped rows (the floor of (c), as (b) is of (a)).

All variants run interleaved within each repeat (the machine is shared). Rates use the best
repeat (the least disturbed; the matmul peak is a best too); the median is kept beside it.

    python benchmarks/world_model.py                 # full setting, writes results JSON
    python benchmarks/world_model.py --quick         # a few seconds, to check the script
    python benchmarks/world_model.py --part ensemble # only the ensemble, merged into the JSON
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_ramco._io import write_json
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss

RESULTS = Path(__file__).parent / "results" / "world_model.json"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, iters: int, device: torch.device) -> float:
    """Seconds per call of ``fn`` over ``iters`` calls."""
    _sync(device)
    start = time.perf_counter()
    for _ in range(iters):
        fn()
    _sync(device)
    return (time.perf_counter() - start) / iters


def matmul_peak(device: torch.device, n: int, repeats: int) -> float:
    """Best fp32 GFLOP/s of an ``n x n @ n x n`` matmul."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    torch.mm(a, b)
    return max(2 * n**3 / _timed(lambda: torch.mm(a, b), 3, device) / 1e9 for _ in range(repeats))


def plain_mlp(model: DropoutWorldModel) -> nn.Sequential:
    """The same architecture as ``nn.Sequential`` with ``nn.Dropout`` on every layer's input."""
    layers: list[nn.Module] = []
    for i, src in enumerate(model.layers):
        lin = nn.Linear(src.in_features, src.out_features, device=src.weight.device)
        lin.load_state_dict(src.state_dict())
        layers += [nn.Dropout(model.dropout[i]), lin]
        if i < len(model.layers) - 1:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def member_stacks(model: GaussianEnsembleWorldModel) -> list[nn.Sequential]:
    """The members as ``E`` separate ``nn.Sequential`` of ``nn.Linear`` (same weights)."""
    stacks = []
    act = {"silu": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}[model.activation]
    for e in range(model.ensemble_size):
        layers: list[nn.Module] = []
        for i, (w, b) in enumerate(zip(model.weights, model.biases)):
            lin = nn.Linear(w.shape[1], w.shape[2], device=w.device, dtype=w.dtype)
            with torch.no_grad():
                lin.weight.copy_(w[e].T)
                lin.bias.copy_(b[e, 0])
            layers.append(lin)
            if i < model.num_layers - 1:
                layers.append(act())
        stacks.append(nn.Sequential(*layers))
    return stacks


def loop_forward(
    model: GaussianEnsembleWorldModel,
    stacks: list[nn.Sequential],
    obs: torch.Tensor,
    act: torch.Tensor,
    members: torch.Tensor,
    sample: bool,
    generator: torch.Generator,
) -> torch.Tensor:
    """What ``model(obs, act, members=...)`` does, written as a loop over member stacks."""
    norm = model.normalizer
    d = model.observation_dim
    flat_obs, flat_members = obs.reshape(-1, d), members.reshape(-1)
    x = torch.cat(
        [
            (flat_obs - norm.observation_mean) / norm.observation_std,
            (act.reshape(-1, act.shape[-1]) - norm.action_mean) / norm.action_std,
        ],
        -1,
    )
    out = x.new_empty(x.shape[0], 2 * model.output_dim)
    for e, stack in enumerate(stacks):
        rows = (flat_members == e).nonzero().squeeze(-1)
        out[rows] = stack(x[rows])
    mean, raw = out.chunk(2, -1)
    if sample:
        logvar = model._bound_logvar(raw)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        mean = mean + noise * (0.5 * logvar).exp()
    next_obs = flat_obs + mean[:, :d] * norm.delta_std + norm.delta_mean
    return next_obs.reshape(obs.shape)


def ensemble_benchmark(args: argparse.Namespace, device: torch.device, peak: float) -> dict:
    """Rows/s of the batched ensemble against a Python loop over members (see the module)."""
    n, m = args.pets_candidates, args.pets_particles
    rows, e = n * m, args.ensemble_size
    g = torch.Generator(device=device).manual_seed(0)
    torch.manual_seed(0)
    model = GaussianEnsembleWorldModel(
        args.observation_dim,
        args.action_dim,
        ensemble_size=e,
        hidden_sizes=(args.ensemble_hidden,) * args.ensemble_depth,
        device=device,
    )
    fit = torch.randn(1000, args.observation_dim, device=device, generator=g)
    model.fit_normalizer(
        fit, torch.rand(1000, args.action_dim, device=device, generator=g) * 2 - 1, fit * 1.1
    )
    stacks = member_stacks(model)
    obs = torch.randn(n, m, args.observation_dim, device=device, generator=g)
    act = torch.rand(n, m, args.action_dim, device=device, generator=g) * 2 - 1
    # TS-inf: one member per particle. i.i.d. uniform draws (sample_elite_members, as the
    # model env draws them) leave the members' shares uneven, and the routed forward pads every
    # member to the largest share; PETS' own TS-inf splits a random permutation of the
    # particles evenly over the members (no padding when E divides the particles).
    members = model.sample_elite_members((m,), generator=g).expand(n, m)
    perm = torch.randperm(m, generator=g, device=device)
    balanced = model.elite_indices[perm % model.num_elites].expand(n, m)
    x = torch.randn(e, rows // e, model.weights[0].shape[1], device=device, generator=g)
    grouped = list(x.unbind(0))
    with torch.no_grad():  # the loop is the same function: check it before timing it
        ours, _ = model(obs, act, members=members, sample=False)
        torch.testing.assert_close(
            loop_forward(model, stacks, obs, act, members, False, g), ours, rtol=1e-4, atol=1e-4
        )
        torch.testing.assert_close(
            torch.stack([s(xe) for s, xe in zip(stacks, grouped)]),
            model._layers(x.clone()),
            rtol=1e-4,
            atol=1e-4,
        )
    variants = {
        "(a) ensemble forward, routed, i.i.d. members": lambda: model(
            obs, act, members=members, generator=g
        ),
        "(a2) ensemble forward, routed, balanced members": lambda: model(
            obs, act, members=balanced, generator=g
        ),
        "(b) batched _layers, pre-grouped": lambda: model._layers(x),
        "(c) loop over E nn.Sequential": lambda: loop_forward(
            model, stacks, obs, act, members, True, g
        ),
        "(d) loop over E nn.Sequential, pre-grouped": lambda: [
            s(xe) for s, xe in zip(stacks, grouped)
        ],
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    with torch.no_grad():
        for fn in variants.values():
            fn()
        for _ in range(args.repeats):
            for name, fn in variants.items():
                times[name].append(_timed(fn, args.iters, device))
    sizes = (model.weights[0].shape[1], *model.hidden_sizes, 2 * model.output_dim)
    flop_per_row = 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))
    best = {k: min(v) for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in times.items()}
    loop = rows / best["(c) loop over E nn.Sequential"]
    loop_grouped = rows / best["(d) loop over E nn.Sequential, pre-grouped"]
    results = {}
    print(
        f"\nensemble: E={e} x {args.ensemble_depth}x{args.ensemble_hidden} SiLU at [{n}, {m}] = "
        f"{rows} rows, {flop_per_row / 1e6:.3f} MFLOP/row"
    )
    print(
        f"{'variant':48s} {'best ms':>8s} {'median ms':>10s} {'rows/s':>9s} {'vs (c)':>7s} "
        f"{'vs (d)':>7s} {'% peak':>7s}"
    )
    for name in variants:
        rate = rows / best[name]
        results[name] = {
            "best_ms": 1e3 * best[name],
            "median_ms": 1e3 * med[name],
            "rows_per_s": rate,
            "vs_loop": rate / loop,
            "vs_loop_pregrouped": rate / loop_grouped,
            "fraction_of_peak": rate * flop_per_row / (peak * 1e9),
        }
        print(
            f"{name:48s} {1e3 * best[name]:8.1f} {1e3 * med[name]:10.1f} {rate:9.0f} "
            f"{rate / loop:6.2f}x {rate / loop_grouped:6.2f}x "
            f"{100 * results[name]['fraction_of_peak']:6.1f}%"
        )
    counts = torch.bincount(members[0], minlength=e).tolist()
    even = torch.bincount(balanced[0], minlength=e).tolist()
    print(f"particles per member: i.i.d. {counts}, balanced {even}")
    return {
        "rows": rows,
        "flop_per_row": flop_per_row,
        "particles_per_member": counts,
        "particles_per_member_balanced": even,
        "results": results,
        "raw_seconds": times,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--candidates", type=int, default=500)
    parser.add_argument("--particles", type=int, default=10)
    parser.add_argument("--hidden", type=int, default=500)
    parser.add_argument("--observation-dim", type=int, default=29)
    parser.add_argument("--action-dim", type=int, default=8)
    parser.add_argument("--train-batch", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--iters", type=int, default=3, help="calls per timing")
    parser.add_argument("--ensemble-size", type=int, default=5)
    parser.add_argument("--ensemble-hidden", type=int, default=200)
    parser.add_argument("--ensemble-depth", type=int, default=4)
    parser.add_argument("--pets-candidates", type=int, default=400)
    parser.add_argument("--pets-particles", type=int, default=20)
    parser.add_argument(
        "--part",
        choices=("all", "dropout", "ensemble"),
        default="all",
        help="what to time; a single part is merged into an existing --out file",
    )
    parser.add_argument("--quick", action="store_true", help="tiny setting to check the script")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.quick:
        args.candidates, args.hidden, args.repeats, args.iters = 50, 64, 2, 2
        args.pets_candidates, args.ensemble_hidden = 40, 32
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "device": str(device),
    }
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    if args.part == "ensemble":
        peak = matmul_peak(device, 512 if args.quick else 2048, args.repeats)
        print(f"fp32 matmul peak: {peak:.1f} GFLOP/s ({args.threads} threads, {device})")
        record = json.loads(args.out.read_text()) if args.out.exists() else {}
        record["ensemble"] = {
            "config": config,
            "machine": machine,
            "matmul_peak_gflops": peak,
            **ensemble_benchmark(args, device, peak),
        }
        write_json(args.out, record)
        print(f"\nwrote {args.out}")
        return
    n, m = args.candidates, args.particles
    rows = n * m
    g = torch.Generator(device=device).manual_seed(0)

    model = DropoutWorldModel(
        args.observation_dim,
        args.action_dim,
        hidden_sizes=(args.hidden, args.hidden),
        device=device,
    )
    baseline = plain_mlp(model).train()
    obs = torch.randn(n, m, args.observation_dim, device=device, generator=g)
    act = torch.rand(n, m, args.action_dim, device=device, generator=g) * 2 - 1
    x = torch.cat([obs, act], -1)
    masks = model.sample_masks((m,), generator=g)
    keep = model.keep_probs[0]
    mask_numel = rows * sum(model.in_features)

    def rand_masks():
        return [
            (torch.rand((n, m, f), device=device, generator=g) < keep).to(obs.dtype) / keep
            for f in model.in_features
        ]

    forward = {
        "fresh": lambda: model(obs, act, mode="fresh", generator=g),
        "fixed": lambda: model(obs, act, mode="fixed", masks=masks),
        "mean": lambda: model(obs, act, mode="mean"),
        "nn.Dropout (train)": lambda: baseline.train()(x),
        "nn.Sequential (eval)": lambda: baseline.eval()(x),
    }
    sampling = {
        "sample_masks (ours)": lambda: model.sample_masks((n, m), generator=g),
        "torch.rand < keep": rand_masks,
    }

    batch_size = args.train_batch
    td = TensorDict(
        {
            "observation": torch.randn(batch_size, args.observation_dim, device=device),
            "action": torch.rand(batch_size, args.action_dim, device=device),
            "next": {"observation": torch.randn(batch_size, args.observation_dim, device=device)},
        },
        [batch_size],
    )
    loss_fn = DropoutWorldModelLoss(model, generator=g)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    base_opt = torch.optim.Adam(baseline.parameters(), lr=1e-3)
    xb = torch.cat([td["observation"], td["action"]], -1)
    yb = td["next", "observation"] - td["observation"]

    def train_ours():
        opt.zero_grad()
        sum(loss_fn(td).values()).backward()
        opt.step()

    def train_plain():
        base_opt.zero_grad()
        baseline.train()
        ((baseline(xb) - yb) ** 2).sum().backward()
        base_opt.step()

    training = {"Adam step, Eq. 5 (ours)": train_ours, "Adam step, plain MLP": train_plain}

    peak = matmul_peak(device, 512 if args.quick else 2048, args.repeats)
    times: dict[str, list[float]] = {k: [] for k in (*forward, *sampling, *training)}
    with torch.no_grad():
        for fn in (*forward.values(), *sampling.values()):
            fn()
    for fn in training.values():
        fn()
    for _ in range(args.repeats):
        with torch.no_grad():
            for name, fn in (*forward.items(), *sampling.items()):
                times[name].append(_timed(fn, args.iters, device))
        for name, fn in training.items():
            times[name].append(_timed(fn, args.iters, device))

    flop_per_row = 2 * sum(layer.in_features * layer.out_features for layer in model.layers)
    med = {k: statistics.median(v) for k, v in times.items()}
    best = {k: min(v) for k, v in times.items()}
    results = {}
    print(f"fp32 matmul peak: {peak:.1f} GFLOP/s ({args.threads} threads, {device})")
    print(f"forward at [{n}, {m}] = {rows} rows, {flop_per_row / 1e6:.3f} MFLOP/row")
    print(
        f"{'variant':24s} {'best ms':>8s} {'median ms':>10s} {'rows/s':>9s} "
        f"{'vs nn.Dropout':>13s} {'% peak':>7s}"
    )
    base_rate = rows / best["nn.Dropout (train)"]
    for name in forward:
        rate = rows / best[name]
        frac = rate * flop_per_row / (peak * 1e9)
        results[name] = {
            "best_ms": 1e3 * best[name],
            "median_ms": 1e3 * med[name],
            "rows_per_s": rate,
            "vs_nn_dropout": rate / base_rate,
            "fraction_of_peak": frac,
        }
        print(
            f"{name:24s} {1e3 * best[name]:8.1f} {1e3 * med[name]:10.1f} {rate:9.0f} "
            f"{rate / base_rate:12.2f}x {100 * frac:6.1f}%"
        )
    print(f"\nmask sampling for [{n}, {m}] rows, all layers ({mask_numel / 1e6:.2f}M entries)")
    for name in sampling:
        rate = mask_numel / best[name]
        results[name] = {"best_ms": 1e3 * best[name], "median_ms": 1e3 * med[name]}
        results[name]["masks_per_s"] = rate
        print(f"{name:24s} {1e3 * best[name]:8.1f} {1e3 * med[name]:10.1f}  {rate / 1e6:6.1f} M/s")
    print(f"\ntraining, batch {batch_size}")
    for name in training:
        rate = batch_size / best[name]
        results[name] = {"best_ms": 1e3 * best[name], "median_ms": 1e3 * med[name]}
        results[name]["samples_per_s"] = rate
        print(f"{name:24s} {1e3 * best[name]:8.1f} {1e3 * med[name]:10.1f}  {rate:6.0f} samples/s")

    record = {
        "config": config,
        "machine": machine,
        "matmul_peak_gflops": peak,
        "flop_per_row": flop_per_row,
        "rows": rows,
        "results": results,
        "raw_seconds": times,
    }
    if args.part == "all":
        record["ensemble"] = {
            "config": config,
            "machine": machine,
            "matmul_peak_gflops": peak,
            **ensemble_benchmark(args, device, peak),
        }
    elif args.out.exists():  # --part dropout keeps an ensemble record already there
        old = json.loads(args.out.read_text())
        if "ensemble" in old:
            record["ensemble"] = old["ensemble"]
    write_json(args.out, record)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
