"""World-model frames: the heading frame is an exact symmetry, invertible, wired into the model."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_ramco.envs.antx import AntXEnv
from torchrl_ramco.modules.frames import (
    HeadingFrame,
    StateFrame,
    _rotate,
    _yaw_multiply,
    make_frame,
)
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.objectives.world_model_loss import DropoutWorldModelLoss


@pytest.fixture(autouse=True)
def _keep_global_rng():
    """These tests seed and draw torch's global RNG; later test files see it untouched."""
    with torch.random.fork_rng():
        yield


@pytest.fixture(scope="module")
def antx_transitions():
    """Random-action AntX transitions, reset states (non-unit quaternions) included."""
    env = AntXEnv(batch_size=(8,), num_threads=1, dtype=torch.float64)
    env.set_seed(0)
    g = torch.Generator().manual_seed(0)
    td = env.reset()
    obs, act, nxt = [], [], []
    for _ in range(30):
        a = torch.rand(8, 8, generator=g, dtype=torch.float64) * 2 - 1
        td["action"] = a
        out = env.step(td)["next"]
        obs.append(td["observation"])
        act.append(a)
        nxt.append(out["observation"])
        td = out.select("observation")
    return torch.cat(obs), torch.cat(act), torch.cat(nxt)


def _turn(s: torch.Tensor, angle: float, shift: float) -> torch.Tensor:
    """The same AntX state turned by ``angle`` about world z and moved by ``shift`` in x and y."""
    s = s.clone()
    c, si = torch.tensor(math.cos(angle)), torch.tensor(math.sin(angle))
    s[..., :2] = _rotate(s[..., :2], c, si) + shift
    half = torch.tensor(angle / 2)
    s[..., 3:7] = _yaw_multiply(half.cos(), half.sin(), s[..., 3:7])
    s[..., 15:17] = _rotate(s[..., 15:17], c, si)
    return s


def test_heading_frame_inverts_its_delta(antx_transitions):
    obs, _, nxt = antx_transitions
    frame = AntXEnv.heading_frame()
    assert torch.allclose(frame.apply(obs, frame.delta(obs, nxt)), nxt, atol=1e-12)


@pytest.mark.parametrize("angle", [0.4, 1.7, 3.1, -2.6])
def test_heading_frame_is_invariant_to_heading_and_position(antx_transitions, angle):
    obs, _, nxt = antx_transitions
    frame = AntXEnv.heading_frame()
    turned, turned_next = _turn(obs, angle, 3.0), _turn(nxt, angle, 3.0)
    assert torch.allclose(frame.features(obs), frame.features(turned), atol=1e-6)
    assert torch.allclose(frame.delta(obs, nxt), frame.delta(turned, turned_next), atol=1e-6)
    # and the raw frame is not: the test can fail
    raw = StateFrame()
    assert not torch.allclose(raw.delta(obs, nxt), raw.delta(turned, turned_next), atol=1e-3)


def test_heading_frame_reads_forward_motion_in_the_body_frame():
    frame = HeadingFrame(position_index=0, quaternion_index=3, velocity_index=7)
    half = math.pi / 4
    facing_y = torch.tensor([0.0, 0.0, 0.5, math.cos(half), 0, 0, math.sin(half), 0, 1])
    moved = facing_y.clone()
    moved[1] += 0.25  # 0.25 m along world y = straight ahead
    delta = frame.delta(facing_y, moved)
    assert torch.allclose(delta[:2], torch.tensor([0.25, 0.0]), atol=1e-6)
    feats = frame.features(facing_y)
    assert torch.allclose(feats[3:7], torch.tensor([1.0, 0, 0, 0]), atol=1e-6)  # heading removed
    assert torch.allclose(feats[7:9], torch.tensor([1.0, 0.0]), atol=1e-6)  # v along body x


def test_heading_frame_checks_its_indices():
    with pytest.raises(ValueError, match="overlap"):
        HeadingFrame(position_index=0, quaternion_index=1, velocity_index=15)
    with pytest.raises(ValueError, match="reads entries up to 16"):
        AntXEnv.heading_frame().features(torch.zeros(3, 10))
    with pytest.raises(ValueError, match="unknown frame 'polar'"):
        make_frame({"name": "polar"})


def test_identity_frame_is_the_papers_model(antx_transitions):
    obs, act, nxt = (t.float() for t in antx_transitions)
    torch.manual_seed(0)
    plain = DropoutWorldModel(29, 8, hidden_sizes=(16, 16))
    torch.manual_seed(0)
    framed = DropoutWorldModel(29, 8, hidden_sizes=(16, 16), frame=StateFrame())
    for m in (plain, framed):
        m.fit_normalizer(obs, act, nxt)
    assert torch.equal(plain(obs, act, mode="mean"), framed(obs, act, mode="mean"))


def test_heading_model_fast_path_loss_and_persistence(antx_transitions, tmp_path):
    obs, act, nxt = (t.float() for t in antx_transitions)
    model = DropoutWorldModel(29, 8, hidden_sizes=(16, 16), frame=AntXEnv.heading_frame())
    model.fit_normalizer(obs, act, nxt)
    # the normaliser holds heading-frame statistics: x and y features are constant zero
    assert torch.equal(model.normalizer.observation_mean[:2], torch.zeros(2))
    g = torch.Generator().manual_seed(0)
    masks = model.sample_masks((2, 3), generator=g)
    rows = obs[:2, None, None].expand(2, 3, 4, 29)
    acts = act[:2, None, None].expand(2, 3, 4, 8)
    slow = model(rows, acts, mode="fixed", masks=tuple(m[:, :, None] for m in masks))
    fast = model.fixed_mask_network(masks)(rows.reshape(6, 4, 29).clone(), acts.reshape(6, 4, 8))
    assert torch.allclose(fast[0], slow.reshape(6, 4, 29), atol=1e-5)
    # the loss regresses the heading-frame delta: a model that predicts it exactly has loss 0
    target = model.delta_target(obs, nxt)
    assert torch.allclose(
        target, model.normalizer.normalize("delta", model.frame.delta(obs, nxt)), atol=0
    )
    loss = DropoutWorldModelLoss(model)
    td = {"observation": obs, "action": act, ("next", "observation"): nxt}
    from tensordict import TensorDict

    assert torch.isfinite(loss(TensorDict(td, batch_size=obs.shape[:1]))["loss_model"])
    path = str(tmp_path / "model.pt")
    model.save(path)
    loaded = DropoutWorldModel.load(path)
    assert isinstance(loaded.frame, HeadingFrame)
    assert torch.equal(loaded(obs, act, mode="mean"), model(obs, act, mode="mean"))


def test_heading_frame_learns_the_step_at_an_unseen_heading(antx_transitions):
    """Fitted at the headings in its data, the heading-frame model predicts the same step turned
    by 90 degrees as well as the original; the raw-frame model does not."""
    obs, act, nxt = (t.float() for t in antx_transitions)
    turned, turned_next = _turn(obs, math.pi / 2, 0.0), _turn(nxt, math.pi / 2, 0.0)
    errors = {}
    for name, frame in [("raw", None), ("heading", AntXEnv.heading_frame())]:
        torch.manual_seed(0)
        model = DropoutWorldModel(29, 8, hidden_sizes=(64, 64), dropout=0.0, frame=frame)
        model.fit_normalizer(obs, act, nxt)
        opt = torch.optim.Adam(model.parameters(), 3e-3)
        for _ in range(300):
            pred = model.normalized_output(obs, act, mode="mean")
            loss = (pred - model.delta_target(obs, nxt)).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            seen = (model(obs, act, mode="mean") - nxt)[:, 15:17].pow(2).mean()
            unseen = (model(turned, act, mode="mean") - turned_next)[:, 15:17].pow(2).mean()
        errors[name] = (float(seen), float(unseen))
    assert errors["heading"][1] == pytest.approx(errors["heading"][0], rel=1e-3)
    assert errors["raw"][1] > 3 * errors["raw"][0]


def test_recipe_builds_the_heading_frame_only_for_a_floating_base():
    from torchrl_ramco.envs.eidos import EidosEnv
    from torchrl_ramco_recipes import utils

    assert isinstance(utils.make_model_frame("heading", AntXEnv(num_threads=1)), HeadingFrame)
    assert utils.make_model_frame(None, AntXEnv(num_threads=1)) is None
    with pytest.raises(utils.ConfigError, match="needs an env with a floating base"):
        utils.make_model_frame("heading", EidosEnv())
    with pytest.raises(utils.ConfigError, match="world_model.frame must be"):
        utils.make_model_frame("polar", AntXEnv(num_threads=1))


def test_ensemble_in_the_heading_frame(antx_transitions, tmp_path):
    from torchrl_ramco.modules.ensemble import GaussianEnsembleWorldModel

    obs, act, nxt = (t.float() for t in antx_transitions)
    model = GaussianEnsembleWorldModel(
        29, 8, ensemble_size=2, hidden_sizes=(16,), frame=AntXEnv.heading_frame()
    )
    model.fit_normalizer(obs, act, nxt)
    # the exact normalised target, denormalised, is the next state in world coordinates
    back, _ = model.denormalize(obs, model.delta_target(obs, nxt))
    assert torch.allclose(back, nxt, atol=1e-4)
    mean, std = model.predict(obs, act)
    assert mean.shape == obs.shape and bool((std >= 0).all())
    # a turned state gets the same step, turned: the members see heading-free features
    turned = _turn(obs, 1.1, 2.0)
    step, _ = model(obs, act, sample=False)
    step_turned, _ = model(turned, act, sample=False)
    assert torch.allclose(_turn(step, 1.1, 2.0), step_turned, atol=1e-4)
    path = str(tmp_path / "ensemble.pt")
    model.save(path)
    assert isinstance(GaussianEnsembleWorldModel.load(path).frame, HeadingFrame)


def test_heading_apply_std_is_the_std_of_apply(antx_transitions):
    obs = antx_transitions[0][:5]
    frame = AntXEnv.heading_frame()
    g = torch.Generator().manual_seed(1)
    std = torch.rand(29, generator=g, dtype=torch.float64) + 0.1
    draws = torch.randn(20000, 29, generator=g, dtype=torch.float64) * std
    out = frame.apply(obs[:, None], draws[None].expand(5, -1, -1))
    empirical = out.std(1)
    assert torch.allclose(frame.apply_std(obs, std.expand(5, -1)), empirical, rtol=0.03)
