"""Training runs under ``fleetbid serve --runs DIR``: each a folder written by
``fleetbid train --out`` with ``seed_S/metrics.csv`` (one row per episode, one file per seed),
``config.json`` and the exported policy (``policy.json`` + ``policy.npz``); the folder's format
is :mod:`fleetbid.contracts.runs`. A run shows its own ``metrics.csv`` where it has one (a
hand-made run), else that of its lowest seed (:func:`fleetbid.contracts.runs.metrics_file`).

The CSV is read generically by column name: any numeric column becomes a curve, missing
columns and unparsable cells (``""``, ``nan``) are tolerated.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleetbid.contracts.runs import (
    CONFIG,
    has_policy,
    metrics_file,
    number_or_none,
    read_columns,
    read_json_object,
)
from fleetbid.service.errors import Invalid, NotFound
from fleetbid.service.schemas import RunCurves, RunSummary

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet

NAME = re.compile(r"^[A-Za-z0-9_.:\-]+$")


def _is_name(name: str) -> bool:
    return bool(NAME.match(name)) and name not in (".", "..")


def runs_root(fleet: Fleet) -> Path | None:
    root = fleet.settings.runs
    return Path(root) if root is not None else None


def run_dir(fleet: Fleet, name: str, field: str = "run") -> Path:
    """The folder of run ``name`` under ``--runs`` (``Invalid`` naming ``field`` otherwise)."""
    root = runs_root(fleet)
    if root is None:
        raise Invalid(field, "the server was started without --runs DIR")
    if not _is_name(name):
        raise Invalid(field, f"not a run name: {name!r}")
    folder = root / name
    if not folder.is_dir():
        raise Invalid(field, f"no run {name!r} under {root}")
    return folder


def read_metrics(path: Path) -> dict[str, list[float | None]]:
    """``metrics.csv`` as ``{column: values}``; non-numeric columns are left out."""
    if not path.is_file():
        return {}
    cells = read_columns(path)
    cols = {c: [number_or_none(x) for x in v] for c, v in cells.items() if c}
    return {c: v for c, v in cols.items() if any(x is not None for x in v)}


def _config(folder: Path) -> dict[str, Any]:
    return read_json_object(folder / CONFIG)


def summary(folder: Path) -> RunSummary:
    metrics = read_metrics(metrics_file(folder))
    n = max((len(v) for v in metrics.values()), default=0)
    last = {c: next((x for x in reversed(v) if x is not None), None) for c, v in metrics.items()}
    return RunSummary(
        name=folder.name,
        episodes=n,
        columns=sorted(metrics),
        last=last,
        has_policy=has_policy(folder),
        modified=max(
            (p.stat().st_mtime for p in folder.iterdir() if p.is_file()),
            default=folder.stat().st_mtime,
        ),
        config=_config(folder),
    )


def list_runs(fleet: Fleet) -> list[RunSummary]:
    """Every run folder under ``--runs`` (newest first); ``[]`` without ``--runs``."""
    root = runs_root(fleet)
    if root is None or not root.is_dir():
        return []
    runs = [summary(p) for p in root.iterdir() if p.is_dir() and _is_name(p.name)]
    return sorted(runs, key=lambda r: (-r.modified, r.name))


def run_curves(fleet: Fleet, name: str) -> RunCurves:
    root = runs_root(fleet)
    if root is None or not _is_name(name) or not (root / name).is_dir():
        raise NotFound(f"no run {name!r}")
    folder = root / name
    return RunCurves(summary=summary(folder), metrics=read_metrics(metrics_file(folder)))
