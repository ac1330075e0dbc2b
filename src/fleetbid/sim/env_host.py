"""Host-side helpers of the JAX environment (:mod:`fleetbid.sim.env`): instances padded and
batched into arrays, episode settings, a layout's tables, batch axes, and the way back to the
NumPy world (auction views, SPEC §4 metrics).

A layout (SPEC §10) enters as :class:`~fleetbid.sim.env_types.FloorArrays` in
:class:`~fleetbid.sim.env_types.EnvParams` (``make_params(..., floor=...)``), padded to the
shape's ``num_nodes``; every episode of a batch shares it, so its tables have no batch axis
and :func:`unstack`, :func:`to_leading` and :func:`to_trailing` leave them as they are (with
``jax.vmap``, map the floor with ``in_axes`` None).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from fleetbid.core.floor import Floor
from fleetbid.core.types import AuctionView
from fleetbid.sim.env_ops import I32, NODE_BITS, UNSET
from fleetbid.sim.env_traffic import road_arrays, traffic_constants
from fleetbid.sim.env_types import (
    EnvParams,
    EnvShape,
    EnvState,
    FloorArrays,
    InstanceArrays,
    RoadArrays,
    View,
)
from fleetbid.sim.generator import generate, traffic_seed
from fleetbid.sim.metrics import episode_metrics
from fleetbid.sim.types import EnvConfig, Instance

T = TypeVar("T")

NEVER = np.iinfo(np.int32).max  # creation time of padded tasks: they never arrive

_FLOORS: dict[int, Floor] = {}  # FloorArrays.ident -> the host Floor (to_auction_view)


@functools.lru_cache(maxsize=32)
def floor_arrays(floor: Floor, num_nodes: int) -> FloorArrays:
    """``floor``'s tables padded to ``num_nodes`` nodes (cached per floor and size)."""
    n = floor.num_nodes
    if n > num_nodes:
        raise ValueError(f"layout {floor.map_id!r} has {n} nodes; does not fit {num_nodes}")
    if n >= 1 << NODE_BITS or int(floor.hop_steps.max(initial=0)) >= 1 << (31 - NODE_BITS):
        raise ValueError(f"layout {floor.map_id!r}: too many nodes or too long an edge")
    travel = np.zeros((num_nodes, num_nodes), dtype=np.int32)
    travel[:n, :n] = floor.travel
    route = np.tile(np.arange(num_nodes, dtype=np.int32)[:, None], (1, num_nodes))
    route[:n, :n] = floor.next_hop | (floor.hop_steps.astype(np.int32) << NODE_BITS)
    scaled = np.zeros((num_nodes, 2), dtype=np.float32)
    scaled[:n] = floor.scaled
    ident = len(_FLOORS)
    _FLOORS[ident] = floor
    return FloorArrays(
        travel=jnp.asarray(travel),
        route=jnp.asarray(route),
        scaled=jnp.asarray(scaled),
        span=jnp.asarray(floor.span, dtype=I32),
        ident=jnp.asarray(ident, dtype=I32),
    )


def host_floor(floor: FloorArrays) -> Floor:
    """The :class:`Floor` whose tables ``floor`` holds (made by :func:`floor_arrays`)."""
    return _FLOORS[int(np.asarray(floor.ident))]


def shape_of(instances: Sequence[Instance], lookahead: int, queue: int) -> EnvShape:
    """The smallest shape that holds all ``instances`` with look-ahead ``K`` and queue ``N``."""
    floors = {id(i.floor): i.floor for i in instances}
    if len(floors) > 1:
        raise ValueError("shape_of: the instances of one batch must share one layout (or grid)")
    (floor,) = floors.values()
    return EnvShape(
        num_agents=max(i.num_agents for i in instances),
        num_tasks=max(i.num_tasks for i in instances),
        lookahead=lookahead,
        queue=queue,
        num_nodes=0 if floor is None else floor.num_nodes,
    )


def _padded(inst: Instance, shape: EnvShape) -> dict[str, Any]:
    """The fields of :class:`InstanceArrays` for one instance, as padded NumPy arrays."""
    a, m = inst.num_agents, inst.num_tasks
    if a > shape.num_agents or m > shape.num_tasks:
        raise ValueError(f"instance {inst.name!r} has A={a}, M={m}; does not fit {shape}")
    if np.any(np.diff(inst.task_create) < 0):
        raise ValueError(f"instance {inst.name!r}: tasks are not in creation order")
    if (inst.floor is None) != (shape.num_nodes == 0):
        world = "the grid" if inst.floor is None else f"layout {inst.floor.map_id!r}"
        raise ValueError(f"instance {inst.name!r} is on {world}; {shape} is not")
    if inst.floor is not None and inst.floor.num_nodes > shape.num_nodes:
        raise ValueError(
            f"instance {inst.name!r}: layout of {inst.floor.num_nodes} nodes; does not fit {shape}"
        )

    def pad(x: np.ndarray, n: int, fill: int) -> np.ndarray:
        out = np.full((n, *x.shape[1:]), fill, dtype=np.int32)
        out[: x.shape[0]] = x
        return out

    return {
        "width": np.int32(inst.width),
        "height": np.int32(inst.height),
        "agent_mask": np.arange(shape.num_agents) < a,
        "agent_pos": pad(inst.agent_pos, shape.num_agents, 0),
        "agent_ability": pad(inst.agent_ability, shape.num_agents, 0),
        "task_mask": np.arange(shape.num_tasks) < m,
        "num_tasks": np.int32(m),
        "task_id": pad(inst.task_id, shape.num_tasks, UNSET),
        "task_start": pad(inst.task_start, shape.num_tasks, 0),
        "task_end": pad(inst.task_end, shape.num_tasks, 0),
        "task_create": pad(inst.task_create, shape.num_tasks, NEVER),
        "task_deadline": pad(inst.task_deadline, shape.num_tasks, 0),
        "task_ability": pad(inst.task_ability, shape.num_tasks, 0),
    }


def pad_instance(inst: Instance, shape: EnvShape) -> InstanceArrays:
    """One instance padded to ``shape`` (its tasks in queue order, as ``Instance`` keeps them).

    On a layout give ``make_params`` the instance's floor (``floor=inst.floor``)."""
    return InstanceArrays(**{k: jnp.asarray(v) for k, v in _padded(inst, shape).items()})


def stack_instances(instances: Sequence[Instance], shape: EnvShape) -> InstanceArrays:
    """A batch: every field gets a trailing batch axis of ``len(instances)``; on a layout the
    instances must share one floor (the batch's ``make_params(..., floor=...)``)."""
    if len({id(inst.floor) for inst in instances}) > 1:
        raise ValueError("stack_instances: the instances of one batch must share one layout")
    fields = [_padded(inst, shape) for inst in instances]
    return InstanceArrays(
        **{k: jnp.asarray(np.stack([f[k] for f in fields], axis=-1)) for k in fields[0]}
    )


def make_params(
    shape: EnvShape,
    lookahead: int | Sequence[int],
    queue: int | Sequence[int],
    max_steps: int | Sequence[int],
    floor: Floor | None = None,
    *,
    traffic_seeds: int | Sequence[int] = 0,
    num_agents: int | Sequence[int] | None = None,
    staging: int | None = None,
) -> EnvParams:
    """Episode settings; give sequences (or scalars with a sequence elsewhere) for a batch.

    ``floor``: the layout of the episodes (shared by a batch), for a shape with ``num_nodes``;
    None on the grid. With ``shape.traffic``: ``traffic_seeds`` (one per episode, as
    :class:`~fleetbid.sim.reference.ReferenceSim`'s ``traffic_seed``), the episodes' real robot
    counts ``num_agents`` (default: the shape's) and the ``staging`` spots (default: half the
    robots, as the reference)."""
    k, n, h = (np.asarray(x, dtype=np.int64) for x in (lookahead, queue, max_steps))
    k, n, h = np.broadcast_arrays(k, n, h)
    if np.any(k < 1) or np.any(k > shape.lookahead):
        raise ValueError(f"lookahead: K must lie in 1..{shape.lookahead}, got {k.tolist()}")
    if np.any(n < 0) or np.any(n > shape.queue):
        raise ValueError(f"queue: N must lie in 0..{shape.queue}, got {n.tolist()}")
    if np.any(h < 1):
        raise ValueError(f"max_steps: must be >= 1, got {h.tolist()}")
    if (floor is None) != (shape.num_nodes == 0):
        raise ValueError(f"floor: a shape with num_nodes > 0 needs its layout, got {shape}")
    extra: dict[str, Any] = {}
    if shape.traffic:
        assert floor is not None
        seeds, agents = np.broadcast_arrays(
            np.asarray(traffic_seeds, dtype=np.int64),
            np.asarray(shape.num_agents if num_agents is None else num_agents, dtype=np.int64),
        )
        seeds, agents = np.broadcast_arrays(seeds, agents, k)[:2]
        spots = {int(a) // 2 if staging is None else staging for a in agents.reshape(-1)}
        if len(spots) > 1:
            raise ValueError("traffic: the episodes of one batch need one number of spots")
        ties, salts = [], []
        for seed, a in zip(seeds.reshape(-1), agents.reshape(-1), strict=True):
            tie, salt = traffic_constants(int(a), shape.num_agents, int(seed))
            ties.append(tie)
            salts.append(salt)
        tie_a = np.stack(ties, axis=-1).reshape(shape.num_agents, *k.shape)
        extra = {
            "roads": road_arrays(floor, shape.num_nodes, spots.pop()),
            "traffic_tie": jnp.asarray(tie_a, dtype=I32),
            "traffic_salt": jnp.asarray(np.asarray(salts, dtype=np.uint32).reshape(k.shape)),
        }
    return EnvParams(
        lookahead=jnp.asarray(k, dtype=I32),
        queue=jnp.asarray(n, dtype=I32),
        max_steps=jnp.asarray(h, dtype=I32),
        shape=shape,
        floor=None if floor is None else floor_arrays(floor, shape.num_nodes),
        **extra,
    )


def generate_batch(
    cfg: EnvConfig,
    seed: int,
    episodes: int | Sequence[int],
    shape: EnvShape | None = None,
    task_episode: int | None = None,
) -> tuple[InstanceArrays, EnvParams]:
    """Episodes ``0 … episodes-1`` (or the listed ones) of ``seed``, batched and padded.

    ``shape`` defaults to the config's own sizes (on a layout, its node count);
    ``task_episode`` fixes the task set as in :func:`fleetbid.sim.generator.generate`.
    """
    ids = list(range(episodes) if isinstance(episodes, int) else episodes)
    instances = [generate(cfg, seed, e, task_episode=task_episode) for e in ids]
    floor = cfg.floor
    if shape is None:
        nodes = 0 if floor is None else floor.num_nodes
        shape = EnvShape(
            cfg.num_agents, cfg.num_tasks, cfg.lookahead, cfg.queue, nodes, traffic=cfg.traffic
        )
    b = len(instances)
    params = make_params(
        shape,
        [cfg.lookahead] * b,
        [cfg.queue] * b,
        [cfg.horizon] * b,
        floor,
        traffic_seeds=[traffic_seed(seed, e) for e in ids],
        num_agents=cfg.num_agents,
    )
    return stack_instances(instances, shape), params


def _per_episode(fn: Any, tree: T) -> T:
    """``fn`` on every leaf of ``tree`` but the layout's tables (which have no batch axis)."""

    def shared(x: Any) -> bool:
        return isinstance(x, FloorArrays | RoadArrays)

    def one(x: Any) -> Any:
        return x if shared(x) else fn(x)

    return jax.tree_util.tree_map(one, tree, is_leaf=shared)


def unstack(tree: T, index: int) -> T:
    """Episode ``index`` of a batched pytree (state, view, instance arrays, params)."""
    return _per_episode(lambda x: x[..., index], tree)


def to_leading(tree: T) -> T:
    """A batched pytree with its (last) batch axis moved to the front, as ``jax.vmap`` wants."""
    return _per_episode(lambda x: jnp.moveaxis(x, -1, 0), tree)


def to_trailing(tree: T) -> T:
    """The inverse of :func:`to_leading`."""
    return _per_episode(lambda x: jnp.moveaxis(x, 0, -1), tree)


def to_auction_view(v: View) -> AuctionView:
    """A single episode's view as the NumPy :class:`AuctionView` (real agents and slots only;
    on a layout with its :class:`Floor`)."""
    h = jax.device_get(dataclasses.replace(v, floor=None))  # not the floor's tables
    a = int(np.sum(h.agent_mask))
    k = int(h.num_slots)

    def i64(x: Any) -> np.ndarray:
        return np.asarray(x, dtype=np.int64)

    return AuctionView(
        grid=(int(h.width), int(h.height)),
        t=int(h.t),
        queue_capacity=int(h.queue_capacity),
        agent_pos=i64(h.agent_pos[:a]),
        agent_ability=i64(h.agent_ability[:a]),
        agent_held=i64(h.agent_held[:a]),
        agent_eligible=np.asarray(h.agent_eligible[:a], dtype=bool),
        slot_valid=np.asarray(h.slot_valid[:k], dtype=bool),
        task_start=i64(h.task_start[:k]),
        task_end=i64(h.task_end[:k]),
        task_ability=i64(h.task_ability[:k]),
        task_deadline=i64(h.task_deadline[:k]),
        task_create=i64(h.task_create[:k]),
        max_steps=int(h.max_steps),
        floor=None if v.floor is None else host_floor(v.floor),
    )


def metrics(state: EnvState) -> dict[str, float]:
    """SPEC §4 metrics of one (finished or truncated) episode, as the reference computes them."""
    s = jax.device_get(state)
    if np.ndim(s.t):
        raise ValueError("metrics: expected one episode; use batch_metrics for a batch")
    agents, tasks = np.asarray(s.inst.agent_mask), np.asarray(s.inst.task_mask)
    start, end = np.asarray(s.inst.task_start)[tasks], np.asarray(s.inst.task_end)[tasks]
    floor = s.params.floor
    loaded = None if floor is None else np.asarray(floor.travel)[start[:, 0], end[:, 0]]
    out = episode_metrics(
        reward=float(np.asarray(s.reward)[agents].sum()),
        distance=float(np.asarray(s.distance)[agents].sum()),
        start=start,
        end=end,
        create=np.asarray(s.inst.task_create)[tasks],
        deadline=np.asarray(s.inst.task_deadline)[tasks],
        assign=np.asarray(s.task_assign)[tasks],
        complete=np.asarray(s.task_complete)[tasks],
        steps=int(s.t),
        truncated=bool(s.truncated),
        loaded=loaded,
    )
    if s.traffic is not None:
        done = float(out["completed"])
        waits = float(np.asarray(s.traffic.wait)[agents].sum())
        out["wait_steps_mean"] = waits / done if done else float("nan")
        out["conflicts"] = float(s.traffic.conflicts)
    return out


def batch_metrics(state: EnvState) -> list[dict[str, float]]:
    """SPEC §4 metrics of every episode of a state with one (trailing) batch axis."""
    s = jax.device_get(state)
    if len(s.batch_shape) != 1:
        raise ValueError(f"batch_metrics: expected one batch axis, got {s.batch_shape}")
    return [metrics(unstack(s, i)) for i in range(s.batch_shape[0])]
