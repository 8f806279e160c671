"""Runs survive faults: corrupt checkpoints, stale temporaries, two runs
started at once, failing writes."""

from __future__ import annotations

import errno
import logging
import multiprocessing
import os

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_ramco.trainers import checkpoint as ckpt
from torchrl_ramco_recipes import folders, resume, utils


def _good(path):
    return ckpt.save_checkpoint(path, {"iteration": 3, "w": torch.arange(1000.0)})


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_corrupt_checkpoint_is_named_and_left_alone(tmp_path, damage):
    path = _good(tmp_path / ckpt.CHECKPOINT_NAME)
    data = path.read_bytes()
    damaged = {"truncated": data[: len(data) // 2], "garbage": b"x" * 64, "empty": b""}
    path.write_bytes(damaged[damage])
    before = path.read_bytes()
    with pytest.raises(ckpt.CheckpointError, match="corrupt or truncated") as info:
        ckpt.load_checkpoint(path)
    assert str(path) in str(info.value)
    assert path.read_bytes() == before


def test_resume_of_a_corrupt_checkpoint_is_a_config_error_naming_the_file(tmp_path):
    path = _good(tmp_path / ckpt.CHECKPOINT_NAME)
    path.write_bytes(path.read_bytes()[:100])
    cfg = OmegaConf.create({"resume": True, "overwrite": False})
    with pytest.raises(utils.ConfigError, match=rf"{path}.*corrupt or truncated"):
        resume.resolve_resume(cfg, str(tmp_path))
    cfg = OmegaConf.create({"resume": str(tmp_path), "overwrite": False})
    with pytest.raises(utils.ConfigError, match="corrupt or truncated"):
        resume.resolve_resume(cfg, "elsewhere")


def test_recipe_exits_2_on_a_corrupt_checkpoint(tmp_path, monkeypatch, capsys):
    import runpy
    from pathlib import Path

    recipe = str(Path(__file__).parents[2] / "recipes" / "ramco.py")
    run_dir = tmp_path / "run"
    path = _good(run_dir / ckpt.CHECKPOINT_NAME)
    path.write_bytes(path.read_bytes()[:100])
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["ramco.py", "resume=true", f"hydra.run.dir={run_dir}"])
    with pytest.raises(SystemExit) as info:
        runpy.run_path(recipe, run_name="__main__")
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"error: the checkpoint {path} is corrupt or truncated" in err
    assert path.is_file()  # the folder is not a stub: kept, checkpoint included


def test_stale_temporaries_are_removed_on_the_next_start(tmp_path):
    _good(tmp_path / ckpt.CHECKPOINT_NAME)
    stale = tmp_path / f".{ckpt.CHECKPOINT_NAME}.0123abcd.tmp"
    stale.write_bytes(b"half a checkpoint")
    other = tmp_path / "notes.tmp"  # not one of atomic_write's names: kept
    other.write_text("mine")
    cfg = OmegaConf.create({"resume": True, "overwrite": False})
    _, _, state = resume.resolve_resume(cfg, str(tmp_path))
    assert state["iteration"] == 3
    assert not stale.exists() and other.exists()


@pytest.mark.parametrize("failure", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_failing_write_keeps_the_last_checkpoint(tmp_path, monkeypatch, failure):
    path = _good(tmp_path / ckpt.CHECKPOINT_NAME)

    def failing_replace(src, dst):
        raise OSError(failure, os.strerror(failure))

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(ckpt.CheckpointError, match=rf"could not write the checkpoint {path}") as e:
        ckpt.save_checkpoint(path, {"iteration": 4})
    assert "is intact" in str(e.value) and os.strerror(failure) in str(e.value)
    monkeypatch.undo()
    assert ckpt.load_checkpoint(path)["iteration"] == 3
    assert sorted(os.listdir(tmp_path)) == [ckpt.CHECKPOINT_NAME]


def test_failing_write_exits_1_with_a_message(tmp_path, caplog):
    class Trainer:
        def train(self):
            ckpt_path = tmp_path / ckpt.CHECKPOINT_NAME
            raise ckpt.CheckpointError(f"could not write the checkpoint {ckpt_path}: disk full")

    with caplog.at_level(logging.ERROR), pytest.raises(SystemExit) as info:
        resume.train_or_exit(Trainer(), logging.getLogger("ramco"))
    assert info.value.code == 1
    assert "could not write the checkpoint" in caplog.text and "resume=true" in caplog.text


def _resolve_after(barrier, queue, cwd):
    os.chdir(cwd)
    barrier.wait()
    queue.put(folders.run_folder("env=eidos", False))


def test_identical_command_lines_started_at_once_get_different_folders(tmp_path):
    ctx = multiprocessing.get_context("fork")
    barrier, queue = ctx.Barrier(3), ctx.Queue()
    procs = [ctx.Process(target=_resolve_after, args=(barrier, queue, tmp_path)) for _ in range(3)]
    for p in procs:
        p.start()
    got = sorted(queue.get(timeout=60) for _ in procs)
    for p in procs:
        p.join(timeout=60)
    assert got == ["outputs/env=eidos", "outputs/env=eidos,run=2", "outputs/env=eidos,run=3"]


def test_a_dead_process_claim_on_an_empty_folder_is_taken_over(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / "outputs" / "default"
    folder.mkdir(parents=True)
    ctx = multiprocessing.get_context("fork")
    dead = ctx.Process(target=lambda: None)
    dead.start()
    dead.join()
    import socket

    (folder / folders.CLAIM).write_text(f"{socket.gethostname()}:{dead.pid}")
    assert folders.run_folder("", False) == "outputs/default"
    (folder / folders.CLAIM).write_text("another-host:1")  # alive as far as we can tell
    assert folders.run_folder("", False) == "outputs/default,run=2"


def test_a_checkpoint_older_than_a_generator_resumes_with_its_fresh_state():
    """A generator appended to GENERATORS after a run's checkpoint: the run never drew from it."""
    import torch

    from torchrl_ramco.trainers.checkpoint import capture_rng_state, restore_rng_state
    from torchrl_ramco_recipes import components

    old = {"fit": torch.Generator().manual_seed(1)}
    torch.rand(3, generator=old["fit"])
    checkpoint = {"rng": capture_rng_state(old, include_global=False)}
    now = {"fit": torch.Generator().manual_seed(1)}
    now["oracle_noise"] = torch.Generator().manual_seed(7)
    fresh = now["oracle_noise"].get_state()
    with pytest.raises(KeyError, match="oracle_noise"):
        restore_rng_state(checkpoint["rng"], now)
    components.complete_generator_states(checkpoint, now)
    restore_rng_state(checkpoint["rng"], now)
    assert torch.equal(now["fit"].get_state(), old["fit"].get_state())
    assert torch.equal(now["oracle_noise"].get_state(), fresh)
