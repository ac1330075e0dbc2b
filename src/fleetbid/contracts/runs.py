"""The run-folder and sweep-folder formats: file names, column lists, readers and writers.

A training run folder (``fleetbid train --out``, or ``runs/{name}/`` of a sweep)::

    config.json          the run's configuration (``DQNConfig.to_json()``)
    checkpoint.npz       every seed's training state (to resume)
    summary.json         wall time, steps, greedy validation, the exported seed
    policy.json + .npz   the exported policy of the best seed (``fleetbid.core.policy``)
    seed_S/metrics.csv   one row per training episode of seed S: METRIC_COLUMNS
    seed_S/tasks.csv     one row per task of every episode of seed S: TASK_COLUMNS
    seed_S/policy.*      seed S's own exported policy; TensorBoard event files

A sweep folder (``fleetbid sweep --out``)::

    sweep.json                   format and version, the grid, every run's status
    results.parquet | .csv       one row per run × seed × episode: RESULT_COLUMNS
    runs/{A}A{M}T_K{K}_N{N}/     a run folder (above)

Everything here is plain files: the standard library and NumPy, no JAX and no pyarrow (the
dashboard of the fleet service reads run folders too). :data:`EPISODE_METRICS` are the SPEC §4
episode metrics; the simulator's :data:`fleetbid.sim.metrics.METRICS` is this list.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# --------------------------------------------------------------------------- file names

CONFIG = "config.json"
CHECKPOINT = "checkpoint.npz"
SUMMARY = "summary.json"
METRICS_CSV = "metrics.csv"
TASKS_CSV = "tasks.csv"
POLICY_JSON = "policy.json"
POLICY_NPZ = "policy.npz"
SWEEP_FILE = "sweep.json"
RUNS_DIR = "runs"
RESULTS_PARQUET = "results.parquet"
RESULTS_CSV = "results.csv"

#: The ``format`` and ``version`` of ``sweep.json`` (those ``fleetbid sweep`` writes and reads).
SWEEP_FORMAT = "fleetbid-sweep"
SWEEP_VERSION = 1

# --------------------------------------------------------------------------- columns

#: The SPEC §4 metrics of one episode (``fleetbid.sim.metrics.METRICS``, in its order).
EPISODE_METRICS: tuple[str, ...] = (
    "reward",
    "delay_mean",
    "delay_sum",
    "lateness_mean",
    "late_rate",
    "leadtime_mean",
    "leadtime_sum",
    "wait_mean",
    "norm_distance",
    "makespan",
    "completed",
    "steps",
    "truncated",
    "throughput",
    "service_time",
)
#: SPEC §10's metrics of an episode with traffic on (absent with traffic off): steps robots
#: with a target stood still because of traffic, per completed task; conflicts the replay
#: checker found in the episode's moves (always 0).
TRAFFIC_METRICS: tuple[str, ...] = ("wait_steps_mean", "conflicts")
#: ``seed_S/tasks.csv``: one row per task of a finished training episode (report Tables 9–10).
TASK_COLUMNS = (
    "episode",
    "id",
    "start_x",
    "start_y",
    "end_x",
    "end_y",
    "create",
    "deadline",
    "ability",
    "assign",
    "pickup",
    "complete",
    "agent",
    "agent_x",
    "agent_y",
)
#: ``seed_S/metrics.csv``: one row per training episode.
METRIC_COLUMNS = (
    "episode",
    "wall_time_s",
    "epsilon",
    "loss",
    "q_mean",
    "updates",
    "transitions",
    "env_steps",
    *EPISODE_METRICS,
)
GRID_KEYS = ("agents", "tasks", "lookahead", "queue")
#: The first columns of the results table; :data:`METRIC_COLUMNS` follow.
RESULT_KEYS = ("run", "agents", "tasks", "lookahead", "queue", "preset", "seed")
RESULT_COLUMNS: tuple[str, ...] = (*RESULT_KEYS, *METRIC_COLUMNS)
#: Columns of the results table stored as text.
TEXT_COLUMNS = ("run", "preset")
#: Columns of the results table stored as integers (the rest are float64).
INT_COLUMNS = frozenset(
    {"agents", "tasks", "lookahead", "queue", "seed", "episode", "updates", "transitions"}
    | {"env_steps"}
)

# --------------------------------------------------------------------------- paths


def seed_dir(run: Path, seed: int) -> Path:
    """The folder of seed ``seed`` in the run folder ``run``."""
    return run / f"seed_{seed}"


def _seed_order(path: Path) -> tuple[int, int, str]:
    """Seed folders by seed number (``seed_2`` before ``seed_10``), any other name after."""
    name = path.parent.name
    try:
        return (0, int(name.removeprefix("seed_")), name)
    except ValueError:
        return (1, 0, name)


def seed_metrics_files(run: Path) -> list[Path]:
    """Every ``seed_*/metrics.csv`` of the run folder ``run``, by seed number."""
    return sorted(run.glob(f"seed_*/{METRICS_CSV}"), key=_seed_order)


def metrics_file(run: Path) -> Path:
    """The metrics of a run folder: its own ``metrics.csv`` where it has one (a hand-made run),
    else that of its lowest seed (``fleetbid train`` writes ``seed_S/metrics.csv``, one per
    seed); the own path (absent) when there is neither."""
    own = run / METRICS_CSV
    if own.is_file():
        return own
    seeds = seed_metrics_files(run)
    return seeds[0] if seeds else own


def has_policy(folder: Path) -> bool:
    """Whether ``folder`` holds an exported policy (``policy.json`` and ``policy.npz``)."""
    return (folder / POLICY_JSON).is_file() and (folder / POLICY_NPZ).is_file()


# --------------------------------------------------------------------------- CSV


def read_columns(path: Path) -> dict[str, list[str | None]]:
    """A CSV file with a header as ``{column: cells}``, in the header's order; a cell is
    ``None`` where its row is short. Raises ``OSError``, ``UnicodeDecodeError``, ``csv.Error``."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        names = list(reader.fieldnames or [])
    return {c: [r.get(c) for r in rows] for c in names}


def data_rows(path: Path) -> list[list[str]]:
    """The rows after the header of a CSV file, blank lines left out (raises ``OSError``)."""
    with path.open(newline="") as f:
        return [r for r in list(csv.reader(f))[1:] if r]


def episodes_of(path: Path) -> list[int]:
    """The episode numbers (first column) of a ``metrics.csv``; ``[]`` if it cannot be read."""
    try:
        return [int(r[0]) for r in data_rows(path)]
    except (OSError, ValueError, IndexError):
        return []


def number_or_nan(cell: Any) -> float:
    """A cell as a float; ``nan`` where it is empty or not a number."""
    if cell is None or cell == "":
        return math.nan
    try:
        return float(cell)
    except (TypeError, ValueError):
        return math.nan


def number_or_none(cell: str | None) -> float | None:
    """A cell as a finite float; ``None`` where it is empty, not a number or not finite."""
    if cell is None or cell.strip() == "":
        return None
    try:
        x = float(cell)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A header and rows, atomically (a temporary file, then a rename)."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        w.writerows(rows)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- JSON


def write_json(path: Path, obj: Any, allow_nan: bool = True) -> None:
    """``obj`` as indented JSON with a final newline."""
    path.write_text(json.dumps(obj, indent=1, allow_nan=allow_nan) + "\n")


def write_json_atomic(path: Path, obj: Any) -> None:
    """:func:`write_json` through a temporary file and a rename (readers never see half)."""
    tmp = path.with_name(path.name + ".tmp")
    write_json(tmp, obj)
    os.replace(tmp, path)


def read_json_object(path: Path) -> dict[str, Any]:
    """``path`` as a JSON object; ``{}`` where it is missing, unreadable or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


class SweepFileError(Exception):
    """``sweep.json`` cannot be used: ``problem`` is ``unreadable`` (``detail`` says why),
    ``not_sweep`` (not an object) or ``version`` (another ``fmt``/``version``). Each command
    words it for its own flag."""

    def __init__(
        self, path: Path, problem: str, detail: str = "", fmt: Any = None, version: Any = None
    ) -> None:
        super().__init__(f"{path}: {problem} {detail}".rstrip())
        self.path = path
        self.problem = problem
        self.detail = detail
        self.fmt = fmt
        self.version = version


def read_sweep(folder: Path) -> dict[str, Any] | None:
    """``folder/sweep.json``, or ``None`` if there is none; :class:`SweepFileError` if it cannot
    be read or is of another format or version."""
    path = folder / SWEEP_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepFileError(path, "unreadable", str(exc)) from None
    if not isinstance(data, dict):
        raise SweepFileError(path, "not_sweep")
    fmt, version = data.get("format"), data.get("version")
    if fmt != SWEEP_FORMAT or version != SWEEP_VERSION:
        raise SweepFileError(path, "version", fmt=fmt, version=version)
    return data
