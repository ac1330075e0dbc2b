"""``fleetbid train`` and ``sweep`` on a floor layout (SPEC §10): the learner plays the JAX
simulator on the layout, its exported policy bids on travel times in ``evaluate``, and the
CNN (the report's grid encoding) is refused off the grid."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetbid.cli import main
from fleetbid.learn.config import load_config

TINY = ["--agents", "3", "--tasks", "6", "--lookahead", "2", "--episodes", "2"]


def _last_json(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_train_on_a_layout__then_evaluate_the_policy_there(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["train", *TINY, "--layout", "fleetbid-warehouse", "--set", "val_episodes=2"]
    assert main([*argv, "--out", str(out), "--device", "cpu", "--json"]) == 0
    obj = _last_json(capsys)
    assert obj["scenario"] == "fleetbid-warehouse_3A6T_K2_N0"
    assert load_config(out).layout == "fleetbid-warehouse"
    assert json.loads((out / "config.json").read_text())["layout"] == "fleetbid-warehouse"
    lines = (out / "seed_0" / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert "throughput" in header and "service_time" in header and len(lines) == 3
    argv = ["evaluate", "-d", "dqn,hungarian", "--policy", str(out), "--layout"]
    argv += ["fleetbid-warehouse", "--agents", "3", "--tasks", "6", "-K", "2"]
    assert main([*argv, "--episodes", "2", "--seed", "7", "--json"]) == 0
    res = {r["dispatcher"]: r["metrics"] for r in _last_json(capsys)["results"]}
    assert res["dqn"]["completed"] == 6 == res["hungarian"]["completed"]


def test_train_on_a_layout__the_cnn_is_refused_with_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["train", *TINY, "--layout", "fleetbid-warehouse", "--network", "cnn"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--network" in err[0] and "grid:WxH" in err[0], err


def test_train_on_a_broken_layout__exit_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", *TINY, "--layout", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--layout" in err[0] and "no such file" in err[0], err


def test_sweep_on_a_layout__every_run_trains_there(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", "--agents", "2,3", "--tasks", "6", "--lookahead", "1", "--queue", "0"]
    argv += ["--episodes", "2", "--set", "val_episodes=0", "--seeds", "0", "--workers", "1"]
    assert main([*argv, "--layout", "fleetbid-warehouse", "--out", str(out)]) == 0
    runs = sorted(p for p in (out / "runs").iterdir() if p.is_dir())
    assert len(runs) == 2
    for run in runs:
        assert load_config(run).layout == "fleetbid-warehouse"
        header = (run / "seed_0" / "metrics.csv").read_text().splitlines()[0].split(",")
        assert "throughput" in header
    import pyarrow.parquet as pq

    table = pq.read_table(out / "results.parquet").to_pylist()
    assert len(table) == 2 * 2  # 2 runs x 2 episodes
    assert {row["agents"] for row in table} == {2, 3}
