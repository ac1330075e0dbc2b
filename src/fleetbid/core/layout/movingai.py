"""MovingAI grid maps (``.map``) and the MAPD pickup/delivery marks (``.pd``) as layouts.

A ``.map`` file is the MovingAI benchmark format::

    type octile        (optional: some files, the MAPD warehouse among them, leave it out)
    height 21
    width 35
    map
    ...TTTT...         (height rows of width characters)

``.``, ``G`` and ``S`` are free cells; ``@``, ``O``, ``T`` and ``W`` are blocked (``W`` is water
in MovingAI's game maps: no ground robot drives there either). A ``.pd`` file has the same rows
without a header and marks the task cells of the MAPD (multi-agent pickup and delivery)
benchmarks: ``p`` pickup, ``d`` delivery, ``s`` both, ``a`` both and an endpoint, ``e`` an
endpoint (a parking spot that is no task location), ``.`` a plain free cell and ``T``/``@``
obstacles.

fleetbid reads them as a layout of 1 m cells: a node ``cell-x-y`` at ``(x, y)`` metres for every
free cell, two directed edges (one per direction) between 4-neighbouring free cells, and a
station on every marked cell: ``p`` → ``pickup``, ``d`` → ``drop``, ``s`` and ``a`` → ``both``,
``e`` → ``park``, named ``<mark>-x-y`` (``p-3-1``).

The y axis is MovingAI's own: ``x`` is the column and ``y`` the row counted from the top of the
file (row 0 is the first map line), so node ``cell-x-y`` is the benchmark's cell ``(x, y)`` and
instance files that give cells as ``x y`` mean the same nodes. Drawn with y pointing up, the
floor appears mirrored top to bottom against the file; pictures of these layouts invert the y
axis.
"""

from __future__ import annotations

from pathlib import Path

from fleetbid.core.layout.grid import cell_id
from fleetbid.core.layout.model import Edge, Layout, LayoutError, Node, Station

#: Characters of a ``.map`` row that are free cells, and those that are blocked.
FREE = frozenset(".GS")
BLOCKED = frozenset("@OTW")

#: ``.pd`` mark → station kind (``.`` is a plain free cell, ``T``/``@`` an obstacle).
PD_KINDS: dict[str, str] = {"p": "pickup", "d": "drop", "s": "both", "a": "both", "e": "park"}
PD_FREE = frozenset(".")
PD_BLOCKED = frozenset("T@")


node_id = cell_id  # the node of cell (x, y): ``cell-x-y``, as on ``grid:WxH`` layouts


def _read_text(path: Path, what: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise LayoutError(what, f"cannot read {path} ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise LayoutError(what, f"{path} is not a text file") from None


def parse_map(text: str, source: str = "map") -> list[str]:
    """The rows of a MovingAI ``.map`` text, checked against its header."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    at = 0
    while at < len(lines):
        words = lines[at].split()
        at += 1
        if not words:
            continue
        key = words[0].lower()
        if key == "map":
            break
        if key not in ("type", "height", "width") or len(words) != 2:
            raise LayoutError(
                f"{source}:{at}",
                f"expected a header line 'type T', 'height H', 'width W' or 'map', "
                f"got {lines[at - 1]!r}",
            )
        header[key] = words[1]
    else:
        raise LayoutError(source, "no 'map' line: not a MovingAI map file")
    if header.get("type", "octile") != "octile":
        raise LayoutError(f"{source}: type", f"expected 'octile', got {header['type']!r}")
    sizes: dict[str, int] = {}
    for key in ("height", "width"):
        if key not in header:
            raise LayoutError(f"{source}: {key}", "missing from the header")
        try:
            sizes[key] = int(header[key])
        except ValueError:
            raise LayoutError(
                f"{source}: {key}", f"expected a positive integer, got {header[key]!r}"
            ) from None
        if sizes[key] < 1:
            raise LayoutError(f"{source}: {key}", f"expected a positive integer, got {sizes[key]}")
    first_row = at
    rows = [line.rstrip("\r") for line in lines[at:]]
    while rows and not rows[-1].strip():
        rows.pop()
    height, width = sizes["height"], sizes["width"]
    if len(rows) != height:
        raise LayoutError(
            f"{source}: height", f"header says {height} rows, the map has {len(rows)}"
        )
    for y, row in enumerate(rows):
        where = f"{source}:{first_row + y + 1} (row y={y})"
        if len(row) != width:
            raise LayoutError(where, f"expected {width} characters (width), got {len(row)}")
        bad = sorted(set(row) - FREE - BLOCKED)
        if bad:
            x = min(row.index(c) for c in bad)
            raise LayoutError(
                f"{where}, x={x}",
                f"unknown map character {row[x]!r} (free: . G S; blocked: @ O T W)",
            )
    return rows


def parse_pd(text: str, rows: list[str], source: str = "pd") -> dict[tuple[int, int], str]:
    """The marked cells ``(x, y) → mark`` of a ``.pd`` text laid over the map ``rows``."""
    marks_rows = [line.rstrip("\r") for line in text.splitlines()]
    while marks_rows and not marks_rows[-1].strip():
        marks_rows.pop()
    if len(marks_rows) != len(rows):
        raise LayoutError(source, f"expected {len(rows)} rows like the map, got {len(marks_rows)}")
    marks: dict[tuple[int, int], str] = {}
    for y, (line, row) in enumerate(zip(marks_rows, rows, strict=True)):
        if len(line) != len(row):
            raise LayoutError(
                f"{source}:{y + 1}", f"expected {len(row)} characters like the map, got {len(line)}"
            )
        for x, (mark, cell) in enumerate(zip(line, row, strict=True)):
            where = f"{source}:{y + 1}, cell ({x}, {y})"
            if mark in PD_BLOCKED:
                if cell not in BLOCKED:
                    raise LayoutError(where, f"obstacle {mark!r} on a free map cell {cell!r}")
            elif mark in PD_FREE or mark in PD_KINDS:
                if cell in BLOCKED:
                    raise LayoutError(where, f"mark {mark!r} on a blocked map cell {cell!r}")
                if mark in PD_KINDS:
                    marks[(x, y)] = mark
            else:
                raise LayoutError(where, f"unknown mark {mark!r} (p, d, s, a, e, '.', T, @)")
    return marks


def build_layout(
    rows: list[str],
    marks: dict[tuple[int, int], str] | None = None,
    *,
    map_id: str = "movingai",
    name: str | None = None,
) -> Layout:
    """The layout of free cells ``rows`` (``.map`` rows) with the station ``marks``."""
    marks = marks or {}
    free = {(x, y) for y, row in enumerate(rows) for x, c in enumerate(row) if c in FREE}
    nodes = []
    edges = []
    for y, row in enumerate(rows):
        for x in range(len(row)):
            if (x, y) not in free:
                continue
            mark = marks.get((x, y))
            station = Station(f"{mark}-{x}-{y}", PD_KINDS[mark]) if mark else None
            nodes.append(Node(node_id(x, y), float(x), float(y), station=station))
            # east, west, south (y + 1: the next row down the file), north
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                if (x + dx, y + dy) in free:
                    edges.append(Edge(node_id(x, y), node_id(x + dx, y + dy)))
    if not nodes:
        raise LayoutError(map_id, "the map has no free cell")
    return Layout(map_id, nodes, edges, name=name, grid=(len(rows[0]), len(rows)))


def read_movingai(
    map_path: Path | str,
    pd_path: Path | str | None = None,
    *,
    map_id: str | None = None,
    name: str | None = None,
) -> Layout:
    """The layout of a MovingAI ``.map`` (and the MAPD ``.pd`` marks, when given).

    The map id defaults to the file's stem (``warehouse`` for ``warehouse.map``); bad input
    raises ``LayoutError`` naming the file, the line and the cell.
    """
    map_path = Path(map_path)
    rows = parse_map(_read_text(map_path, str(map_path)), map_path.name)
    marks = None
    if pd_path is not None:
        pd_path = Path(pd_path)
        marks = parse_pd(_read_text(pd_path, str(pd_path)), rows, pd_path.name)
    height, width = len(rows), len(rows[0])
    label = f"MovingAI map {map_path.name} ({width} x {height} cells"
    label += f", marks {pd_path.name})" if pd_path is not None else ")"
    return build_layout(rows, marks, map_id=map_id or map_path.stem, name=name or label)
