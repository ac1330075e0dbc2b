"""``fleetbid train`` and ``fleetbid evaluate --dispatcher dqn --policy`` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetbid.cli import main

TINY = ["--agents", "3", "--tasks", "8", "--lookahead", "2", "--episodes", "4"]


def _last_json(capsys: pytest.CaptureFixture[str]) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", *TINY, "--seeds", "0,1", "--out", str(out), "--device", "cpu"]) == 0
    return out


def test_train__json_and_files(trained: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = trained.parent / "again"
    assert main(["train", *TINY, "--out", str(out), "--json"]) == 0
    obj = _last_json(capsys)
    assert obj["scenario"] == "3A8T_K2_N0" and obj["dispatcher"] == "dqn"
    assert obj["episodes"] == 4 and obj["seed"] == 0 and obj["preset"] == "report"
    assert set(obj["metrics"]) >= {"leadtime_mean", "late_rate", "norm_distance"}
    for name in ("config.json", "checkpoint.npz", "policy.json", "policy.npz", "summary.json"):
        assert (out / name).is_file()
    assert (trained / "seed_1" / "metrics.csv").is_file()


def test_evaluate__dqn_side_by_side_with_classical(
    trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["evaluate", "-d", "dqn,greedy", "--policy", str(trained), "--agents", "3"]
    argv += ["--tasks", "8", "-K", "2", "--episodes", "3", "--seed", "1000", "--json"]
    assert main(argv) == 0
    obj = _last_json(capsys)
    names = [r["dispatcher"] for r in obj["results"]]
    assert names == ["dqn", "greedy"]
    assert obj["results"][0]["metrics"]["completed"] == 8


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--preset", "best"], "--preset: unknown preset 'best'"),
        (["train", "--device", "tpu"], "--device: unknown device 'tpu'"),
        (["train", "--lookahead", "0"], "--lookahead"),
        (["train", "--agents", "0"], "--agents"),
        (["train", "--queue", "-1"], "--queue"),
        (["train", "--agents", "101"], "--agents: A must lie in 1..100"),
        (["train", "--seeds", "a,b"], "--seeds"),
        (["evaluate", "-d", "dqn"], "needs a trained policy: --policy"),
    ],
)
def test_train__bad_input_exits_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_evaluate__policy_of_another_k_or_version_exits_2(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["evaluate", "--policy", str(trained), "-K", "5", "--episodes", "1"]) == 2
    assert "trained for K=2, not K=5" in capsys.readouterr().err
    other = tmp_path / "v2"
    other.mkdir()
    meta = json.loads((trained / "policy.json").read_text())
    (other / "policy.json").write_text(json.dumps({**meta, "version": 2}))
    (other / "policy.npz").write_bytes((trained / "policy.npz").read_bytes())
    assert main(["evaluate", "--policy", str(other), "-K", "2", "--episodes", "1"]) == 2
    assert "policy version 2" in capsys.readouterr().err


def test_train__resume_refuses_a_corrupt_checkpoint(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text((trained / "config.json").read_text())
    (run / "checkpoint.npz").write_bytes((trained / "checkpoint.npz").read_bytes()[:100])
    assert main(["train", "--resume", str(run), "--episodes", "6"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt" in err[0]
    assert main(["train", "--resume", str(tmp_path / "none")]) == 2
    assert "config.json is missing" in capsys.readouterr().err


def test_train__ctrl_c_leaves_a_resumable_checkpoint(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    argv = [*TINY[:-1], "100000", "--set", "chunk=2", "--out", str(out), "--device", "cpu"]
    code = "import sys; from fleetbid.cli import entry; sys.argv[0] = 'fleetbid'; entry()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "train", *argv], stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.npz").is_file() and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert f"fleetbid train --resume {out}" in err
    from fleetbid.learn.config import load_config
    from fleetbid.learn.run_folder import load_checkpoint
    from fleetbid.learn.trainer import abstract_states

    cfg = load_config(out)
    done = int(load_checkpoint(out / "checkpoint.npz", abstract_states(cfg)).episode[0])
    assert done >= 2 and done % 2 == 0


def test_train__tensorboard_itself_reads_the_event_files(tmp_path: Path) -> None:
    """The event files of ``fleetbid train`` as TensorBoard reads them: its EventAccumulator
    finds every tag once per episode trained (learning from the first episode on, so the losses
    too), and ``tensorboard`` (what ``train`` tells users to run) is installed and lists them."""
    import csv
    import subprocess
    import sys

    from tensorboard.backend.event_processing import event_accumulator as ea

    from fleetbid.contracts.runs import EPISODE_METRICS

    out = tmp_path / "run"
    argv = ["train", *TINY, "--seeds", "0,1", "--out", str(out), "--device", "cpu"]
    argv += ["--set", "learning_starts=4", "--set", "batch_size=4", "--set", "val_episodes=0"]
    assert main(argv) == 0
    tags = {f"charts/{m}" for m in EPISODE_METRICS} | {
        "charts/epsilon",
        "charts/wall_time_s",
        "charts/env_steps",
        "charts/transitions",
        "losses/td_loss",
        "losses/q_values",
    }
    for seed in (0, 1):
        folder = out / f"seed_{seed}"
        assert len(list(folder.glob("events.out.tfevents.*"))) == 1
        acc = ea.EventAccumulator(str(folder), size_guidance={ea.SCALARS: 0})
        acc.Reload()
        assert set(acc.Tags()[ea.SCALARS]) == tags
        for tag in tags:
            assert [e.step for e in acc.Scalars(tag)] == [0, 1, 2, 3], tag
        with (folder / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        for tag, column in (("charts/epsilon", "epsilon"), ("losses/td_loss", "loss")):
            got = [e.value for e in acc.Scalars(tag)]
            assert got == pytest.approx([float(r[column]) for r in rows], rel=1e-6), tag
        completed = [e.value for e in acc.Scalars("charts/completed")]
        assert completed == [float(r["completed"]) for r in rows]
    viewer = Path(sys.executable).with_name("tensorboard")
    assert viewer.is_file(), "tensorboard (the viewer) is not installed with fleetbid[learn]"
    shown = subprocess.run(
        [str(viewer), "--inspect", "--logdir", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert shown.returncode == 0, shown.stderr
    assert "charts/reward" in shown.stdout and "losses/q_values" in shown.stdout
