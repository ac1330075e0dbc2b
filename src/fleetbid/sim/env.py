"""The fast simulator: SPEC §3 as pure JAX functions over fixed, padded shapes.

One episode is a grid (or a floor layout, SPEC §10), ``A`` robots and ``M`` transport tasks
released over time. Each step runs one look-ahead auction round, then every robot with a task
moves one cell (on a layout: one step along its route)::

      global queue (arrived, unassigned tasks, creation order)
      ┌────┬────┬────┬────┬────┬────┬────┐
      │ t3 │ t5 │ t6 │ t8 │ t9 │ .. │ .. │   look-ahead set = first K (here K = 4)
      └────┴────┴────┴────┴────┴────┴────┘
      └──────── bids (A, K) ──┘                 agent j: cell, ability,
                  │  look-ahead rule + award    current task, individual
                  ▼                             queue of up to N more
      winner per slot (or -1) ───► tail of the winner's individual queue
                  │
      start: idle agents take their queue head   move: x first, then y (report Fig. 7)

**Shapes.** Shapes are static and padded: ``A_max`` agents, ``M_max`` tasks, ``K_max``
look-ahead slots and ``N_max`` queue places (:class:`EnvShape`). The grid, ``K``, ``N``,
``max_steps`` and the masks of real agents and tasks are per-episode arrays, so episodes of
different sizes share one compiled program. Padded agents are never eligible, never move and
get no reward (not even the team reward); padded tasks never arrive.

**Layouts** (SPEC §10, traffic off). A shape with ``num_nodes > 0`` serves every layout of at
most that many nodes: the layout's tables (:class:`FloorArrays`: travel times, routes, scaled
node coordinates, span) are traced arrays in ``params.floor``, shared by the batch, so layouts
of one padded size share one compiled program. Positions are node indices ``(…, 1)``; a robot
on a node takes its route's next edge and spends that edge's steps on it (``edge_next``,
``edge_left``), its position the last node reached; ``d(p, q)`` is the travel time. On the
grid these fields are None and the program is the report's, unchanged.

**Batches.** Every function takes arrays whose leading axes are the episode's own (agents,
tasks, slots, …) and whose *trailing* axes, if any, are batch axes: ``agent_pos`` is
``(A, 2)`` for one episode and ``(A, 2, B)`` for ``B`` of them, the clock ``()`` or ``(B,)``.
NumPy broadcasting aligns trailing axes, so the same code runs one episode or a batch, and on
CPUs XLA vectorises its loops along the long batch axis: about 2 to 5 times faster than
``jax.vmap``, whose leading batch axis leaves tiny minor axes of 2, A or K.
:func:`stack_instances` builds such batches; ``jax.vmap`` over single-episode arrays (see
:func:`to_leading`) works as well and gives the same results.

**Order.** The state between two steps is what the next dispatch sees: like
:class:`fleetbid.sim.reference.ReferenceSim`, the arrival of step ``t`` is done at the end of
step ``t - 1`` (and by :func:`reset` for ``t = 0``). Tasks are stored in queue order
(creation, then id), so the global queue is the arrived, unassigned tasks in index order; the
state keeps its first ``K`` in a small look-ahead buffer and the index of the first task not
yet in it, so a step never scans all ``M`` tasks.

- **Actions**: ``bids``, ``(A_max, K_max, *batch)`` levels ``0 … 10`` (0 = no bid), one per
  agent and look-ahead slot. Bids of ineligible or padded agents, of empty slots and of tasks
  the agent cannot serve count as 0; levels outside ``0 … 10`` are clipped (the NumPy core
  refuses them, but traced code cannot raise).
- **Observation**: :func:`observe` gives ``(A_max, K_max, *batch, NUM_FEATURES)`` float32
  features, equal to :func:`fleetbid.core.observation.observe` on the real agents and slots
  (bit for bit, but for the sign of the zeros of masked features); slots past ``K`` look like
  empty slots, padded agents' rows are 0 with the mask bit set.
- **Reward** per agent and step (report Eq. 12): −1 per move; +100 for a completion, −60 more if
  it is late; +50 to every real agent for every completion in the team.
- **Episode end**: ``terminated`` when all real tasks are complete, ``truncated`` at
  ``max_steps``. A finished episode is frozen: :func:`step` leaves it unchanged, rewards 0.

Example::

    >>> import jax
    >>> from fleetbid.sim import env
    >>> from fleetbid.sim.types import EnvConfig
    >>> inst, params = env.generate_batch(EnvConfig(), seed=1, episodes=8)  # 4A20T_K5_N0
    >>> state = jax.jit(env.reset)(inst, params)
    >>> run = jax.jit(lambda s, k: env.run_episode(env.auction_policy, s, k))
    >>> final = run(state, jax.random.key(0))
    >>> final.agent_pos.shape  # (A, 2, B)
    (4, 2, 8)
    >>> [m["completed"] for m in env.batch_metrics(final)]
    [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from fleetbid.core.auction import MAX_LEVEL, NUM_LEVELS
from fleetbid.core.observation import MAX_ABILITY, NUM_FEATURES, SLACK_CLIP
from fleetbid.sim.env_host import NEVER as NEVER  # re-exported: env.make_params etc.
from fleetbid.sim.env_host import batch_metrics as batch_metrics
from fleetbid.sim.env_host import floor_arrays as floor_arrays
from fleetbid.sim.env_host import generate_batch as generate_batch
from fleetbid.sim.env_host import make_params as make_params
from fleetbid.sim.env_host import metrics as metrics
from fleetbid.sim.env_host import pad_instance as pad_instance
from fleetbid.sim.env_host import shape_of as shape_of
from fleetbid.sim.env_host import stack_instances as stack_instances
from fleetbid.sim.env_host import to_auction_view as to_auction_view
from fleetbid.sim.env_host import to_leading as to_leading
from fleetbid.sim.env_host import to_trailing as to_trailing
from fleetbid.sim.env_host import unstack as unstack
from fleetbid.sim.env_ops import I32, move_on_floor, node_table
from fleetbid.sim.env_ops import auction_wins as _auction_wins
from fleetbid.sim.env_ops import div as _div
from fleetbid.sim.env_ops import floor_div as _floor_div
from fleetbid.sim.env_ops import iota as _iota
from fleetbid.sim.env_ops import lookahead_auction_jax as lookahead_auction_jax
from fleetbid.sim.env_ops import put as _put
from fleetbid.sim.env_ops import take as _take
from fleetbid.sim.env_ops import winners_of as _winners
from fleetbid.sim.env_traffic import initial_state, traffic_move
from fleetbid.sim.env_types import EnvParams as EnvParams  # re-exported: env.EnvState etc.
from fleetbid.sim.env_types import EnvShape as EnvShape
from fleetbid.sim.env_types import EnvState as EnvState
from fleetbid.sim.env_types import FloorArrays as FloorArrays
from fleetbid.sim.env_types import InstanceArrays as InstanceArrays
from fleetbid.sim.env_types import Policy as Policy
from fleetbid.sim.env_types import RoadArrays as RoadArrays
from fleetbid.sim.env_types import View as View
from fleetbid.sim.reference import COMPLETE_REWARD, LATE_PENALTY, MOVE_COST, TEAM_REWARD, UNSET

Array = jax.Array

MOVE = int(MOVE_COST)
COMPLETE = int(COMPLETE_REWARD)
LATE = int(LATE_PENALTY)
TEAM = int(TEAM_REWARD)


# --------------------------------------------------------------------------- reset and view


def _refill(state: EnvState) -> EnvState:
    """Arrival: top the look-ahead buffer up from the tasks that have arrived by ``state.t``.

    The buffer holds the first ``K`` queued tasks in index order; every task from
    ``next_task`` on is unassigned, so the next slots are simply ``next_task, next_task + 1,
    …`` as far as they have arrived (creation times are sorted, padding never arrives).
    """
    buf = state.lookahead
    num_tasks = state.inst.task_create.shape[0]
    filled = (buf >= 0).sum(axis=0)
    slot = _iota(buf.shape[0], buf)
    cand = state.next_task + slot - filled
    arrived = _take(state.inst.task_create, cand) <= state.t
    take = (slot >= filled) & (slot < state.params.lookahead) & (cand < num_tasks) & arrived
    return dataclasses.replace(
        state,
        lookahead=jnp.where(take, cand, buf).astype(I32),
        next_task=(state.next_task + take.sum(axis=0)).astype(I32),
    )


def reset(inst: InstanceArrays, params: EnvParams) -> EnvState:
    """The state at ``t = 0``, with the tasks created at 0 already queued."""
    shape = params.shape
    num_agents, num_tasks = inst.agent_mask.shape[0], inst.task_mask.shape[0]
    if (num_agents, num_tasks) != (shape.num_agents, shape.num_tasks):
        raise ValueError(f"instance arrays have A={num_agents}, M={num_tasks}; params say {shape}")
    coords = inst.agent_pos.shape[1]
    floor = params.floor
    if coords != shape.coords or (floor is None) != (shape.num_nodes == 0):
        raise ValueError(f"positions of {coords} coordinates (floor: {floor is not None}): {shape}")
    if floor is not None and floor.num_nodes != shape.num_nodes:
        raise ValueError(f"floor of {floor.num_nodes} nodes; params say {shape}")
    batch = inst.width.shape

    def full(lead: tuple[int, ...], value: int | bool, dtype: Any = I32) -> Array:
        return jnp.full((*lead, *batch), value, dtype=dtype)

    state = EnvState(
        inst=inst,
        params=params,
        t=full((), 0),
        agent_pos=inst.agent_pos.astype(I32),
        current=full((num_agents,), UNSET),
        loaded=full((num_agents,), False, bool),
        queue=full((num_agents, shape.queue + 1), UNSET),
        queue_len=full((num_agents,), 0),
        distance=full((num_agents,), 0),
        reward=full((num_agents,), 0),
        lookahead=full((shape.lookahead,), UNSET),
        next_task=full((), 0),
        completed=full((), 0),
        task_assign=full((num_tasks,), UNSET),
        task_pickup=full((num_tasks,), UNSET),
        task_complete=full((num_tasks,), UNSET),
        task_agent=full((num_tasks,), UNSET),
        task_agent_pos=full((num_tasks, coords), UNSET),
        terminated=full((), False, bool),
        truncated=jnp.broadcast_to(params.max_steps <= 0, batch),
        edge_next=None if floor is None else full((num_agents,), UNSET),
        edge_left=None if floor is None else full((num_agents,), 0),
        traffic=_traffic_start(params, batch),
    )
    return _refill(state)


def _traffic_start(params: EnvParams, batch: tuple[int, ...]) -> Any:
    """The planner's state at ``t = 0`` with traffic on, else None."""
    if not params.shape.traffic:
        return None
    if params.roads is None or params.traffic_tie is None or params.traffic_salt is None:
        raise ValueError("traffic: params need the road graph and tie-breakers (make_params)")
    return initial_state(params.roads, params.traffic_tie, params.traffic_salt)


def held(state: EnvState) -> Array:
    """``(A,)`` tasks each agent holds: its current task plus its individual queue."""
    return (state.current >= 0) + state.queue_len


def effective_position(state: EnvState) -> Array:
    """``(A, 2)`` end cell of the last task each agent holds, or its own cell if none."""
    places = _iota(state.queue.shape[1], state.queue, axis=1)
    tail = jnp.where(places == state.queue_len[:, None] - 1, state.queue, 0).sum(axis=1)
    last = jnp.where(state.queue_len > 0, tail, state.current)
    end = _take(state.inst.task_end, last)
    own = state.agent_pos
    if state.edge_next is not None:  # an idle robot pushed onto an edge: where it arrives
        own = jnp.where((state.edge_next >= 0)[:, None], state.edge_next[:, None], own)
    return jnp.where((last >= 0)[:, None], end, own)


def global_queue(state: EnvState) -> Array:
    """``(M,)`` bool: the global queue (arrived, unassigned real tasks; order = index order)."""
    inst = state.inst
    return inst.task_mask & (inst.task_create <= state.t) & (state.task_assign < 0)


def view(state: EnvState) -> View:
    """What the coming dispatch round sees."""
    inst, params = state.inst, state.params
    slot_task = state.lookahead
    valid = slot_task >= 0

    def slots(field: Array) -> Array:
        got = _take(field, slot_task)
        return jnp.where(valid[:, None] if got.ndim > valid.ndim else valid, got, 0)

    agent_held = held(state)
    return View(
        width=inst.width,
        height=inst.height,
        t=state.t,
        queue_capacity=params.queue,
        max_steps=params.max_steps,
        num_slots=params.lookahead,
        agent_mask=inst.agent_mask,
        agent_pos=effective_position(state),
        agent_ability=inst.agent_ability,
        agent_held=agent_held,
        agent_eligible=inst.agent_mask & (agent_held < params.queue + 1),
        slot_task=slot_task,
        slot_valid=valid,
        task_start=slots(inst.task_start),
        task_end=slots(inst.task_end),
        task_ability=slots(inst.task_ability),
        task_deadline=slots(inst.task_deadline),
        task_create=slots(inst.task_create),
        floor=params.floor,
    )


def observe_view(v: View) -> Array:
    """SPEC §6 features, ``(A_max, K_max, *batch, NUM_FEATURES)`` float32, as in the NumPy core.

    Positions are ``x / (W − 1)``, ``y / (H − 1)`` of cells on the grid, the floor's scaled node
    coordinates on a layout; distances are divided by :attr:`View.span`.
    """
    f32 = jnp.float32
    shape = v.bid_shape  # (A, K, *batch)
    floor = v.floor
    if floor is None:
        scale = (jnp.maximum(v.width - 1, 1).astype(f32), jnp.maximum(v.height - 1, 1).astype(f32))
    span = v.span.astype(f32)

    def per_agent(x: Array) -> Array:
        return jnp.broadcast_to(x[:, None], shape)

    def per_slot(x: Array) -> Array:
        return jnp.broadcast_to(x[None], shape)

    if floor is None:
        pos, start, end = (x.astype(f32) for x in (v.agent_pos, v.task_start, v.task_end))

        def xy(p: Array, c: int) -> Array:
            return _div(p[:, c], scale[c])
    else:
        pos, start, end = v.agent_pos[:, 0], v.task_start[:, 0], v.task_end[:, 0]

        def xy(p: Array, c: int) -> Array:
            return node_table(floor.scaled[:, c], p)

    valid = per_slot(v.slot_valid).astype(f32)
    slack = jnp.clip(_div((v.task_deadline - v.t).astype(f32), span), *SLACK_CLIP)
    d_task = _div(v.task_length().astype(f32), span)
    slot_index = _iota(shape[1], v.slot_valid).astype(f32)
    slot = _div(
        jnp.broadcast_to(slot_index, v.slot_valid.shape),
        jnp.maximum(v.num_slots - 1, 1).astype(f32),
    )
    agent = [
        xy(pos, 0),
        xy(pos, 1),
        _div(v.agent_ability.astype(f32), f32(MAX_ABILITY)),
        _div(v.agent_held.astype(f32), (v.queue_capacity + 1).astype(f32)),
        _div(
            jnp.broadcast_to(v.t, v.agent_mask.shape).astype(f32),
            jnp.maximum(v.max_steps, 1).astype(f32),
        ),
    ]
    task = [
        per_slot(xy(start, 0)),
        per_slot(xy(start, 1)),
        per_slot(xy(end, 0)),
        per_slot(xy(end, 1)),
        per_slot(_div(v.task_ability.astype(f32), f32(MAX_ABILITY))),
        per_slot(slack),
        _div(v.distance_to_start().astype(f32), span),
        per_slot(d_task),
        per_slot(slot),
    ]
    features = (
        [per_agent(x) for x in agent]
        + [x * valid for x in task]  # empty slots: task features 0, as the NumPy core does
        + [(~v.capable()).astype(f32)]
    )
    obs = jnp.stack(features, axis=-1)
    padded = jnp.zeros((NUM_FEATURES,), dtype=f32).at[-1].set(1.0)
    return jnp.where(per_agent(v.agent_mask)[..., None], obs, padded)


def observe(state: EnvState) -> Array:
    """``(A_max, K_max, *batch, NUM_FEATURES)`` float32 features of the coming dispatch round."""
    return observe_view(view(state))


# --------------------------------------------------------------------------- the step of §3


def _step_toward(pos: Array, target: Array) -> Array:
    """One cell toward ``target``: along x until it matches, then along y (report Fig. 7)."""
    dx = jnp.sign(target[:, 0] - pos[:, 0])
    dy = jnp.where(dx == 0, jnp.sign(target[:, 1] - pos[:, 1]), 0)
    return pos + jnp.stack([dx, dy], axis=1)


def step(state: EnvState, bids: Array) -> tuple[EnvState, Array]:
    """Dispatch with ``bids`` (``(A_max, K_max, *batch)`` levels), start, move, ``t + 1``, arrival.

    Returns the new state and this step's ``(A_max, *batch)`` float32 rewards. A finished
    episode is returned unchanged with zero rewards.
    """
    v = view(state)
    if bids.shape != v.bid_shape:
        raise ValueError(f"bids: expected shape {v.bid_shape}, got {bids.shape}")
    inst, params = state.inst, state.params
    num_tasks = inst.task_mask.shape[0]
    active = ~state.done
    t = state.t

    # 2. dispatch: mask, look-ahead auction, award
    biddable = (v.agent_eligible & active)[:, None] & v.capable()
    levels = jnp.where(biddable, jnp.clip(bids, 0, MAX_LEVEL), 0)
    wins = _auction_wins(levels)  # (A, K_max), at most one per row and column
    winners = _winners(wins)  # (K_max,)
    awarded = winners >= 0
    award_idx = jnp.where(awarded, state.lookahead, num_tasks)  # num_tasks: dropped
    won = wins.any(axis=1)
    won_task = jnp.where(wins, state.lookahead[None], 0).sum(axis=1)
    places = _iota(state.queue.shape[1], state.queue, axis=1)
    push = won[:, None] & (places == state.queue_len[:, None])
    queue = jnp.where(push, won_task[:, None], state.queue)
    queue_len = state.queue_len + won

    # the look-ahead buffer loses its awarded tasks, the others move up in order
    keep = (state.lookahead >= 0) & ~awarded
    rank = jnp.cumsum(keep, axis=0) - 1
    new_slot = _iota(keep.shape[0], keep[None], axis=0)
    moved = keep[None] & (rank[None] == new_slot)  # (new, old)
    lookahead = jnp.where(
        moved.any(axis=1), jnp.where(moved, state.lookahead[None], 0).sum(axis=1), UNSET
    )

    # 3. start: idle agents take the head of their queue; pickup now if on its start cell
    start_now = active & (state.current < 0) & (queue_len > 0)
    current = jnp.where(start_now, queue[:, 0], state.current)
    shifted = jnp.concatenate([queue[:, 1:], jnp.full_like(queue[:, :1], UNSET)], axis=1)
    queue = jnp.where(start_now[:, None], shifted, queue)
    queue_len = queue_len - start_now
    task_start, task_end = _take(inst.task_start, current), _take(inst.task_end, current)
    pickup_now = start_now & (state.agent_pos == task_start).all(axis=1)
    if state.edge_next is not None:  # on a node, not on an edge pushed aside (traffic on)
        pickup_now = pickup_now & (state.edge_next < 0)
    loaded = jnp.where(start_now, pickup_now, state.loaded)

    # 4. move one cell (a step along the route on a layout); pickup or completion on arrival
    moving = active & (current >= 0)
    target = jnp.where(loaded[:, None], task_end, task_start)
    edge: dict[str, Any] = {}
    stepped = moving  # robots that move this step (one step of distance, the move cost)
    if params.floor is None:
        pos = jnp.where(moving[:, None], _step_toward(state.agent_pos, target), state.agent_pos)
    elif params.shape.traffic:
        assert params.roads is not None and state.traffic is not None
        assert state.edge_next is not None and state.edge_left is not None
        goal = jnp.where(moving, target[:, 0], UNSET)
        node, edge["edge_next"], edge["edge_left"], stepped, reached, edge["traffic"] = (
            traffic_move(
                params.roads,
                params.floor.travel,
                state.agent_pos[:, 0],
                state.edge_next,
                state.edge_left,
                state.traffic,
                goal,
                loaded & moving,
                inst.agent_mask,
                t,
                active,
            )
        )
        pos = node[:, None]
    else:
        assert state.edge_next is not None and state.edge_left is not None
        pos, edge["edge_next"], edge["edge_left"] = move_on_floor(
            params.floor, state.agent_pos, target, moving, state.edge_next, state.edge_left
        )
    arrived = moving & (pos == target).all(axis=1)
    if params.shape.traffic:
        arrived = arrived & reached
    picked = arrived & ~loaded
    finished = arrived & loaded
    late = finished & (t + 1 > _take(inst.task_deadline, current))
    n_finished = finished.sum(axis=0, dtype=I32)
    reward = (
        MOVE * stepped + COMPLETE * finished + LATE * late + TEAM * n_finished * inst.agent_mask
    ).astype(I32)

    pickup_idx = jnp.where(pickup_now | picked, current, num_tasks)
    complete_idx = jnp.where(finished, current, num_tasks)
    winner_pos = _take(state.agent_pos, winners)
    state = dataclasses.replace(
        state,
        t=(t + active).astype(I32),
        agent_pos=pos.astype(I32),
        current=jnp.where(finished, UNSET, current).astype(I32),
        loaded=(loaded | picked) & ~finished,
        queue=queue.astype(I32),
        queue_len=queue_len.astype(I32),
        distance=(state.distance + stepped).astype(I32),
        reward=state.reward + reward,
        lookahead=lookahead.astype(I32),
        completed=(state.completed + n_finished).astype(I32),
        task_assign=_put(state.task_assign, award_idx, jnp.broadcast_to(t, award_idx.shape)),
        task_agent=_put(state.task_agent, award_idx, winners),
        task_agent_pos=_put(state.task_agent_pos, award_idx, winner_pos),
        task_pickup=_put(state.task_pickup, pickup_idx, jnp.where(pickup_now, t, t + 1)),
        task_complete=_put(
            state.task_complete, complete_idx, jnp.broadcast_to(t + 1, complete_idx.shape)
        ),
        **edge,
    )
    # 5. the clock has moved; 1. arrival of the next step
    state = _refill(state)
    terminated = state.completed == inst.num_tasks
    state = dataclasses.replace(
        state,
        terminated=terminated,
        truncated=~terminated & (state.t >= params.max_steps),
    )
    return state, reward.astype(jnp.float32)


# --------------------------------------------------------------------------- policies, rollouts


def _mix32(x: Array) -> Array:
    """A 32-bit integer hash with good avalanche (Wellons' ``lowbias32``)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def random_policy(key: Array, v: View) -> Array:
    """Uniform random levels 0–10 (an untrained network's behaviour), drawn from ``key``.

    One threefry draw seeds a counter-based hash over the ``(agent, slot, *batch)`` grid:
    XLA's threefry does not vectorise on CPUs, and drawing every level from it costs more
    than the whole step. Levels are uniform up to a relative bias of ``3e-9``.
    """
    seed = jax.random.bits(key, (2,), jnp.uint32)
    size = int(np.prod(v.bid_shape))
    counter = lax.iota(jnp.uint32, size).reshape(v.bid_shape)
    bits = _mix32(_mix32(counter ^ seed[0]) ^ seed[1])
    # floor(bits * 11 / 2**32) in 32-bit arithmetic, from the two 16-bit halves
    high, low = bits >> 16, bits & 0xFFFF
    return ((high * NUM_LEVELS + ((low * NUM_LEVELS) >> 16)) >> 16).astype(I32)


def auction_policy(key: Array, v: View) -> Array:
    """The report's hand-made bid: ``max(1, 10 - floor(10 d / (W + H - 2)))`` if capable
    (on a layout ``d`` is the travel time and ``W + H − 2`` the floor's span)."""
    span = v.span
    level = jnp.maximum(1, MAX_LEVEL - _floor_div(MAX_LEVEL * v.distance_to_start(), span))
    return jnp.where(v.capable(), level, 0).astype(I32)


def rollout(policy: Policy, state: EnvState, key: Array, num_steps: int) -> tuple[EnvState, Array]:
    """``num_steps`` steps with ``policy`` (``lax.scan``); the state and ``(T, A, *batch)`` rewards.

    Steps after an episode ends are no-ops, so ``num_steps = max(max_steps)`` runs whole
    episodes.
    """

    def body(carry: tuple[EnvState, Array], _: None) -> tuple[tuple[EnvState, Array], Array]:
        s, k = carry
        k, sub = jax.random.split(k)
        s, reward = step(s, policy(sub, view(s)))
        return (s, k), reward

    (state, _), rewards = lax.scan(body, (state, key), length=num_steps)
    return state, rewards


def run_episode(policy: Policy, state: EnvState, key: Array) -> EnvState:
    """Step with ``policy`` until every episode has ended (``lax.while_loop``); the final state."""

    def body(carry: tuple[EnvState, Array]) -> tuple[EnvState, Array]:
        s, k = carry
        k, sub = jax.random.split(k)
        s, _ = step(s, policy(sub, view(s)))
        return s, k

    state, _ = lax.while_loop(lambda c: ~c[0].done.all(), body, (state, key))
    return state


def sharded_run_episode(
    policy: Policy, devices: Sequence[jax.Device] | None = None
) -> Callable[[EnvState, Array], EnvState]:
    """:func:`run_episode` with the batch split over ``devices`` (default: every local device).

    Each device runs its share of the episodes in a ``lax.while_loop`` of its own, to the end of
    its own longest episode, with no exchange between the devices on the way: on a CPU started
    with ``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>`` that puts every core to
    work (``bench/bench_sim_layout.py --devices``), on several GPUs every GPU. The returned
    function, jitted, takes a batched state (from :func:`reset`; the batch, its trailing axis,
    a multiple of the device count) and a key, and returns the final state. Device ``d`` plays
    with ``jax.random.fold_in(key, d)``: a deterministic policy gives exactly the states of
    :func:`run_episode`, a random one other draws.
    """
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    devs = list(jax.local_devices() if devices is None else devices)
    mesh = Mesh(np.asarray(devs, dtype=object), ("batch",))

    def is_floor(x: Any) -> bool:
        return isinstance(x, FloorArrays | RoadArrays)

    def specs(state: EnvState) -> Any:
        def one(x: Any) -> Any:
            if is_floor(x):  # the layout's tables: on every device whole
                return jax.tree_util.tree_map(lambda _: P(), x)
            return P(*([None] * (x.ndim - 1)), "batch")

        return jax.tree_util.tree_map(one, state, is_leaf=is_floor)

    def local(state: EnvState, key: Array) -> EnvState:
        return run_episode(policy, state, jax.random.fold_in(key, lax.axis_index("batch")))

    compiled: dict[Any, Any] = {}

    def run(state: EnvState, key: Array) -> EnvState:
        batch = state.t.shape
        if len(batch) != 1 or batch[0] % len(devs):
            raise ValueError(
                f"batch: expected one batch axis of a multiple of {len(devs)} episodes "
                f"(the devices), got shape {batch}"
            )
        tree = jax.tree_util.tree_structure(state)
        if tree not in compiled:
            spec = specs(state)
            compiled[tree] = jax.jit(
                jax.shard_map(
                    local, mesh=mesh, in_specs=(spec, P()), out_specs=spec, check_vma=False
                )
            )
        return compiled[tree](state, key)

    return run
