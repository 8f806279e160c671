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
