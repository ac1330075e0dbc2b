"""The ``fleetbid`` command line (SPEC §8): JSON shape, tables, exit codes, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleetbid.cli import main
from fleetbid.sim.metrics import METRICS

SCENARIO = {
    "grid": [5, 5],
    "agents": [{"pos": [0, 0], "ability": 0}, {"pos": [4, 4], "ability": 2}],
    "tasks": [
        {"id": 7, "start": [1, 0], "end": [3, 0], "create": 0, "deadline": 20, "ability": 0},
        {"id": 3, "start": [4, 3], "end": [4, 0], "create": 2, "deadline": 9, "ability": 2},
    ],
}


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(list(args)) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    return json.loads(last)


def test_evaluate__single_dispatcher_json_has_spec_fields(capsys):
    obj = run_json(
        capsys,
        "evaluate",
        "-d",
        "greedy",
        "--agents",
        "4",
        "--tasks",
        "20",
        "--lookahead",
        "5",
        "--queue",
        "0",
        "--episodes",
        "3",
        "--seed",
        "1",
        "--json",
    )
    assert obj["scenario"] == "4A20T_K5_N0"
    assert obj["dispatcher"] == "greedy"
    assert obj["episodes"] == 3 and obj["seed"] == 1
    assert set(obj["metrics"]) == set(METRICS)
    assert len(obj["per_episode"]) == 3
    assert all(set(ep) == set(METRICS) for ep in obj["per_episode"])
    assert obj["config"]["lookahead"] == 5 and obj["config"]["max_steps"] == 364
    mean_lead = sum(ep["leadtime_mean"] for ep in obj["per_episode"]) / 3
    assert obj["metrics"]["leadtime_mean"] == pytest.approx(mean_lead)


def test_evaluate__several_dispatchers_share_seeds(capsys):
    obj = run_json(
        capsys,
        "evaluate",
        "-d",
        "hungarian,fifo",
        "--episodes",
        "2",
        "--seed",
        "5",
        "--agents",
        "3",
        "--tasks",
        "8",
        "--json",
    )
    assert obj["scenario"] == "3A8T_K5_N0"
    assert [r["dispatcher"] for r in obj["results"]] == ["hungarian", "fifo"]
    for r in obj["results"]:
        assert r["scenario"] == "3A8T_K5_N0" and r["episodes"] == 2 and r["seed"] == 5
        assert set(r["metrics"]) == set(METRICS)
    # Same instances for both: every task completes in both, and loaded distance is common,
    # so completed counts agree per episode.
    a, b = (r["per_episode"] for r in obj["results"])
    assert [e["completed"] for e in a] == [e["completed"] for e in b] == [8.0, 8.0]


def test_evaluate__same_seed_gives_identical_json(capsys):
    args = ["evaluate", "-d", "random", "--episodes", "2", "--seed", "9", "--json"]
    assert run_json(capsys, *args) == run_json(capsys, *args)


def test_evaluate__scenario_file_names_the_run_after_the_file(tmp_path, capsys):
    path = tmp_path / "two_robots.json"
    path.write_text(json.dumps(SCENARIO))
    obj = run_json(
        capsys,
        "evaluate",
        "-d",
        "hungarian",
        "--scenario",
        str(path),
        "--lookahead",
        "2",
        "--episodes",
        "1",
        "--json",
    )
    assert obj["scenario"] == "two_robots.json"
    assert obj["metrics"]["completed"] == 2.0
    assert obj["config"]["num_agents"] == 2


def test_evaluate__table_and_plot_written(tmp_path, capsys):
    plot = tmp_path / "cmp.png"
    save = tmp_path / "cmp.json"
    assert (
        main(
            [
                "evaluate",
                "-d",
                "fifo,greedy",
                "--episodes",
                "2",
                "--plot",
                str(plot),
                "--save",
                str(save),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "fifo" in text and "greedy" in text and "lead time" in text
    assert plot.stat().st_size > 1000
    assert len(json.loads(save.read_text())["results"]) == 2


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["evaluate", "--lookahead", "0"], "--lookahead: K must be >= 1"),
        (["evaluate", "--queue", "-1"], "--queue: N must be >= 0"),
        (["evaluate", "--agents", "0"], "--agents"),
        (["evaluate", "--episodes", "0"], "--episodes"),
        (["evaluate", "-d", "nope"], "unknown dispatcher 'nope'"),
        (["evaluate", "-d", "fifo,fifo"], "listed twice"),
        (["evaluate", "-d", "dqn"], "needs a trained policy"),
        (["evaluate", "--agents", "x"], "--agents"),
        (["evaluate", "--no-such-option"], "No such option"),
        (["evaluate", "--scenario", "/nonexistent/file.json"], "cannot read"),
        (["evaluate", "--seed", "-1"], "--seed"),
        (["evaluate", "--seed", "-1", "--bound-episodes", "2"], "--seed"),
        (["train", "--seed", "-1"], "--seed"),
        (["render", "--seed", "-1"], "--seed"),
        (["bound", "--seed", "-1"], "--seed"),
        (["bound", "--episode", "-1"], "--episode"),
        (["render", "--episode", "-1"], "--episode"),
        (["report", "/nonexistent", "--eval-seed", "-1"], "--eval-seed"),
        (["robot", "--id", "r", "--seed", "-1"], "--seed"),
        (["demo", "--seed", "-1"], "--seed"),
        (["demo", "--vda5050", "-1"], "--vda5050"),
        (["loadtest", "--seed", "-1"], "--seed"),
    ],
)
def test_cli__bad_input_exits_2_with_one_line(args, needle, capsys):
    assert main(args) == 2
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, captured.err
    assert needle in lines[0]
    assert "Traceback" not in captured.err


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda s: s["tasks"][0].update(start=[9, 0]), "tasks[0].start"),
        (lambda s: s["tasks"][1].update(end=[4, 3]), "tasks[1].end"),
        (lambda s: s["tasks"][1].update(id=7), "duplicate id 7"),
        (lambda s: s["tasks"][0].update(create=-1), "negative time"),
        (lambda s: s["tasks"][0].update(deadline=0, create=2), "before create"),
        (lambda s: s["agents"][1].update(ability=0), "no agent has ability 2"),
    ],
)
def test_cli__bad_scenario_exits_2_naming_the_field(tmp_path, capsys, mutate, needle):
    data = json.loads(json.dumps(SCENARIO))
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    assert main(["evaluate", "--scenario", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "bad.json" in err and needle in err


def test_cli__malformed_json_scenario(tmp_path, capsys):
    path = tmp_path / "broken.json"
    path.write_text('{"grid": [5, 5],')
    assert main(["evaluate", "--scenario", str(path)]) == 2
    assert "invalid JSON at line 1" in capsys.readouterr().err


def test_cli__console_script_runs_and_help_works():
    exe = Path(sys.executable).with_name("fleetbid")
    proc = subprocess.run(
        [str(exe), "evaluate", "--help"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0
    assert "--dispatcher" in proc.stdout and "--lookahead" in proc.stdout
    proc = subprocess.run(
        [str(exe), "evaluate", "--lookahead", "0"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "fleetbid: error: --lookahead: K must be >= 1, got 0"


RESEARCH_LIBRARIES = (
    "jax",
    "optax",
    "ray",
    "ortools",
    "matplotlib",
    "pyarrow",
    "gymnasium",
    "pettingzoo",
)


def test_cli__fleet_commands_import_no_research_library() -> None:
    """A robot agent runs where JAX and the research libraries are missing: the fleet commands
    (their help, and serve up to its first bad option) must not import them."""
    code = f"""
import contextlib, io, sys
from fleetbid.cli import main
calls = [["serve", "--help"], ["robot", "--help"], ["token", "--help"],
         ["vda5050-sim", "--help"], ["serve", "--dispatcher", "nope"]]
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    codes = [main(args) for args in calls]
print(codes)
print(",".join(m for m in {RESEARCH_LIBRARIES!r} if m in sys.modules))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    codes, loaded = proc.stdout.splitlines()[-2:]
    assert codes == "[0, 0, 0, 0, 2]"
    assert loaded == "", f"imported {loaded}"


def test_cli__serve_and_demo_share_the_server_options() -> None:
    import typer.main

    from fleetbid.cli import app

    group = typer.main.get_command(app)
    serve, demo = (group.commands[n] for n in ("serve", "demo"))  # type: ignore[attr-defined]
    demo_params = {p.name: p for p in demo.params}
    for p in serve.params:
        q = demo_params[p.name]
        assert (q.opts, q.default, q.help, q.envvar) == (p.opts, p.default, p.help, p.envvar)


def test_bound__json_brackets_the_solver_between_bounds(capsys):
    obj = run_json(
        capsys,
        "bound",
        "--agents",
        "3",
        "--tasks",
        "6",
        "--seed",
        "2",
        "--time-limit",
        "0.5",
        "--json",
    )
    assert obj["scenario"] == "3A6T"
    assert obj["lower"]["travel_lb"] <= obj["upper"]["travel"]
    assert obj["lower"]["objective_lb"] <= obj["upper"]["objective"]


def test_evaluate__bound_episodes_adds_offline_section(capsys):
    obj = run_json(
        capsys,
        "evaluate",
        "-d",
        "hungarian,fifo",
        "--agents",
        "3",
        "--tasks",
        "6",
        "--episodes",
        "3",
        "--bound-episodes",
        "2",
        "--bound-time-limit",
        "0.3",
        "--json",
    )
    off = obj["offline"]
    assert off["episodes"] == 2
    assert off["lower"]["norm_distance"] <= off["upper"]["norm_distance"]
    for name in ("hungarian", "fifo"):
        assert (
            off["lower"]["norm_distance"] <= off["dispatchers_same_episodes"][name]["norm_distance"]
        )


def test_evaluate__scenario_warns_about_the_options_it_overrides(tmp_path, capsys):
    path = tmp_path / "two.json"
    path.write_text(json.dumps(SCENARIO))
    args = ["evaluate", "--scenario", str(path), "-d", "fifo,random", "--episodes", "2"]
    assert main([*args, "--agents", "7", "--load", "0.5", "--json"]) == 0
    err = capsys.readouterr().err.splitlines()
    warnings = [line for line in err if "warning" in line]
    assert len(warnings) == 1, err
    assert "--agents" in warnings[0] and "--load" in warnings[0] and "--tasks" not in warnings[0]
    notes = [line for line in err if "note" in line]
    assert len(notes) == 1 and "fifo" in notes[0] and "random" not in notes[0], err
    assert "--episodes 1 is enough" in notes[0]
    # nothing overridden and one episode: no warning, no note
    assert main(["evaluate", "--scenario", str(path), "-d", "fifo", "--episodes", "1"]) == 0
    err = capsys.readouterr().err
    assert "warning" not in err and "note" not in err


def test_bound__scenario_warns_that_seed_and_episode_are_ignored(tmp_path, capsys):
    path = tmp_path / "two.json"
    path.write_text(json.dumps(SCENARIO))
    args = ["bound", "--scenario", str(path), "--seed", "3", "--time-limit", "1", "--json"]
    assert main(args) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "--seed" in warnings[0] and "--episode" not in warnings[0]
