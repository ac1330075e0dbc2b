"""Traffic on (SPEC §10) in the JAX environment: the PIBT planner of
:mod:`fleetbid.core.traffic` as one traced function, move for move the same.

:class:`fleetbid.core.traffic.Traffic` is the specification; this module computes the same
plan with the same rules in the same order, written for XLA:

- the per-robot loop of its ``goals`` is vectorised, but for the staging spots, which robots
  take in index order (a ``fori_loop``);
- the recursive ``pibt(i, parent)`` becomes one ``while_loop`` over an explicit stack: each
  iteration either starts the next robot of the priority order or tries the next candidate of
  the robot on top of the stack. A candidate taken from a robot that has no move yet pushes that
  robot; a robot out of candidates stays and pops (its parent goes on with its next candidate);
  a success ends the whole chain, as the recursion returns ``True`` all the way up. Each robot
  is pushed at most once a step, so the loop ends after at most ``A · (D + 2)`` iterations
  (``D`` the largest out-degree);
- candidates are ranked with ``lexsort`` on the same keys as the tuples of the reference
  (steps + travel time, occupied, staying last, the 32-bit hash, the node), the hash computed in
  ``uint32`` arithmetic, which wraps exactly like the reference's ``& 0xFFFFFFFF``.

One episode's function is written without batch axes and mapped over the trailing batch axis of
the environment's arrays with ``jax.vmap(…, in_axes=-1)``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.core.floor import Floor
from fleetbid.core.layout import UNREACHABLE
from fleetbid.core.traffic import roads_of, staging_spots
from fleetbid.sim.env_ops import I32, UNSET
from fleetbid.sim.env_types import RoadArrays, TrafficState

Array = jax.Array
U32 = jnp.uint32
HASH_MUL = 2654435761
SALT_MUL = 40503
ROBOT_MUL = 97
BIG = np.iinfo(np.int32).max


@functools.lru_cache(maxsize=32)
def road_arrays(floor: Floor, num_nodes: int, staging: int) -> RoadArrays:
    """``floor``'s road graph padded to ``num_nodes`` nodes, with ``staging`` spots."""
    roads = roads_of(floor)
    n = floor.num_nodes
    deg = np.diff(roads.ptr)
    d = max(int(deg.max(initial=0)), 1)
    nbr = np.full((num_nodes, d), -1, dtype=np.int32)
    steps = np.zeros((num_nodes, d), dtype=np.int32)
    for u in range(n):
        a, b = int(roads.ptr[u]), int(roads.ptr[u + 1])
        nbr[u, : b - a] = roads.nbr[a:b]
        steps[u, : b - a] = roads.steps[a:b]
    spur = np.full(num_nodes, -1, dtype=np.int32)
    spur[:n] = roads.spur
    exits = np.zeros(max(roads.spur_exit.size, 1), dtype=np.int32)
    exits[: roads.spur_exit.size] = roads.spur_exit
    park = np.zeros(num_nodes, dtype=bool)
    park[:n] = roads.park
    spots = staging_spots(floor, staging)
    padded_spots = np.full(max(spots.size, 1), -1, dtype=np.int32)
    padded_spots[: spots.size] = spots
    return RoadArrays(
        nbr=jnp.asarray(nbr),
        steps=jnp.asarray(steps),
        spur=jnp.asarray(spur),
        spur_exit=jnp.asarray(exits),
        park=jnp.asarray(park),
        spots=jnp.asarray(padded_spots),
        num_spots=jnp.asarray(spots.size, dtype=I32),
    )


def traffic_constants(num_agents: int, shape_agents: int, seed: int) -> tuple[np.ndarray, int]:
    """``(tie, salt)`` exactly as :class:`~fleetbid.core.traffic.Traffic` draws them from
    ``seed`` for ``num_agents`` robots, ``tie`` padded to ``shape_agents``."""
    rng = np.random.default_rng([int(seed), 0x7AFF1C])
    tie = np.full(shape_agents, BIG, dtype=np.int32)
    tie[:num_agents] = rng.permutation(num_agents)
    salt = int(rng.integers(0, 1 << 32))
    return tie, salt


def initial_state(roads: RoadArrays, tie: Array, salt: Array) -> TrafficState:
    """The planner state at ``t = 0`` (``tie`` ``(A, *batch)``, ``salt`` ``(*batch)``)."""
    batch = salt.shape
    a = tie.shape[0]
    p = roads.spots.shape[0]
    owner = jnp.where(jnp.arange(p) < roads.num_spots, UNSET, a).astype(I32)
    zeros = jnp.zeros((a, *batch), dtype=I32)
    return TrafficState(
        tie=tie.astype(I32),
        salt=salt.astype(U32),
        elapsed=zeros,
        stopped=jnp.zeros((a, *batch), dtype=bool),
        spot=jnp.full((a, *batch), UNSET, dtype=I32),
        spot_owner=jnp.broadcast_to(owner.reshape(p, *([1] * len(batch))), (p, *batch)).astype(I32),
        wait=zeros,
        conflicts=jnp.zeros(batch, dtype=I32),
    )


def _plan_one(
    roads: RoadArrays,
    travel: Array,
    node: Array,
    nxt: Array,
    ts: TrafficState,
    goal: Array,
    loaded: Array,
    mask: Array,
    t: Array,
) -> tuple[Array, Array, TrafficState]:
    """One episode's plan (no batch axes): ``(plan, eff, state)`` as ``Traffic.plan``."""
    a = node.shape[0]
    n = travel.shape[0]
    d = roads.nbr.shape[1]
    on_edge = nxt >= 0
    u = jnp.where(on_edge, nxt, node)

    # release the spots of robots that got a task
    busy = (goal >= 0) & (ts.spot >= 0) & mask
    owner = ts.spot_owner.at[jnp.where(busy, ts.spot, roads.spots.shape[0])].set(UNSET, mode="drop")
    spot = jnp.where(busy, UNSET, ts.spot)

    # goals and classes (Traffic.goals)
    g = goal
    unreachable = (g >= 0) & (travel[u, jnp.maximum(g, 0)] >= UNREACHABLE)
    stopped = jnp.where(unreachable, True, jnp.where(g >= 0, False, ts.stopped))
    g = jnp.where(unreachable, -1, g)
    s = roads.spur[u]
    in_spur = s >= 0
    g_spur = roads.spur[jnp.maximum(g, 0)]
    exiting = ~stopped & in_spur & (((g < 0) & ~roads.park[u]) | ((g >= 0) & (g_spur != s)))
    targeted = ~stopped & ~exiting & (g >= 0)
    idle = ~stopped & ~exiting & (g < 0)
    exit_node = roads.spur_exit[jnp.maximum(s, 0)]
    eff = jnp.where(exiting, jnp.where(g < 0, exit_node, g), jnp.where(targeted, g, u))
    cls = jnp.where(exiting, 4, jnp.where(targeted, jnp.where(loaded, 3, 2), 1))

    # staging spots, in robot order: only the robots that need a new one loop
    want = idle & mask & (roads.num_spots > 0)
    need = want & (spot < 0)
    agents = jnp.arange(a, dtype=I32)

    def first_from(need: Array, j: Array) -> Array:
        return jnp.min(jnp.where(need & (agents >= j), agents, a)).astype(I32)

    def stage_cond(c: tuple[Array, Array, Array]) -> Array:
        return c[0] < a

    def stage(c: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
        j, spot, owner = c
        free = owner < 0
        dist = jnp.where(free, travel[u[j], jnp.maximum(roads.spots, 0)], UNREACHABLE)
        k = jnp.argmin(dist).astype(I32)
        take = dist[k] < UNREACHABLE
        spot = spot.at[j].set(jnp.where(take, k, spot[j]))
        owner = owner.at[jnp.where(take, k, owner.shape[0])].set(j, mode="drop")
        return first_from(need, j + 1), spot, owner

    start = first_from(need, jnp.asarray(0, I32))
    _, spot, owner = jax.lax.while_loop(stage_cond, stage, (start, spot, owner))
    has = want & (spot >= 0)
    eff = jnp.where(has, roads.spots[jnp.maximum(spot, 0)], eff)

    # reservations
    on_node = mask & ~on_edge
    occ_now = jnp.full(n, UNSET, I32).at[jnp.where(on_node, node, n)].set(agents, mode="drop")
    occ_next = (
        jnp.full(n, UNSET, I32).at[jnp.where(mask & on_edge, nxt, n)].set(agents, mode="drop")
    )
    held = on_node & stopped  # a stopped robot keeps its node: nobody pushes it
    occ_next = occ_next.at[jnp.where(held, node, n)].set(agents, mode="drop")
    plan = jnp.where(mask & on_edge, nxt, jnp.where(held, node, UNSET)).astype(I32)
    num_spurs = roads.spur_exit.shape[0]
    inside = (
        jnp.zeros(num_spurs, I32).at[jnp.where(mask & in_spur, s, num_spurs)].add(1, mode="drop")
    )

    # priority order: on-node robots by class, elapsed (both descending), tie
    order = jnp.lexsort((ts.tie, -ts.elapsed, -cls, ~on_node)).astype(I32)
    n_on = on_node.sum().astype(I32)
    salt = t.astype(U32) * U32(SALT_MUL) + ts.salt

    # every robot's candidates, ranked as the reference's tuples (computed once: they depend on
    # the robots' nodes and goals only)
    vs = roads.nbr[node]  # (A, D)
    valid = vs >= 0
    v0 = jnp.maximum(vs, 0)
    dist = jnp.where(valid, roads.steps[node] + travel[v0, eff[:, None]], BIG)
    occ = occ_now[v0] >= 0
    h = v0.astype(U32) * U32(HASH_MUL) + salt + agents[:, None].astype(U32) * U32(ROBOT_MUL)
    all_v = jnp.concatenate([vs, node[:, None]], axis=1)
    all_d = jnp.concatenate([dist, (1 + travel[node, eff])[:, None]], axis=1)
    all_o = jnp.concatenate([occ, jnp.ones((a, 1), bool)], axis=1)
    all_s = jnp.concatenate([jnp.zeros((a, d), bool), jnp.ones((a, 1), bool)], axis=1)
    all_h = jnp.concatenate([h, jnp.zeros((a, 1), U32)], axis=1)
    rank = jnp.lexsort((all_v, all_h, all_s, all_o, all_d), axis=1)
    cands = jnp.take_along_axis(all_v, rank, axis=1).astype(I32)  # (A, D + 1)

    stack = jnp.zeros(a + 1, I32)
    ptr = jnp.zeros(a + 1, I32)

    slot = jnp.arange(a, dtype=I32)  # positions in the priority order
    cidx = jnp.arange(d + 1, dtype=I32)  # candidate places

    def next_root(o: Array, plan: Array) -> Array:
        """The first position from ``o`` on whose robot has no move yet (``a``: none)."""
        pending = (plan[order] < 0) & (slot >= o) & (slot < n_on)
        return jnp.min(jnp.where(pending, slot, a)).astype(I32)

    def cond(c: tuple[Array, ...]) -> Array:
        o, depth = c[0], c[1]
        return (depth > 0) | (o < a)

    def body(c: tuple[Array, ...]) -> tuple[Array, ...]:
        o, depth, stack, ptr, occ_next, plan, inside = c
        # with an empty stack the next robot of the order starts a frame in this iteration
        starting = depth == 0
        root = order[jnp.minimum(o, a - 1)]
        level = jnp.where(starting, 1, depth)  # the stack depth with the frame worked on
        top = jnp.where(starting, root, stack[jnp.maximum(depth - 1, 0)])
        parent = jnp.where(level >= 2, stack[jnp.maximum(level - 2, 0)], UNSET)
        p = jnp.where(starting, 0, ptr[jnp.maximum(depth - 1, 0)])
        # the first candidate from p on that is free, not the parent's node, and allowed
        cand = cands[top]
        c0 = jnp.maximum(cand, 0)
        ut = node[top]
        sv, su = roads.spur[c0], roads.spur[ut]
        entering = (sv >= 0) & (sv != su)
        spur_ok = ~entering | ((inside[jnp.maximum(sv, 0)] == 0) & (roads.spur[eff[top]] == sv))
        parent_node = node[jnp.maximum(parent, 0)]
        fits = (
            (cidx >= p)
            & (cand >= 0)
            & (occ_next[c0] < 0)
            & ((parent < 0) | (cand != parent_node))
            & spur_ok
        )
        first = jnp.min(jnp.where(fits, cidx, d + 1)).astype(I32)
        ok = first <= d
        v = cand[jnp.minimum(first, d)]
        v0 = jnp.maximum(v, 0)
        enter = ok & entering[jnp.minimum(first, d)]
        k = occ_now[v0]
        push = ok & (k >= 0) & (k != top) & (plan[jnp.maximum(k, 0)] < 0)
        success = ok & ~push

        # updates
        stack = stack.at[jnp.where(starting, 0, a + 1)].set(root, mode="drop")
        ptr = ptr.at[level - 1].set(first + 1)
        occ_next = occ_next.at[jnp.where(ok, v0, ut)].set(top)
        plan = plan.at[top].set(jnp.where(ok, v, ut))
        inside = inside.at[jnp.where(enter, sv[jnp.minimum(first, d)], num_spurs)].add(
            1, mode="drop"
        )
        stack = stack.at[jnp.where(push, level, a + 1)].set(k, mode="drop")
        ptr = ptr.at[jnp.where(push, level, a + 1)].set(0, mode="drop")
        depth = jnp.where(push, level + 1, jnp.where(success, 0, level - 1)).astype(I32)
        o = jnp.where(depth == 0, next_root(jnp.where(starting, o + 1, o), plan), o)
        return o, depth, stack, ptr, occ_next, plan, inside

    zero = jnp.asarray(0, I32)
    init: tuple[Array, ...] = (next_root(zero, plan), zero, stack, ptr, occ_next, plan, inside)
    _, _, _, _, _, plan, _ = jax.lax.while_loop(cond, body, init)
    ts = dataclasses.replace(ts, stopped=stopped, spot=spot, spot_owner=owner)
    return plan, eff, ts


def _apply_one(
    roads: RoadArrays,
    node: Array,
    nxt: Array,
    left: Array,
    plan: Array,
    eff: Array,
    goal: Array,
    ts: TrafficState,
    mask: Array,
) -> tuple[Array, Array, Array, Array, Array, TrafficState]:
    """Apply one episode's plan (``Traffic.step``): new ``node, next, left``, ``moved``,
    ``arrived``, and the state with elapsed, wait steps and the conflict count updated."""
    on_edge = nxt >= 0
    # on an edge: one step further
    left_e = left - 1
    arrive_e = on_edge & (left_e == 0)
    # on a node: stay or enter the planned edge
    row = roads.nbr[node]
    match = row == plan[:, None]
    s = jnp.where(match, roads.steps[node], 0).sum(axis=1)
    go = mask & ~on_edge & (plan != node) & (plan >= 0)
    arrive_n = go & (s == 1)
    moved = mask & (on_edge | go)
    arrived = (mask & arrive_e) | arrive_n
    new_node = jnp.where(mask & arrive_e, nxt, jnp.where(arrive_n, plan, node))
    new_next = jnp.where(
        mask & arrive_e, UNSET, jnp.where(go & (s > 1), plan, jnp.where(mask, nxt, nxt))
    )
    new_left = jnp.where(mask & on_edge, left_e, jnp.where(go & (s > 1), s - 1, left))
    waited = mask & ~on_edge & ~go & (eff != node) & (goal >= 0)  # a task's target, not a spot
    at_goal = (new_next < 0) & (new_node == eff)
    elapsed = jnp.where(at_goal, 0, ts.elapsed + 1)

    # the step's conflicts: nodes holding two robots, robots beyond the first on an edge
    a = node.shape[0]
    n = roads.spur.shape[0]
    here = mask & (new_next < 0)
    counts = jnp.zeros(n, I32).at[jnp.where(here, new_node, n)].add(1, mode="drop")
    vertex = (counts > 1).sum()
    e_from = jnp.where(on_edge, node, node)
    e_to = jnp.where(on_edge, nxt, plan)
    using = moved
    lo, hi = jnp.minimum(e_from, e_to), jnp.maximum(e_from, e_to)
    key = jnp.where(using, lo * n + hi, -1 - jnp.arange(a))
    srt = jnp.sort(key)
    edge = ((srt[1:] == srt[:-1]) & (srt[1:] >= 0)).sum()
    ts = dataclasses.replace(
        ts,
        elapsed=elapsed.astype(I32),
        wait=(ts.wait + waited).astype(I32),
        conflicts=(ts.conflicts + vertex + edge).astype(I32),
    )
    return (
        new_node.astype(I32),
        new_next.astype(I32),
        new_left.astype(I32),
        moved,
        arrived,
        ts,
    )


def _step_one(
    roads: RoadArrays,
    travel: Array,
    node: Array,
    nxt: Array,
    left: Array,
    ts: TrafficState,
    goal: Array,
    loaded: Array,
    mask: Array,
    t: Array,
    active: Array,
) -> tuple[Array, Array, Array, Array, Array, TrafficState]:
    plan, eff, new_ts = _plan_one(roads, travel, node, nxt, ts, goal, loaded, mask, t)
    out = _apply_one(roads, node, nxt, left, plan, eff, goal, new_ts, mask)
    # a finished episode is frozen
    keep = lambda new, old: jnp.where(active, new, old)  # noqa: E731
    node2, next2, left2, moved, arrived, ts2 = out
    ts_final = jax.tree_util.tree_map(keep, ts2, ts)
    return (
        keep(node2, node),
        keep(next2, nxt),
        keep(left2, left),
        moved & active,
        arrived & active,
        ts_final,
    )


def traffic_move(
    roads: RoadArrays,
    travel: Array,
    node: Array,
    nxt: Array,
    left: Array,
    ts: TrafficState,
    goal: Array,
    loaded: Array,
    mask: Array,
    t: Array,
    active: Array,
) -> tuple[Array, Array, Array, Array, Array, TrafficState]:
    """One traffic step of every episode: ``(node, next, left, moved, arrived, state)``.

    Per-episode arrays carry the batch axes last (``node`` ``(A, *batch)``); ``roads`` and
    ``travel`` are the floor's, shared by the batch."""
    fn = _step_one
    for _ in range(t.ndim):
        fn = jax.vmap(fn, in_axes=(None, None, -1, -1, -1, -1, -1, -1, -1, -1, -1), out_axes=-1)
    return fn(roads, travel, node, nxt, left, ts, goal, loaded, mask, t, active)
