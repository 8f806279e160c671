"""GaussianEnsembleWorldModel and GaussianEnsembleLoss (PETS, Chua et al. 2018): the model's
routing, bounds, mixture prediction and persistence; the loss's terms, gradients and keys."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives import PETS_WEIGHT_DECAY, GaussianEnsembleLoss
from torchrl_ramco.objectives.ensemble_loss import default_weight_decay


def _model(reward_head=False, **kwargs):
    torch.manual_seed(0)
    kwargs = {"ensemble_size": 4, "hidden_sizes": (16, 16), **kwargs}
    model = GaussianEnsembleWorldModel(3, 2, reward_head=reward_head, **kwargs)
    g = torch.Generator().manual_seed(1)
    obs, act = torch.randn(64, 3, generator=g) * 2 + 1, torch.rand(64, 2, generator=g)
    reward = torch.randn(64, 1, generator=g) if reward_head else None
    model.fit_normalizer(obs, act, obs + 0.3 * torch.randn(64, 3, generator=g), reward)
    return model


def _batch(lead, seed=0, reward=False):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(*lead, 3, generator=g)
    td = {
        "observation": obs,
        "action": torch.rand(*lead, 2, generator=g),
        ("next", "observation"): obs + 0.1 * torch.randn(*lead, 3, generator=g),
    }
    if reward:
        td["next", "reward"] = torch.randn(*lead, 1, generator=g)
    return TensorDict(td, batch_size=list(lead))


# -- the model --------------------------------------------------------------------------------


def test_members_differ_at_init():
    model = _model()
    for w in model.weights:
        assert w.shape[0] == 4
        flat = w.detach().flatten(1)
        assert all(not torch.equal(flat[0], flat[e]) for e in range(1, 4))
    obs, act = torch.randn(10, 3), torch.rand(10, 2)
    mean, _ = model.all_members(obs, act)
    assert mean.shape == (4, 10, 3)
    gaps = (mean[1:] - mean[:1]).abs().amax((1, 2))
    assert bool((gaps > 1e-3).all()), gaps


@pytest.mark.parametrize("reward_head", [False, True])
def test_routed_forward_equals_all_members_gathered(reward_head):
    model = _model(reward_head)
    g = torch.Generator().manual_seed(2)
    obs, act = torch.randn(5, 7, 3, generator=g), torch.rand(5, 7, 2, generator=g)
    members = torch.randint(4, (5, 7), generator=g)
    members[0] = 2  # an uneven split: member 2 holds more rows than the others (padding)
    with torch.no_grad():
        next_obs, reward = model(obs, act, members=members, sample=False)
        mean, _ = model.all_members(obs, act)
    picked = mean.gather(0, members.expand(1, 5, 7).unsqueeze(-1).expand(1, 5, 7, mean.shape[-1]))
    picked = picked[0]
    norm = model.normalizer
    expected = obs + picked[..., :3] * norm.delta_std + norm.delta_mean
    torch.testing.assert_close(next_obs, expected)
    assert next_obs.shape == (5, 7, 3)
    if reward_head:
        torch.testing.assert_close(reward, picked[..., 3:] * norm.reward_std + norm.reward_mean)
        assert reward.shape == (5, 7, 1)
    else:
        assert reward is None


def test_sampled_forward_draws_from_the_members_gaussian():
    model = _model()
    obs, act = torch.randn(1, 3).expand(4000, 3), torch.rand(1, 2).expand(4000, 2)
    members = torch.full((4000,), 1, dtype=torch.long)
    with torch.no_grad():
        draws, _ = model(obs, act, members=members, generator=torch.Generator().manual_seed(0))
        mean, logvar = model.all_members(obs[:1], act[:1])
    norm = model.normalizer
    z = (draws - obs - norm.delta_mean) / norm.delta_std  # normalised delta draws
    torch.testing.assert_close(z.mean(0), mean[1, 0], atol=0.1, rtol=0)
    torch.testing.assert_close(z.std(0), (0.5 * logvar[1, 0]).exp(), rtol=0.08, atol=0)
    again, _ = model(obs, act, members=members, generator=torch.Generator().manual_seed(0))
    assert torch.equal(draws, again)


def test_members_broadcast_and_expectation_mode():
    model = _model()
    obs, act = torch.randn(6, 5, 3), torch.rand(6, 5, 2)
    per_particle = torch.tensor([0, 1, 2, 3, 0]).long()  # (5,) over (6, 5): one per particle
    with torch.no_grad():
        out, _ = model(obs, act, members=per_particle, sample=False)
        full, _ = model(obs, act, members=per_particle.expand(6, 5), sample=False)
        torch.testing.assert_close(out, full)
        model.set_elites(torch.tensor([0.3, 0.1, 0.2, 0.4]))  # all four are elites here
        expect, _ = model(obs, act)  # members=None: the mean of the elites' means
        mean, _ = model.all_members(obs, act)
    norm = model.normalizer
    torch.testing.assert_close(expect, obs + mean.mean(0) * norm.delta_std + norm.delta_mean)


def test_bad_input_is_named():
    model = _model()
    obs, act = torch.randn(5, 3), torch.rand(5, 2)
    with pytest.raises(ValueError, match="members must lie in"):
        model(obs, act, members=torch.tensor([0, 1, 4, 0, 0]))
    with pytest.raises(ValueError, match="members must lie in"):
        model(obs, act, members=torch.tensor([0, -1, 0, 0, 0]))
    with pytest.raises(ValueError, match="members must be an integer tensor"):
        model(obs, act, members=torch.zeros(5))
    with pytest.raises(ValueError, match="members must be an integer tensor"):
        model(obs, act, members=[0, 1, 2, 3, 0])
    with pytest.raises(ValueError, match="does not broadcast"):
        model(obs, act, members=torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="observation must have shape"):
        model.normalized_output(torch.randn(3, 5, 3), torch.rand(3, 5, 2))  # E is 4
    with pytest.raises(ValueError, match="num_elites must be <= ensemble_size"):
        GaussianEnsembleWorldModel(3, 2, ensemble_size=3, num_elites=4)
    with pytest.raises(ValueError, match="min_logvar"):
        GaussianEnsembleWorldModel(3, 2, min_logvar=0.5, max_logvar=0.5)
    with pytest.raises(ValueError, match="min_logvar"):
        GaussianEnsembleWorldModel(3, 2, min_logvar=1.0, max_logvar=-1.0)
    with pytest.raises(ValueError, match="ensemble_size"):
        GaussianEnsembleWorldModel(3, 2, ensemble_size=0)
    with pytest.raises(ValueError, match="holdout_loss must have one value per member"):
        model.set_elites([0.1, 0.2])


def test_logvar_stays_within_the_learned_bounds():
    model = _model()
    with torch.no_grad():
        model.max_logvar.copy_(torch.tensor([0.5, 0.0, -1.0]))
        model.min_logvar.copy_(torch.tensor([-3.0, -4.0, -5.0]))
        for sign in (1e4, -1e4):  # push the raw log-variance far beyond either bound
            model.biases[-1][..., 3:] = sign
            _, logvar = model.all_members(torch.randn(20, 3), torch.rand(20, 2))
            # PETS' bounds are soft: the lower softplus may lift the value over the upper
            # bound by at most softplus(min - max) (2.8e-5 for the defaults -10, 0.5).
            slack = torch.nn.functional.softplus(model.min_logvar - model.max_logvar)
            assert bool((logvar <= model.max_logvar + slack).all())
            assert bool((logvar >= model.min_logvar).all())
            bound = model.max_logvar + slack if sign > 0 else model.min_logvar
            torch.testing.assert_close(logvar, bound.expand_as(logvar), atol=1e-4, rtol=0)


def test_elites_and_sampling_among_them():
    model = _model(num_elites=2)
    assert model.elite_indices.tolist() == [0, 1]
    assert model.set_elites([0.5, float("nan"), 0.1, 0.3]).tolist() == [2, 3]
    draws = model.sample_elite_members((1000,), torch.Generator().manual_seed(0))
    assert set(draws.unique().tolist()) == {2, 3}


def test_predict_exact_mixture_agrees_with_monte_carlo():
    model = _model(num_elites=3)
    model.set_elites([0.1, 0.2, 0.9, 0.3])  # elites 0, 1, 3
    with torch.no_grad():
        obs, act = torch.randn(4, 3), torch.rand(4, 2)
        mean, std = model.predict(obs, act)
        mc_mean, mc_std = model.predict(
            obs, act, num_samples=40_000, generator=torch.Generator().manual_seed(0)
        )
        # the mixture really mixes: its std exceeds the average member std when means differ
        m, logvar = model.all_members(obs, act)
    assert mean.shape == std.shape == (4, 3)
    scale = model.normalizer.delta_std
    torch.testing.assert_close(mc_mean, mean, atol=0.02 * float(scale.max()), rtol=0)
    torch.testing.assert_close(mc_std, std, rtol=0.03, atol=0)
    elite = m[[0, 1, 3]]
    spread = elite.var(0, correction=0) + logvar[[0, 1, 3]].exp().mean(0)
    torch.testing.assert_close(std, spread.sqrt() * scale)


def test_save_load_round_trip(tmp_path):
    model = _model(reward_head=True, num_elites=2)
    model.set_elites([0.4, 0.1, 0.3, 0.2])
    with torch.no_grad():
        model.max_logvar.add_(0.1)
    path = tmp_path / "ensemble.pt"
    model.save(str(path))
    loaded = GaussianEnsembleWorldModel.load(str(path))
    assert loaded.config() == model.config()
    assert loaded.elite_indices.tolist() == [1, 3]
    assert torch.equal(loaded.max_logvar, model.max_logvar)
    obs, act = torch.randn(6, 3), torch.rand(6, 2)
    members = torch.tensor([0, 1, 2, 3, 1, 0])
    with torch.no_grad():
        a = model(obs, act, members=members, generator=torch.Generator().manual_seed(0))
        b = loaded(obs, act, members=members, generator=torch.Generator().manual_seed(0))
        torch.testing.assert_close(a, b, rtol=0, atol=0)
        torch.testing.assert_close(model.predict(obs, act), loaded.predict(obs, act))


# -- the loss ---------------------------------------------------------------------------------


@pytest.mark.parametrize("reward_head", [False, True])
def test_loss_terms_match_their_formulas(reward_head):
    model = _model(reward_head)
    loss_fn = GaussianEnsembleLoss(model, weight_decay=(1e-3, 2e-3, 3e-3), bound_coef=0.05)
    batch = _batch((4, 9), reward=reward_head)
    losses = loss_fn(batch)
    assert set(losses.keys()) == set(loss_fn.out_keys)
    assert all(math.isfinite(v.item()) for v in losses.values())
    obs, nxt = batch["observation"], batch["next", "observation"]
    mean, logvar = model.normalized_output(obs, batch["action"])
    target = model.normalizer.normalize("delta", nxt - obs)
    if reward_head:
        target = torch.cat(
            [target, model.normalizer.normalize("reward", batch["next", "reward"])], -1
        )
    nll = ((mean - target) ** 2 * (-logvar).exp() + logvar).sum(-1).mean(-1).sum()
    torch.testing.assert_close(losses["loss_model"], nll)
    bounds = 0.05 * (model.max_logvar.sum() - model.min_logvar.sum())
    torch.testing.assert_close(losses["loss_logvar_bounds"], bounds)
    decay = sum(c * w.pow(2).sum() / 2 for c, w in zip((1e-3, 2e-3, 3e-3), model.weights))
    torch.testing.assert_close(losses["loss_weight_decay"], decay)
    # the holdout score: every member's squared error of its mean, (E,)
    mse = loss_fn.member_mse(batch)
    torch.testing.assert_close(mse, (mean - target).pow(2).sum(-1).mean(-1))


def test_loss_gradients_reach_the_bounds_and_the_bounds_move():
    model = _model()
    loss_fn = GaussianEnsembleLoss(model)
    batch = _batch((4, 32))
    sum(loss_fn(batch).values()).backward()
    assert model.max_logvar.grad is not None and bool(model.max_logvar.grad.abs().gt(0).all())
    assert model.min_logvar.grad is not None and bool(model.min_logvar.grad.abs().gt(0).all())
    assert all(bool(w.grad.abs().sum() > 0) for w in model.weights)
    before = (model.max_logvar.detach().clone(), model.min_logvar.detach().clone())
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(20):
        opt.zero_grad()
        sum(loss_fn(batch).values()).backward()
        opt.step()
    assert not torch.allclose(model.max_logvar, before[0])
    assert not torch.allclose(model.min_logvar, before[1])


def test_shared_rows_batch_scores_every_member_on_every_row():
    model = _model()
    loss_fn = GaussianEnsembleLoss(model)
    rows = _batch((10,))
    stacked = TensorDict(
        {k: v.expand(4, *v.shape) for k, v in rows.items(include_nested=True, leaves_only=True)},
        batch_size=[4, 10],
    )
    torch.testing.assert_close(loss_fn(rows)["loss_model"], loss_fn(stacked)["loss_model"])
    torch.testing.assert_close(loss_fn.member_mse(rows), loss_fn.member_mse(stacked))


def test_weight_decay_arguments():
    model = _model()  # 3 dense layers
    assert GaussianEnsembleLoss(model, weight_decay=0.1).weight_decay == (0.1, 0.1, 0.1)
    assert default_weight_decay(5) == PETS_WEIGHT_DECAY
    pets = GaussianEnsembleWorldModel(3, 2)  # the PETS size: 4 x 200 + output layer
    assert GaussianEnsembleLoss(pets).weight_decay == PETS_WEIGHT_DECAY
    decay = GaussianEnsembleLoss(model).weight_decay
    assert len(decay) == 3 and decay[0] == 2.5e-5 and decay[-1] == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="one value per layer"):
        GaussianEnsembleLoss(model, weight_decay=(1e-4, 1e-4))
    with pytest.raises(ValueError, match="weight_decay"):
        GaussianEnsembleLoss(model, weight_decay=-1.0)
    with pytest.raises(ValueError, match="bound_coef"):
        GaussianEnsembleLoss(model, bound_coef=float("nan"))


def test_set_keys():
    model = _model(reward_head=True)
    loss_fn = GaussianEnsembleLoss(model)
    batch = _batch((4, 6), reward=True)
    expected = loss_fn(batch)
    renamed = TensorDict(
        {
            "obs": batch["observation"],
            "act": batch["action"],
            "obs_next": batch["next", "observation"],
            "r": batch["next", "reward"],
        },
        batch_size=[4, 6],
    )
    with pytest.raises(ValueError, match="no observation entry 'observation'"):
        loss_fn(renamed)
    loss_fn.set_keys(observation="obs", action="act", next_observation="obs_next", reward="r")
    torch.testing.assert_close(loss_fn(renamed)["loss_model"], expected["loss_model"])


def test_loss_bad_input_is_named():
    model = _model(reward_head=True)
    loss_fn = GaussianEnsembleLoss(model)
    with pytest.raises(ValueError, match=r"batch shape \(E=4"):
        loss_fn(_batch((3, 5), reward=True))
    with pytest.raises(ValueError, match="reward"):
        loss_fn(_batch((4, 5)))
    bad = _batch((4, 5), reward=True)
    bad["action"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="nan or inf"):
        loss_fn(bad)
    with pytest.raises(ValueError, match="world_model must be a GaussianEnsembleWorldModel"):
        GaussianEnsembleLoss(DropoutWorldModel(3, 2, hidden_sizes=(8,)))
