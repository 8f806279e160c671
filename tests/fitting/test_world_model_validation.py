import pytest
import torch
from support.rollout_data import random_rollouts

from torchrl_ramco.fitting.fit import fit_world_model
from torchrl_ramco.fitting.validation import ValidationTable, multi_step_validation, one_step_mse
from torchrl_ramco.modules.world_model import DropoutWorldModel
from torchrl_ramco.plots import plot_multi_step_error, plot_prediction_fan


def _linear(obs_dim=3, action_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(obs_dim, obs_dim, generator=g))
    A, B = 0.97 * q, 0.3 * torch.randn(obs_dim, action_dim, generator=g)
    return lambda s, a: s @ A.T + a @ B.T


def _fitted_model(step, epochs):
    g = torch.Generator().manual_seed(0)
    model = DropoutWorldModel(3, 2, hidden_sizes=(64, 64))
    fit_world_model(
        model,
        random_rollouts(step, 20, 50, g, clamp_s0=False),
        epochs=epochs,
        batch_size=64,
        lr=3e-3,
        generator=g,
        progress=False,
    )
    return model


@pytest.fixture(scope="module")
def imperfect():
    step = _linear()
    return step, _fitted_model(step, epochs=4)


def test_horizon_one_equals_one_step_eq6(imperfect):
    step, model = imperfect
    traj = random_rollouts(step, 4, 30, torch.Generator().manual_seed(1), clamp_s0=False)
    table = multi_step_validation(
        model, traj, horizons=(1,), num_samples=5, generator=torch.Generator().manual_seed(3)
    )
    raw, norm = one_step_mse(model, traj, num_samples=5, generator=torch.Generator().manual_seed(3))
    assert table.mse_raw == [raw] and table.mse_normalized == [norm]
    assert table.num_windows == [4 * 30]


def test_vectorised_windows_match_naive_loop():
    # Without dropout the Eq. 8 expectation is deterministic, so a loop over every window
    # (trajectory, start) must reproduce the batched rollout to float precision.
    step = _linear()
    model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16), dropout=0.0)
    traj = random_rollouts(step, 3, 12, torch.Generator().manual_seed(2), clamp_s0=False)
    horizons = (1, 4, 12)
    table = multi_step_validation(model, traj, horizons=horizons, num_samples=2)
    for h, got in zip(horizons, table.mse_raw):
        errs = []
        for n in range(3):
            for t in range(12 - h + 1):
                s, e = traj["observation"][n, t], 0.0
                for k in range(h):
                    s = model(s, traj["action"][n, t + k], mode="mean")
                    e += (traj["next", "observation"][n, t + k] - s).pow(2).sum()
                errs.append(e / h)
        assert got == pytest.approx(torch.stack(errs).mean().item(), rel=1e-5)


def test_perfect_model_gives_zero_error():
    # Known system s' = s; a model whose last layer is zero predicts delta = 0 under every
    # dropout mask, i.e. exactly the identity dynamics.
    g = torch.Generator().manual_seed(0)
    traj = random_rollouts(lambda s, a: s, 3, 40, g, clamp_s0=False)
    model = DropoutWorldModel(3, 2, hidden_sizes=(16, 16))
    with torch.no_grad():
        model.layers[-1].weight.zero_()
        model.layers[-1].bias.zero_()
    table = multi_step_validation(model, traj, horizons=(1, 5, 10, 40), generator=g)
    assert max(table.mse_raw) < 1e-10 and max(table.mse_normalized) < 1e-10


def test_error_grows_with_horizon(imperfect):
    step, model = imperfect
    traj = random_rollouts(step, 5, 60, torch.Generator().manual_seed(1), clamp_s0=False)
    table = multi_step_validation(
        model,
        traj,
        horizons=(1, 5, 10, 50),
        num_samples=5,
        generator=torch.Generator().manual_seed(0),
    )
    # A model trained for 4 epochs has a one-step bias; open loop it compounds through the
    # slowly contracting (|eigenvalues| = 0.97) dynamics, so the error rises with T_val.
    assert all(a < b for a, b in zip(table.mse_raw, table.mse_raw[1:])), table
    assert table.mse_raw[-1] > 3 * table.mse_raw[0], table
    assert table.num_windows == [5 * 60, 5 * 56, 5 * 51, 5 * 11]
    # Extra leading dims (e.g. (rollouts, env batch, T)) are trajectories too.
    again = multi_step_validation(
        model,
        traj[:4].reshape(2, 2, 60),
        horizons=(1, 5, 10, 50),
        generator=torch.Generator().manual_seed(0),
    )
    assert again.num_windows == [4 * 60, 4 * 56, 4 * 51, 4 * 11]


def test_long_horizons_are_skipped_with_warning(imperfect):
    step, model = imperfect
    traj = random_rollouts(step, 2, 20, torch.Generator().manual_seed(1), clamp_s0=False)
    with pytest.warns(UserWarning, match="exceed the trajectory length 20"):
        table = multi_step_validation(model, traj, horizons=(1, 5, 10, 50, 100))
    assert table.horizons == [1, 5, 10]
    with pytest.raises(ValueError, match="none of"):
        with pytest.warns(UserWarning):
            multi_step_validation(model, traj, horizons=(50,))
    with pytest.raises(ValueError, match="num_traj, T"):
        multi_step_validation(model, traj[0], horizons=(1,))


def test_table_str_and_dict(imperfect):
    step, model = imperfect
    traj = random_rollouts(step, 2, 12, torch.Generator().manual_seed(1), clamp_s0=False)
    table = multi_step_validation(model, traj, horizons=(1, 10), generator=torch.Generator())
    assert isinstance(table, ValidationTable)
    text = str(table)
    assert "| horizon | windows | MSE raw | MSE normalised |" in text
    assert text.count("\n") == 4
    assert set(table.to_dict()) == {"mse_raw_h1", "mse_norm_h1", "mse_raw_h10", "mse_norm_h10"}


def test_plots_are_written(imperfect, tmp_path):
    step, model = imperfect
    traj = random_rollouts(step, 2, 30, torch.Generator().manual_seed(1), clamp_s0=False)
    table = multi_step_validation(model, traj, horizons=(1, 5, 10), generator=torch.Generator())
    for path in (
        plot_multi_step_error(table, tmp_path / "a" / "multi.png"),
        plot_multi_step_error({"x": table, "y": table}, tmp_path / "multi2.png", normalized=False),
        plot_prediction_fan(
            model,
            traj[0],
            tmp_path / "fan.png",
            num_samples=5,
            generator=torch.Generator().manual_seed(0),
        ),
    ):
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) < 200_000
