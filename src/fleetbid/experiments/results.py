"""The results table of a sweep: one row per run × seed × episode (``results.parquet`` and
``results.csv``), built from the runs' ``seed_S/metrics.csv``.

The columns are :data:`fleetbid.contracts.runs.RESULT_COLUMNS`; integers where
:data:`~fleetbid.contracts.runs.INT_COLUMNS` says so, else float64 (text: run and preset).
pyarrow is imported only where a table is written or read.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from fleetbid.contracts import runs
from fleetbid.contracts.runs import INT_COLUMNS, RESULTS_CSV, RESULTS_PARQUET, RUNS_DIR
from fleetbid.experiments.grid import RunSpec


def result_columns() -> tuple[str, ...]:
    return runs.RESULT_COLUMNS


def _number(text: Any, integer: bool) -> float | int:
    if integer:
        return int(float(text))
    return float(text) if text not in ("", None) else math.nan


def results_rows(out: Path, configs: Iterable[tuple[RunSpec, Any]]) -> list[dict[str, Any]]:
    """The table's rows: every finished run × seed × episode, in grid order."""
    rows: list[dict[str, Any]] = []
    for spec, cfg in configs:
        folder = out / RUNS_DIR / spec.name
        for seed in cfg.seeds:
            path = runs.seed_dir(folder, seed) / runs.METRICS_CSV
            episodes = runs.episodes_of(path)
            if episodes != list(range(cfg.episodes)):
                continue  # not finished (failed or interrupted): not in the table
            cols = runs.read_columns(path)
            for i in range(len(episodes)):
                row: dict[str, Any] = {
                    "run": spec.name,
                    **dataclasses.asdict(spec),
                    "preset": cfg.preset,
                    "seed": seed,
                }
                for col in runs.METRIC_COLUMNS:
                    cell = cols[col][i] if col in cols else ""
                    row[col] = _number(cell, col in INT_COLUMNS)
                rows.append(row)
    return rows


def write_results(out: Path, configs: Sequence[tuple[RunSpec, Any]]) -> Any:
    """Write ``results.parquet`` and ``results.csv`` (atomically); returns the Arrow table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = result_columns()
    rows = results_rows(out, configs)
    types = {c: pa.int64() if c in INT_COLUMNS else pa.float64() for c in columns}
    types["run"] = types["preset"] = pa.string()
    schema = pa.schema([(c, types[c]) for c in columns])
    table = pa.table({c: pa.array([r[c] for r in rows], type=types[c]) for c in columns}, schema)
    tmp = out / (RESULTS_PARQUET + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out / RESULTS_PARQUET)
    runs.write_csv(out / RESULTS_CSV, columns, [[r[c] for c in columns] for r in rows])
    return table


def same_results(a: Any, b: Any, ignore: Sequence[str] = ("wall_time_s",)) -> bool:
    """Two results tables (Arrow) hold the same values, NaN equal to NaN, the ``ignore``
    columns (the wall times: they differ between any two runs) aside."""
    import numpy as np

    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for col in a.column_names:
        if col not in ignore:
            x, y = a.column(col).to_numpy(), b.column(col).to_numpy()
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
    return True


def read_results(out: Path) -> Any:
    """``DIR/results.parquet`` as an Arrow table."""
    import pyarrow.parquet as pq

    return pq.read_table(out / RESULTS_PARQUET)
