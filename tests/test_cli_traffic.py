"""``fleetbid evaluate --traffic`` and ``fleetbid mapd`` (SPEC §10, traffic on): what a user
reads, and one line with exit status 2 on bad input."""

from __future__ import annotations

import json

import pytest

from fleetbid.cli import main


def last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def test_evaluate_traffic__table_and_json_carry_the_traffic_metrics(capsys):
    args = ["evaluate", "--layout", "grid:6x6", "--traffic", "--agents", "6", "--tasks", "12"]
    args += ["--episodes", "2", "-d", "hungarian,greedy"]
    assert main(args) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "traffic" in text and "conflicts" in text  # the two §10 columns (headers may wrap)
    assert main([*args, "--json"]) == 0
    obj = last_json(capsys.readouterr().out)
    assert obj["scenario"].endswith("_traffic")
    for result in obj["results"]:
        assert result["metrics"]["conflicts"] == 0
        assert result["metrics"]["completed"] == 12
        assert result["metrics"]["wait_steps_mean"] >= 0
        assert result["config"]["traffic"] is True


def test_evaluate_without_traffic__stores_no_traffic_key(capsys):
    assert main(["evaluate", "--episodes", "1", "-d", "fifo", "--json"]) == 0
    obj = last_json(capsys.readouterr().out)  # one dispatcher: its own object
    assert "traffic" not in obj["config"]
    assert "conflicts" not in obj["metrics"] and "wait_steps_mean" not in obj["metrics"]


def test_mapd__json_run(capsys):
    args = ["mapd", "--agents", "12", "--tasks", "30", "--seeds", "2", "-d", "greedy", "--json"]
    assert main(args) == 0
    obj = last_json(capsys.readouterr().out)
    assert obj["completed_all"] and obj["conflicts"] == 0
    assert [r["config"]["seed"] for r in obj["runs"]] == [0, 1]
    assert all(r["config"]["layout"] == "mapd-warehouse" for r in obj["runs"])
    assert obj["service_time_mean"] > 0
    assert set(obj["runs"][0]["plan_ms"]) == {"median", "p99", "max"}


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["evaluate", "--layout", "grid:3x3", "--traffic", "--agents", "10"], "--agents"),
        (["mapd", "--task-frequency", "0"], "--task-frequency"),
        (["mapd", "--agents", "0"], "--agents"),
        (["mapd", "--agents", "700"], "--agents"),
        (["mapd", "-d", "nearest"], "--dispatcher"),
        (["mapd", "--layout", "no-such-floor"], "--layout"),
    ],
)
def test_bad_input__one_line_exit_2(args, flag, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0], err


def test_evaluate_traffic__grid_scenario_is_refused(tmp_path, capsys):
    scenario = {
        "grid": [3, 3],
        "agents": [{"pos": [0, 0], "ability": 0}],
        "tasks": [
            {"id": 0, "start": [0, 1], "end": [2, 2], "create": 0, "deadline": 9, "ability": 0}
        ],
    }
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scenario))
    assert main(["evaluate", "--traffic", "--scenario", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert any("--traffic" in line and "layout scenario" in line for line in err), err
