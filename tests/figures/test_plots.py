"""torchrl_ramco.plots: matplotlib stays out of imports, plots need no display, saves are atomic."""

import os
import subprocess
import sys
import textwrap

import pytest

from torchrl_ramco.plots import plot_learning_curve, plot_return_histogram, save_figure

PNG = b"\x89PNG\r\n\x1a\n"


def _run(code: str) -> subprocess.CompletedProcess:
    # A fresh interpreter: this test process has long imported matplotlib through other tests.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("MPLBACKEND", None)
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_importing_the_package_does_not_import_matplotlib():
    # trainers included: it imported plots (and so pyplot, with a backend switch) before.
    result = _run(
        """
        import sys
        import torchrl_ramco
        import torchrl_ramco.plots
        import torchrl_ramco.trainers
        loaded = sorted(m for m in sys.modules if m.split(".")[0] == "matplotlib")
        assert not loaded, loaded
        """
    )
    assert result.returncode == 0, result.stderr


def test_plots_are_written_without_a_display_pyplot_or_backend_switch(tmp_path):
    result = _run(
        f"""
        import sys
        import matplotlib

        def refuse(*args, **kwargs):
            raise AssertionError("the library switched matplotlib's backend")

        matplotlib.use = refuse
        from torchrl_ramco.plots import plot_learning_curve, plot_return_histogram

        curve = plot_learning_curve([10, 20, 30], [1.0, 2.0, 3.0], {str(tmp_path)!r} + "/a/c.png",
                                    warmup_steps=15, phases=["warmup", "control", "control"],
                                    baselines={{"random": 0.5}})
        hist = plot_return_histogram([1.0, 2.0, 2.5], {str(tmp_path)!r} + "/h.pdf")
        assert "matplotlib.pyplot" not in sys.modules
        print(curve, hist)
        """
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "a" / "c.png").read_bytes()[:8] == PNG
    assert (tmp_path / "h.pdf").read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "c.png", "h.pdf"]  # no temp file


def test_save_figure_refuses_an_unknown_format_and_leaves_nothing(tmp_path):
    from matplotlib.figure import Figure

    with pytest.raises(ValueError, match="unknown image format 'txt'"):
        save_figure(Figure(), tmp_path / "fig.txt")
    with pytest.raises(ValueError, match="unknown image format ''"):
        save_figure(Figure(), tmp_path / "fig")
    assert list(tmp_path.iterdir()) == []


def test_failed_save_keeps_the_previous_image(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    path = plot_return_histogram([1.0, 2.0], tmp_path / "h.png")
    before = path.read_bytes()
    fig = Figure()

    def dying_savefig(handle, **kwargs):
        handle.write(PNG)  # half an image, then the process is interrupted
        raise KeyboardInterrupt

    monkeypatch.setattr(fig, "savefig", dying_savefig)
    with pytest.raises(KeyboardInterrupt):
        save_figure(fig, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["h.png"]


def test_saved_files_get_the_default_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        path = plot_learning_curve([1, 2], [0.0, 1.0], tmp_path / "c.png")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


# ------------------------------------------------------------------ what the plots show
@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions build, kept instead of written."""
    import torchrl_ramco.plots as plots

    figures = []

    def keep(fig, path, **kwargs):
        figures.append(fig)
        return path

    monkeypatch.setattr(plots, "save_figure", keep)
    return figures


def test_learning_curve_draws_each_phase_apart(drawn, tmp_path):
    # A PPO warm-up's RAMCO run: planner episodes (~100) and PPO update episodes (~-75)
    # interleaved; no line may join the two (it zigzagged between them before).
    steps, returns, phases = [100, 200], [1.0, 2.0], ["warmup", "warmup"]
    for k in range(4):
        steps += [300 + 300 * k, 400 + 300 * k, 500 + 300 * k]
        returns += [100.0, 101.0, -75.0]
        phases += ["control", "control", "update"]
    plot_learning_curve(
        steps,
        returns,
        tmp_path / "c.png",
        phases=phases,
        warmup_steps=200,
        baselines={"random": 0.0},
    )
    (ax,) = drawn[0].axes
    by_phase = dict(zip(steps, phases))
    lines = [
        line for line in ax.lines if len(line.get_xdata()) > 1 and line.get_label() != "random"
    ]
    assert len(lines) == 3
    for line in lines:  # every data line runs through the episodes of one phase only
        assert len({by_phase[x] for x in line.get_xdata()}) == 1, line.get_label()
    labels = {line.get_label() for line in lines}
    assert labels == {"warm-up agent", "MPC (planner)", "PPO update (own rollouts)"}
    ticks = ax.xaxis.get_major_locator().tick_values(0, 1400)
    assert all(float(t).is_integer() for t in ticks)


def test_return_histogram_counts_get_integer_ticks(drawn, tmp_path):
    plot_return_histogram([1.0, 2.0, 2.5], tmp_path / "h.png", title="alpha 0.05, seed 3")
    (ax,) = drawn[0].axes
    assert ax.get_title() == "alpha 0.05, seed 3"
    drawn[0].canvas.draw()
    assert all(float(t).is_integer() for t in ax.get_yticks())


def test_multi_step_error_names_its_units_and_iteration(drawn, tmp_path):
    from torchrl_ramco.fitting.validation import ValidationTable
    from torchrl_ramco.plots import plot_multi_step_error

    table = ValidationTable([1, 5, 10], [0.1, 0.4, 0.8], [0.2, 0.9, 1.5], [40, 32, 20], 5, 29)
    plot_multi_step_error(table, tmp_path / "m.png", iteration=3, title="RAMCO on AntX, seed 1")
    plot_multi_step_error({"a": table}, tmp_path / "r.png", normalized=False)
    (z,), (raw,) = drawn[0].axes, drawn[1].axes
    assert "summed over 29 dims, z-scored" in z.get_ylabel()
    assert "summed over 29 dims, raw units" in raw.get_ylabel()
    assert z.get_title().startswith("RAMCO on AntX, seed 1, iteration 3")
    assert raw.get_title().startswith("Multi-step model error\n")
    with pytest.raises(ValueError, match="iteration"):
        plot_multi_step_error(table, tmp_path / "x.png", iteration=-1)
