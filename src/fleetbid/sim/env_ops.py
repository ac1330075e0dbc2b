"""Array helpers of the JAX environment (:mod:`fleetbid.sim.env`): per-episode gathers and
scatters over trailing batch axes, exact divisions, the SPEC §3 award rule and one move along a
layout's route (SPEC §10).

Everything here is a pure function of arrays shaped ``(lead…, *batch)``; the layout's tables
(:class:`~fleetbid.sim.env_types.FloorArrays`) have no batch axis and are read by flat index.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from fleetbid.sim.env_types import FloorArrays

Array = jax.Array

I32 = jnp.int32
UNSET = -1  # as fleetbid.sim.reference.UNSET
NODE_BITS = 16  # FloorArrays.route: next_hop | hop_steps << NODE_BITS
NODE_MASK = (1 << NODE_BITS) - 1


# --------------------------------------------------------------------------- array helpers


def iota(n: int, like: Array, axis: int = 0) -> Array:
    """``0 … n-1`` along ``axis``, shaped to broadcast against ``like`` (size-1 elsewhere)."""
    shape = [1] * like.ndim
    shape[axis] = n
    return jnp.arange(n, dtype=I32).reshape(shape)


def take(table: Array, idx: Array) -> Array:
    """``table[idx]`` per episode: ``(M, *batch)`` by ``(I, *batch)`` → ``(I, *batch)``.

    Cells, ``(M, 2, *batch)``, are gathered one coordinate at a time: a gather of 2-wide
    slices puts the slice axis last and costs a transpose in every fusion that reads it.
    """
    if table.ndim > idx.ndim:
        return jnp.stack([take(table[:, c], idx) for c in range(table.shape[1])], axis=1)
    idx = jnp.clip(idx, 0, table.shape[0] - 1)
    return jnp.take_along_axis(table, idx, axis=0, mode="promise_in_bounds")


def put(table: Array, idx: Array, value: Array | int) -> Array:
    """``table[idx] = value`` per episode (``take``'s shapes); indices ``>= M`` are dropped."""
    extra = table.ndim - idx.ndim
    idx = idx.reshape(idx.shape[:1] + (1,) * extra + idx.shape[1:])
    rest = jnp.indices(table.shape[1:], sparse=True)
    return table.at[(idx, *rest)].set(value, mode="drop")


def div(x: Array, d: Array) -> Array:
    """``x / d`` as an IEEE division, like NumPy's.

    XLA rewrites a division by a broadcast value into a multiplication by its reciprocal,
    which is off by one ulp for about a quarter of the operands; the barrier hides the
    broadcast, so the features equal those of :mod:`fleetbid.core.observation` bit for bit.
    """
    return x / lax.optimization_barrier(jnp.broadcast_to(d, x.shape))


def floor_div(x: Array, d: Array) -> Array:
    """``x // d`` for integers ``0 <= x < 2**24``, ``d >= 1``, without integer division.

    Integer division does not vectorise on CPUs; the float estimate is off by at most one,
    and the integer correction makes it exact.
    """
    q = jnp.floor(x.astype(jnp.float32) / d.astype(jnp.float32)).astype(I32)
    q = q - (q * d > x)
    return q + ((q + 1) * d <= x)


# --------------------------------------------------------------------------- the auction


def auction_wins(levels: Array) -> Array:
    """``(A, K, *batch)`` bool: agent ``j`` wins slot ``k`` under the SPEC §3 rule."""
    num_agents, num_slots = levels.shape[:2]
    best = jnp.argmax(levels, axis=1)  # first maximum: earliest slot
    kept = jnp.where(iota(num_slots, levels, axis=1) == best[:, None], levels, 0)
    winner = jnp.argmax(kept, axis=0)  # first maximum: lowest agent index
    return (iota(num_agents, levels) == winner[None]) & (kept > 0)


def winners_of(wins: Array) -> Array:
    """``(K, *batch)`` the winning agent of each slot, or -1, from the wins matrix."""
    agents = iota(wins.shape[0], wins)
    return jnp.where(wins.any(axis=0), jnp.where(wins, agents, 0).sum(axis=0), -1).astype(I32)


def lookahead_auction_jax(bids: Array) -> Array:
    """SPEC §3 award rule on ``(A, K, *batch)`` levels: the winner per slot, or -1.

    Equal to :func:`fleetbid.core.auction.lookahead_auction`: each agent keeps its highest
    bid (earliest slot on ties), each slot goes to its highest non-zero kept bid (lowest
    agent index on ties).
    """
    levels = jnp.asarray(bids, dtype=I32)
    num_agents, num_slots = levels.shape[:2]
    if num_agents == 0 or num_slots == 0:
        return jnp.full(levels.shape[1:], -1, dtype=I32)
    return winners_of(auction_wins(levels))


# --------------------------------------------------------------------------- layouts


def node_table(table: Array, nodes: Array) -> Array:
    """``table[nodes]`` of a per-node table without batch axis: ``(N,)`` by any index shape."""
    return table.at[nodes].get(mode="promise_in_bounds")


def move_on_floor(
    floor: FloorArrays,
    pos: Array,
    target: Array,
    moving: Array,
    edge_next: Array,
    edge_left: Array,
) -> tuple[Array, Array, Array]:
    """One move step on a layout (:meth:`fleetbid.sim.reference.ReferenceSim._advance`):
    ``(pos, edge_next, edge_left)`` after it.

    A ``moving`` robot on a node (``edge_left == 0``) takes the route's next edge toward its
    ``target`` node; every move step takes one step off the edge, and the robot's position
    becomes the edge's end node at the last of them. ``pos``/``target`` are ``(A, 1, *batch)``
    node positions; robots that do not move keep everything.
    """
    u = pos[:, 0]
    route = (
        floor.route.reshape(-1).at[u * floor.num_nodes + target[:, 0]].get(mode="promise_in_bounds")
    )
    on_node = edge_left == 0
    nxt = jnp.where(on_node, route & NODE_MASK, edge_next)
    left = jnp.where(on_node, route >> NODE_BITS, edge_left) - 1
    reached = moving & (left <= 0)
    new_pos = jnp.where(reached, nxt, u)[:, None]
    new_next = jnp.where(reached, UNSET, jnp.where(moving, nxt, edge_next))
    return new_pos, new_next.astype(I32), jnp.where(moving, left, edge_left).astype(I32)
