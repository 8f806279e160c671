import os
import random

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_ramco.trainers import checkpoint as ckpt


def test_save_load_roundtrip_with_tensordict(tmp_path):
    data = TensorDict({"observation": torch.randn(5, 3), ("next", "reward"): torch.ones(5, 1)}, [5])
    path = ckpt.save_checkpoint(tmp_path / "run" / ckpt.CHECKPOINT_NAME, {"step": 7, "data": data})
    state = ckpt.load_checkpoint(path)
    assert state["step"] == 7
    assert (state["data"] == data).all()
    assert ckpt.find_checkpoint(tmp_path / "run") == path
    assert ckpt.find_checkpoint(path) == path


def test_interrupted_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / ckpt.CHECKPOINT_NAME
    ckpt.save_checkpoint(path, {"version": 1})
    real_save = torch.save

    def dying_save(obj, handle):
        real_save({"partial": True}, handle)
        raise KeyboardInterrupt  # the process dies half-way through the new checkpoint

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_checkpoint(path, {"version": 2})
    monkeypatch.undo()
    assert ckpt.load_checkpoint(path) == {"version": 1}
    assert os.listdir(tmp_path) == [ckpt.CHECKPOINT_NAME]  # no temporary file left behind


def test_missing_checkpoint():
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        ckpt.load_checkpoint("/nonexistent/checkpoint.pt")


def test_rng_state_restores_every_stream():
    gens = {"a": torch.Generator().manual_seed(1), "b": torch.Generator().manual_seed(2)}
    state = ckpt.capture_rng_state(gens)

    def draw():
        return (
            torch.rand(3),
            np.random.rand(3),
            random.random(),
            torch.rand(3, generator=gens["a"]),
            torch.rand(3, generator=gens["b"]),
        )

    first = draw()
    ckpt.restore_rng_state(state, gens)
    second = draw()
    for x, y in zip(first, second):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(KeyError, match="'c'"):
        ckpt.restore_rng_state(state, {"c": torch.Generator()})


def test_object_rngs_of_an_env():
    from torchrl_ramco.envs.eidos import EidosEnv

    env = EidosEnv(hidden_dim=8, max_steps=5)
    env.set_seed(3)
    state = ckpt.capture_object_rngs(env)
    assert state  # the env keeps its episode RNG as an attribute
    first = env.rollout(5)["observation"]
    ckpt.restore_object_rngs(env, state)
    assert torch.equal(env.rollout(5)["observation"][0], first[0])
    with pytest.raises(KeyError, match="no generator attribute"):
        ckpt.restore_object_rngs(env, {"_missing": None})


def test_generators_only_capture_leaves_global_rngs_alone():
    gen = torch.Generator().manual_seed(3)
    state = ckpt.capture_rng_state({"g": gen}, include_global=False)
    assert set(state) == {"generators"}
    a = torch.rand(2, generator=gen)
    torch.manual_seed(7)
    expected = torch.rand(3)
    torch.manual_seed(7)
    ckpt.restore_rng_state(state, {"g": gen})
    assert torch.equal(torch.rand(3), expected)  # global stream not rewound
    assert torch.equal(torch.rand(2, generator=gen), a)


def test_a_checkpoint_of_a_class_at_its_old_module_path_loads(tmp_path):
    # Checkpoints written before the results format and the fitting code moved pickled
    # ValidationTable under torchrl_ramco.trainers.world_model_validation.
    import sys
    import types

    from torchrl_ramco.fitting.validation import ValidationTable

    old = "torchrl_ramco.trainers.world_model_validation"
    assert ckpt.MOVED_MODULES[old] == "torchrl_ramco.fitting.validation"
    module = types.ModuleType(old)

    class Old(ValidationTable):
        pass

    Old.__module__, Old.__qualname__, Old.__name__ = old, "ValidationTable", "ValidationTable"
    module.ValidationTable = Old
    sys.modules[old] = module
    try:
        table = Old(horizons=[1], mse_raw=[0.5], mse_normalized=[0.25], num_windows=[3],
                    num_samples=2, observation_dim=4)  # fmt: skip
        path = ckpt.save_checkpoint(tmp_path / "old.pt", {"validation": table})
    finally:
        del sys.modules[old]
    loaded = ckpt.load_checkpoint(path)["validation"]
    assert type(loaded) is ValidationTable and loaded.mse_raw == [0.5]
