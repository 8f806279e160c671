"""fit_world_model on a GaussianEnsembleWorldModel (PETS/MBPO fitting) and the multi-step
validation of Eq. 7 on the ensemble."""

import pytest
import torch
from support.rollout_data import random_rollouts
from tensordict import TensorDict
from torch import nn

from torchrl_ramco.fitting.data import split_rows
from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.strategies import strategy_for
from torchrl_ramco.fitting.validation import multi_step_validation, one_step_mse
from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives import GaussianEnsembleLoss


def _linear(obs_dim=3, action_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(obs_dim, obs_dim, generator=g))
    A, B = 0.9 * q, 0.5 * torch.randn(obs_dim, action_dim, generator=g)
    return lambda s, a: s @ A.T + a @ B.T


def _ensemble(**kwargs):
    torch.manual_seed(0)
    kwargs = {"ensemble_size": 4, "num_elites": 2, "hidden_sizes": (32, 32), **kwargs}
    return GaussianEnsembleWorldModel(3, 2, **kwargs)


def _noise_data(n=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": torch.randn(n, 2, generator=g),
            ("next", "observation"): torch.randn(n, 3, generator=g),
        },
        batch_size=[n],
    )


@pytest.fixture(scope="module")
def fitted():
    g = torch.Generator().manual_seed(0)
    data = random_rollouts(_linear(), 20, 30, g).reshape(-1)
    model = _ensemble()
    init = [w.detach().clone() for w in model.weights]
    result = fit_world_model(
        model, data, epochs=15, batch_size=32, lr=3e-3, early_stopping_patience=None,
        generator=torch.Generator().manual_seed(4), progress=False,
    )  # fmt: skip
    return model, data, result, init


def test_fit_lowers_the_holdout_loss_and_sets_the_elites(fitted):
    model, data, result, _ = fitted
    assert result.epochs_run == 15 and not result.stopped_early
    # z-scored deltas: the mean predictor scores ~3 (one per dim); measured 2.27 -> 0.0030
    assert result.holdout_loss[-1] < 0.05 * result.holdout_loss[0], result.holdout_loss
    per_member = torch.tensor(result.holdout_loss_per_member)
    assert per_member.shape == (4,)
    assert result.elites == torch.argsort(per_member)[:2].sort().values.tolist()
    assert model.elite_indices.tolist() == result.elites
    # the scores are those of the weights kept: rebuild the holdout split (the generator's first
    # draw) and score every member again
    _, holdout = split_rows(data, 0.1, torch.Generator().manual_seed(4))
    with torch.no_grad():
        again = GaussianEnsembleLoss(model).member_mse(holdout)
    torch.testing.assert_close(again.double(), per_member.double(), rtol=1e-5, atol=1e-7)
    assert result.holdout_loss[result.best_epoch] == pytest.approx(float(per_member.mean()))
    logged = result.to_dict()
    assert logged["num_elites"] == 2 and "holdout_loss_member3" in logged


def test_members_differ_after_fitting(fitted):
    model, data, _, init = fitted
    assert all(not torch.equal(w, w0) for w, w0 in zip(model.weights, init))
    with torch.no_grad():
        mean, _ = model.all_members(data["observation"][:50], data["action"][:50])
    gaps = (mean[1:] - mean[:1]).abs().mean((1, 2))
    assert bool((gaps > 1e-3).all()), gaps  # each member saw its own bootstrap


def test_bootstrap_minibatches_are_per_member_draws_with_replacement():
    model = _ensemble()
    rows = _noise_data(100)
    strategy = strategy_for(model)(model, None, None, torch.Generator().manual_seed(0))
    strategy.prepare(rows, torch.device("cpu"))
    boot = strategy.bootstrap
    assert boot.shape == (4, 100)
    assert all(len(boot[e].unique()) < 100 for e in range(4))  # with replacement
    assert all(not torch.equal(boot[0], boot[e]) for e in range(1, 4))
    batches = list(strategy.minibatches(rows, 32, torch.device("cpu")))
    assert [tuple(b.batch_size) for b in batches] == [(4, 32)] * 3 + [(4, 4)]
    seen = torch.cat([b["observation"] for b in batches], 1)  # (4, 100, 3)
    for e in range(4):  # an epoch covers member e's bootstrap exactly once
        expected = rows["observation"][boot[e]]
        key = lambda x: sorted(map(tuple, x.tolist()))  # noqa: E731
        assert key(seen[e]) == key(expected)


def test_early_stopping_default_patience_and_restore():
    data = _noise_data()  # pure noise: the holdout error cannot keep improving
    model = _ensemble()
    result = fit_world_model(
        model, data, epochs=300, batch_size=32, lr=1e-2, holdout_fraction=0.25,
        generator=torch.Generator().manual_seed(5), progress=False,
    )  # fmt: skip
    assert result.stopped_early and result.epochs_run < 300
    assert result.best_epoch == result.epochs_run - 1 - 5  # "auto" patience: 5 (MBPO)
    _, holdout = split_rows(data, 0.25, torch.Generator().manual_seed(5))
    with torch.no_grad():
        kept = GaussianEnsembleLoss(model).member_mse(holdout).double()
    torch.testing.assert_close(kept, torch.tensor(result.holdout_loss_per_member).double())
    # patience None trains every epoch
    other = fit_world_model(
        _ensemble(), data, epochs=8, early_stopping_patience=None, progress=False,
        generator=torch.Generator().manual_seed(5),
    )  # fmt: skip
    assert other.epochs_run == 8 and not other.stopped_early


def test_determinism_and_no_holdout():
    def run(seed, **kw):
        model = _ensemble()
        r = fit_world_model(
            model, _noise_data(), epochs=3, batch_size=32, input_noise=0.05,
            generator=torch.Generator().manual_seed(seed), progress=False, **kw,
        )  # fmt: skip
        return r, torch.cat([p.detach().flatten() for p in model.parameters()])

    (r1, p1), (r2, p2), (_, p3) = run(7), run(7), run(8)
    assert r1.train_loss == r2.train_loss and r1.holdout_loss == r2.holdout_loss
    assert torch.equal(p1, p2) and not torch.equal(p1, p3)
    r, _ = run(7, holdout_fraction=0.0)
    assert r.holdout_loss == [] and r.holdout_loss_per_member is None
    assert r.elites is not None and len(r.elites) == 2  # ranked on the training rows


def test_weight_decay_and_loss_kwargs():
    data = _noise_data(64)
    kw = {"epochs": 1, "progress": False, "generator": torch.Generator().manual_seed(0)}
    fit_world_model(_ensemble(), data, weight_decay_l2=(0.0, 1e-4, 1e-3), **kw)
    fit_world_model(_ensemble(), data, weight_decay_l2=1e-3, loss_kwargs={"bound_coef": 0.1}, **kw)
    with pytest.raises(ValueError, match="weight_decay_l2 must have one value per layer"):
        fit_world_model(_ensemble(), data, weight_decay_l2=(1e-4,), **kw)
    with pytest.raises(ValueError, match="use weight_decay_l2"):
        fit_world_model(_ensemble(), data, loss_kwargs={"weight_decay": 0.1}, **kw)
    with pytest.raises(ValueError, match="unknown argument 'lambda_l2'"):
        fit_world_model(_ensemble(), data, loss_kwargs={"lambda_l2": 0.1}, **kw)
    dropout = DropoutWorldModel(3, 2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="weight_decay_l2 must be a float"):
        fit_world_model(dropout, data, weight_decay_l2=(1e-4, 1e-4), **kw)
    with pytest.raises(ValueError, match="use weight_decay_l2"):
        fit_world_model(dropout, data, loss_kwargs={"lambda_l2": 0.1}, **kw)
    with pytest.raises(ValueError, match="early_stopping_patience"):
        fit_world_model(_ensemble(), data, early_stopping_patience="never", **kw)


def test_unsupported_model_is_refused():
    with pytest.raises(ValueError, match="model must be a DropoutWorldModel or a Gaussian"):
        fit_world_model(nn.Linear(5, 3), _noise_data(), epochs=1, progress=False)


def test_reward_head_is_trained():
    data = _noise_data(256)
    data["next", "observation"] = 0.9 * data["observation"]
    data["next", "reward"] = data["observation"].sum(-1, keepdim=True)
    model = _ensemble(reward_head=True)
    with pytest.raises(ValueError, match="reward"):
        fit_world_model(model, data.exclude(("next", "reward")), epochs=1, progress=False)
    fit_world_model(
        model, data, epochs=15, batch_size=32, lr=3e-3, progress=False,
        generator=torch.Generator().manual_seed(0),
    )  # fmt: skip
    with torch.no_grad():
        _, reward = model(data["observation"], data["action"])
    target = data["next", "reward"]
    assert (reward - target).pow(2).mean() < 0.1 * target.var()


def test_multi_step_validation_runs_on_the_ensemble(fitted):
    model, _, _, _ = fitted
    traj = random_rollouts(_linear(), 4, 20, torch.Generator().manual_seed(1))
    table = multi_step_validation(
        model, traj, horizons=(1, 5, 20), num_samples=5, generator=torch.Generator().manual_seed(3)
    )
    assert table.horizons == [1, 5, 20] and table.num_windows == [80, 64, 4]
    raw, norm = one_step_mse(model, traj, num_samples=5, generator=torch.Generator().manual_seed(3))
    assert table.mse_raw[0] == raw and table.mse_normalized[0] == norm
    untrained = multi_step_validation(
        _ensemble(), traj, horizons=(1, 5), num_samples=5,
        generator=torch.Generator().manual_seed(3),
    )  # fmt: skip
    # measured at horizon 5: 0.038 (fitted) against 2.95 (untrained, identity normaliser)
    assert table.mse_normalized[1] < 0.1 * untrained.mse_normalized[1]


def test_a_refit_that_only_hurts_keeps_the_weights_it_started_with():
    # MBPO's refits (Eidos-10 quick run): the first epochs of a refit on new rows can only raise
    # the holdout error. The weights the call starts with are the first candidate (mbrl-lib's
    # ModelTrainer.train scores them before the first epoch); before, epoch 0 always counted as
    # a best and the fit ended on that damaged snapshot.
    g = torch.Generator().manual_seed(0)
    data = random_rollouts(_linear(), 20, 30, g).reshape(-1)
    model = _ensemble()
    kw = {"batch_size": 32, "progress": False, "update_normalizer": False}
    fit_world_model(
        model, data, epochs=15, lr=3e-3, generator=torch.Generator().manual_seed(1), **kw
    )
    start = {k: v.clone() for k, v in model.state_dict().items()}
    _, holdout = split_rows(data, 0.1, torch.Generator().manual_seed(2))
    with torch.no_grad():
        before = GaussianEnsembleLoss(model).member_mse(holdout).double()
    # lr 0.3: every epoch wrecks the members (measured: holdout 0.004 -> 1e3 after one epoch)
    result = fit_world_model(
        model, data, epochs=20, lr=0.3, generator=torch.Generator().manual_seed(2), **kw
    )
    assert result.best_epoch == -1 and result.stopped_early and result.epochs_run == 5
    for key, value in model.state_dict().items():
        torch.testing.assert_close(value, start[key], rtol=0, atol=0, msg=key)
    assert result.holdout_loss_initial == pytest.approx(float(before.mean()))
    assert min(result.holdout_loss) > result.holdout_loss_initial
    torch.testing.assert_close(torch.tensor(result.holdout_loss_per_member).double(), before)
    assert result.elites == torch.argsort(before)[:2].sort().values.tolist()
    logged = result.to_dict()
    assert logged["best_holdout_loss"] == result.holdout_loss_initial
    assert logged["holdout_loss"] == result.holdout_loss[-1]
    # without restore_best the last epoch's weights stay (as mbrl-lib) and score the elites
    last = fit_world_model(
        model, data, epochs=20, lr=0.3, restore_best=False,
        generator=torch.Generator().manual_seed(2), **kw,
    )  # fmt: skip
    assert last.best_epoch == -1
    assert last.holdout_loss_per_member == pytest.approx(
        [float(x) for x in GaussianEnsembleLoss(model).member_mse(holdout).detach()], rel=1e-5
    )
