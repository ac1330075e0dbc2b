"""``fleetbid sweep`` on the local backend: grid, run folders, results table, resume, bad input."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from fleetbid.cli import main
from fleetbid.contracts.runs import CHECKPOINT, METRIC_COLUMNS, SUMMARY
from fleetbid.experiments import sweep
from fleetbid.experiments.grid import REPORT_GRID, Grid, Plan, load_grid, make_grid
from fleetbid.experiments.results import same_results
from fleetbid.learn.config import DQNConfig, load_config, make_config
from fleetbid.learn.runner import ChunkReport, run_group, run_training

# 2 × 1 × 2 × 1 = 4 tiny runs; 4 episodes in chunks of 2 (so that a run can stop half way),
# no validation: a few seconds per run
TINY = ["--agents", "2,3", "--tasks", "6", "--lookahead", "1,2", "--queue", "1"]
TINY += ["--episodes", "4", "--set", "chunk=2", "--set", "val_episodes=0", "--seeds", "0"]
NAMES = [f"{a}A6T_K{k}_N1" for a in (2, 3) for k in (1, 2)]


def _sweep(out: Path, *extra: str) -> int:
    return main(["sweep", *TINY, "--out", str(out), *extra])


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "s"
    assert _sweep(out, "--workers", "2") == 0
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------- the grid


def test_grid__report_grid_is_the_reports_120_runs() -> None:
    runs = REPORT_GRID.runs()
    assert len(runs) == 120 and len({r.name for r in runs}) == 120
    assert runs[0].name == "4A20T_K1_N0" and runs[-1].name == "20A1000T_K20_N4"
    plan = Plan(REPORT_GRID, "report", (0,), None, {}, Path("x"))
    episodes = {spec.name: cfg.episodes for spec, cfg in plan.configs()}
    assert episodes["4A20T_K5_N0"] == 1000 and episodes["10A1000T_K20_N4"] == 50
    assert set(episodes.values()) == {1000, 50}


def test_plan__one_seed_runs_skip_the_trainers_validation_unless_set() -> None:
    one = Plan(REPORT_GRID, "report", (0,), None, {}, Path("x")).configs()
    assert {cfg.val_episodes for _, cfg in one} == {0}
    two = Plan(REPORT_GRID, "report", (0, 1), None, {}, Path("x")).configs()
    assert {cfg.val_episodes for _, cfg in two} == {DQNConfig().val_episodes}
    asked = Plan(REPORT_GRID, "report", (0,), None, {"val_episodes": 4}, Path("x"))
    assert {cfg.val_episodes for _, cfg in asked.configs()} == {4}


def test_worker__xla_on_one_thread_keeping_the_users_flags() -> None:
    from fleetbid.experiments.worker import xla_flags

    assert xla_flags("") == "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    mine = "--xla_cpu_multi_thread_eigen=true --xla_dump_to=/tmp/d"
    assert xla_flags(mine).split() == [*mine.split(), "intra_op_parallelism_threads=1"]


def test_sweep__workers_end_with_a_killed_sweep(tmp_path: Path) -> None:
    """SIGKILL of the sweep process alone (not its group): its workers do not train on."""
    out = tmp_path / "orphans"
    args = ["sweep", "--agents", "2,3", "--tasks", "6", "--lookahead", "2", "--episodes", "400"]
    args += ["--set", "chunk=2", "--set", "val_episodes=0", "--out", str(out)]
    exe = str(Path(sys.executable).with_name("fleetbid"))
    proc = subprocess.Popen([exe, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = out / "runs" / "2A6T_K2_N0" / "seed_0" / "metrics.csv"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (metrics.is_file() and _rows(metrics)):
            time.sleep(0.1)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        children = [
            int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        ]
        assert children, "the sweep has no worker processes"
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 20
    alive = children
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if Path(f"/proc/{p}").exists() and _not_zombie(p)]
        time.sleep(0.1)
    assert not alive, f"worker processes {alive} outlived the killed sweep"


def _not_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][0] != "Z"
    except OSError:
        return False


def test_grid__file_and_list_flags(tmp_path: Path) -> None:
    yml = tmp_path / "g.yaml"
    yml.write_text("agents: [4, 10]\ntasks: 20\nlookahead: [1, 5]\n")
    grid = make_grid(str(yml), {"queue": "0,2", "agents": None})
    assert grid == Grid((4, 10), (20,), (1, 5), (0, 2))
    assert [r.name for r in grid.runs()][:3] == ["4A20T_K1_N0", "4A20T_K1_N2", "4A20T_K5_N0"]
    js = tmp_path / "g.json"
    js.write_text(json.dumps({"queue": [3]}))
    assert load_grid(str(js)) == Grid((4,), (20,), (5,), (3,))
    assert make_grid("report", {"agents": "4", "tasks": "20"}).runs()[0].name == ("4A20T_K1_N0")
    assert len(make_grid("report", {"agents": "4"}).runs()) == 40


# --------------------------------------------------------------------------- end to end


def test_sweep__run_folders_and_sweep_json(swept: Path) -> None:
    meta = json.loads((swept / "sweep.json").read_text())
    assert meta["format"] == "fleetbid-sweep" and meta["version"] == 1
    assert meta["grid"] == {"agents": [2, 3], "tasks": [6], "lookahead": [1, 2], "queue": [1]}
    assert meta["preset"] == "report" and meta["seeds"] == [0] and meta["backend"] == "local"
    assert meta["started"] and meta["finished"] and meta["fleetbid_version"]
    assert [r["name"] for r in meta["runs"]] == NAMES
    assert all(r["status"] == "done" and r["error"] is None for r in meta["runs"])
    for name in NAMES:
        run = swept / "runs" / name
        for f in ("config.json", "checkpoint.npz", "policy.json", "policy.npz", "summary.json"):
            assert (run / f).is_file(), (name, f)
        for f in ("metrics.csv", "tasks.csv", "policy.json"):
            assert (run / "seed_0" / f).is_file()
        assert list((run / "seed_0").glob("events.out.tfevents.*"))
        cfg = json.loads((run / "config.json").read_text())
        a, rest = name.split("A", 1)
        assert (cfg["agents"], cfg["tasks"], cfg["episodes"], cfg["chunk"]) == (int(a), 6, 4, 2)
        assert name.endswith(f"K{cfg['lookahead']}_N{cfg['queue']}") and rest


def test_sweep__results_table_is_every_run_seed_episode(swept: Path) -> None:
    table = pq.read_table(swept / "results.parquet")
    columns = ["run", "agents", "tasks", "lookahead", "queue", "preset", "seed"]
    assert table.column_names == [*columns, *METRIC_COLUMNS]
    assert table.num_rows == 4 * 1 * 4
    data = table.to_pydict()
    assert data["run"] == [n for n in NAMES for _ in range(4)]
    assert data["episode"] == [0, 1, 2, 3] * 4
    assert set(data["preset"]) == {"report"} and set(data["seed"]) == {0}
    assert data["lookahead"][:8] == [1] * 4 + [2] * 4 and set(data["queue"]) == {1}
    # the table holds exactly what each run's metrics.csv says
    per_run = _rows(swept / "runs" / "3A6T_K2_N1" / "seed_0" / "metrics.csv")
    i = NAMES.index("3A6T_K2_N1") * 4
    for e, rec in enumerate(per_run):
        for col in ("reward", "leadtime_mean", "epsilon", "env_steps", "completed"):
            assert data[col][i + e] == pytest.approx(float(rec[col]), nan_ok=True), col
    csv_rows = _rows(swept / "results.csv")
    assert list(csv_rows[0]) == table.column_names and len(csv_rows) == 16
    assert float(csv_rows[5]["reward"]) == data["reward"][5]


def test_sweep__resume_skips_finished_continues_partial_reports_crash(
    swept: Path, tmp_path: Path
) -> None:
    out = tmp_path / "s"
    shutil.copytree(swept, out)
    before = pq.read_table(swept / "results.parquet")
    # a run stopped after its first chunk of 2 episodes (what Ctrl-C or a kill leaves)
    partial = out / "runs" / "2A6T_K2_N1"
    cfg = load_config(partial)
    shutil.rmtree(partial)

    def stop(report: ChunkReport) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, partial, on_chunk=stop, log=lambda _m: None)
    assert len(_rows(partial / "seed_0" / "metrics.csv")) == 2
    # a run that crashes: its folder cannot be created
    broken = out / "runs" / "3A6T_K1_N1"
    shutil.rmtree(broken)
    broken.write_text("not a folder")
    finished = [n for n in NAMES if n not in ("2A6T_K2_N1", "3A6T_K1_N1")]
    mtimes = {n: (out / "runs" / n / "policy.npz").stat().st_mtime_ns for n in finished}

    assert _sweep(out) == 1  # one run failed: internal failure, after all the others

    meta = json.loads((out / "sweep.json").read_text())
    runs = {r["name"]: r for r in meta["runs"]}
    assert runs["2A6T_K2_N1"]["status"] == "done" and runs["2A6T_K2_N1"]["resumed_from"] == 2
    assert runs["3A6T_K1_N1"]["status"] == "failed"
    assert "3A6T_K1_N1" in runs["3A6T_K1_N1"]["error"]
    assert {n for n, r in runs.items() if r["skipped"]} == set(finished)
    for n, t in mtimes.items():  # finished runs were not trained again
        assert (out / "runs" / n / "policy.npz").stat().st_mtime_ns == t
    after = pq.read_table(out / "results.parquet")
    assert after.num_rows == 12 and "3A6T_K1_N1" not in set(after.column("run").to_pylist())
    # the resumed run continued exactly as the uninterrupted one
    keep = [r != "3A6T_K1_N1" for r in before.column("run").to_pylist()]
    assert same_results(after, before.filter(keep))


def test_sweep__killed_sweep_continues_where_it_stopped(tmp_path: Path) -> None:
    out = tmp_path / "k"
    args = ["sweep", "--agents", "2", "--tasks", "6", "--lookahead", "2", "--episodes", "400"]
    args += ["--set", "chunk=2", "--set", "val_episodes=0", "--out", str(out)]
    metrics = out / "runs" / "2A6T_K2_N0" / "seed_0" / "metrics.csv"
    exe = str(Path(sys.executable).with_name("fleetbid"))
    proc = subprocess.Popen(
        [exe, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if metrics.is_file() and len(_rows(metrics)) >= 4:
                break
            time.sleep(0.1)
        assert proc.poll() is None, "the sweep ended before it could be killed"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker processes
        proc.wait()
    assert json.loads((out / "sweep.json").read_text())["finished"] is None
    assert main(args) == 0
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["runs"][0]["status"] == "done" and meta["runs"][0]["resumed_from"] >= 2
    assert [int(r["episode"]) for r in _rows(metrics)] == list(range(400))


# --------------------------------------------------------------------------- merged runs

# runs that differ only in N: one group of 3 runs × 2 seeds, 4 episodes in chunks of 2
MERGED = ["--agents", "2", "--tasks", "6", "--lookahead", "2", "--queue", "0,1,2"]
MERGED += ["--episodes", "4", "--set", "chunk=2", "--set", "val_episodes=0", "--seeds", "0,1"]
MERGED_NAMES = [f"2A6T_K2_N{n}" for n in (0, 1, 2)]


@pytest.fixture(scope="module")
def merged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("merged") / "m"
    assert main(["sweep", *MERGED, "--out", str(out)]) == 0
    return out


def _same_run_files(a: Path, b: Path, seeds: tuple[int, ...]) -> None:
    """Every seed's metrics (but the wall times) and tasks, and the policies, bit for bit."""
    for s in seeds:
        ra, rb = _rows(a / f"seed_{s}" / "metrics.csv"), _rows(b / f"seed_{s}" / "metrics.csv")
        assert len(ra) == len(rb) > 0
        for x, y in zip(ra, rb, strict=True):
            assert {k: v for k, v in x.items() if k != "wall_time_s"} == {
                k: v for k, v in y.items() if k != "wall_time_s"
            }
        assert (a / f"seed_{s}" / "tasks.csv").read_text() == (
            b / f"seed_{s}" / "tasks.csv"
        ).read_text()
    for name in ("policy.npz", *(f"seed_{s}/policy.npz" for s in seeds)):
        with np.load(a / name) as x, np.load(b / name) as y:
            assert sorted(x.files) == sorted(y.files)
            assert all(np.array_equal(x[k], y[k]) for k in x.files), name


def test_sweep__runs_differing_in_n_share_a_program_and_equal_each_run_alone(
    merged: Path, tmp_path: Path
) -> None:
    meta = json.loads((merged / "sweep.json").read_text())
    assert meta["merge"] is True
    assert [(r["name"], r["status"], r["group"]) for r in meta["runs"]] == [
        (n, "done", "2A6T_K2_N[0,1,2]") for n in MERGED_NAMES
    ]
    for name in MERGED_NAMES:
        summary = json.loads((merged / "runs" / name / SUMMARY).read_text())
        assert summary["trained_with"] == MERGED_NAMES and summary["batched"] is True
    # each run trained alone (the batched program of its own seeds) gives the same, bit for bit
    for name in ("2A6T_K2_N0", "2A6T_K2_N2"):
        cfg = load_config(merged / "runs" / name)
        alone = tmp_path / name
        run_group([cfg], [alone], log=lambda _m: None, batched=True)
        _same_run_files(merged / "runs" / name, alone, cfg.seeds)
    # the runs really differ (N is each run's own, not the group's largest)
    results = pq.read_table(merged / "results.parquet")
    assert results.num_rows == 3 * 2 * 4
    assert sorted(set(results.column("queue").to_pylist())) == [0, 1, 2]


def test_sweep__no_merge_trains_each_run_in_its_own_program(tmp_path: Path) -> None:
    out = tmp_path / "n"
    assert main(["sweep", *MERGED, "--no-merge", "--out", str(out)]) == 0
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["merge"] is False
    assert [(r["status"], r["group"]) for r in meta["runs"]] == [("done", None)] * 3
    summary = json.loads((out / "runs" / "2A6T_K2_N1" / SUMMARY).read_text())
    assert summary["trained_with"] == ["2A6T_K2_N1"]


def test_sweep__interrupted_group_resumes_as_the_straight_one(merged: Path, tmp_path: Path) -> None:
    out = tmp_path / "r"
    cfgs = [load_config(merged / "runs" / n) for n in MERGED_NAMES]
    folders = [out / "runs" / n for n in MERGED_NAMES]

    def stop(report: ChunkReport) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):  # Ctrl-C after the group's first chunk
        run_group(cfgs, folders, on_chunk=stop, log=lambda _m: None, batched=True)
    for f in folders:
        assert len(_rows(f / "seed_1" / "metrics.csv")) == 2 and (f / CHECKPOINT).is_file()
    assert main(["sweep", *MERGED, "--out", str(out)]) == 0
    meta = json.loads((out / "sweep.json").read_text())
    assert [(r["status"], r["resumed_from"]) for r in meta["runs"]] == [("done", 2)] * 3
    assert same_results(
        pq.read_table(out / "results.parquet"), pq.read_table(merged / "results.parquet")
    )


def test_group_tasks__runs_differing_only_in_n_become_one_task_longest_first() -> None:
    def task(
        name: str, queue: int, cost: float, episodes: int = 10, k: int = 5
    ) -> tuple[dict[str, Any], float]:
        cfg = make_config("report", lookahead=k, queue=queue, episodes=episodes)
        return {"name": name, "config": cfg.to_json(), "out": name, "resume": False}, cost

    made = [
        task("4A20T_K5_N2", 2, 1.0),
        task("4A20T_K5_N0", 0, 1.0),
        task("4A20T_K1_N0", 0, 0.5, k=1),
    ]
    made += [task("4A20T_K5_N1", 1, 5.0, episodes=11)]  # other episodes: another program
    tasks = [{**t, "device": "cpu", "cost": c} for t, c in made]
    grouped = sweep.group_tasks(tasks)
    assert [t["name"] for t in grouped] == ["4A20T_K5_N1", "4A20T_K5_N[0,2]", "4A20T_K1_N0"]
    assert [m["name"] for m in grouped[1]["members"]] == ["4A20T_K5_N0", "4A20T_K5_N2"]
    assert grouped[1]["cost"] == 2.0 and grouped[1]["device"] == "cpu"
    # a run alone is trained in the batched program all the same
    assert grouped[0]["batched"] is True and grouped[2]["batched"] is True


def test_run_group__refuses_runs_that_differ_in_more_than_n(tmp_path: Path) -> None:
    a = make_config("report", agents=2, tasks=6, lookahead=2, queue=0, episodes=2)
    b = make_config("report", agents=2, tasks=6, lookahead=1, queue=1, episodes=2)
    with pytest.raises(ValueError, match="differ only in N"):
        run_group([a, b], [tmp_path / "a", tmp_path / "b"], log=lambda _m: None)


# --------------------------------------------------------------------------- bad input


def _dead_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"  # closed when the block ends: nothing answers


@pytest.mark.parametrize(
    "grid_text, suffix, message",
    [
        ("agents: [4]\nrobots: [3]\n", ".yaml", "unknown grid key 'robots'"),
        ("{}", ".json", "empty grid"),
        ("agents: []\n", ".yml", "empty grid: agents has no values"),
        ("agents: [4, x]\n", ".yaml", "agents: expected an integer"),
        ("agents: [4\n", ".yaml", "not valid YAML"),
    ],
)
def test_sweep__bad_grid_file_exits_2_naming_key_and_file(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    grid_text: str,
    suffix: str,
    message: str,
) -> None:
    grid = tmp_path / f"grid{suffix}"
    grid.write_text(grid_text)
    assert main(["sweep", "--grid", str(grid), "--out", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(grid) in lines[0], lines
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--grid", "paper"], "--grid: expected 'report' or a .yaml/.json file"),
        (["--grid", "missing.yaml"], "missing.yaml: no such file"),
        (["--agents", ""], "--agents: empty grid"),
        (["--lookahead", "1,a"], "--lookahead: expected a comma list"),
        (["--agents", "0"], "run 0A20T_K5_N0: agents"),
        (["--backend", "slurm"], "--backend: unknown backend 'slurm'"),
        (["--set", "agents=3"], "--set: agents is set by the sweep's own flags"),
        (["--preset", "best"], "--preset: unknown preset 'best'"),
        (["--seeds", "x"], "--seeds"),
    ],
)
def test_sweep__bad_flags_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert main(["sweep", *argv, "--out", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


def test_sweep__results_of_another_version_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "old"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"format": "fleetbid-sweep", "version": 0}))
    assert main(["sweep", "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "version 0" in lines[0] and "version 1" in lines[0], lines


def test_sweep__run_of_another_configuration_exit_2(
    swept: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    shutil.copytree(swept, out)
    argv = ["sweep", *TINY, "--out", str(out), "--set", "gamma=0.9"]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "another configuration: gamma=0.99 (now 0.9)" in lines[0], lines


def test_sweep__ray_address_that_does_not_answer_exits_2_quickly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    address = _dead_address()
    t0 = time.monotonic()
    argv = ["sweep", "--backend", "ray", "--address", address, "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert time.monotonic() - t0 < 15
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"--address: no Ray cluster answers at {address}" in lines[0]
