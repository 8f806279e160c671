"""Multi-step error (Fig. 7) and prediction fan (Fig. 6) of a DropoutWorldModel on Eidos-10.

Trains the paper's network (500-500, ReLU, keep prob 0.9 on every layer's input) on random-policy
Eidos-10 data, validates it on held-out trajectories after several epoch counts (continuing
training with the same Adam, as the RAMCO loop does), and writes
docs/img/world_model_multistep.png, docs/img/world_model_fan.png and prints the tables behind
them. Run from the repo root (a few minutes on 2 CPU cores):
    OPENBLAS_NUM_THREADS=1 .venv/bin/python docs/img/make_world_model_plots.py
"""

from pathlib import Path

import torch

from torchrl_ramco.envs.eidos import EidosEnv
from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.validation import multi_step_validation
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.plots import plot_multi_step_error, plot_prediction_fan

TRAIN_EPISODES, VAL_EPISODES, STEPS = 100, 10, 100
EPOCH_MARKS = (5, 20, 50)
HERE = Path(__file__).parent


def random_episodes(num: int, seed: int) -> "torch.Tensor":
    """``num`` 100-step episodes of Eidos-10 (world 0) under uniform random actions."""
    env = EidosEnv(batch_size=(num,), world_seed=0)
    env.set_seed(seed)
    g = torch.Generator().manual_seed(seed)
    td, steps = env.reset(), []
    for _ in range(STEPS):
        td["action"] = torch.rand(num, 10, generator=g) * 2 - 1
        td = env.step(td)
        steps.append(td.select("observation", "action", ("next", "observation")))
        td = td["next"].exclude("done", "terminated", "truncated", "reward")
    return torch.stack(steps, 1)


def least_squares_table(train, val) -> None:
    """One-step MSE of the affine least-squares model, for comparison (printed)."""

    def features(td):
        x = torch.cat([td["observation"], td["action"]], -1).reshape(-1, 20)
        return torch.cat([x, torch.ones(x.shape[0], 1)], -1)

    def delta(td):
        return (td["next", "observation"] - td["observation"]).reshape(-1, 10)

    W = torch.linalg.lstsq(features(train), delta(train)).solution
    err = (features(val) @ W - delta(val)).pow(2).sum(-1).mean().item()
    print(f"affine least squares, one-step MSE (raw, Eq. 6): {err:.3g}")


def main() -> None:
    """Train, validate, plot."""
    torch.set_num_threads(1)
    train, val = random_episodes(TRAIN_EPISODES, seed=0), random_episodes(VAL_EPISODES, seed=1)
    model = DropoutWorldModel(10, 10)  # the paper's 500-500 network
    g = torch.Generator().manual_seed(0)
    tables, optimizer, done = {}, None, 0
    for mark in EPOCH_MARKS:
        result = fit_world_model(
            model, train, epochs=mark - done, optimizer=optimizer, generator=g, progress=False
        )
        optimizer, done = result.optimizer, mark
        print(f"after {mark} epochs: {result.to_dict()}")
        tables[f"{mark} epochs"] = table = multi_step_validation(model, val, generator=g)
        print(table)
    least_squares_table(train, val)
    plot_multi_step_error(tables, HERE / "world_model_multistep.png")
    plot_prediction_fan(model, val[0], HERE / "world_model_fan.png", num_samples=20, generator=g)


if __name__ == "__main__":
    main()
