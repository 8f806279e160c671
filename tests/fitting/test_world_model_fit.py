import math

import pytest
import torch
from support.rollout_data import random_rollouts
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_ramco.fitting.data import split_rows
from torchrl_ramco.fitting.fit import FitResult, fit_world_model
from torchrl_ramco.modules.world_model import DropoutWorldModel


def _linear_system(obs_dim=4, action_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(obs_dim, obs_dim, generator=g))
    A = 0.9 * q  # a contracting rotation: trajectories neither explode nor collapse
    B = 0.5 * torch.randn(obs_dim, action_dim, generator=g)
    return lambda s, a: s @ A.T + a @ B.T


def _tanh_system(obs_dim=4, action_dim=2, hidden=32, seed=1):
    """A random two-layer tanh network with saturating gains: clearly nonlinear dynamics."""
    g = torch.Generator().manual_seed(seed)
    W1 = (
        torch.randn(obs_dim + action_dim, hidden, generator=g) * 2.0 / (obs_dim + action_dim) ** 0.5
    )
    W2 = torch.randn(hidden, obs_dim, generator=g) * 2.0 / hidden**0.5

    def step(s, a):
        return 0.9 * s + 0.5 * torch.tanh(torch.tanh(torch.cat([s, a], -1) @ W1) @ W2)

    return step


def _delta_mse(model, td):
    """One-step error on normalised deltas of the deterministic mean prediction, per row."""
    obs, act, nxt = td["observation"], td["action"], td["next", "observation"]
    with torch.no_grad():
        pred = model(obs, act, mode="mean")
    std = model.normalizer.std("delta")
    return ((pred - nxt) / std).pow(2).sum(-1).mean().item()


def _least_squares_mse(train, test, model):
    """The affine least-squares baseline ``s' - s = [s, a, 1] W``, same units as _delta_mse."""

    def features(td):
        x = torch.cat([td["observation"], td["action"]], -1).reshape(-1, 6)
        return torch.cat([x, torch.ones(x.shape[0], 1)], -1)

    def delta(td):
        return (td["next", "observation"] - td["observation"]).reshape(-1, 4)

    W = torch.linalg.lstsq(features(train), delta(train)).solution
    err = (features(test) @ W - delta(test)) / model.normalizer.std("delta")
    return err.pow(2).sum(-1).mean().item()


def test_learns_linear_system():
    g = torch.Generator().manual_seed(0)
    step = _linear_system()
    train = random_rollouts(step, 20, 50, g, obs_dim=4)
    test = random_rollouts(step, 10, 100, g, obs_dim=4)
    # the weights' init: the result must not depend on the tests before (nor change those after)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        model = DropoutWorldModel(4, 2, hidden_sizes=(64, 64))
    result = fit_world_model(
        model, train, epochs=20, batch_size=64, lr=3e-3, generator=g, progress=False
    )
    assert isinstance(result, FitResult) and result.epochs_run == 20
    # Units: the delta is z-scored, so predicting its mean scores 4 (one per dim). Measured
    # 0.07-0.10 over seeds after 20 epochs (the paper's dropout on every layer's input, incl.
    # the raw features, sets this floor); < 0.15 means > 96% of the variance explained on
    # held-out trajectories.
    assert _delta_mse(model, test) < 0.15
    assert result.holdout_loss[-1] < 0.25 * result.holdout_loss[0]
    assert result.samples_per_second > 0


def test_beats_least_squares_on_nonlinear_system():
    g = torch.Generator().manual_seed(0)
    step = _tanh_system()
    train = random_rollouts(step, 20, 50, g, obs_dim=4)
    test = random_rollouts(step, 10, 100, g, obs_dim=4)
    # Dropout on the hidden layers only: a dropped *input* feature is information lost, which
    # puts a floor under the error that hides the nonlinearity at this data size (measured:
    # dropout on all three inputs leaves the error at 0.8x the baseline after 20 epochs).
    model = DropoutWorldModel(4, 2, hidden_sizes=(64, 64), dropout=(0.0, 0.1, 0.1))
    fit_world_model(model, train, epochs=20, batch_size=32, lr=3e-3, generator=g, progress=False)
    ours, linear = _delta_mse(model, test), _least_squares_mse(train, test, model)
    # Saturating tanh layers leave an affine model 15-40% of the delta variance (0.6-2.1 of
    # 4.0 for two systems and three seeds); the 64-unit MLP reached 0.22-0.40x the baseline in
    # those six runs after 20 epochs. 0.6x is beyond that spread, while an MLP that only learned
    # the affine part would sit at 1x.
    assert ours < 0.6 * linear, (ours, linear)


def test_learns_eidos10_from_random_policy_data():
    from torchrl_ramco.envs.eidos import EidosEnv

    g = torch.Generator().manual_seed(0)
    env = EidosEnv(batch_size=(30,))
    env.set_seed(0)
    td, steps = env.reset(), []
    for _ in range(100):
        td["action"] = torch.rand(30, 10, generator=g) * 2 - 1
        td = env.step(td)
        steps.append(td.select("observation", "action", ("next", "observation")))
        td = td["next"].exclude("done", "terminated", "truncated", "reward")
    data = torch.stack(steps, 1)  # (30 trajectories, 100 steps)
    train, test = data[:20], data[20:]
    rb = ReplayBuffer(storage=LazyTensorStorage(10_000))
    rb.extend(train.reshape(-1))
    model = DropoutWorldModel(10, 10, hidden_sizes=(64, 64))
    fit_world_model(model, rb, epochs=20, batch_size=64, lr=3e-3, generator=g, progress=False)
    ours = _delta_mse(model, test)
    persistence = (
        ((test["next", "observation"] - test["observation"]) / model.normalizer.std("delta"))
        .pow(2)
        .sum(-1)
        .mean()
        .item()
    )
    # Predicting s' = s scores ~10 (one per z-scored delta dim); the model measured 0.50 (5%).
    # The bar is 10% of persistence. NOT a least-squares bar: Eidos-10's default world is
    # almost affine under random actions (Glorot weights on inputs of std ~0.2 keep the tanh
    # units linear) and least squares scores 0.0015 here, 300x below this dropout MLP; see
    # docs/world_model.md.
    assert ours < 0.1 * persistence, (ours, persistence)


def test_early_stopping_and_restore_best():
    g = torch.Generator().manual_seed(0)
    # Targets are pure noise: the holdout loss cannot keep improving, so patience runs out.
    td = TensorDict(
        {
            "observation": torch.randn(200, 3, generator=g),
            "action": torch.randn(200, 2, generator=g),
            ("next", "observation"): torch.randn(200, 3, generator=g),
        },
        batch_size=[200],
    )
    model = DropoutWorldModel(3, 2, hidden_sizes=(64, 64))
    result = fit_world_model(
        model,
        td,
        epochs=300,
        batch_size=32,
        lr=1e-2,
        generator=torch.Generator().manual_seed(5),
        holdout_fraction=0.25,
        early_stopping_patience=3,
        progress=False,
    )
    assert result.stopped_early and result.epochs_run < 300
    assert result.best_epoch == result.epochs_run - 1 - 3
    assert min(result.holdout_loss) == result.holdout_loss[result.best_epoch]
    assert result.holdout_loss[-1] > result.holdout_loss[result.best_epoch]
    # restore_best (default) reloaded the best epoch's weights: the holdout split (the first
    # permutation drawn from the generator) scores the best holdout loss again.
    perm = torch.randperm(200, generator=torch.Generator().manual_seed(5))
    holdout = td[perm[:50]]
    assert _delta_mse(model, holdout) == pytest.approx(
        result.holdout_loss[result.best_epoch], rel=1e-5
    )


def _small_data(n=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, 2, generator=g),
            ("next", "observation"): 0.9 * obs,
        },
        batch_size=[n],
    )


def test_empty_buffer_raises():
    rb = ReplayBuffer(storage=LazyTensorStorage(100))
    with pytest.raises(ValueError, match="empty"):
        fit_world_model(DropoutWorldModel(3, 2, hidden_sizes=(8,)), rb, epochs=1, progress=False)


@pytest.mark.parametrize("key", ["observation", "action", ("next", "observation")])
def test_non_finite_data_raises_naming_the_key(key):
    td = _small_data()
    td.get(key)[5, 1] = float("nan")
    with pytest.raises(ValueError, match=str(key).replace("(", r"\(").replace(")", r"\)")):
        fit_world_model(DropoutWorldModel(3, 2, hidden_sizes=(8,)), td, epochs=1, progress=False)


def test_shape_mismatch_and_missing_key_raise():
    model = DropoutWorldModel(4, 2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="observation"):
        fit_world_model(model, _small_data(), epochs=1, progress=False)
    with pytest.raises(ValueError, match="missing key"):
        fit_world_model(model, _small_data().exclude("action"), epochs=1, progress=False)
    with pytest.raises(ValueError, match="holdout_fraction"):
        fit_world_model(model, _small_data(), epochs=1, holdout_fraction=1.0, progress=False)


def test_determinism_with_seeded_generator():
    def run():
        model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
        model.load_state_dict(init)
        r = fit_world_model(
            model,
            _small_data(),
            epochs=3,
            batch_size=32,
            input_noise=0.05,
            generator=torch.Generator().manual_seed(7),
            progress=False,
        )
        return r, torch.cat([p.flatten() for p in model.parameters()])

    init = DropoutWorldModel(3, 2, hidden_sizes=(16, 16)).state_dict()
    (r1, p1), (r2, p2) = run(), run()
    assert r1.train_loss == r2.train_loss and r1.holdout_loss == r2.holdout_loss
    assert torch.equal(p1, p2)
    model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
    model.load_state_dict(init)
    fit_world_model(
        model,
        _small_data(),
        epochs=3,
        batch_size=32,
        input_noise=0.05,
        generator=torch.Generator().manual_seed(8),
        progress=False,
    )
    assert not torch.equal(p1, torch.cat([p.flatten() for p in model.parameters()]))


def test_continue_training_with_passed_optimizer():
    g = torch.Generator().manual_seed(0)
    data = _small_data(256)
    model = DropoutWorldModel(3, 2, hidden_sizes=(32, 32))
    first = fit_world_model(model, data, epochs=3, batch_size=32, generator=g, progress=False)
    stats = model.normalizer.std("observation").clone()
    steps = first.optimizer.state[model.layers[0].weight]["step"].item()
    more = _small_data(256, seed=1)
    more["observation"] *= 3  # the new data would change the statistics if they were refit
    second = fit_world_model(
        model, more, epochs=3, batch_size=32, generator=g, optimizer=first.optimizer, progress=False
    )
    assert second.optimizer is first.optimizer
    assert second.optimizer.state[model.layers[0].weight]["step"].item() == 2 * steps
    # update_normalizer=None keeps warm-up statistics (the original's rule)...
    assert torch.equal(model.normalizer.std("observation"), stats)
    # ... and True refits them on the data passed.
    fit_world_model(model, more, epochs=1, update_normalizer=True, generator=g, progress=False)
    assert not torch.equal(model.normalizer.std("observation"), stats)


def test_input_noise_options():
    model = DropoutWorldModel(3, 2, hidden_sizes=(16,))
    g = torch.Generator().manual_seed(0)
    r = fit_world_model(
        model,
        _small_data(),
        epochs=2,
        input_noise=0.01,
        input_noise_scale="mean",
        generator=g,
        progress=False,
    )
    assert all(math.isfinite(x) for x in r.train_loss)
    with pytest.raises(ValueError, match="input_noise_scale"):
        fit_world_model(
            model, _small_data(), epochs=1, input_noise=0.1, input_noise_scale="max", progress=False
        )


def test_fixed_holdout_data():
    model = DropoutWorldModel(3, 2, hidden_sizes=(16,))
    g = torch.Generator().manual_seed(0)
    heldout = _small_data(40, seed=3)
    r = fit_world_model(
        model,
        _small_data(),
        epochs=2,
        holdout_data=heldout,
        early_stopping_patience=5,
        generator=g,
        progress=False,
    )
    assert (r.num_train, r.num_holdout) == (128, 40)
    assert r.holdout_loss[-1] == pytest.approx(_delta_mse(model, heldout), rel=1e-5)
    heldout["action"][0, 0] = float("inf")
    with pytest.raises(ValueError, match="holdout_data: 1 of 40 rows of 'action'"):
        fit_world_model(model, _small_data(), epochs=1, holdout_data=heldout, progress=False)


def test_reward_head_is_trained_from_next_reward():
    data = _small_data(256)
    data["next", "reward"] = data["observation"].sum(-1, keepdim=True)
    model = DropoutWorldModel(3, 2, hidden_sizes=(32, 32), reward_head=True)
    with pytest.raises(ValueError, match="reward"):
        fit_world_model(model, data.exclude(("next", "reward")), epochs=1, progress=False)
    g = torch.Generator().manual_seed(0)
    fit = fit_world_model(
        model, data, epochs=10, batch_size=32, lr=3e-3, generator=g, progress=False
    )
    # the normaliser sees the training split only (256 rows less the 10% holdout)
    assert model.normalizer.fitted and float(model.normalizer.reward_count) == fit.num_train == 230
    with torch.no_grad():
        _, reward = model.step_with_reward(data["observation"], data["action"], mode="mean")
    target = data["next", "reward"]
    assert (reward - target).pow(2).mean() < 0.2 * target.var()


def test_normalizer_is_fit_on_the_training_split_only():
    data = random_rollouts(_linear_system(), 10, 10, torch.Generator().manual_seed(0), obs_dim=4)
    rows = data.reshape(-1)
    rows.set("observation", rows["observation"].clone())
    rows["observation"][:5] += 100.0  # outliers: wherever they land, they move the statistics
    model = DropoutWorldModel(4, 2, hidden_sizes=(8, 8))
    result = fit_world_model(
        model, rows, epochs=1, batch_size=32, holdout_fraction=0.2,
        generator=torch.Generator().manual_seed(7), progress=False,
    )  # fmt: skip
    assert int(model.normalizer.count) == result.num_train == 80
    # the split is the generator's first draw: rebuild it and check the statistics against it
    train, holdout = split_rows(rows, 0.2, torch.Generator().manual_seed(7))
    torch.testing.assert_close(model.normalizer.observation_mean, train["observation"].mean(0))
    assert not torch.allclose(model.normalizer.observation_mean, rows["observation"].mean(0))


def test_aggregated_fraction_repeats_only_the_aggregated_training_rows():
    from torchrl_ramco.fitting.data import AGGREGATED, balance

    g = torch.Generator().manual_seed(0)
    n = 120
    rows = TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            AGGREGATED: torch.arange(n) >= 100,  # 100 warm-up rows, 20 aggregated
        },
        batch_size=[n],
    )
    out = balance(rows, 0.5)
    assert AGGREGATED not in out.keys()
    assert out.shape[0] == 100 + 5 * 20  # 5 copies: half of the rows
    agg = rows["observation"][100:]
    assert torch.equal(out["observation"][100:120], agg)
    assert torch.equal(out["observation"][-20:], agg)
    # no aggregated row yet (the first iteration): the plain fit
    only_warm = rows[:100]
    assert balance(only_warm, 0.5).shape[0] == 100


def test_aggregated_fraction_fits_and_checks_its_arguments():
    with torch.random.fork_rng():  # later tests see the global RNG as without this test
        _fit_with_aggregated_fraction()


def _fit_with_aggregated_fraction():
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(200, 3, generator=g), torch.rand(200, 2, generator=g) * 2 - 1
    td = TensorDict(
        {"observation": obs, "action": act, ("next", "observation"): 0.9 * obs},
        batch_size=[200],
    )
    model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
    res = fit_world_model(
        model, td, epochs=2, batch_size=64, generator=g, progress=False,
        aggregated_fraction=0.5, aggregated_from=180,
    )  # fmt: skip
    assert res.num_holdout == 20 and res.num_train > 180
    with pytest.raises(ValueError, match="aggregated_fraction"):
        fit_world_model(model, td, epochs=1, aggregated_fraction=1.0, aggregated_from=0,
                        progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="aggregated_from"):
        fit_world_model(model, td, epochs=1, aggregated_fraction=0.5, progress=False)
