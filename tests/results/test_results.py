"""The results format shared by every algorithm (torchrl_ramco/results/rows.py)."""

import json
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_ramco.results.episode_log import EpisodeLog
from torchrl_ramco.results.rows import (
    EPISODE_COLUMNS,
    PHASES,
    complete_rows,
    episode_row,
    read_episodes_csv,
    write_episodes_csv,
)
from torchrl_ramco.results.summary import RESULTS_KEYS, phase_returns, results_summary


def _row(k, phase="control", algorithm="ramco", ret=1.0, steps=100, forward=None, **kw):
    # hazard=: the hazard_steps column (None: the env has none).
    return episode_row(
        algorithm=algorithm,
        phase=phase,
        episode=k,
        real_steps_end=steps,
        episode_return=ret,
        wall_s=0.5 * k,
        length=kw.pop("length", 100),
        env=kw.pop("env", "antx"),
        seed=kw.pop("seed", 2),
        iteration=kw.pop("iteration", -1),
        forward_m=forward,
        hazard_steps=kw.pop("hazard", None),
        flip_steps=kw.pop("flips", None),
    )


def _same(a, b):
    # Row lists equal, NaN equal to NaN.
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert list(x) == list(y)
        for key in x:
            if isinstance(x[key], float) and math.isnan(x[key]):
                assert isinstance(y[key], float) and math.isnan(y[key]), key
            else:
                assert x[key] == y[key] and type(x[key]) is type(y[key]), key


def test_write_read_round_trip_is_exact(tmp_path):
    rows = [
        _row(0, "eval", "zero", ret=98.91234567890123, steps=0, forward=0.0),
        _row(1, "warmup", ret=-0.1, steps=100, length=-1),
        _row(2, "control", ret=1 / 3, steps=200, forward=1.2345678901234567, iteration=0),
        _row(3, "update", ret=-1e-300, steps=300, env=None, seed=None, iteration=0, hazard=7),
    ]
    path = write_episodes_csv(rows, tmp_path / "sub" / "episodes.csv")
    assert path.read_text().splitlines()[0] == ",".join(EPISODE_COLUMNS)
    back = read_episodes_csv(path)
    _same(back, rows)
    assert back[3]["env"] is None and back[3]["seed"] is None
    assert math.isnan(back[1]["forward_m"]) and back[1]["length"] == -1
    assert math.isnan(back[0]["hazard_steps"]) and back[3]["hazard_steps"] == 7.0
    # forward 0.0, no hazard and no flips: empty cells
    assert path.read_text().splitlines()[1].endswith(",0.0,,")
    # The file holds no temporary left-over (atomic write).
    assert [p.name for p in path.parent.iterdir()] == ["episodes.csv"]


def test_bad_rows_are_refused(tmp_path):
    with pytest.raises(ValueError, match="phase must be one of 'warmup', 'control'"):
        _row(0, phase="ramco")
    with pytest.raises(ValueError, match="episode_return must be a real number"):
        episode_row(
            algorithm="a", phase="eval", episode=0, real_steps_end=0, episode_return="1", wall_s=0
        )
    with pytest.raises(ValueError, match="length must be an int >= 1"):
        _row(0, length=0)
    with pytest.raises(ValueError, match="env must be None or a non-empty string"):
        _row(0, env="")
    # A hand-made row with a wrong phase or a missing column writes nothing.
    bad = dict(_row(0))
    bad["phase"] = "baseline"
    with pytest.raises(ValueError, match=r"rows\[1\]: phase must be one of"):
        write_episodes_csv([_row(0), bad], tmp_path / "e.csv")
    del bad["forward_m"]
    with pytest.raises(ValueError, match=r"rows\[0\] must have the keys"):
        write_episodes_csv([bad], tmp_path / "e.csv")
    assert not (tmp_path / "e.csv").exists()
    (tmp_path / "old.csv").write_text("algorithm,phase,iteration\nramco,ramco,0\n")
    with pytest.raises(ValueError, match="header must be"):
        read_episodes_csv(tmp_path / "old.csv")


def _two_algorithms():
    # A RAMCO-like run (baselines, warm-up, control) and an MBPO-like one (train, eval).
    ramco = [
        _row(0, "eval", "random", ret=-30.0, steps=0),
        _row(1, "eval", "random", ret=-40.0, steps=0),
        _row(2, "warmup", ret=5.0, steps=100),
        _row(3, "control", ret=90.0, steps=200, iteration=0),
        _row(4, "control", ret=110.0, steps=300, iteration=1),
    ]
    mbpo = [
        _row(0, "train", "mbpo", ret=1.0, steps=100, forward=0.5),
        _row(1, "eval", "mbpo", ret=2.0, steps=100, forward=1.0),
        _row(2, "train", "mbpo", ret=3.0, steps=200, forward=1.5),
        _row(3, "train", "mbpo", ret=5.0, steps=300, forward=2.5),
        _row(4, "train", "mbpo", ret=7.0, steps=400, forward=3.5),
    ]
    a = results_summary(
        ramco,
        algorithm="ramco",
        env="antx",
        seed=2,
        real_steps=310,
        wall_s=9.0,
        details={"iterations": [{"return_mean": 90.0}, {"return_mean": 110.0}]},
    )
    b = results_summary(
        mbpo, algorithm="mbpo", env="antx", seed=2, real_steps=400, wall_s=4.0, details={}
    )
    return a, b


def test_every_algorithm_has_the_same_summary_keys():
    a, b = _two_algorithms()
    assert tuple(a) == tuple(b) == RESULTS_KEYS
    assert set(a["eval"]["random"]) == set(b["eval"]["mbpo"])
    json.dumps(a), json.dumps(b)  # results.json content


def test_summary_records_the_library_versions():
    import importlib.metadata
    import platform

    a, _ = _two_algorithms()
    versions = a["versions"]
    assert versions["python"] == platform.python_version()
    for name in ("torch", "torchrl", "tensordict", "torchrl_ramco"):
        assert versions[name] == importlib.metadata.version(name)
    assert versions["mujoco"] == importlib.metadata.version("mujoco")  # AntX depends on it
    given = {"python": "3.0.0", "torch": None}
    summary = results_summary([_row(0)], algorithm="ramco", env="antx", seed=2, real_steps=100,
                              wall_s=1.0, versions=given)  # fmt: skip
    assert summary["versions"] == given and summary["versions"] is not given


def test_summary_on_rows():
    a, b = _two_algorithms()
    assert (a["episodes"], a["returns"], a["phases"]) == (
        3,
        [5.0, 90.0, 110.0],
        ["warmup", "control", "control"],
    )
    assert a["real_steps_end"] == [100, 200, 300] and a["real_steps"] == 310
    assert a["return_mean_last"] == pytest.approx(205 / 3)
    assert a["final_return"] == 110.0 and math.isnan(a["forward_m_last"])
    assert a["eval"] == {
        "random": {
            "episodes": 2,
            "return_mean": -35.0,
            "return_std": 5.0,
            "returns": [-30.0, -40.0],
            "real_steps_end": [0, 0],
            "forward_m": a["eval"]["random"]["forward_m"],
            "hazard_steps": a["eval"]["random"]["hazard_steps"],
            "flip_steps": a["eval"]["random"]["flip_steps"],
        }
    }
    assert math.isnan(a["eval"]["random"]["hazard_steps"])  # no hazard in these rows
    assert a["details"]["iterations"][1]["return_mean"] == 110.0
    assert phase_returns(a, "control") == [90.0, 110.0]
    # The eval episode is not a training one; the last 3 training episodes: 3, 5, 7.
    assert b["returns"] == [1.0, 3.0, 5.0, 7.0]
    assert b["return_mean_last"] == 5.0 and b["forward_m_last"] == 2.5
    assert b["return_std_last"] == pytest.approx(math.sqrt(8 / 3))
    assert b["eval"]["mbpo"]["returns"] == [2.0] and b["eval"]["mbpo"]["forward_m"] == 1.0
    empty = results_summary([], algorithm="pets", env=None, seed=None, real_steps=0, wall_s=0)
    assert empty["episodes"] == 0 and math.isnan(empty["final_return"])


def test_summary_refuses_rows_of_another_run():
    rows = [_row(0, "control", "ramco")]
    with pytest.raises(ValueError, match=r"rows\[0\]: a control row must have algorithm 'pets'"):
        results_summary(rows, algorithm="pets", env="antx", seed=2, real_steps=1, wall_s=0)
    with pytest.raises(ValueError, match=r"rows\[0\]: env and seed must be 'antx' and 3"):
        results_summary(rows, algorithm="ramco", env="antx", seed=3, real_steps=1, wall_s=0)
    with pytest.raises(ValueError, match="last_k must be an int >= 1"):
        results_summary(
            rows, algorithm="ramco", env="antx", seed=2, real_steps=1, wall_s=0, last_k=0
        )
    with pytest.raises(ValueError, match="phase must be one of 'warmup'"):
        phase_returns({"returns": [], "phases": []}, "eval")


def test_episode_log_reads_rollouts_and_flat_agent_data():
    log = EpisodeLog(algorithm="mbmf", env_name="eidos", seed=0, batch_size=(2,))
    rollouts = TensorDict(
        {("next", "reward"): torch.ones(4, 3, 1), ("next", "done"): torch.zeros(4, 3, 1).bool()},
        batch_size=[4, 3],
    )
    # B = 2: episodes 0, 1 end with the first batched rollout, 2, 3 with the second.
    rows = log.record_rollouts("control", rollouts, real_steps=10, t0=1.0, t1=3.0, iteration=0)
    assert [r["real_steps_end"] for r in rows] == [16, 16, 22, 22]
    assert [r["wall_s"] for r in rows] == [2.0, 2.0, 3.0, 3.0]
    ev = log.record_rollouts("eval", rollouts[:2], real_steps=22, t0=3.0, t1=4.0, algorithm="zero")
    assert [(r["algorithm"], r["real_steps_end"], r["iteration"]) for r in ev] == [
        ("zero", 22, -1),
        ("zero", 22, -1),
    ]
    # Flat data of an unbatched agent: exact lengths; a batched one's are unknown.
    done = torch.tensor([0, 1, 0, 0, 1, 0], dtype=torch.bool).unsqueeze(-1)
    flat = TensorDict({("next", "done"): done}, batch_size=[6])
    single = EpisodeLog(algorithm="ramco")
    rows = single.record_segment("warmup", flat, [1.0, 2.0], start=0, t0=0.0, t1=6.0)
    assert [(r["real_steps_end"], r["length"], r["wall_s"]) for r in rows] == [
        (2, 2, 2.0),
        (5, 3, 5.0),
    ]
    rows = log.record_segment("update", flat, [1.0, 2.0], start=22, t0=0.0, t1=6.0)
    assert [(r["real_steps_end"], r["length"]) for r in rows] == [(24, -1), (27, -1)]
    assert [r["episode"] for r in log.rows] == list(range(8))
    assert {r["phase"] for r in log.rows} <= set(PHASES)


def test_hazard_and_flip_steps_columns_are_last_and_checked():
    assert EPISODE_COLUMNS[-3:] == ("forward_m", "hazard_steps", "flip_steps")
    assert _row(0, flips=torch.tensor(5.0))["flip_steps"] == 5.0 and math.isnan(
        _row(0)["flip_steps"]
    )
    with pytest.raises(ValueError, match="flip_steps must be None, NaN or >= 0"):
        _row(0, flips=-2)
    assert _row(0, hazard=torch.tensor(3.0))["hazard_steps"] == 3.0  # a tensor count is fine
    assert _row(0, hazard=2)["hazard_steps"] == 2.0 and math.isnan(_row(0)["hazard_steps"])
    with pytest.raises(ValueError, match="hazard_steps must be None, NaN or >= 0"):
        _row(0, hazard=-1)
    with pytest.raises(ValueError, match="hazard_steps must be a real number"):
        _row(0, hazard="3")
    rows = [_row(0, "eval", "random", hazard=4, flips=1), _row(1, "eval", "random", hazard=1),
            _row(2, "eval", "zero", hazard=0), _row(3, "control", hazard=2)]  # fmt: skip
    summary = results_summary(rows, algorithm="ramco", env="antx", seed=2, real_steps=100,
                              wall_s=1.0)  # fmt: skip
    assert summary["eval"]["random"]["hazard_steps"] == 2.5
    assert summary["eval"]["zero"]["hazard_steps"] == 0.0
    assert math.isnan(summary["eval"]["random"]["flip_steps"])  # one row has none: NaN mean
    assert math.isnan(summary["eval"]["zero"]["flip_steps"])
    assert tuple(summary) == RESULTS_KEYS  # no new top-level key


def test_files_and_rows_without_hazard_steps_still_read(tmp_path):
    # An episodes.csv written before the hazard_steps column: NaN there, every other cell as is.
    old_header = ",".join(EPISODE_COLUMNS[:-2])
    path = tmp_path / "episodes.csv"
    path.write_text(f"{old_header}\nramco,eidos,0,0,control,100,61.5,100,2.0,0,\n")
    (row,) = read_episodes_csv(path)
    assert tuple(row) == EPISODE_COLUMNS and row["return"] == 61.5 and row["iteration"] == 0
    assert math.isnan(row["hazard_steps"]) and math.isnan(row["forward_m"])
    assert math.isnan(row["flip_steps"])
    # One written before flip_steps only: its hazard cell is kept.
    path.write_text(f"{old_header},hazard_steps\nramco,eidos,0,0,control,100,61.5,100,2.0,0,,3.0\n")
    (row,) = read_episodes_csv(path)
    assert row["hazard_steps"] == 3.0 and math.isnan(row["flip_steps"])
    # Rows of those formats (an older checkpoint's) are completed, written and summarised.
    old = {k: v for k, v in _row(0, forward=1.5).items() if k not in ("hazard_steps", "flip_steps")}
    (new,) = complete_rows([old])
    assert tuple(new) == EPISODE_COLUMNS and math.isnan(new["hazard_steps"])
    assert "hazard_steps" not in old  # a copy: the row given is left as it is
    newer = {k: v for k, v in _row(1, hazard=2).items() if k != "flip_steps"}
    assert complete_rows([newer])[0]["hazard_steps"] == 2.0
    write_episodes_csv([old], tmp_path / "again.csv")
    assert read_episodes_csv(tmp_path / "again.csv")[0]["forward_m"] == 1.5
    summary = results_summary([old], algorithm="ramco", env="antx", seed=2, real_steps=100,
                              wall_s=1.0)  # fmt: skip
    assert summary["returns"] == [1.0]
    # A file with the added columns but another one missing is still refused.
    path.write_text("algorithm,env,seed,episode,phase,real_steps_end,return,length,wall_s,"
                    "hazard_steps\n")  # fmt: skip
    with pytest.raises(ValueError, match="header must be"):
        read_episodes_csv(path)


def test_rows_restored_from_a_checkpoint_compare_equal():
    # Unpickled NaNs are new objects (NaN != NaN); complete_rows makes them math.nan again.
    import pickle

    rows = [_row(0), _row(1, forward=2.0, hazard=3)]
    back = pickle.loads(pickle.dumps(rows))
    assert back[0]["hazard_steps"] is not math.nan and back != rows
    assert complete_rows(back) == rows
