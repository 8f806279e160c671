"""torchrl_ramco._checks: the argument error every constructor raises, and how recipes map it."""

import pickle

import pytest
from omegaconf import OmegaConf

from torchrl_ramco._checks import ArgumentError, check_int, check_optional_float
from torchrl_ramco.trainers.context import SettingsError, checked
from torchrl_ramco_recipes import utils


def test_argument_error_carries_the_name_and_the_rest():
    with pytest.raises(ArgumentError) as err:
        check_int("num_candidates", 0, minimum=1)
    assert isinstance(err.value, ValueError)
    assert (err.value.name, err.value.detail) == ("num_candidates", " must be an int >= 1, got 0")
    assert str(err.value) == "num_candidates must be an int >= 1, got 0"
    copy = pickle.loads(pickle.dumps(err.value))  # crosses launcher processes
    assert (type(copy), copy.name, copy.detail) == (ArgumentError, err.value.name, err.value.detail)


def test_optional_check_keeps_the_name():
    with pytest.raises(ArgumentError) as err:
        check_optional_float("reward_snr_db", float("inf"))
    assert err.value.name == "reward_snr_db"
    assert err.value.detail == " must be None or a float (finite), got inf"


def test_checked_names_the_field_of_an_entry():
    with pytest.raises(SettingsError) as err:
        checked("schedule", lambda f, v: check_int(f + "[1] (max)", v, minimum=2), 1)
    assert (err.value.field, str(err.value)) == (
        "schedule",
        "schedule[1] (max) must be an int >= 2, got 1",
    )
    with pytest.raises(SettingsError, match=r"^total: plain$"):
        checked("total", lambda f, v: (_ for _ in ()).throw(ValueError("plain")), 1)


def _raises(err):
    def factory(cfg):
        raise err

    return factory


def test_build_maps_by_the_argument_name_not_the_message():
    cfg = OmegaConf.create({"horizon": 0, "width": 1})
    with pytest.raises(utils.ConfigError, match=r"^invalid configuration: planner\.horizon must"):
        utils.build("planner", _raises(ArgumentError("horizon", " must be >= 1")), cfg)
    # a message that merely starts with a key is not parsed: it reads with its section
    with pytest.raises(utils.ConfigError, match=r"^invalid configuration: planner: width is odd$"):
        utils.build("planner", _raises(ValueError("width is odd")), cfg)
    # an argument that is not a key of the section reads with its section too
    with pytest.raises(utils.ConfigError, match=r"^invalid configuration: planner: depth must"):
        utils.build("planner", _raises(ArgumentError("depth", " must be >= 1")), cfg)
    with pytest.raises(utils.ConfigError, match=r"^invalid configuration: env\.name must"):
        utils.build(
            "planner", _raises(ArgumentError("name", " must be")), cfg, keys={"name": "env.name"}
        )
