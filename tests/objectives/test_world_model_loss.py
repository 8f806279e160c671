import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss

OBS, ACT, N = 3, 2, 16


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def batch(n=N, seed=0, reward=False):
    g = gen(seed)
    obs = torch.randn(n, OBS, generator=g) * 2 + 1
    act = torch.rand(n, ACT, generator=g) * 2 - 1
    nxt = obs + 0.3 * torch.randn(n, OBS, generator=g) + 0.1
    td = TensorDict({"observation": obs, "action": act, "next": {"observation": nxt}}, [n])
    if reward:
        td["next", "reward"] = torch.randn(n, 1, generator=g) * 3 + 2
    return td


@pytest.fixture
def model():
    m = DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8), dropout=(0.1, 0.2, 0.3))
    td = batch(200, seed=5)
    m.fit_normalizer(td["observation"], td["action"], td["next", "observation"])
    return m


def hand_eq5(model, td, lam, masks=None):
    """Eq. 5 written out: normalise by hand, three F.linear layers, SSE + keep-scaled L2."""
    norm = model.normalizer
    s, a, s2 = td["observation"], td["action"], td["next", "observation"]
    x = torch.cat(
        [
            (s - norm.observation_mean) / norm.observation_std,
            (a - norm.action_mean) / norm.action_std,
        ],
        -1,
    )
    for i, layer in enumerate(model.layers):
        if masks is not None:
            x = x * masks[i]
        x = F.linear(x, layer.weight, layer.bias)
        if i < 2:
            x = torch.relu(x)
    target = (s2 - s - norm.delta_mean) / norm.delta_std
    sse = ((x - target) ** 2).sum()
    keeps = [0.9, 0.8, 0.7]
    l2 = lam * sum(p * (layer.weight**2).sum() for p, layer in zip(keeps, model.layers))
    return sse, l2


def test_matches_hand_computation_without_dropout(model):
    td = batch()
    out = DropoutWorldModelLoss(model, lambda_l2=0.01, mode="mean")(td)
    sse, l2 = hand_eq5(model, td, 0.01)
    torch.testing.assert_close(out["loss_model"], sse)
    torch.testing.assert_close(out["loss_l2"], l2, rtol=1e-4, atol=0)  # keep rounded to 2**-16


def test_matches_hand_computation_with_dropout(model):
    """With dropout the loss uses one fresh mask per row: the same draws as sample_masks."""
    td = batch()
    out = DropoutWorldModelLoss(model, lambda_l2=0.0, generator=gen(3))(td)
    masks = model.sample_masks((N,), generator=gen(3))
    sse, _ = hand_eq5(model, td, 0.0, masks)
    torch.testing.assert_close(out["loss_model"], sse)
    assert out["loss_l2"] == 0
    assert out["loss_model"] != DropoutWorldModelLoss(model, mode="mean")(td)["loss_model"]


def test_reduction_mean_is_sum_over_rows(model):
    td = batch()
    total = DropoutWorldModelLoss(model, mode="mean")(td)
    mean = DropoutWorldModelLoss(model, mode="mean", reduction="mean")(td)
    torch.testing.assert_close(mean["loss_model"] * N, total["loss_model"])
    torch.testing.assert_close(mean["loss_l2"], total["loss_l2"])


def test_does_not_mutate_input(model):
    td = batch(reward=True)
    before = td.clone()
    loss = DropoutWorldModelLoss(model, generator=gen())(td)
    sum(loss.values()).backward()
    assert set(td.keys(True, True)) == set(before.keys(True, True))
    assert (td == before).all()


def test_gradients_reach_every_layer(model):
    loss = DropoutWorldModelLoss(model, generator=gen())(batch())
    sum(loss.values()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_on_replay_buffer_samples(model):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
    rb.extend(batch(50))
    sample = rb.sample()
    out = DropoutWorldModelLoss(model, generator=gen())(sample)
    assert out.batch_size == () and set(out.keys()) == {"loss_model", "loss_l2"}
    assert torch.isfinite(out["loss_model"])


def test_set_keys(model):
    td = batch()
    renamed = TensorDict(
        {"s": td["observation"], "a": td["action"], "s2": td["next", "observation"]}, [N]
    )
    loss_fn = DropoutWorldModelLoss(model, mode="mean")
    loss_fn.set_keys(observation="s", action="a", next_observation="s2")
    torch.testing.assert_close(
        loss_fn(renamed)["loss_model"],
        DropoutWorldModelLoss(model, mode="mean")(td)["loss_model"],
    )


def test_reward_head_loss():
    model = DropoutWorldModel(OBS, ACT, hidden_sizes=(8, 8), reward_head=True)
    td = batch(reward=True)
    model.fit_normalizer(
        td["observation"], td["action"], td["next", "observation"], td["next", "reward"]
    )
    loss_fn = DropoutWorldModelLoss(model, mode="mean")
    out = loss_fn(td)
    assert set(out.keys()) == set(loss_fn.out_keys) == {"loss_model", "loss_l2", "loss_reward"}
    pred = model.normalized_output(td["observation"], td["action"], mode="mean")[..., OBS:]
    target = (td["next", "reward"] - td["next", "reward"].mean()) / td["next", "reward"].std(
        correction=0
    )
    torch.testing.assert_close(out["loss_reward"], ((pred - target) ** 2).sum())


def test_bad_batches(model):
    loss_fn = DropoutWorldModelLoss(model)
    td = batch()
    with pytest.raises(ValueError, match="next_observation"):
        loss_fn(td.exclude(("next", "observation")))
    bad = td.clone()
    bad["action"][3, 0] = float("nan")
    with pytest.raises(ValueError, match="nan or inf"):
        loss_fn(bad)
    bad = td.clone()
    bad["next", "observation"] = torch.zeros(N, OBS + 1)
    with pytest.raises(ValueError, match="shape"):
        loss_fn(bad)
    with pytest.raises(ValueError, match="non-empty"):
        loss_fn(batch(0))
    with pytest.raises(ValueError, match="lambda_l2"):
        DropoutWorldModelLoss(model, lambda_l2=-1.0)
    with pytest.raises(ValueError, match="reduction"):
        DropoutWorldModelLoss(model, reduction="max")
    with pytest.raises(ValueError, match="reward"):
        DropoutWorldModelLoss(DropoutWorldModel(OBS, ACT, hidden_sizes=(4, 4), reward_head=True))(
            td
        )
