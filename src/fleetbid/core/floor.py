"""A layout made ready for dispatch and simulation: the tables every step reads (SPEC §10).

A :class:`Floor` is a :class:`~fleetbid.core.layout.Layout` seen by a fleet of one speed: the
travel time between every pair of nodes, and for every node and target the next node of the
route and the steps of that edge. The simulators (reference and JAX), the dispatchers and the
observation read these tables; nothing walks the graph during an episode.

Positions on a floor are node indices. Arrays of positions keep a trailing coordinate axis of
length 1 — ``(A, 1)`` agents, ``(M, 1)`` tasks — where the report's grid world has ``(…, 2)``
cells, so code that moves positions around (queues, winners' cells) serves both worlds.

>>> from fleetbid.core.floor import floor_of
>>> f = floor_of("fleetbid-warehouse")
>>> f.num_nodes, f.span > 0
(259, True)
>>> route = f.route(0, 5)
>>> route[0], route[-1], sum(int(f.hop_steps[u, 5]) for u in route[:-1]) == int(f.travel[0, 5])
(0, 5, True)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetbid.contracts.arrays import IntArray
from fleetbid.core.layout import UNREACHABLE, Layout, LayoutError, load_layout

__all__ = ["Floor", "floor_of", "next_hops"]

Int32Array = npt.NDArray[np.int32]


def next_hops(
    layout: Layout, speed: float = 1.0, step_speed: float | None = None
) -> tuple[Int32Array, Int32Array]:
    """``(next_hop, hop_steps)``, both ``N × N`` int32: from node ``u`` toward target ``q``
    the next node of :meth:`Layout.route`'s route and the steps of that edge (``u`` and 0 when
    ``u == q`` or no route leads there). Same tie rule as :meth:`Layout.route`: the first
    out-edge of ``u``, in the layout's edge order, that starts a quickest route. Steps as in
    :meth:`Layout.edge_steps` (one step: 1 m at ``step_speed``, default ``speed``)."""
    travel = layout.travel_steps(speed, step_speed=step_speed)
    steps = layout.edge_steps(speed, step_speed=step_speed)
    n = len(layout)
    nxt = np.tile(np.arange(n, dtype=np.int32)[:, None], (1, n))
    hop = np.zeros((n, n), dtype=np.int32)
    for u in range(n):
        row = travel[u]
        todo = (row > 0) & (row < UNREACHABLE)
        for k in layout.out_edges(u):
            v = layout.index[layout.edges[k].end]
            on_route = todo & (travel[v] + int(steps[k]) == row)
            nxt[u, on_route] = v
            hop[u, on_route] = int(steps[k])
            todo &= ~on_route
            if not todo.any():
                break
    nxt.setflags(write=False)
    hop.setflags(write=False)
    return nxt, hop


@dataclass(frozen=True, eq=False)
class Floor:
    """A layout and the tables of a fleet of robots of ``speed`` [m/s] on it.

    One step is the time for 1 m at ``step_speed`` (SPEC §10; default ``speed`` itself). A
    fleet of mixed speeds shares one clock: each speed class has its own ``Floor``, all with
    the fleet's ``step_speed`` (:meth:`with_speed`).

    - ``travel`` ``(N, N)`` int32: SPEC §10's ``d(p, q)`` in steps, :data:`UNREACHABLE` where
      no route leads;
    - ``next_hop``, ``hop_steps`` ``(N, N)`` int32: see :func:`next_hops`;
    - ``starts`` / ``ends``: the nodes tasks start and end at (pickup/both and drop/both
      stations; every node when the layout has none of them);
    - ``homes``: where robots start an episode (park stations, or every node when there are
      none);
    - ``span``: the largest finite travel time (``W + H − 2`` on a full grid), the scale of
      distances and slacks in observations and the hand-made auction bid;
    - ``scaled``: ``(N, 2)`` float32, each node's coordinates scaled to ``[0, 1]`` by the
      nodes' bounding box (each side at least 1 m): the positions of observations, one table
      for the NumPy and the JAX observation alike.
    """

    layout: Layout
    speed: float
    travel: Int32Array
    next_hop: Int32Array
    hop_steps: Int32Array
    starts: IntArray
    ends: IntArray
    homes: IntArray
    span: int
    scaled: np.ndarray
    source: str  # what names the layout: the name or file it was loaded from, else its map id
    step_speed: float = 0.0  # the speed whose 1 m is one step (0: ``speed`` itself)

    @classmethod
    def from_layout(
        cls,
        layout: Layout,
        speed: float = 1.0,
        source: str | None = None,
        step_speed: float | None = None,
    ) -> Floor:
        travel = layout.travel_steps(speed, step_speed=step_speed).astype(np.int32)
        travel.setflags(write=False)
        nxt, hop = next_hops(layout, speed, step_speed)
        # without task stations tasks run between any two nodes of the largest part of the
        # floor where every node reaches every other
        parts = np.asarray(layout.components)
        everywhere = np.flatnonzero(parts == np.bincount(parts).argmax()).astype(np.int64)
        starts = layout.station_nodes("pickup", "both")
        ends = layout.station_nodes("drop", "both")
        if not (starts.size and ends.size):
            starts = ends = everywhere
        homes = layout.station_nodes("park")
        if not homes.size:
            homes = np.arange(len(layout), dtype=np.int64)
        homes = homes[(travel[np.ix_(homes, starts)] < UNREACHABLE).all(axis=1)]
        if not homes.size:
            raise LayoutError(
                f"layout {layout.map_id!r}", "no park station (or node) reaches every pickup"
            )
        finite = travel[travel < UNREACHABLE]
        lo = layout.xy.min(axis=0)
        size = np.maximum(layout.xy.max(axis=0) - lo, 1.0)
        scaled = ((layout.xy - lo) / size).astype(np.float32)
        scaled.setflags(write=False)
        return cls(
            layout=layout,
            speed=float(speed),
            travel=travel,
            next_hop=nxt,
            hop_steps=hop,
            starts=starts,
            ends=ends,
            homes=homes,
            span=max(int(finite.max()), 1),
            scaled=scaled,
            source=layout.map_id if source is None else source,
            step_speed=0.0 if step_speed is None or step_speed == speed else float(step_speed),
        )

    @property
    def clock_speed(self) -> float:
        """The speed [m/s] whose 1 m is one step of this floor's clock."""
        return self.step_speed or self.speed

    def with_speed(self, speed: float) -> Floor:
        """The floor of robots of ``speed`` [m/s] on the same clock (itself when equal)."""
        if float(speed) == self.speed:
            return self
        return Floor.from_layout(self.layout, speed, self.source, step_speed=self.clock_speed)

    @property
    def map_id(self) -> str:
        return self.layout.map_id

    @property
    def num_nodes(self) -> int:
        return len(self.layout)

    def node(self, node: int | str) -> int:
        """The index of ``node`` (an index or a node id), checked."""
        return self.layout.node_index(node)

    def distance(self, p: IntArray, q: IntArray) -> IntArray:
        """``d(p, q)`` (int64, like Manhattan distances of cells) for node positions ``(…, 1)``
        broadcast against each other."""
        return self.travel[np.asarray(p)[..., 0], np.asarray(q)[..., 0]].astype(np.int64)

    def scaled_xy(self, nodes: IntArray) -> np.ndarray:
        """The nodes' coordinates scaled to ``[0, 1]`` (:attr:`scaled`), ``(…, 2)`` float32."""
        return self.scaled[np.asarray(nodes)]

    def route(self, a: int, b: int) -> list[int]:
        """The node indices of the route from ``a`` to ``b`` (``[a]`` when equal)."""
        if self.travel[a, b] >= UNREACHABLE:
            raise LayoutError(
                f"route {self.layout.nodes[a].id!r}→{self.layout.nodes[b].id!r}",
                "no route leads there",
            )
        path = [int(a)]
        while path[-1] != b:
            path.append(int(self.next_hop[path[-1], b]))
        return path


@functools.lru_cache(maxsize=16)
def _named(spec: str, speed: float) -> Floor:
    return Floor.from_layout(load_layout(spec), speed, source=spec)


def floor_of(layout: str | Layout, speed: float = 1.0) -> Floor:
    """The floor of ``layout`` (a :class:`Layout`, or a name :func:`load_layout` knows);
    floors of names are cached, so every episode of a run shares one set of tables."""
    if isinstance(layout, Layout):
        return Floor.from_layout(layout, speed)
    return _named(str(layout), float(speed))
