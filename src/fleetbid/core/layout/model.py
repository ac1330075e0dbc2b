"""The layout of a floor (SPEC §10): a directed graph of nodes with metric coordinates.

A :class:`Layout` is built once, checked in its constructor, and then only read: node and edge
tuples, the node index, the coordinates as one ``(N, 2)`` array, the stations, and the travel
times of a robot of a given speed — per edge (:meth:`Layout.edge_steps`), between every pair of
nodes (:meth:`Layout.travel_steps`, computed with SciPy's Dijkstra and cached per speed) — and
shortest routes with a fixed tie rule (:meth:`Layout.route`).

Time is counted in steps: one step is the time a robot of speed ``v`` needs for 1 m, so an
edge of ``length`` metres takes ``max(1, round(length / (v_eff · step)))`` steps with
``v_eff = min(v, max_speed)``; halves round up (2.5 → 3). On ``grid:WxH`` (1 m cells) every edge
takes one step and the travel time is the Manhattan distance of SPEC §2.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, shortest_path

from fleetbid.contracts.errors import ConfigError

__all__ = [
    "STATION_KINDS",
    "UNREACHABLE",
    "Edge",
    "Layout",
    "LayoutError",
    "Node",
    "Station",
]

#: The kinds of station a node may carry. Tasks start at ``pickup``/``both`` and end at
#: ``drop``/``both`` stations; ``charger`` and ``park`` are where robots charge and wait.
STATION_KINDS = ("pickup", "drop", "both", "charger", "park")

#: The travel time :meth:`Layout.travel_steps` gives a pair of nodes with no route between them.
#: Far above any real travel time, and small enough that two of them still add up within int32
#: (``2 · UNREACHABLE < 2³¹``), so a consumer may sum two travel times without overflow.
UNREACHABLE = 1_000_000_000


class LayoutError(ConfigError):
    """A layout that cannot be used; the message names the element (``node 'a'``,
    ``edge 'a'→'b'``, ``station 'P1'``) and the reason.

    ``ref`` says which input element it is, as ``("nodes", i)`` or ``("edges", i)`` into the
    sequences given to :class:`Layout`, so a reader can name the place in its file."""

    def __init__(self, element: str, reason: str, *, ref: tuple[str, int] | None = None) -> None:
        super().__init__(element, reason)
        self.element = element
        self.ref = ref

    def __reduce__(self) -> tuple[Any, ...]:  # picklable (worker processes raise it too)
        return (type(self), (self.element, self.reason), {"ref": self.ref})


@dataclass(frozen=True)
class Station:
    """A named place where robots do something: ``kind`` is one of :data:`STATION_KINDS`."""

    name: str
    kind: str


@dataclass(frozen=True)
class Node:
    """A node of the layout at ``(x, y)`` metres, optionally a station."""

    id: str
    x: float
    y: float
    station: Station | None = None


@dataclass(frozen=True)
class Edge:
    """A directed edge ``start → end`` (node ids); a two-way lane is two edges.

    ``length`` [m] defaults to the Euclidean distance of the two nodes; ``max_speed`` [m/s]
    caps the speed of every robot on it (``None``: no cap)."""

    start: str
    end: str
    length: float | None = None
    max_speed: float | None = None


def node_name(node_id: object) -> str:
    return f"node {node_id!r}"


def edge_name(start: object, end: object) -> str:
    return f"edge {start!r}→{end!r}"


def _number(value: object) -> float | None:
    """``value`` as a float, or None when it is not a real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    return float(value)


def _speed(speed: object) -> float:
    v = _number(speed)
    if v is None or not math.isfinite(v) or v <= 0:
        raise LayoutError("speed", f"must be a positive number of m/s, got {speed!r}")
    return v


class Layout:
    """A floor: nodes, directed edges and stations, checked when built (SPEC §10).

    Attributes: ``map_id``, ``name``, ``nodes`` and ``edges`` (tuples; edge lengths resolved,
    coordinates as floats), ``index`` (node id → index), ``xy`` (``(N, 2)`` float coordinates),
    ``grid`` (``(W, H)`` when the nodes are the cells of a ``W × H`` grid, else None) and
    ``stations`` (station name → node index, in node order).

    Refused with a :class:`LayoutError` naming the element: an empty or duplicate node id,
    non-finite coordinates, an edge whose start or end node does not exist, a self-loop, a
    non-positive length or max_speed, an unknown station kind, a duplicate station name, a
    station that no other station can reach, and (when the layout has both) a pickup and a drop
    station that are not mutually reachable. Parallel edges are allowed; routes use the quickest.
    """

    def __init__(
        self,
        map_id: str,
        nodes: Sequence[Node],
        edges: Sequence[Edge],
        *,
        name: str | None = None,
        grid: tuple[int, int] | None = None,
    ) -> None:
        if not isinstance(map_id, str) or not map_id:
            raise LayoutError("map_id", f"must be a non-empty string, got {map_id!r}")
        if name is not None and not isinstance(name, str):
            raise LayoutError("name", f"must be a string, got {name!r}")
        self.map_id = map_id
        self.name = name
        self.nodes: tuple[Node, ...] = self._check_nodes(nodes)
        self.index: dict[str, int] = {n.id: i for i, n in enumerate(self.nodes)}
        self.xy: np.ndarray = np.array([(n.x, n.y) for n in self.nodes], dtype=np.float64)
        self.xy.setflags(write=False)
        self.stations: dict[str, int] = {
            n.station.name: i for i, n in enumerate(self.nodes) if n.station is not None
        }
        self.edges: tuple[Edge, ...] = self._check_edges(edges)
        self.grid: tuple[int, int] | None = self._check_grid(grid)
        n = len(self.nodes)
        self._src = np.array([self.index[e.start] for e in self.edges], dtype=np.int64)
        self._dst = np.array([self.index[e.end] for e in self.edges], dtype=np.int64)
        self._length = np.array([e.length for e in self.edges], dtype=np.float64)
        self._max_speed = np.array(
            [math.inf if e.max_speed is None else e.max_speed for e in self.edges],
            dtype=np.float64,
        )
        # out-edges of each node, in the layout's edge order: the order routes try them in
        self._out: list[list[int]] = [[] for _ in range(n)]
        for k, s in enumerate(self._src.tolist()):
            self._out[s].append(k)
        self._adj = csr_matrix((np.ones(len(self.edges)), (self._src, self._dst)), shape=(n, n))
        self._components: np.ndarray = connected_components(
            self._adj, directed=True, connection="strong"
        )[1]
        # caches, keyed by (speed, step_speed)
        self._edge_steps: dict[tuple[float, float], np.ndarray] = {}
        self._travel: dict[tuple[float, float], np.ndarray] = {}
        self._check_stations()

    # ------------------------------------------------------------------------------ checks

    @staticmethod
    def _check_nodes(nodes: Iterable[Node]) -> tuple[Node, ...]:
        out: list[Node] = []
        seen: dict[str, int] = {}
        station_names: dict[str, str] = {}
        for i, node in enumerate(nodes):
            ref = ("nodes", i)
            if not isinstance(node, Node):
                raise LayoutError(f"nodes[{i}]", f"not a Node: {node!r}", ref=ref)
            if not isinstance(node.id, str) or not node.id:
                raise LayoutError(node_name(node.id), "the id must be a non-empty string", ref=ref)
            if node.id in seen:
                raise LayoutError(
                    node_name(node.id),
                    f"duplicate id (nodes {seen[node.id]} and {i} share it)",
                    ref=ref,
                )
            seen[node.id] = i
            x, y = _number(node.x), _number(node.y)
            if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)):
                raise LayoutError(
                    node_name(node.id),
                    f"coordinates ({node.x!r}, {node.y!r}) are not finite numbers",
                    ref=ref,
                )
            station = node.station
            if station is not None:
                where = f"station {station.name!r} (node {node.id!r})"
                if not isinstance(station, Station):
                    raise LayoutError(node_name(node.id), f"not a Station: {station!r}", ref=ref)
                if not isinstance(station.name, str) or not station.name:
                    raise LayoutError(
                        node_name(node.id), "the station name must be a non-empty string", ref=ref
                    )
                if station.kind not in STATION_KINDS:
                    raise LayoutError(
                        where,
                        f"unknown kind {station.kind!r} (one of {', '.join(STATION_KINDS)})",
                        ref=ref,
                    )
                if station.name in station_names:
                    raise LayoutError(
                        where,
                        f"duplicate station name (node {station_names[station.name]!r} has it)",
                        ref=ref,
                    )
                station_names[station.name] = node.id
            out.append(Node(node.id, x, y, station))
        if not out:
            raise LayoutError("nodes", "a layout needs at least one node")
        return tuple(out)

    def _check_edges(self, edges: Iterable[Edge]) -> tuple[Edge, ...]:
        out: list[Edge] = []
        for k, edge in enumerate(edges):
            ref = ("edges", k)
            if not isinstance(edge, Edge):
                raise LayoutError(f"edges[{k}]", f"not an Edge: {edge!r}", ref=ref)
            where = edge_name(edge.start, edge.end)
            for end, node_id in (("start", edge.start), ("end", edge.end)):
                if not isinstance(node_id, str) or node_id not in self.index:
                    raise LayoutError(where, f"{end} node {node_id!r} does not exist", ref=ref)
            if edge.start == edge.end:
                raise LayoutError(where, "a self-loop (it starts and ends at one node)", ref=ref)
            if edge.length is None:
                a, b = self.nodes[self.index[edge.start]], self.nodes[self.index[edge.end]]
                length = math.hypot(b.x - a.x, b.y - a.y)
                if length <= 0:
                    raise LayoutError(
                        where, "length 0: its nodes share a position (give a length)", ref=ref
                    )
            else:
                value = _number(edge.length)
                if value is None or not math.isfinite(value) or value <= 0:
                    raise LayoutError(
                        where, f"length must be a positive number [m], got {edge.length!r}", ref=ref
                    )
                length = value
            max_speed = None
            if edge.max_speed is not None:
                max_speed = _number(edge.max_speed)
                if max_speed is None or not math.isfinite(max_speed) or max_speed <= 0:
                    raise LayoutError(
                        where,
                        f"max_speed must be a positive number [m/s], got {edge.max_speed!r}",
                        ref=ref,
                    )
            out.append(Edge(edge.start, edge.end, length, max_speed))
        return tuple(out)

    def _check_grid(self, grid: tuple[int, int] | None) -> tuple[int, int] | None:
        if grid is None:
            return None
        try:
            w, h = grid
        except (TypeError, ValueError):
            raise LayoutError("grid", f"must be (width, height), got {grid!r}") from None
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (w, h)):
            raise LayoutError("grid", f"must be two integers, got {grid!r}")
        w, h = int(w), int(h)
        if w < 1 or h < 1:
            raise LayoutError("grid", f"must be at least 1 × 1, got {w} × {h}")
        cells: dict[tuple[int, int], str] = {}
        for i, node in enumerate(self.nodes):
            cell = (int(node.x), int(node.y))
            if (
                node.x != cell[0]
                or node.y != cell[1]
                or not (0 <= cell[0] < w and 0 <= cell[1] < h)
            ):
                raise LayoutError(
                    node_name(node.id),
                    f"({node.x:g}, {node.y:g}) is not a cell of the {w} × {h} grid",
                    ref=("nodes", i),
                )
            if cell in cells:
                raise LayoutError(
                    node_name(node.id),
                    f"shares cell {cell} with node {cells[cell]!r}",
                    ref=("nodes", i),
                )
            cells[cell] = node.id
        return (w, h)

    def _station_label(self, i: int) -> str:
        node = self.nodes[i]
        assert node.station is not None
        return f"{node.station.kind} station {node.station.name!r} (node {node.id!r})"

    def _reaches(self, a: int, b: int) -> bool:
        if self._components[a] == self._components[b]:
            return True
        return bool(np.isin(b, breadth_first_order(self._adj, a, return_predecessors=False)))

    def _check_stations(self) -> None:
        at = np.array(sorted(self.stations.values()), dtype=np.int64)
        if len(at) >= 2:
            reverse = self._adj.T.tocsr()
            for i in at.tolist():
                same = at[(self._components[at] == self._components[i]) & (at != i)]
                if same.size:
                    continue
                reached = breadth_first_order(reverse, i, return_predecessors=False)
                if not np.isin(at[at != i], reached).any():
                    node = self.nodes[i]
                    assert node.station is not None
                    raise LayoutError(
                        f"station {node.station.name!r} (node {node.id!r})",
                        "no other station can reach it (no route leads to it)",
                        ref=("nodes", i),
                    )
        pick = self.station_nodes("pickup", "both")
        drop = self.station_nodes("drop", "both")
        if not (pick.size and drop.size):
            return
        for p in pick.tolist():
            bad = drop[(self._components[drop] != self._components[p]) & (drop != p)]
            if bad.size:
                d = int(bad[0])
                a, b = (d, p) if self._reaches(p, d) else (p, d)
                pn, dn = self.nodes[p].station, self.nodes[d].station
                assert pn is not None and dn is not None
                raise LayoutError(
                    f"stations {pn.name!r} and {dn.name!r}",
                    f"the {self._station_label(p)} and the {self._station_label(d)} are not "
                    f"mutually reachable (no route from {self.nodes[a].id!r} "
                    f"to {self.nodes[b].id!r})",
                    ref=("nodes", p),
                )

    # ------------------------------------------------------------------------------ reading

    def __len__(self) -> int:
        return len(self.nodes)

    def __repr__(self) -> str:
        grid = f", grid={self.grid}" if self.grid else ""
        return (
            f"Layout({self.map_id!r}, {len(self.nodes)} nodes, {len(self.edges)} edges, "
            f"{len(self.stations)} stations{grid})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Layout):
            return NotImplemented
        return (self.map_id, self.name, self.grid, self.nodes, self.edges) == (
            other.map_id,
            other.name,
            other.grid,
            other.nodes,
            other.edges,
        )

    __hash__ = None  # type: ignore[assignment]

    def node_index(self, node: int | str) -> int:
        """The index of ``node``, given as its index or its id."""
        if isinstance(node, str):
            if node not in self.index:
                raise LayoutError(node_name(node), f"not a node of layout {self.map_id!r}")
            return self.index[node]
        integer = isinstance(node, (int, np.integer)) and not isinstance(node, bool)
        if integer and 0 <= node < len(self.nodes):
            return int(node)
        raise LayoutError(
            f"node {node!r}", f"not a node index of layout {self.map_id!r} (0…{len(self) - 1})"
        )

    def station_nodes(self, *kinds: str) -> np.ndarray:
        """Indices (sorted, int64) of the station nodes whose kind is one of ``kinds``; no kinds:
        every station. Kinds match literally: the task starts are
        ``station_nodes("pickup", "both")``, the task ends ``station_nodes("drop", "both")``."""
        for kind in kinds:
            if kind not in STATION_KINDS:
                raise LayoutError(
                    "kind", f"unknown station kind {kind!r} (one of {', '.join(STATION_KINDS)})"
                )
        return np.array(
            sorted(
                i
                for i in self.stations.values()
                if not kinds or self.nodes[i].station.kind in kinds  # type: ignore[union-attr]
            ),
            dtype=np.int64,
        )

    def out_edges(self, node: int | str) -> list[int]:
        """Indices of the edges leaving ``node``, in the layout's edge order."""
        return list(self._out[self.node_index(node)])

    def successors(self, node: int | str) -> list[int]:
        """The nodes one edge away from ``node``, in the order of its out-edges (each once)."""
        seen: dict[int, None] = {}
        for k in self._out[self.node_index(node)]:
            seen.setdefault(int(self._dst[k]), None)
        return list(seen)

    @property
    def components(self) -> np.ndarray:
        """Each node's strongly connected component label (nodes that reach each other share
        one), read-only."""
        out = self._components.view()
        out.setflags(write=False)
        return out

    def strongly_connected(self, nodes: np.ndarray | Sequence[int] | None = None) -> bool:
        """Whether every node of ``nodes`` (default: all) can reach every other."""
        at = np.arange(len(self.nodes)) if nodes is None else np.asarray(nodes, dtype=np.int64)
        return bool(at.size == 0 or (self._components[at] == self._components[at[0]]).all())

    # ------------------------------------------------------------------------------ time

    def edge_steps(self, speed: float = 1.0, *, step_speed: float | None = None) -> np.ndarray:
        """Steps each edge takes a robot of ``speed`` [m/s] (int64, ≥ 1, read-only, cached).

        One step is the time for 1 m at ``step_speed`` (default: ``speed`` itself, SPEC §10),
        so an edge takes ``max(1, round(length · step_speed / v_eff))`` steps with
        ``v_eff = min(speed, max_speed)``, halves rounded up. A fleet of mixed speeds shares
        one clock: give every speed class the fleet's ``step_speed``."""
        v = _speed(speed)
        step = v if step_speed is None else _speed(step_speed)
        steps = self._edge_steps.get((v, step))
        if steps is None:
            v_eff = np.minimum(v, self._max_speed)
            # v_eff == step (the usual case) gives the rounded length exactly
            ratio = np.where(v_eff == step, 1.0, step / v_eff)
            steps = np.maximum(1, np.floor(self._length * ratio + 0.5)).astype(np.int64)
            steps.setflags(write=False)
            self._edge_steps[(v, step)] = steps
        return steps

    def travel_steps(self, speed: float = 1.0, *, step_speed: float | None = None) -> np.ndarray:
        """The ``N × N`` shortest travel times in steps (int64, read-only) of a robot of
        ``speed`` [m/s] (steps as in :meth:`edge_steps`): entry ``[p, q]`` is SPEC §10's
        ``d(p, q)``, 0 on the diagonal, :data:`UNREACHABLE` where no route leads from p to q.
        Dijkstra on the edge graph (SciPy), computed once per speed and cached."""
        v = _speed(speed)
        step = v if step_speed is None else _speed(step_speed)
        travel = self._travel.get((v, step))
        if travel is None:
            n = len(self.nodes)
            w = self.edge_steps(v, step_speed=step)
            # parallel edges: the quickest counts (a sparse matrix would add them up)
            order = np.lexsort((w, self._dst, self._src))
            src, dst, wt = self._src[order], self._dst[order], w[order]
            first = np.ones(len(order), dtype=bool)
            first[1:] = (src[1:] != src[:-1]) | (dst[1:] != dst[:-1])
            graph = csr_matrix(
                (wt[first].astype(np.float64), (src[first], dst[first])), shape=(n, n)
            )
            dist = shortest_path(graph, method="D", directed=True)
            unreachable = np.isinf(dist)
            if np.max(dist, where=~unreachable, initial=0.0) >= UNREACHABLE:
                raise LayoutError(
                    f"layout {self.map_id!r}", f"travel times reach {UNREACHABLE} steps"
                )
            np.copyto(dist, UNREACHABLE, where=unreachable)
            travel = dist.astype(np.int64)
            travel.setflags(write=False)
            self._travel[(v, step)] = travel
        return travel

    def route(
        self, a: int | str, b: int | str, speed: float = 1.0, *, step_speed: float | None = None
    ) -> list[int]:
        """A quickest route from node ``a`` to node ``b`` (indices or ids): the node indices
        from ``a`` to ``b`` inclusive (``[a]`` when ``a == b``).

        Tie rule: from each node the route takes the first of its out-edges, in the layout's
        edge order, that starts a quickest route to ``b``. :func:`~.grid.grid_layout` lists a
        cell's x moves before its y moves, so on ``grid:WxH`` this is SPEC §3's x-then-y path.
        """
        ia, ib = self.node_index(a), self.node_index(b)
        travel = self.travel_steps(speed, step_speed=step_speed)
        if travel[ia, ib] >= UNREACHABLE:
            raise LayoutError(
                f"route {self.nodes[ia].id!r}→{self.nodes[ib].id!r}",
                f"no route leads from {self.nodes[ia].id!r} to {self.nodes[ib].id!r}",
            )
        steps = self.edge_steps(speed, step_speed=step_speed).tolist()
        to_b = travel[:, ib]
        dst = self._dst.tolist()
        path = [ia]
        u = ia
        while u != ib:
            left = int(to_b[u])
            for k in self._out[u]:
                if steps[k] + int(to_b[dst[k]]) == left:
                    u = dst[k]
                    break
            path.append(u)
        return path

    def summary(self, speed: float = 1.0) -> dict[str, Any]:
        """What ``fleetbid layout check`` prints: counts, stations by kind, reachability and
        the largest finite travel time at ``speed``."""
        travel = self.travel_steps(speed)
        reachable = travel < UNREACHABLE
        kinds = {k: int(self.station_nodes(k).size) for k in STATION_KINDS}
        return {
            "map_id": self.map_id,
            "name": self.name,
            "nodes": len(self.nodes),
            "edges": len(self.edges),
            "grid": list(self.grid) if self.grid else None,
            "stations": {k: n for k, n in kinds.items() if n},
            "stations_mutually_reachable": self.strongly_connected(self.station_nodes()),
            "strongly_connected": self.strongly_connected(),
            "unreachable_pairs": int((~reachable).sum()),
            "speed": float(speed),
            "max_travel_steps": int(travel[reachable].max()),
        }
