import pytest
import torch
from tensordict import TensorDict

from torchrl_ramco.modules.normalizer import Normalizer
from torchrl_ramco.modules.world_model import DropoutWorldModel, NonFinitePredictionError
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss

OBS, ACT = 4, 2


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.fixture
def model():
    m = DropoutWorldModel(OBS, ACT, hidden_sizes=(32, 32))
    g = gen(123)
    obs = torch.randn(64, OBS, generator=g) * 3 + 1
    act = torch.rand(64, ACT, generator=g) * 2 - 1
    m.fit_normalizer(obs, act, obs + 0.5 * torch.randn(64, OBS, generator=g))
    return m


def data(*shape, seed=1):
    g = gen(seed)
    return torch.randn(*shape, OBS, generator=g), torch.rand(*shape, ACT, generator=g)


# -- contract ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["fresh", "fixed", "mean"])
@pytest.mark.parametrize("batch", [(), (5,), (6, 3)])
def test_forward_shapes(model, mode, batch):
    obs, act = data(*batch)
    masks = model.sample_masks(batch, generator=gen()) if mode == "fixed" else None
    out = model(obs, act, mode=mode, masks=masks, generator=gen())
    assert out.shape == (*batch, OBS)
    assert out.dtype == torch.float32


def test_sample_masks_values_and_rate(model):
    masks = model.sample_masks((2000,), generator=gen())
    assert [m.shape for m in masks] == [(2000, f) for f in (OBS + ACT, 32, 32)]
    for m, keep in zip(masks, model.keep_probs):
        assert m.unique().tolist() == pytest.approx([0.0, 1 / keep])
        rate = (m > 0).float().mean().item()
        se = (keep * (1 - keep) / m.numel()) ** 0.5
        assert abs(rate - keep) < 5 * se
    assert abs(model.keep_probs[0] - 0.9) < 1e-5


def test_fixed_masks_broadcast_over_candidates(model):
    """(M,) masks against (N, M) inputs: every candidate sees the same M models."""
    obs, act = data(1, 3)
    obs, act = obs.expand(7, 3, OBS), act.expand(7, 3, ACT)
    masks = model.sample_masks((3,), generator=gen())
    out = model(obs, act, mode="fixed", masks=masks)
    assert torch.equal(out, out[:1].expand_as(out))
    assert not torch.allclose(out[0, 0], out[0, 1])  # particles are different models


@pytest.mark.parametrize("grad", [True, False])  # no_grad takes the in-place path
def test_fresh_equals_fixed_with_same_draws(model, grad):
    """'fresh' consumes the generator exactly as sample_masks does for the same batch shape."""
    obs, act = data(10, 3)
    before = obs.clone(), act.clone()
    with torch.set_grad_enabled(grad):
        fresh = model(obs, act, mode="fresh", generator=gen(7))
        masks = model.sample_masks((3,), generator=gen(8))
        kept = tuple(m.clone() for m in masks)
        fixed = model(obs, act, mode="fixed", masks=masks)
        ref = model(obs, act, mode="fixed", masks=model.sample_masks((10, 3), generator=gen(7)))
    torch.testing.assert_close(fresh, ref)
    with torch.enable_grad():
        torch.testing.assert_close(fixed, model(obs, act, mode="fixed", masks=masks))
    assert all(torch.equal(a, b) for a, b in zip(masks, kept))  # inputs are never modified
    assert torch.equal(obs, before[0]) and torch.equal(act, before[1])


def test_masks_with_extra_leading_dims_grow_the_batch(model):
    obs, act = data()
    masks = model.sample_masks((7,), generator=gen())
    with torch.no_grad():
        out = model(obs, act, mode="fixed", masks=masks)
    assert out.shape == (7, OBS)
    expected = torch.stack(
        [model(obs, act, mode="fixed", masks=[m[i] for m in masks]) for i in range(7)]
    )
    torch.testing.assert_close(out, expected)


def test_fresh_masks_differ_per_row_and_call(model):
    obs, act = data(1)
    obs, act = obs.expand(8, OBS), act.expand(8, ACT)
    g = gen()
    a, b = model(obs, act, generator=g), model(obs, act, generator=g)
    assert len({tuple(r.tolist()) for r in a}) == 8
    assert not torch.allclose(a, b)


def test_fresh_matches_naive_per_sample_loop_in_distribution(model):
    """One batched 'fresh' call vs a loop of single-row calls: same mean and std per dim."""
    n = 600
    obs, act = data(1)
    batched = model(obs.expand(n, OBS), act.expand(n, ACT), generator=gen(1))
    g = gen(2)
    looped = torch.cat([model(obs, act, generator=g) for _ in range(n)])
    se_mean = (batched.var(0) / n + looped.var(0) / n).sqrt()
    assert ((batched.mean(0) - looped.mean(0)).abs() < 5 * se_mean).all()
    ratio = batched.std(0) / looped.std(0)
    assert ((ratio > 0.8) & (ratio < 1.2)).all()  # se of the ratio ~ 1/sqrt(n) = 0.04


def test_mean_mode_is_no_dropout_and_eval_independent(model):
    obs, act = data(5)
    ones = tuple(torch.ones(f) for f in model.in_features)
    mean = model(obs, act, mode="mean")
    torch.testing.assert_close(mean, model(obs, act, mode="fixed", masks=ones))
    train = model(obs, act, generator=gen(3))
    model.eval()
    torch.testing.assert_close(model(obs, act, generator=gen(3)), train)
    torch.testing.assert_close(model(obs, act, mode="mean"), mean)


def test_determinism_with_seeded_generator(model):
    obs, act = data(4, 2)
    for fn in (
        lambda g: model(obs, act, generator=g),
        lambda g: model.predict(obs, act, num_samples=3, generator=g)[1],
        lambda g: model.moment_matched_step(obs, act, num_samples=3, generator=g),
    ):
        assert torch.equal(fn(gen(5)), fn(gen(5)))
        assert not torch.equal(fn(gen(5)), fn(gen(6)))


# -- predict and moment matching vs naive loops --------------------------------------------


def test_predict_equals_naive_loop(model):
    k = 6
    obs, act = data(3, 2)
    mean, std = model.predict(obs, act, num_samples=k, generator=gen(9))
    masks = model.sample_masks((3, 2, k), generator=gen(9))
    samples = torch.stack(
        [model(obs, act, mode="fixed", masks=[m[..., i, :] for m in masks]) for i in range(k)]
    )
    torch.testing.assert_close(mean, samples.mean(0))
    torch.testing.assert_close(std, samples.std(0, correction=0))
    assert (std > 0).all()


def test_moment_matched_step_equals_naive_loop(model):
    k, n, m = 5, 4, 3
    obs, act = data(n, m)
    masks = model.sample_masks((m, k), generator=gen(0))  # K models per particle, all candidates
    out = model.moment_matched_step(obs, act, num_samples=k, masks=masks, generator=gen(11))
    noise = torch.randn(n, m, OBS, generator=gen(11))
    expected = torch.empty(n, m, OBS)
    for i in range(n):
        for j in range(m):
            samples = torch.stack(
                [
                    model(obs[i, j], act[i, j], mode="fixed", masks=[x[j, s] for x in masks])
                    for s in range(k)
                ]
            )
            mu = samples.mean(0)
            sd = ((samples - mu) ** 2).mean(0).sqrt()
            expected[i, j] = mu + sd * noise[i, j]
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)


def test_sample_next_masks_need_the_k_axis(model):
    """With K > 1 every mask needs a K axis (size 1 or K) just before the features."""
    k, n, m = 3, 2, 4
    obs, act = data(n, m)
    particle = model.sample_masks((m,), generator=gen(0))  # no K axis
    for masks in (particle, model.sample_masks((), generator=gen(0)), model.sample_masks((m, 2))):
        with pytest.raises(ValueError, match="num_samples=3"):
            model.sample_next(obs, act, k, masks=masks)
        with pytest.raises(ValueError, match="num_samples=3"):
            model.moment_matched_step(obs, act, k, masks=masks, generator=gen(1))
    # the particle axis made explicit: one model per particle shared by its K samples ...
    shared = tuple(mk.unsqueeze(-2) for mk in particle)
    samples = model.sample_next(obs, act, k, masks=shared)[0]
    assert samples.shape == (n, m, k, OBS)
    torch.testing.assert_close(samples, samples[..., :1, :].expand_as(samples))
    # ... or K models per particle; K = 1 needs its K axis too (else (M, f) grew K to M)
    per_particle = model.sample_masks((m, k), generator=gen(2))
    assert model.sample_next(obs, act, k, masks=per_particle)[0].shape == (n, m, k, OBS)
    assert model.sample_next(obs, act, 1, masks=shared)[0].shape == (n, m, 1, OBS)
    with pytest.raises(ValueError, match="num_samples=1"):
        model.sample_next(obs, act, 1, masks=particle)
    grows = tuple(mk.expand(5, *mk.shape) for mk in shared)  # (5, M, 1, f) for batch (2, M)
    with pytest.raises(ValueError, match="broadcast"):
        model.sample_next(obs, act, k, masks=grows)
    # A (K, f) mask is, by its shape, K models shared by every row (documented): the same
    # samples for every particle, K different ones.
    k_models = model.sample_masks((k,), generator=gen(3))
    samples = model.sample_next(obs[:, :1].expand(n, m, OBS), act[:, :1].expand(n, m, ACT), k,
                                masks=k_models)[0]  # fmt: skip
    torch.testing.assert_close(samples, samples[:, :1].expand_as(samples))
    assert not torch.allclose(samples[..., 0, :], samples[..., 1, :])


def test_moment_matched_step_with_one_sample_is_the_sample(model):
    obs, act = data(3)
    out = model.moment_matched_step(obs, act, num_samples=1, generator=gen(4))
    torch.testing.assert_close(out, model(obs, act, generator=gen(4)))


# -- learning: predictive std -----------------------------------------------------------------


def test_predictive_std_larger_off_distribution():
    """Train briefly on s in [-1, 1] of s' = s + 0.2 a; the MC-dropout std must be > 0 on the
    training range and clearly larger far outside it (epistemic uncertainty grows)."""
    g = gen(0)
    model = DropoutWorldModel(1, 1, hidden_sizes=(32, 32))
    obs = torch.rand(128, 1, generator=g) * 2 - 1
    act = torch.rand(128, 1, generator=g) * 2 - 1
    nxt = obs + 0.2 * act
    model.fit_normalizer(obs, act, nxt)
    batch = TensorDict({"observation": obs, "action": act, "next": {"observation": nxt}}, [128])
    loss_fn = DropoutWorldModelLoss(model, reduction="mean", generator=g)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(100):
        opt.zero_grad()
        sum(loss_fn(batch).values()).backward()
        opt.step()
    a = torch.zeros(50, 1)
    _, std_in = model.predict(torch.linspace(-0.9, 0.9, 50)[:, None], a, 64, generator=g)
    _, std_out = model.predict(torch.linspace(6.0, 8.0, 50)[:, None], a, 64, generator=g)
    assert (std_in > 0).all()
    # Over seeds 0-2 the ratio is 12-14 and the error 0.013-0.015: both bounds hold by a wide
    # margin, yet fail for an untrained net (error ~ delta std 0.115) or a constant std.
    assert std_out.mean() > 3 * std_in.mean()
    mean, _ = model.predict(obs[:50], act[:50], 64, generator=g)
    assert (mean - nxt[:50]).abs().mean() < 0.05


# -- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("dropout", [1.0, -0.1, 1.5, (0.1, 0.1)])
def test_bad_dropout(dropout):
    with pytest.raises(ValueError, match="dropout"):
        DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8), dropout=dropout)


def test_bad_inputs(model):
    obs, act = data(3)
    with pytest.raises(ValueError, match="observation"):
        model(obs[..., :2], act)
    with pytest.raises(ValueError, match="action"):
        model(obs, act[..., :1])
    with pytest.raises(ValueError, match="broadcast"):
        model(obs, torch.rand(2, ACT))
    with pytest.raises(ValueError, match="mode"):
        model(obs, act, mode="train")
    with pytest.raises(ValueError, match="needs masks"):
        model(obs, act, mode="fixed")
    with pytest.raises(ValueError, match=r"masks\[1\]"):
        model(obs, act, mode="fixed", masks=(torch.ones(6), torch.ones(5), torch.ones(32)))
    with pytest.raises(ValueError, match="num_samples"):
        model.predict(obs, act, num_samples=0)
    bad = obs.clone()
    bad[1, 0] = float("nan")
    with pytest.raises(ValueError, match="observation contains non-finite"):
        model(bad, act)
    with pytest.raises(ValueError, match="reward_head"):
        model.step_with_reward(obs, act)


def test_non_finite_prediction_is_reported(model):
    obs, act = data(3)
    with torch.no_grad():
        model.layers[2].bias[0] = float("inf")
    with pytest.raises(NonFinitePredictionError, match="3 of 3 rows"):
        model(obs, act, mode="mean")
    model.check_finite = False
    assert not torch.isfinite(model(obs, act, mode="mean")).all()


# -- reward head, dtype, persistence ----------------------------------------------------------


def test_reward_head_and_float64():
    m = DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8), reward_head=True, dtype=torch.float64)
    obs, act = data(5, 3)
    nxt, rew = m.step_with_reward(obs, act, generator=gen())
    assert nxt.shape == (5, 3, OBS) and rew.shape == (5, 3, 1)
    assert nxt.dtype == rew.dtype == torch.float64
    samples, rewards = m.sample_next(obs, act, 4, generator=gen())
    assert samples.shape == (5, 3, 4, OBS) and rewards.shape == (5, 3, 4, 1)


def test_save_load_round_trip(model, tmp_path):
    keys = model.state_dict().keys()
    assert {"normalizer.delta_mean", "normalizer.observation_std", "normalizer.count"} <= set(keys)
    path = tmp_path / "wm.pt"
    model.save(str(path))
    loaded = DropoutWorldModel.load(str(path))
    obs, act = data(4)
    torch.testing.assert_close(loaded(obs, act, mode="mean"), model(obs, act, mode="mean"))
    torch.testing.assert_close(
        loaded(obs, act, generator=gen(2)), model(obs, act, generator=gen(2))
    )
    assert loaded.normalizer.fitted and loaded.config() == model.config()
    fresh = DropoutWorldModel(OBS, ACT, hidden_sizes=(32, 32))
    fresh.load_state_dict(model.state_dict())
    torch.testing.assert_close(fresh(obs, act, mode="mean"), model(obs, act, mode="mean"))


# -- normaliser -------------------------------------------------------------------------------


def test_normalizer_round_trip_and_statistics():
    g = gen(0)
    obs = torch.randn(500, OBS, generator=g) * torch.tensor([1.0, 10.0, 0.1, 3.0]) + 2
    act = torch.rand(500, ACT, generator=g)
    nxt = obs + torch.randn(500, OBS, generator=g)
    norm = Normalizer(OBS, ACT)
    assert not norm.fitted
    norm.fit(obs, act, nxt)
    assert norm.fitted and int(norm.count) == 500
    for name, x in (("observation", obs), ("action", act), ("delta", nxt - obs)):
        z = norm.normalize(name, x)
        torch.testing.assert_close(z.mean(0), torch.zeros(x.shape[-1]), atol=1e-5, rtol=0)
        torch.testing.assert_close(
            z.std(0, correction=0), torch.ones(x.shape[-1]), atol=1e-4, rtol=0
        )
        torch.testing.assert_close(norm.denormalize(name, z), x, atol=1e-5, rtol=1e-5)


def test_normalizer_update_equals_fit_on_concatenation():
    obs, act = data(300, seed=3)
    nxt, rew = obs * 1.1 + 0.3, torch.randn(300, 1)
    a, b = Normalizer(OBS, ACT), Normalizer(OBS, ACT)
    a.fit(obs, act, nxt, rew)
    b.fit(obs[:100], act[:100], nxt[:100], rew[:100])
    b.update(obs[100:250], act[100:250], nxt[100:250], rew[100:250])
    b.update(obs[250:], act[250:], nxt[250:], rew[250:])
    for key, value in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[key], value, rtol=1e-5, atol=1e-6)


def test_normalizer_floor_and_errors():
    norm = Normalizer(2, 1, min_std=1e-3)
    obs = torch.zeros(10, 2)
    obs[:, 1] = torch.arange(10.0)
    norm.fit(obs, torch.ones(10, 1), obs)
    assert norm.std("observation")[0] == 1.0  # constant dim: centred, not scaled
    assert norm.std("observation")[1] == pytest.approx(torch.arange(10.0).std(correction=0).item())
    assert torch.isfinite(norm.normalize("observation", obs)).all()
    # InvertedDoublePendulum-v5's case: a dim 0 in every state, -10 in one terminal next state.
    # A model error of 1e-3 in it stays 1e-3 after normalising (a 1e-6 floor made it 1e3).
    nxt = obs.clone()
    nxt[-1, 0] = -10.0
    norm.fit(obs, torch.ones(10, 1), nxt)
    assert norm.std("observation")[0] == 1.0
    assert norm.std("delta")[0] == pytest.approx(3.0)  # sqrt(100 * 0.1 * 0.9)
    err = torch.tensor([[1e-3, 0.0]])
    assert norm.normalize("observation", err)[0, 0] == pytest.approx(1e-3)
    norm.update(obs, torch.ones(10, 1), obs)  # the running merge keeps the same rule
    assert norm.std("observation")[0] == 1.0
    with pytest.raises(ValueError, match="empty"):
        norm.fit(torch.zeros(0, 2), torch.zeros(0, 1), torch.zeros(0, 2))
    with pytest.raises(ValueError, match="non-finite"):
        norm.fit(torch.full((3, 2), float("inf")), torch.zeros(3, 1), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="leading shape"):
        norm.fit(torch.zeros(3, 2), torch.zeros(4, 1), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="action"):
        norm.fit(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="name"):
        norm.mean("state")
