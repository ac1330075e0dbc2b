"""One way to name a layout: ``grid:WxH``, a shipped name, or a file (SPEC §10).

:func:`load_layout` reads

- ``grid:WxH`` — the built-in empty grid (:func:`~.grid.grid_layout`);
- a shipped name — a file ``<name>.json`` of ``fleetbid/core/layout/shipped/``
  (:func:`shipped_names` lists them);
- a path: ``.json`` in fleetbid's layout JSON, or the VDA 5050 Layout Interchange Format when
  the file is LIF (it has ``layouts`` and no ``format``); ``.map`` a MovingAI grid, with the
  MAPD marks of ``<path>.pd`` (or ``<stem>.pd``) beside it when there is one.

:func:`save_layout` writes by suffix: ``.lif.json`` LIF, ``.json`` fleetbid's JSON.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from fleetbid.core.layout.fleetbid_json import read_json, write_json
from fleetbid.core.layout.grid import grid_layout
from fleetbid.core.layout.model import Layout, LayoutError

__all__ = ["SHIPPED", "load_layout", "save_layout", "shipped_names"]

#: The folder of the shipped layouts.
SHIPPED = Path(__file__).resolve().parent / "shipped"

_GRID = re.compile(r"grid:(\d+)x(\d+)")


def shipped_names() -> list[str]:
    """The names of the shipped layouts, sorted."""
    if not SHIPPED.is_dir():
        return []
    return sorted(p.name[: -len(".json")] for p in SHIPPED.glob("*.json") if p.is_file())


def _reader(module: str, name: str, what: str, path: Path) -> Any:
    """``fleetbid.core.layout.<module>.<name>``, imported only when a file needs it."""
    import importlib

    try:
        mod = importlib.import_module(f"fleetbid.core.layout.{module}")
    except ImportError as exc:
        if exc.name != f"fleetbid.core.layout.{module}":
            raise
        raise LayoutError(
            str(path), f"{what} needs fleetbid.core.layout.{module}, which this fleetbid lacks"
        ) from None
    return getattr(mod, name)


def _is_lif(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False  # read_json names the problem
    return isinstance(data, dict) and "layouts" in data and "format" not in data


def _load_file(path: Path) -> Layout:
    if not path.is_file():
        raise LayoutError(str(path), "no such file" if not path.exists() else "not a file")
    suffix = path.suffix.lower()
    if suffix == ".json":
        if _is_lif(path):
            return _reader("lif", "read_lif", "a LIF layout", path)(path)
        return read_json(path)
    if suffix == ".map":
        pd = next((p for p in (Path(f"{path}.pd"), path.with_suffix(".pd")) if p.is_file()), None)
        read_movingai = _reader("movingai", "read_movingai", "a MovingAI map", path)
        return read_movingai(path, pd_path=pd)
    raise LayoutError(str(path), f"unknown layout file type {path.suffix!r} (.json or .map)")


def load_layout(spec: str | Path) -> Layout:
    """The layout ``spec`` names: ``grid:WxH``, a shipped name, or a file path."""
    if isinstance(spec, str):
        if spec.startswith("grid:"):
            m = _GRID.fullmatch(spec)
            if m is None:
                raise LayoutError(spec, "expected grid:WxH with whole numbers, e.g. grid:10x10")
            return grid_layout(int(m.group(1)), int(m.group(2)))
        names = shipped_names()
        if spec in names:
            return _load_file(SHIPPED / f"{spec}.json")
        path = Path(spec)
        if not path.exists() and not path.suffix and "/" not in spec and "\\" not in spec:
            shipped = ", ".join(names) if names else "none"
            raise LayoutError(
                spec,
                f"not a layout: neither grid:WxH, nor a shipped layout ({shipped}), nor a file",
            )
        return _load_file(path)
    return _load_file(Path(spec))


def save_layout(layout: Layout, path: str | Path) -> Path:
    """Write ``layout`` by the suffix of ``path``: ``.lif.json`` LIF, ``.json`` fleetbid JSON."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".lif.json"):
        write_lif = _reader("lif", "write_lif", "writing LIF", path)
        write_lif(layout, path)
        return path
    if name.endswith(".json"):
        return write_json(layout, path)
    raise LayoutError(str(path), "unknown layout file type (.json or .lif.json)")
