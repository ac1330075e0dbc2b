"""The results of a sweep as the report reads them, and the report's smoothing (Eq. 13).

:func:`load_results` reads the results table (``results.parquet`` with pyarrow, else
``results.csv``) or, without one, every run folder's ``config.json`` and ``seed_*/metrics.csv``;
the formats are :mod:`fleetbid.contracts.runs`. The smoothing rules are those of
:mod:`fleetbid.experiments.report`'s docstring.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import (
    CONFIG,
    METRIC_COLUMNS,
    RESULT_COLUMNS,
    RESULT_KEYS,
    RESULTS_CSV,
    RESULTS_PARQUET,
    RUNS_DIR,
    SWEEP_FORMAT,
    SWEEP_VERSION,
    TEXT_COLUMNS,
    SweepFileError,
    number_or_nan,
    read_columns,
    seed_metrics_files,
)
from fleetbid.contracts.runs import read_sweep as read_sweep_file
from fleetbid.learn.curves import ema as ema_list

#: The ``format`` and ``version`` of sweep.json this report reads (those ``fleetbid sweep`` writes).
SWEEP_FORMAT = SWEEP_FORMAT
SWEEP_VERSION = SWEEP_VERSION
ID_COLUMNS = RESULT_KEYS

FloatArray = npt.NDArray[np.float64]


# ----------------------------------------------------------------------------- smoothing


def check_alpha(alpha: float) -> float:
    if not (0.0 < alpha <= 1.0) or math.isnan(alpha):
        raise ConfigError("--alpha", f"must lie in (0, 1], got {alpha}")
    return float(alpha)


def ema(values: Sequence[float] | FloatArray, alpha: float) -> FloatArray:
    """Report Eq. 13 over ``values`` in order (NaNs skipped, see the module docstring)."""
    return np.asarray(ema_list([float(v) for v in values], check_alpha(alpha)), dtype=np.float64)


def seed_band(values: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean over seeds (rows) and the Student-t 95% half width; NaN where fewer than 2 seeds."""
    finite = ~np.isnan(values)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.where(finite, values, 0.0).sum(axis=0)
        mean = np.where(n > 0, total / np.maximum(n, 1), np.nan)
        dev = np.where(finite, values - mean, 0.0)
        sd = np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1))
        t = stats.t.ppf(0.975, np.maximum(n - 1, 1))
        half = np.where(n >= 2, t * sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return mean.astype(np.float64), half.astype(np.float64)


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class RunData:
    """One run's per-episode metrics: ``values[m]`` is ``(seeds, episodes)``, NaN where absent."""

    run: str
    agents: int
    tasks: int
    lookahead: int
    queue: int
    preset: str
    seeds: tuple[int, ...]
    episodes: FloatArray
    values: dict[str, FloatArray] = field(repr=False)


@dataclass(frozen=True)
class Results:
    runs_dir: Path
    source: str
    runs: list[RunData]
    failed: dict[str, str] = field(default_factory=dict)  # sweep.json: run → status and error

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({s for r in self.runs for s in r.seeds}))


def _read_table(path: Path) -> dict[str, list[Any]]:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            return dict(pq.read_table(path).to_pydict())
        except Exception as exc:  # arrow's errors for a truncated or foreign file
            raise ConfigError(str(path), f"cannot read ({exc})") from None
    try:
        return dict(read_columns(path))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(str(path), f"cannot read ({exc})") from None


def read_sweep(runs_dir: Path) -> dict[str, Any]:
    """``sweep.json`` (``{}`` if absent); another format or version raises ``ConfigError``."""
    try:
        return read_sweep_file(runs_dir) or {}
    except SweepFileError as exc:
        where = str(exc.path)
        if exc.problem == "unreadable":
            raise ConfigError(where, f"cannot read ({exc.detail})") from None
        if exc.problem == "not_sweep":
            raise ConfigError(where, f"is not a {SWEEP_FORMAT} file") from None
        raise ConfigError(
            where,
            f"format {exc.fmt!r} version {exc.version!r} is not {SWEEP_FORMAT} version "
            f"{SWEEP_VERSION}, the one this fleetbid reads (re-run fleetbid sweep with this "
            "version)",
        ) from None


def _runs_from_table(table: dict[str, list[Any]], path: Path) -> list[RunData]:
    missing = [c for c in RESULT_COLUMNS if c not in table]
    if missing:
        raise ConfigError(
            str(path),
            f"not a results table of this fleetbid version (missing columns: "
            f"{', '.join(missing)}); re-run fleetbid sweep",
        )
    n = len(table["run"])
    if n == 0:
        raise ConfigError(str(path), "has no results (no run of the sweep has finished)")
    num = {
        c: np.array([number_or_nan(v) for v in table[c]])
        for c in RESULT_COLUMNS
        if c not in TEXT_COLUMNS
    }
    names = [str(v) for v in table["run"]]
    presets = [str(v) for v in table["preset"]]
    by_run: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        by_run.setdefault(name, []).append(i)
    runs = []
    for name, rows in sorted(by_run.items()):
        idx = np.asarray(rows)
        ids = {c: np.unique(num[c][idx]) for c in ("agents", "tasks", "lookahead", "queue")}
        bad = [c for c, v in ids.items() if v.size != 1 or not np.isfinite(v[0])]
        if bad or len({presets[i] for i in rows}) != 1:
            raise ConfigError(str(path), f"run {name}: {', '.join(bad) or 'preset'} differ")
        seeds = np.unique(num["seed"][idx])
        episodes = np.unique(num["episode"][idx])
        if not (np.all(np.isfinite(seeds)) and np.all(np.isfinite(episodes))):
            raise ConfigError(str(path), f"run {name}: a seed or episode is not a number")
        si = np.searchsorted(seeds, num["seed"][idx])
        ei = np.searchsorted(episodes, num["episode"][idx])
        values = {}
        for m in METRIC_COLUMNS:
            grid = np.full((seeds.size, episodes.size), np.nan)
            grid[si, ei] = num[m][idx]
            values[m] = grid
        runs.append(
            RunData(
                run=name,
                agents=int(ids["agents"][0]),
                tasks=int(ids["tasks"][0]),
                lookahead=int(ids["lookahead"][0]),
                queue=int(ids["queue"][0]),
                preset=presets[rows[0]],
                seeds=tuple(int(s) for s in seeds),
                episodes=episodes,
                values=values,
            )
        )
    return sorted(runs, key=lambda r: (r.tasks, r.agents, r.lookahead, r.queue, r.run))


def _table_from_run_folders(runs_dir: Path) -> dict[str, list[Any]]:
    """The results table rebuilt from ``runs/*/config.json`` and ``seed_*/metrics.csv``."""
    table: dict[str, list[Any]] = {c: [] for c in RESULT_COLUMNS}
    for cfg_path in sorted((runs_dir / RUNS_DIR).glob(f"*/{CONFIG}")):
        try:
            cfg = json.loads(cfg_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(str(cfg_path), f"cannot read ({exc})") from None
        for metrics in seed_metrics_files(cfg_path.parent):
            seed = metrics.parent.name.removeprefix("seed_")
            part = _read_table(metrics)
            missing = [c for c in METRIC_COLUMNS if c not in part]
            if missing:
                raise ConfigError(
                    str(metrics), f"not of this fleetbid version (missing: {', '.join(missing)})"
                )
            rows = len(part["episode"])
            ident = {
                "run": cfg_path.parent.name,
                "agents": cfg.get("agents"),
                "tasks": cfg.get("tasks"),
                "lookahead": cfg.get("lookahead"),
                "queue": cfg.get("queue"),
                "preset": cfg.get("preset"),
                "seed": seed,
            }
            for c, v in ident.items():
                table[c].extend([v] * rows)
            for c in METRIC_COLUMNS:
                table[c].extend(part[c])
    return table


def load_results(runs_dir: Path) -> Results:
    """Read a sweep's results (see the module docstring); bad input raises ``ConfigError``."""
    if not runs_dir.exists():
        raise ConfigError("RUNS_DIR", f"{runs_dir} does not exist")
    if not runs_dir.is_dir():
        raise ConfigError("RUNS_DIR", f"{runs_dir} is not a directory")
    sweep = read_sweep(runs_dir)
    failed = {
        str(r.get("name")): f"{r.get('status')}: {r.get('error') or ''}".rstrip(": ")
        for r in sweep.get("runs", [])
        if isinstance(r, dict) and r.get("status") != "done"
    }
    parquet, table_csv = runs_dir / RESULTS_PARQUET, runs_dir / RESULTS_CSV
    source: Path | None = None
    if parquet.is_file():
        try:
            import pyarrow.parquet  # noqa: F401

            source = parquet
        except ImportError:
            source = table_csv if table_csv.is_file() else None
    elif table_csv.is_file():
        source = table_csv
    if source is not None:
        return Results(runs_dir, str(source), _runs_from_table(_read_table(source), source), failed)
    table = _table_from_run_folders(runs_dir)
    if not table["run"]:
        raise ConfigError(
            "RUNS_DIR",
            f"{runs_dir} has no results (no results.parquet, results.csv or "
            "runs/*/seed_*/metrics.csv)",
        )
    folders = runs_dir / RUNS_DIR
    return Results(runs_dir, str(folders), _runs_from_table(table, folders), failed)


def smoothed(run: RunData, metric: str, alpha: float) -> FloatArray:
    """The per-seed EMAs of ``metric``, ``(seeds, episodes)``."""
    return np.stack([ema(row, alpha) for row in run.values[metric]])
