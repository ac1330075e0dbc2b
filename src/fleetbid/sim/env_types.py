"""The array types of the JAX environment (:mod:`fleetbid.sim.env`): static sizes, one episode's
padded arrays, the traced parameters, the dynamic state and the auction view.

Static vs dynamic as in gymnax: :class:`EnvShape` fixes a compiled program; :class:`EnvParams`
(K, N, the horizon, a layout's tables) are traced, so one program serves them all;
:class:`EnvState` changes every step. Every field carries its shape; multi-agent data are
stacked ``(A, …)`` arrays.

Two worlds (SPEC §10): on the report's grid (``EnvShape.num_nodes == 0``) positions are cells
``(…, 2)`` and the floor fields are None, so the grid program is the report's own; on a layout
positions are node indices ``(…, 1)``, :class:`FloorArrays` holds the layout's tables padded to
``num_nodes`` (one program serves every layout of that padded size) and the state carries each
robot's progress along its edge.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class EnvShape:
    """The static, padded sizes one compiled program serves."""

    num_agents: int  # A_max
    num_tasks: int  # M_max
    lookahead: int  # K_max
    queue: int  # N_max
    num_nodes: int = 0  # N_nodes: a layout's node count padded; 0: the report's grid
    traffic: bool = False  # SPEC §10 traffic on (a layout only): the PIBT planner moves robots

    def __post_init__(self) -> None:
        if self.num_agents < 1 or self.num_tasks < 1 or self.lookahead < 1 or self.queue < 0:
            raise ValueError(f"EnvShape needs A, M, K >= 1 and N >= 0, got {self}")
        if not 0 <= self.num_nodes < 2**15:
            raise ValueError(f"EnvShape needs 0 <= num_nodes < 32768, got {self.num_nodes}")
        if self.traffic and not self.num_nodes:
            raise ValueError("EnvShape: traffic needs a layout (num_nodes > 0)")

    @property
    def coords(self) -> int:
        """Coordinates of a position: 2 (a cell) on the grid, 1 (a node index) on a layout."""
        return 1 if self.num_nodes else 2


# Shape comments give one episode's shape; a batch appends its axes to every field, except
# those of FloorArrays: a batch shares one layout, and its tables have no batch axis.


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FloorArrays:
    """A layout's tables (:class:`fleetbid.core.floor.Floor`) padded to ``num_nodes`` nodes.

    Padded nodes are never a position (their rows are 0, their routes stay put). ``route``
    packs the next hop and its steps, ``next_hop | hop_steps << 16``: one gather per move.
    """

    travel: Array  # (N, N) int32, d(p, q) in steps
    route: Array  # (N, N) int32, next_hop[p, q] | hop_steps[p, q] << 16
    scaled: Array  # (N, 2) float32, node coordinates scaled to [0, 1]
    span: Array  # () int32, the largest finite travel time (>= 1)
    ident: Array  # () int32, which host Floor these are (for to_auction_view)

    @property
    def num_nodes(self) -> int:
        return int(self.travel.shape[0])

    def distance(self, p: Array, q: Array) -> Array:
        """``d(p, q)`` of node indices (no coordinate axis) broadcast against each other."""
        flat = self.travel.reshape(-1)
        return flat.at[p * self.num_nodes + q].get(mode="promise_in_bounds")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RoadArrays:
    """A floor's road graph (:class:`fleetbid.core.traffic.Roads`) and staging spots, padded to
    ``N`` nodes, ``D`` out-neighbours, ``S`` spurs and ``P`` spots (no batch axis)."""

    nbr: Array  # (N, D) int32 out-neighbours in the reference's order, -1 padded
    steps: Array  # (N, D) int32 their steps
    spur: Array  # (N,) int32 spur of each node, -1 on the core
    spur_exit: Array  # (S,) int32 the core node each spur hangs off
    park: Array  # (N,) bool park stations
    spots: Array  # (P,) int32 staging spots, -1 padded
    num_spots: Array  # () int32


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrafficState:
    """Each episode's planner state (:class:`~fleetbid.core.traffic.Traffic`'s fields)."""

    tie: Array  # (A,) int32 tie-breakers of the priority order (padded agents: largest)
    salt: Array  # () uint32 the seed's part of the candidates' hash
    elapsed: Array  # (A,) int32 steps since the robot last reached its goal
    stopped: Array  # (A,) bool stopped by an unreachable goal
    spot: Array  # (A,) int32 staging spot index or -1
    spot_owner: Array  # (P,) int32 robot holding each spot, -1 free, A for padding
    wait: Array  # (A,) int32 steps stood still with a target (SPEC §10 wait steps)
    conflicts: Array  # () int32 vertex and edge conflicts counted after each step (always 0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InstanceArrays:
    """One episode's instance (:class:`Instance`), padded to an :class:`EnvShape`."""

    width: Array  # () int32, W
    height: Array  # () int32, H
    agent_mask: Array  # (A,) bool, real agents
    agent_pos: Array  # (A, 2) int32, initial cells; (A, 1) nodes on a layout
    agent_ability: Array  # (A,) int32
    task_mask: Array  # (M,) bool, real tasks
    num_tasks: Array  # () int32, number of real tasks
    task_id: Array  # (M,) int32, external ids; -1 for padding
    task_start: Array  # (M, 2) int32; (M, 1) nodes on a layout
    task_end: Array  # (M, 2) int32; (M, 1) nodes on a layout
    task_create: Array  # (M,) int32, non-decreasing; NEVER for padding
    task_deadline: Array  # (M,) int32
    task_ability: Array  # (M,) int32


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvParams:
    """Per-episode settings; ``shape`` is static (part of the compiled program)."""

    lookahead: Array  # () int32, K with 1 <= K <= K_max
    queue: Array  # () int32, N with 0 <= N <= N_max
    max_steps: Array  # () int32, truncation step
    shape: EnvShape = dataclasses.field(metadata={"static": True})  # in the treedef, not a leaf
    floor: FloorArrays | None = None  # the layout's tables (no batch axis); None on the grid
    roads: RoadArrays | None = None  # traffic on: the road graph and spots (no batch axis)
    traffic_tie: Array | None = None  # traffic on: (A,) int32 priority tie-breakers
    traffic_salt: Array | None = None  # traffic on: () uint32 the seed's part of the hash


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvState:
    """Everything one episode carries between steps (what the next dispatch sees)."""

    inst: InstanceArrays
    params: EnvParams
    t: Array  # () int32, the clock
    agent_pos: Array  # (A, 2) int32, cells; (A, 1) nodes on a layout (the last reached)
    current: Array  # (A,) int32, current task index or -1
    loaded: Array  # (A,) bool, current task picked up (heading for its end cell)
    queue: Array  # (A, N_max + 1) int32, individual queue, head first, -1 padded
    queue_len: Array  # (A,) int32
    distance: Array  # (A,) int32, cells moved
    reward: Array  # (A,) int32, episode reward so far
    lookahead: Array  # (K_max,) int32, the first K tasks of the global queue, -1 padded
    next_task: Array  # () int32, first task index not yet in the look-ahead buffer
    completed: Array  # () int32, completed tasks
    task_assign: Array  # (M,) int32, step of assignment or -1
    task_pickup: Array  # (M,) int32, step of pickup or -1
    task_complete: Array  # (M,) int32, step of completion or -1
    task_agent: Array  # (M,) int32, winner or -1
    task_agent_pos: Array  # (M, 2) int32, winner's cell at assignment (Table 9); (M, 1) node
    terminated: Array  # () bool, all real tasks complete
    truncated: Array  # () bool, t reached max_steps first
    edge_next: Array | None = None  # (A,) int32 on a layout: node at the end of its edge or -1
    edge_left: Array | None = None  # (A,) int32 on a layout: steps left to reach edge_next
    traffic: TrafficState | None = None  # traffic on: the planner's state

    @property
    def done(self) -> Array:
        return self.terminated | self.truncated

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.t.shape)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class View:
    """What one auction round may see (SPEC §5): a padded, array-only :class:`AuctionView`."""

    width: Array  # () int32
    height: Array  # () int32
    t: Array  # () int32
    queue_capacity: Array  # () int32, N
    max_steps: Array  # () int32
    num_slots: Array  # () int32, K
    agent_mask: Array  # (A,) bool, real agents
    agent_pos: Array  # (A, 2) int32, effective positions ((A, 1) nodes on a layout)
    agent_ability: Array  # (A,) int32
    agent_held: Array  # (A,) int32, current + individual queue
    agent_eligible: Array  # (A,) bool, real and held < N + 1
    slot_task: Array  # (K_max,) int32, task index in the slot or -1
    slot_valid: Array  # (K_max,) bool
    task_start: Array  # (K_max, 2) int32, 0 for empty slots
    task_end: Array  # (K_max, 2) int32
    task_ability: Array  # (K_max,) int32
    task_deadline: Array  # (K_max,) int32
    task_create: Array  # (K_max,) int32
    floor: FloorArrays | None = None  # the layout's tables; None on the grid

    @property
    def bid_shape(self) -> tuple[int, ...]:
        """``(A_max, K_max, *batch)``: the shape of ``bids``."""
        return (self.agent_mask.shape[0], self.slot_valid.shape[0], *self.t.shape)

    def capable(self) -> Array:
        """``(A, K_max)``: the slot holds a task the agent can serve (``a_j >= r_i``)."""
        return (self.agent_ability[:, None] >= self.task_ability[None]) & self.slot_valid[None]

    def distance_to_start(self) -> Array:
        """``(A, K_max)`` distance from each effective position to each task start: Manhattan
        on the grid, the travel time on a layout."""
        if self.floor is not None:
            return self.floor.distance(self.agent_pos[:, None, 0], self.task_start[None, :, 0])
        return jnp.abs(self.agent_pos[:, None] - self.task_start[None]).sum(axis=2)

    def task_length(self) -> Array:
        """``(K_max,)`` distance from each slot's start to its end (0 for empty slots)."""
        if self.floor is not None:
            return self.floor.distance(self.task_start[:, 0], self.task_end[:, 0])
        return jnp.abs(self.task_start - self.task_end).sum(axis=1)

    @property
    def span(self) -> Array:
        """The scale of distances: ``max(W + H − 2, 1)`` on the grid, the floor's largest
        travel time on a layout."""
        if self.floor is not None:
            return self.floor.span
        return jnp.maximum(self.width + self.height - 2, 1)


Policy = Callable[[Array, View], Array]
"""A bid policy: ``(key, view) -> view.bid_shape`` int32 levels."""
