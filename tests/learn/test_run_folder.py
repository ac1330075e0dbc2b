"""The run-folder contract: its metric names are the simulator's, its columns the trainer's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleetbid.contracts import runs
from fleetbid.core.dispatchers import DISPATCHERS
from fleetbid.learn import run_folder
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import METRICS, reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig


def test_run_folder__episode_metrics_are_the_simulators() -> None:
    cfg = EnvConfig(num_agents=2, num_tasks=3)
    sim = ReferenceSim(generate(cfg, 0, 0), cfg.lookahead, cfg.queue, cfg.horizon)
    sim.run(lambda view: DISPATCHERS["greedy"](view, np.random.default_rng(0)))
    assert tuple(reference_metrics(sim)) == runs.EPISODE_METRICS == METRICS
    assert runs.METRIC_COLUMNS[-len(METRICS) :] == METRICS
    assert run_folder.METRIC_COLUMNS is runs.METRIC_COLUMNS


def test_run_folder__metrics_file_of_a_train_folder_is_its_first_seeds(tmp_path: Path) -> None:
    assert runs.metrics_file(tmp_path) == tmp_path / runs.METRICS_CSV  # neither: the own path
    (tmp_path / "seed_3").mkdir()
    runs.write_csv(tmp_path / "seed_3" / runs.METRICS_CSV, ["episode"], [[0], [1]])
    assert runs.metrics_file(tmp_path) == tmp_path / "seed_3" / runs.METRICS_CSV
    assert runs.episodes_of(runs.metrics_file(tmp_path)) == [0, 1]
    runs.write_csv(tmp_path / runs.METRICS_CSV, ["episode"], [[5]])
    assert runs.metrics_file(tmp_path) == tmp_path / runs.METRICS_CSV


def test_run_folder__seed_folders_in_seed_order_not_name_order(tmp_path: Path) -> None:
    for seed in (10, 2, 1):
        (tmp_path / f"seed_{seed}").mkdir()
        runs.write_csv(tmp_path / f"seed_{seed}" / runs.METRICS_CSV, ["episode"], [[seed]])
    assert [p.parent.name for p in runs.seed_metrics_files(tmp_path)] == [
        "seed_1",
        "seed_2",
        "seed_10",
    ]
    (tmp_path / "seed_1" / runs.METRICS_CSV).unlink()
    assert runs.metrics_file(tmp_path) == tmp_path / "seed_2" / runs.METRICS_CSV  # the lowest


def test_run_folder__sweep_file_errors_name_the_problem(tmp_path: Path) -> None:
    assert runs.read_sweep(tmp_path) is None
    for text, problem in (("{", "unreadable"), ("[]", "not_sweep"), ('{"version": 1}', "version")):
        (tmp_path / runs.SWEEP_FILE).write_text(text)
        with pytest.raises(runs.SweepFileError) as err:
            runs.read_sweep(tmp_path)
        assert err.value.problem == problem
    sweep = {"format": runs.SWEEP_FORMAT, "version": runs.SWEEP_VERSION, "runs": []}
    runs.write_json_atomic(tmp_path / runs.SWEEP_FILE, sweep)
    assert runs.read_sweep(tmp_path) == sweep
