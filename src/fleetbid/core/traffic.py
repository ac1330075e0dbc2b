"""Traffic on a floor (SPEC §10, ``traffic = on``): one planner for the simulator and the fleet.

Every step each robot on a node is given its next move — stay, or enter one out-edge — so
that no node ever holds two robots and no two robots use one edge, or an edge and its reverse,
at the same time. The method is **PIBT** (priority inheritance with backtracking; Okumura,
Machida, Défago and Tamura, "Priority Inheritance with Backtracking for Iterative Multi-agent
Path Finding", AIJ 2022, reference implementation Kei18/pibt2), chosen because it is the
lifelong planner of the state of the art for pickup and delivery with hundreds of robots: one
step at a time, no search in time, linear in the robots, so it replans every fleet step and
dispatching can change a goal at any step. Its loop, as written here:

1. Robots are taken in priority order: class first (a robot leaving a dead-end spur, then a
   robot carrying a load, then one heading for a pickup, then an idle one), then the steps
   since it last reached its goal
   (``elapsed``, the longer the higher), then a tie-breaker drawn once from the seed.
2. ``pibt(i, parent)``: robot ``i`` ranks its candidates — each out-edge ``u → v`` by
   ``steps(u, v) + d(v, goal)``, staying by ``1 + d(u, goal)``; equal ranks prefer a node no
   robot stands on, then the lower value of a 32-bit hash of ``(v, step, i, seed)`` (the
   paper's random tie-break, reproducible in any language), staying last — and takes the
   first that no robot has reserved for the next step and that is not its parent's node (no
   swap). If a robot ``k`` stands there and has no move yet, ``k`` inherits the priority:
   ``pibt(k, i)`` must move ``k`` away, and when it cannot, ``i`` tries its next candidate
   (backtracking). When nothing works ``i`` stays.

What fleetbid adds to the paper's grid setting, for real floors:

- **Edges of several steps** (long or slow edges, SPEC §10's time): a robot that enters an
  edge reserves its end node from that step until it arrives; nobody can push it, follow it on
  the edge or come the other way (both need that node).
- **Dead-end spurs** (docks, parking and charger spurs: the parts of the floor that hang off
  its cycles, found by peeling nodes of one neighbour): PIBT is complete only where every
  edge lies on a cycle; in a spur two robots going in and out would block each other forever.
  A robot may enter a spur only when it is empty and its goal is inside; a robot in a spur
  whose goal is outside (or an idle robot, unless it is on a ``park`` station) gets the top
  priority class until it is out, with the spur's exit as its goal.
- **Idle robots** go to a staging spot (``staging`` spots spread over the floor's plain core
  nodes by :func:`staging_spots`; each idle robot keeps the nearest free one until it gets a
  task), or stay where they are without spots, and are pushed aside by priority inheritance
  when another robot needs the node. On the MAPD warehouse (50 robots, 500 tasks, ten seeds)
  spots for half the fleet cut the mean service time from 26.6 to 24.8 steps, and the hashed
  tie-break from 24.8 to 24.4.
- **Bad input** never blocks the fleet: a goal no route reaches from the robot's node stops
  that robot — it keeps its node, which nobody may push it from, until it gets a goal it can
  reach — and is reported as an event (again for every other refused goal). The others rank
  their moves by travel times on the floor without the stopped robots' nodes, so they drive
  round them wherever a way round exists.

``Traffic`` keeps the fleet's positions (node, or the edge it is on and the steps left) and
applies each step's moves; :func:`count_conflicts` replays any log of positions — the
simulator's, the service's or the robots' own reports — and counts vertex and edge conflicts
and impossible moves, independently of the planner.

>>> from fleetbid.core.floor import floor_of
>>> floor = floor_of("grid:3x2")    # two robots swap the ends of a two-lane corridor
>>> a, b = floor.node("cell-0-0"), floor.node("cell-2-0")
>>> t = Traffic(floor, [a, b], seed=0)
>>> log = [t.position()]
>>> for _ in range(5):
...     _ = t.step([b, a])
...     log.append(t.position())
>>> t.node.tolist() == [b, a], count_conflicts(floor, log).total
(True, 0)
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleetbid.core.floor import Floor
from fleetbid.core.layout import UNREACHABLE, LayoutError

__all__ = [
    "Conflicts",
    "Roads",
    "StepMoves",
    "Traffic",
    "TrafficError",
    "TrafficEvent",
    "count_conflicts",
    "roads_of",
    "traffic_summary",
]

Int32Array = npt.NDArray[np.int32]
IDLE = -1  # a goal of -1: the robot has no target


class TrafficError(LayoutError):
    """A traffic request that names a bad element (two robots on one node, a node that does
    not exist); a :class:`~fleetbid.contracts.errors.ConfigError`, so the CLI prints one line."""


# --------------------------------------------------------------------------- the road graph


@dataclass(frozen=True, eq=False)
class Roads:
    """A floor's out-neighbours (CSR, layout edge order, parallel edges merged to the quickest)
    and its dead-end spurs.

    - ``ptr`` ``(N + 1,)``, ``nbr``, ``steps``: node ``u``'s out-neighbours are
      ``nbr[ptr[u]:ptr[u+1]]``, taking ``steps[…]`` steps each;
    - ``spur`` ``(N,)``: the spur a node belongs to, ``-1`` for the floor's core (the nodes on
      cycles of the undirected floor); ``spur_exit[s]`` is the core node spur ``s`` hangs off;
    - ``park`` ``(N,)``: park stations (an idle robot may stay on one inside a spur).
    """

    floor: Floor
    ptr: npt.NDArray[np.int64]
    nbr: Int32Array
    steps: Int32Array
    spur: Int32Array
    spur_exit: Int32Array
    park: npt.NDArray[np.bool_]
    edge_steps: dict[tuple[int, int], int] = field(repr=False)

    @property
    def num_nodes(self) -> int:
        return self.floor.num_nodes

    def neighbours(self, u: int) -> list[tuple[int, int]]:
        """``[(v, steps), …]`` of node ``u``."""
        a, b = int(self.ptr[u]), int(self.ptr[u + 1])
        return list(zip(self.nbr[a:b].tolist(), self.steps[a:b].tolist(), strict=True))


def _peel(n: int, undirected: list[set[int]]) -> npt.NDArray[np.bool_]:
    """The nodes peeled off by removing nodes of at most one neighbour until none is left:
    everything but the core (the nodes on cycles of the undirected floor, and between them)."""
    degree = [len(s) for s in undirected]
    peeled = np.zeros(n, dtype=bool)
    stack = [u for u in range(n) if degree[u] <= 1]
    while stack:
        u = stack.pop()
        if peeled[u]:
            continue
        peeled[u] = True
        for v in undirected[u]:
            if not peeled[v]:
                degree[v] -= 1
                if degree[v] <= 1:
                    stack.append(v)
    return peeled


def _spurs(n: int, undirected: list[set[int]]) -> tuple[Int32Array, Int32Array]:
    """What :func:`_peel` takes off hangs off the core in trees (spurs). Each tree is one
    spur, its exit the core node it hangs from. A floor with no cycle at all has no core; then
    nothing is a spur (and PIBT gives no guarantee there)."""
    peeled = _peel(n, undirected)
    spur = np.full(n, -1, dtype=np.int32)
    exits: list[int] = []
    if peeled.all():
        return spur, np.zeros(0, dtype=np.int32)
    for u in range(n):
        if not peeled[u] or spur[u] != -1:  # core, or a part already seen
            continue
        s = len(exits)
        exit_node = -1
        todo = [u]
        part = [u]
        spur[u] = s
        while todo:
            w = todo.pop()
            for v in undirected[w]:
                if peeled[v] and spur[v] == -1:
                    spur[v] = s
                    todo.append(v)
                    part.append(v)
                elif not peeled[v]:
                    exit_node = v
        if exit_node < 0:  # a tree part not joined to the core: no spur (and no guarantee)
            spur[part] = -2
            continue
        exits.append(exit_node)
    spur[spur == -2] = -1
    return spur, np.asarray(exits, dtype=np.int32)


def _undirected(floor: Floor) -> list[set[int]]:
    layout = floor.layout
    undirected: list[set[int]] = [set() for _ in range(len(layout))]
    for e in layout.edges:
        u, v = layout.index[e.start], layout.index[e.end]
        if u != v:
            undirected[u].add(v)
            undirected[v].add(u)
    return undirected


def _bridges(undirected: list[set[int]], keep: npt.NDArray[np.bool_]) -> int:
    """The bridges (lanes on no cycle) of the undirected floor restricted to ``keep``:
    Tarjan's low-link, iteratively."""
    n = len(undirected)
    index = np.full(n, -1, dtype=np.int64)
    low = np.zeros(n, dtype=np.int64)
    count = 0
    bridges = 0
    for root in range(n):
        if not keep[root] or index[root] >= 0:
            continue
        index[root] = low[root] = count
        count += 1
        stack = [(root, -1, iter(sorted(undirected[root])))]
        while stack:
            u, parent, it = stack[-1]
            for v in it:
                if not keep[v] or v == parent:
                    continue
                if index[v] < 0:
                    index[v] = low[v] = count
                    count += 1
                    stack.append((v, u, iter(sorted(undirected[v]))))
                    break
                low[u] = min(low[u], index[v])
            else:
                stack.pop()
                if parent >= 0:
                    low[parent] = min(low[parent], low[u])
                    if low[u] > index[parent]:
                        bridges += 1
    return bridges


def traffic_summary(floor: Floor) -> dict[str, int]:
    """What ``fleetbid layout check`` says of a floor for ``traffic = on``: ``core_nodes`` (on
    or between cycles of the undirected floor), ``spurs`` and ``spur_nodes`` (dead ends,
    entered one robot at a time), ``tree_nodes`` (parts with no cycle at all) and
    ``core_bridges`` (lanes of the core on no cycle: corridors between loops). PIBT's
    guarantee that every robot reaches its goal holds where every lane lies on a cycle; spurs
    are covered by their rule; on tree parts and bridges two robots meeting head-on may wait
    for ever (without a conflict)."""
    undirected = _undirected(floor)
    n = len(undirected)
    peeled = _peel(n, undirected)
    spur, exits = _spurs(n, undirected)
    in_spur = spur >= 0
    return {
        "core_nodes": int((~peeled).sum()),
        "spurs": int(exits.size),
        "spur_nodes": int(in_spur.sum()),
        "tree_nodes": int((peeled & ~in_spur).sum()),
        "core_bridges": _bridges(undirected, ~peeled),
    }


@functools.lru_cache(maxsize=16)
def roads_of(floor: Floor) -> Roads:
    """The :class:`Roads` of ``floor`` (cached: a floor's tables never change)."""
    layout = floor.layout
    n = len(layout)
    steps_of = layout.edge_steps(floor.speed)
    best: dict[tuple[int, int], int] = {}
    order: list[list[int]] = [[] for _ in range(n)]
    for k, e in enumerate(layout.edges):
        u, v = layout.index[e.start], layout.index[e.end]
        if u == v:
            continue
        s = int(steps_of[k])
        if (u, v) not in best:
            order[u].append(v)
            best[(u, v)] = s
        else:
            best[(u, v)] = min(best[(u, v)], s)
    ptr = np.zeros(n + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(o) for o in order])
    nbr = np.asarray([v for o in order for v in o], dtype=np.int32)
    steps = np.asarray([best[(u, v)] for u, o in enumerate(order) for v in o], dtype=np.int32)
    spur, exits = _spurs(n, _undirected(floor))
    park = np.zeros(n, dtype=bool)
    park[layout.station_nodes("park")] = True
    return Roads(floor, ptr, nbr, steps, spur, exits, park, best)


def staging_spots(floor: Floor, count: int) -> npt.NDArray[np.int64]:
    """``count`` nodes spread over the floor where idle robots wait for their next task:
    farthest-point sampling (in travel time, ties to the lowest index) over the nodes that are
    no station and lie on the floor's core, starting from the one nearest on average to the
    pickups. Robots waiting there keep the stations and spurs free and stand, together, near
    wherever the next pickup appears."""
    if count <= 0:
        return np.zeros(0, dtype=np.int64)
    roads = roads_of(floor)
    layout = floor.layout
    plain = np.asarray(
        [i for i, n in enumerate(layout.nodes) if n.station is None and roads.spur[i] < 0],
        dtype=np.int64,
    )
    reach = (floor.travel[np.ix_(plain, floor.starts)] < UNREACHABLE).all(axis=1)
    pool = plain[reach]
    if not pool.size:
        return pool
    to_pickups = floor.travel[np.ix_(pool, floor.starts)].astype(np.float64).mean(axis=1)
    chosen = [int(np.argmin(to_pickups))]
    nearest = floor.travel[pool[chosen[0]], pool].astype(np.int64)
    while len(chosen) < min(count, pool.size):
        k = int(np.argmax(nearest))
        chosen.append(k)
        nearest = np.minimum(nearest, floor.travel[pool[k], pool])
    return pool[np.asarray(chosen)]


# --------------------------------------------------------------------------- the planner


@dataclass(frozen=True)
class TrafficEvent:
    """Something the planner refused: ``kind`` ``unreachable`` (a goal no route reaches)."""

    robot: int
    kind: str
    detail: str


@dataclass
class StepMoves:
    """What one :meth:`Traffic.step` did, per robot (``(A,)`` bool each).

    ``moved``: entered or went on along an edge (a move of SPEC §3: one step of distance);
    ``arrived``: reached a node this step (its node is :attr:`Traffic.node`); ``waited``: had a
    target (other than the node it stands on) and stood still; ``events``: refused requests.
    """

    moved: npt.NDArray[np.bool_]
    arrived: npt.NDArray[np.bool_]
    waited: npt.NDArray[np.bool_]
    events: list[TrafficEvent]


class Traffic:
    """The fleet's positions on a floor and the PIBT planner that moves them one step.

    ``node[j]`` is the last node robot ``j`` reached; while it is on an edge ``next[j]`` is the
    edge's end node and ``left[j]`` the steps until it arrives (``next = -1`` on a node).
    """

    def __init__(
        self,
        floor: Floor,
        nodes: Sequence[int] | npt.ArrayLike,
        seed: int = 0,
        *,
        staging: int = 0,
    ) -> None:
        self.roads = roads_of(floor)
        self.floor = floor
        node = np.array(nodes, dtype=np.int64).reshape(-1)  # its own copy: steps move it
        n = floor.num_nodes
        bad = np.flatnonzero((node < 0) | (node >= n))
        if bad.size:
            raise TrafficError(f"robot {int(bad[0])}", f"node {int(node[bad[0]])} is no node")
        seen: dict[int, int] = {}
        for j, u in enumerate(node.tolist()):
            if u in seen:
                raise TrafficError(
                    f"robot {j}",
                    f"stands on node {floor.layout.nodes[u].id!r} with robot {seen[u]} "
                    "(with traffic on each node holds one robot)",
                )
            seen[u] = j
        self.node = node
        a = node.size
        self.next = np.full(a, -1, dtype=np.int64)
        self.left = np.zeros(a, dtype=np.int64)
        self.elapsed = np.zeros(a, dtype=np.int64)
        rng = np.random.default_rng([int(seed), 0x7AFF1C])
        self.tie = rng.permutation(a).astype(np.int64)  # lower: higher priority on ties
        self.salt = int(rng.integers(0, 1 << 32))  # the seed's part of the candidates' hash
        self.stopped = np.zeros(a, dtype=bool)  # robots stopped by a refused goal
        self.stopped_goal = np.full(a, -1, dtype=np.int64)  # the goal each was refused
        self._blocked: frozenset[int] = frozenset()  # nodes of stopped robots
        self._columns: dict[int, np.ndarray] = {}  # goal -> travel times around them
        self.spots = staging_spots(floor, staging)  # where idle robots wait
        self.spot = np.full(a, -1, dtype=np.int64)  # each robot's spot (index), -1: none
        self.spot_owner = np.full(self.spots.size, -1, dtype=np.int64)
        self.t = 0

    @property
    def num_robots(self) -> int:
        return int(self.node.size)

    def position(self) -> npt.NDArray[np.int64]:
        """``(A, 3)``: ``node, next, left`` of every robot (a row of a replay log)."""
        return np.stack([self.node, self.next, self.left], axis=1).copy()

    # ------------------------------------------------------------------ one step

    def goals(
        self, goal: npt.NDArray[np.int64], loaded: npt.NDArray[np.bool_]
    ) -> tuple[list[int], list[int], list[TrafficEvent]]:
        """Each robot's effective goal and priority class for this step (see the module)."""
        roads, travel = self.roads, self.floor.travel
        spur = roads.spur
        eff: list[int] = []
        cls: list[int] = []
        events: list[TrafficEvent] = []
        for j in range(self.num_robots):
            u = int(self.next[j]) if self.next[j] >= 0 else int(self.node[j])
            g = int(goal[j])
            if g >= 0 and travel[u, g] >= UNREACHABLE:
                if not self.stopped[j] or self.stopped_goal[j] != g:
                    nodes = self.floor.layout.nodes
                    events.append(
                        TrafficEvent(
                            j,
                            "unreachable",
                            f"no route from {nodes[u].id!r} to {nodes[g].id!r}: robot {j} stopped",
                        )
                    )
                self.stopped[j] = True
                self.stopped_goal[j] = g
                g = IDLE
            elif g >= 0:
                self.stopped[j] = False
            s = int(spur[u])
            if self.stopped[j]:
                eff.append(u)
                cls.append(1)
            elif s >= 0 and ((g < 0 and not roads.park[u]) or (g >= 0 and spur[g] != s)):
                eff.append(int(roads.spur_exit[s]) if g < 0 else g)
                cls.append(4)
            elif g >= 0:
                eff.append(g)
                cls.append(3 if loaded[j] else 2)
            else:
                eff.append(self._staging_goal(j, u))
                cls.append(1)
        return eff, cls, events

    def _staging_goal(self, j: int, u: int) -> int:
        """An idle robot's goal: its staging spot (kept while it stays idle; the nearest spot
        no other robot holds, ties to the first spot), or its node without spots."""
        if not self.spots.size:
            return u
        if self.spot[j] < 0:
            free = self.spot_owner < 0
            if not free.any():
                return u
            d = np.where(free, self.floor.travel[u, self.spots], UNREACHABLE)
            k = int(np.argmin(d))
            if d[k] >= UNREACHABLE:
                return u
            self.spot[j], self.spot_owner[k] = k, j
        return int(self.spots[self.spot[j]])

    def _release_spots(self, goal: npt.NDArray[np.int64]) -> None:
        busy = (goal >= 0) & (self.spot >= 0)
        self.spot_owner[self.spot[busy]] = -1
        self.spot[busy] = -1

    def _column(self, goal: int) -> np.ndarray:
        """Travel times to ``goal`` from every node on the floor without the nodes of stopped
        robots (they stand there until they get a goal they can reach), so that robots route
        round them; the floor's own times where no way round is left."""
        if goal not in self._columns:
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import dijkstra

            roads, n = self.roads, self.floor.num_nodes
            src = np.repeat(np.arange(n), np.diff(roads.ptr))
            dst = roads.nbr.astype(np.int64)
            keep = ~np.isin(src, list(self._blocked)) & ~np.isin(dst, list(self._blocked))
            reverse = csr_matrix(
                (roads.steps[keep].astype(np.float64), (dst[keep], src[keep])), shape=(n, n)
            )
            d = dijkstra(reverse, directed=True, indices=goal)
            col = np.where(np.isfinite(d), d, UNREACHABLE).astype(np.int64)
            around = col < UNREACHABLE
            base = self.floor.travel[:, goal].astype(np.int64)
            self._columns[goal] = np.where(around, col, base)
        return self._columns[goal]

    def plan(
        self, goal: npt.ArrayLike, loaded: npt.ArrayLike | None = None
    ) -> tuple[list[int], list[TrafficEvent]]:
        """Every robot's node for the next step (for a robot on an edge: the edge's end)
        toward ``goal`` (``(A,)`` nodes, ``-1`` idle), without moving anyone. ``loaded``
        (``(A,)`` bool): robots carrying a load, which go before those heading for a pickup."""
        goal_a = np.asarray(goal, dtype=np.int64).reshape(-1)
        if goal_a.size != self.num_robots:
            raise TrafficError("goal", f"expected {self.num_robots} goals, got {goal_a.size}")
        load_a = (
            np.zeros(self.num_robots, dtype=bool)
            if loaded is None
            else np.asarray(loaded, dtype=bool).reshape(-1)
        )
        if load_a.size != self.num_robots:
            raise TrafficError("loaded", f"expected {self.num_robots} flags, got {load_a.size}")
        n = self.floor.num_nodes
        bad = np.flatnonzero((goal_a >= n) | (goal_a < IDLE))
        if bad.size:
            raise TrafficError(f"goal[{int(bad[0])}]", f"node {int(goal_a[bad[0]])} is no node")
        self._release_spots(goal_a)
        eff, cls, events = self.goals(goal_a, load_a)
        roads, travel = self.roads, self.floor.travel
        spur, ptr, nbr, steps = roads.spur, roads.ptr, roads.nbr.tolist(), roads.steps.tolist()
        node = self.node.tolist()
        a = self.num_robots
        occ_now = [-1] * n
        occ_next = [-1] * n
        plan = [-1] * a
        inside = [0] * len(roads.spur_exit)  # robots in (or entering) each spur
        for j in range(a):
            nxt = int(self.next[j])
            if nxt >= 0:
                plan[j] = nxt
                occ_next[nxt] = j
                where = nxt
            else:
                occ_now[node[j]] = j
                where = node[j]
                if self.stopped[j]:  # a stopped robot keeps its node: nobody pushes it
                    plan[j] = node[j]
                    occ_next[node[j]] = j
            if spur[where] >= 0:
                inside[spur[where]] += 1
        spur_l = spur.tolist()
        blocked = frozenset(
            int(self.node[j]) for j in np.flatnonzero(self.stopped & (self.next < 0))
        )
        if blocked != self._blocked:
            self._blocked, self._columns = blocked, {}
        salt = (self.t * 40503 + self.salt) & 0xFFFFFFFF  # ties: a hash of node, step, robot

        def pibt(i: int, parent: int) -> bool:
            u, g = node[i], eff[i]
            col = self._column(g) if blocked else travel[:, g]
            lo, hi = int(ptr[u]), int(ptr[u + 1])
            cands = [
                (
                    steps[k] + int(col[nbr[k]]),
                    occ_now[nbr[k]] >= 0,
                    (nbr[k] * 2654435761 + salt + i * 97) & 0xFFFFFFFF,
                    nbr[k],
                )
                for k in range(lo, hi)
            ]
            cands.append((1 + int(col[u]), True, 1 << 32, u))  # staying: last among equals
            cands.sort()
            su = spur_l[u]
            for _, _, _, v in cands:
                if occ_next[v] >= 0:
                    continue
                if parent >= 0 and v == node[parent]:
                    continue
                sv = spur_l[v]
                if sv >= 0 and sv != su:  # entering a spur: only an empty one, only to its goal
                    if inside[sv] or spur_l[g] != sv:
                        continue
                    inside[sv] += 1
                occ_next[v] = i
                plan[i] = v
                k = occ_now[v]
                if k >= 0 and k != i and plan[k] < 0 and not pibt(k, i):
                    continue
                return True
            occ_next[u] = i
            plan[i] = u
            return False

        order = sorted(
            (j for j in range(a) if self.next[j] < 0),
            key=lambda j: (-cls[j], -int(self.elapsed[j]), int(self.tie[j])),
        )
        limit = sys.getrecursionlimit()
        if limit < 4 * a + 200:
            sys.setrecursionlimit(4 * a + 200)
        try:
            for j in order:
                if plan[j] < 0:
                    pibt(j, -1)
        finally:
            sys.setrecursionlimit(limit)
        self._eff = eff
        return plan, events

    def step(self, goal: npt.ArrayLike, loaded: npt.ArrayLike | None = None) -> StepMoves:
        """Plan and apply one step toward ``goal`` (``(A,)`` nodes, ``-1`` idle; ``loaded``:
        see :meth:`plan`)."""
        plan, events = self.plan(goal, loaded)
        goal_a = np.asarray(goal, dtype=np.int64).reshape(-1)
        eff = self._eff
        a = self.num_robots
        moved = np.zeros(a, dtype=bool)
        arrived = np.zeros(a, dtype=bool)
        waited = np.zeros(a, dtype=bool)
        edge_steps = self.roads.edge_steps
        for j in range(a):
            if self.next[j] >= 0:  # on an edge: one step further
                moved[j] = True
                self.left[j] -= 1
                if self.left[j] == 0:
                    self.node[j], self.next[j] = self.next[j], -1
                    arrived[j] = True
                continue
            u, v = int(self.node[j]), plan[j]
            if v == u:
                waited[j] = bool(goal_a[j] >= 0) and eff[j] != u  # a task's target, not a spot
                continue
            moved[j] = True
            s = edge_steps[(u, v)]
            if s == 1:
                self.node[j] = v
                arrived[j] = True
            else:
                self.next[j], self.left[j] = v, s - 1
        at_goal = (self.next < 0) & (self.node == np.asarray(eff, dtype=np.int64))
        self.elapsed = np.where(at_goal, 0, self.elapsed + 1)
        self.t += 1
        return StepMoves(moved, arrived, waited, events)


# --------------------------------------------------------------------------- the checker


@dataclass
class Conflicts:
    """What :func:`count_conflicts` found in a replayed log."""

    vertex: int = 0  # two robots on one node at one step
    edge: int = 0  # two robots on one edge (or an edge and its reverse) at one step
    invalid: int = 0  # a position change no edge of the floor explains (teleport, bad steps)
    first: list[str] = field(default_factory=list)  # the first few, described

    @property
    def total(self) -> int:
        return self.vertex + self.edge + self.invalid

    def _note(self, text: str) -> None:
        if len(self.first) < 10:
            self.first.append(text)


def count_conflicts(floor: Floor, log: npt.ArrayLike) -> Conflicts:
    """Replay ``log`` ``(T, A, 3)`` — each step's ``node, next, left`` per robot, as
    :meth:`Traffic.position` writes it (a robot on a node has ``next = -1``) — and count
    conflicts under SPEC §10's rules: one robot per node; one robot per edge and its reverse
    (a robot uses edge ``u → v`` from the step it leaves ``u`` until it reaches ``v``); every
    change of position a move along an edge of the floor taking its steps."""
    roads = roads_of(floor)
    steps = roads.edge_steps
    log_a = np.asarray(log, dtype=np.int64)
    if log_a.ndim != 3 or log_a.shape[2] != 3:
        raise TrafficError("log", f"expected (steps, robots, 3), got shape {log_a.shape}")
    out = Conflicts()
    ids = [n.id for n in floor.layout.nodes]
    for t in range(log_a.shape[0]):
        row = log_a[t]
        on_node = row[:, 1] < 0
        nodes = row[on_node, 0]
        if nodes.size != np.unique(nodes).size:
            vals, counts = np.unique(nodes, return_counts=True)
            for v in vals[counts > 1]:
                out.vertex += 1
                out._note(f"step {t}: robots share node {ids[int(v)]!r}")
        if t == 0:
            continue
        prev = log_a[t - 1]
        used: dict[tuple[int, int], int] = {}
        for j in range(row.shape[0]):
            (u0, n0, l0), (u1, n1, l1) = prev[j].tolist(), row[j].tolist()
            edge: tuple[int, int] | None = None
            if n0 < 0:  # was on node u0
                if n1 < 0 and u1 == u0:
                    continue  # waited
                if n1 < 0:
                    ok = steps.get((u0, u1)) == 1
                    edge = (u0, u1)
                else:
                    ok = u1 == u0 and steps.get((u0, n1), 0) == l1 + 1 and l1 >= 1
                    edge = (u0, n1)
            else:  # was on edge u0 → n0 with l0 steps left
                edge = (u0, n0)
                arrives = n1 < 0 and u1 == n0
                ok = arrives if l0 == 1 else (u1 == u0 and n1 == n0 and l1 == l0 - 1)
            if not ok:
                out.invalid += 1
                out._note(f"step {t}: robot {j} moved from {prev[j].tolist()} to {row[j].tolist()}")
                continue
            key = (min(edge), max(edge))
            if key in used:
                out.edge += 1
                out._note(
                    f"step {t}: robots {used[key]} and {j} on edge "
                    f"{ids[edge[0]]!r}–{ids[edge[1]]!r}"
                )
            else:
                used[key] = j
    return out
