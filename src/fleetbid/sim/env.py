"""The fast simulator: SPEC §3 as pure JAX functions over fixed, padded shapes.

One episode is a grid, ``A`` robots and ``M`` transport tasks released over time. Each step
runs one look-ahead auction round, then every robot with a task moves one cell::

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
from collections.abc import Sequence
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from fleetbid.core.auction import MAX_LEVEL, NUM_LEVELS
from fleetbid.core.observation import MAX_ABILITY, NUM_FEATURES, SLACK_CLIP
from fleetbid.core.types import AuctionView
from fleetbid.sim.env_types import EnvParams as EnvParams  # re-exported: env.EnvState etc.
from fleetbid.sim.env_types import EnvShape as EnvShape
from fleetbid.sim.env_types import EnvState as EnvState
from fleetbid.sim.env_types import InstanceArrays as InstanceArrays
from fleetbid.sim.env_types import Policy as Policy
from fleetbid.sim.env_types import View as View
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import episode_metrics
from fleetbid.sim.reference import COMPLETE_REWARD, LATE_PENALTY, MOVE_COST, TEAM_REWARD, UNSET
from fleetbid.sim.types import EnvConfig, Instance

Array = jax.Array
T = TypeVar("T")

I32 = jnp.int32
NEVER = np.iinfo(np.int32).max  # creation time of padded tasks: they never arrive
MOVE = int(MOVE_COST)
COMPLETE = int(COMPLETE_REWARD)
LATE = int(LATE_PENALTY)
TEAM = int(TEAM_REWARD)


# --------------------------------------------------------------------------- array helpers


def _iota(n: int, like: Array, axis: int = 0) -> Array:
    """``0 … n-1`` along ``axis``, shaped to broadcast against ``like`` (size-1 elsewhere)."""
    shape = [1] * like.ndim
    shape[axis] = n
    return jnp.arange(n, dtype=I32).reshape(shape)


def _take(table: Array, idx: Array) -> Array:
    """``table[idx]`` per episode: ``(M, *batch)`` by ``(I, *batch)`` → ``(I, *batch)``.

    Cells, ``(M, 2, *batch)``, are gathered one coordinate at a time: a gather of 2-wide
    slices puts the slice axis last and costs a transpose in every fusion that reads it.
    """
    if table.ndim > idx.ndim:
        return jnp.stack([_take(table[:, c], idx) for c in range(table.shape[1])], axis=1)
    idx = jnp.clip(idx, 0, table.shape[0] - 1)
    return jnp.take_along_axis(table, idx, axis=0, mode="promise_in_bounds")


def _put(table: Array, idx: Array, value: Array | int) -> Array:
    """``table[idx] = value`` per episode (``_take``'s shapes); indices ``>= M`` are dropped."""
    extra = table.ndim - idx.ndim
    idx = idx.reshape(idx.shape[:1] + (1,) * extra + idx.shape[1:])
    rest = jnp.indices(table.shape[1:], sparse=True)
    return table.at[(idx, *rest)].set(value, mode="drop")


def _div(x: Array, d: Array) -> Array:
    """``x / d`` as an IEEE division, like NumPy's.

    XLA rewrites a division by a broadcast value into a multiplication by its reciprocal,
    which is off by one ulp for about a quarter of the operands; the barrier hides the
    broadcast, so the features equal those of :mod:`fleetbid.core.observation` bit for bit.
    """
    return x / lax.optimization_barrier(jnp.broadcast_to(d, x.shape))


def _floor_div(x: Array, d: Array) -> Array:
    """``x // d`` for integers ``0 <= x < 2**24``, ``d >= 1``, without integer division.

    Integer division does not vectorise on CPUs; the float estimate is off by at most one,
    and the integer correction makes it exact.
    """
    q = jnp.floor(x.astype(jnp.float32) / d.astype(jnp.float32)).astype(I32)
    q = q - (q * d > x)
    return q + ((q + 1) * d <= x)


# --------------------------------------------------------------------------- the auction


def _auction_wins(levels: Array) -> Array:
    """``(A, K, *batch)`` bool: agent ``j`` wins slot ``k`` under the SPEC §3 rule."""
    num_agents, num_slots = levels.shape[:2]
    best = jnp.argmax(levels, axis=1)  # first maximum: earliest slot
    kept = jnp.where(_iota(num_slots, levels, axis=1) == best[:, None], levels, 0)
    winner = jnp.argmax(kept, axis=0)  # first maximum: lowest agent index
    return (_iota(num_agents, levels) == winner[None]) & (kept > 0)


def _winners(wins: Array) -> Array:
    """``(K, *batch)`` the winning agent of each slot, or -1, from the wins matrix."""
    agents = _iota(wins.shape[0], wins)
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
    return _winners(_auction_wins(levels))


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
        task_agent_pos=full((num_tasks, 2), UNSET),
        terminated=full((), False, bool),
        truncated=jnp.broadcast_to(params.max_steps <= 0, batch),
    )
    return _refill(state)


def held(state: EnvState) -> Array:
    """``(A,)`` tasks each agent holds: its current task plus its individual queue."""
    return (state.current >= 0) + state.queue_len


def effective_position(state: EnvState) -> Array:
    """``(A, 2)`` end cell of the last task each agent holds, or its own cell if none."""
    places = _iota(state.queue.shape[1], state.queue, axis=1)
    tail = jnp.where(places == state.queue_len[:, None] - 1, state.queue, 0).sum(axis=1)
    last = jnp.where(state.queue_len > 0, tail, state.current)
    end = _take(state.inst.task_end, last)
    return jnp.where((last >= 0)[:, None], end, state.agent_pos)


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
    )


def observe_view(v: View) -> Array:
    """SPEC §6 features, ``(A_max, K_max, *batch, NUM_FEATURES)`` float32, as in the NumPy core."""
    f32 = jnp.float32
    shape = v.bid_shape  # (A, K, *batch)
    sx = jnp.maximum(v.width - 1, 1).astype(f32)
    sy = jnp.maximum(v.height - 1, 1).astype(f32)
    span = jnp.maximum(v.width + v.height - 2, 1).astype(f32)

    def per_agent(x: Array) -> Array:
        return jnp.broadcast_to(x[:, None], shape)

    def per_slot(x: Array) -> Array:
        return jnp.broadcast_to(x[None], shape)

    pos = v.agent_pos.astype(f32)
    start = v.task_start.astype(f32)
    end = v.task_end.astype(f32)
    valid = per_slot(v.slot_valid).astype(f32)
    slack = jnp.clip(_div((v.task_deadline - v.t).astype(f32), span), *SLACK_CLIP)
    d_task = _div(jnp.abs(v.task_start - v.task_end).sum(axis=1).astype(f32), span)
    slot_index = _iota(shape[1], v.slot_valid).astype(f32)
    slot = _div(
        jnp.broadcast_to(slot_index, v.slot_valid.shape),
        jnp.maximum(v.num_slots - 1, 1).astype(f32),
    )
    agent = [
        _div(pos[:, 0], sx),
        _div(pos[:, 1], sy),
        _div(v.agent_ability.astype(f32), f32(MAX_ABILITY)),
        _div(v.agent_held.astype(f32), (v.queue_capacity + 1).astype(f32)),
        _div(
            jnp.broadcast_to(v.t, v.agent_mask.shape).astype(f32),
            jnp.maximum(v.max_steps, 1).astype(f32),
        ),
    ]
    task = [
        per_slot(_div(start[:, 0], sx)),
        per_slot(_div(start[:, 1], sy)),
        per_slot(_div(end[:, 0], sx)),
        per_slot(_div(end[:, 1], sy)),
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
    loaded = jnp.where(start_now, pickup_now, state.loaded)

    # 4. move one cell; pickup or completion on arrival
    moving = active & (current >= 0)
    target = jnp.where(loaded[:, None], task_end, task_start)
    pos = jnp.where(moving[:, None], _step_toward(state.agent_pos, target), state.agent_pos)
    arrived = moving & (pos == target).all(axis=1)
    picked = arrived & ~loaded
    finished = arrived & loaded
    late = finished & (t + 1 > _take(inst.task_deadline, current))
    n_finished = finished.sum(axis=0, dtype=I32)
    reward = (
        MOVE * moving + COMPLETE * finished + LATE * late + TEAM * n_finished * inst.agent_mask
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
        distance=(state.distance + moving).astype(I32),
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
    """The report's hand-made bid: ``max(1, 10 - floor(10 d / (W + H - 2)))`` if capable."""
    span = jnp.maximum(v.width + v.height - 2, 1)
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


# --------------------------------------------------------------------------- host-side helpers


def shape_of(instances: Sequence[Instance], lookahead: int, queue: int) -> EnvShape:
    """The smallest shape that holds all ``instances`` with look-ahead ``K`` and queue ``N``."""
    return EnvShape(
        num_agents=max(i.num_agents for i in instances),
        num_tasks=max(i.num_tasks for i in instances),
        lookahead=lookahead,
        queue=queue,
    )


def _padded(inst: Instance, shape: EnvShape) -> dict[str, Any]:
    """The fields of :class:`InstanceArrays` for one instance, as padded NumPy arrays."""
    a, m = inst.num_agents, inst.num_tasks
    if a > shape.num_agents or m > shape.num_tasks:
        raise ValueError(f"instance {inst.name!r} has A={a}, M={m}; does not fit {shape}")
    if np.any(np.diff(inst.task_create) < 0):
        raise ValueError(f"instance {inst.name!r}: tasks are not in creation order")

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
    """One instance padded to ``shape`` (its tasks in queue order, as ``Instance`` keeps them)."""
    return InstanceArrays(**{k: jnp.asarray(v) for k, v in _padded(inst, shape).items()})


def stack_instances(instances: Sequence[Instance], shape: EnvShape) -> InstanceArrays:
    """A batch: every field gets a trailing batch axis of ``len(instances)``."""
    fields = [_padded(inst, shape) for inst in instances]
    return InstanceArrays(
        **{k: jnp.asarray(np.stack([f[k] for f in fields], axis=-1)) for k in fields[0]}
    )


def make_params(
    shape: EnvShape,
    lookahead: int | Sequence[int],
    queue: int | Sequence[int],
    max_steps: int | Sequence[int],
) -> EnvParams:
    """Episode settings; give sequences (or scalars with a sequence elsewhere) for a batch."""
    k, n, h = (np.asarray(x, dtype=np.int64) for x in (lookahead, queue, max_steps))
    k, n, h = np.broadcast_arrays(k, n, h)
    if np.any(k < 1) or np.any(k > shape.lookahead):
        raise ValueError(f"lookahead: K must lie in 1..{shape.lookahead}, got {k.tolist()}")
    if np.any(n < 0) or np.any(n > shape.queue):
        raise ValueError(f"queue: N must lie in 0..{shape.queue}, got {n.tolist()}")
    if np.any(h < 1):
        raise ValueError(f"max_steps: must be >= 1, got {h.tolist()}")
    return EnvParams(
        lookahead=jnp.asarray(k, dtype=I32),
        queue=jnp.asarray(n, dtype=I32),
        max_steps=jnp.asarray(h, dtype=I32),
        shape=shape,
    )


def generate_batch(
    cfg: EnvConfig,
    seed: int,
    episodes: int | Sequence[int],
    shape: EnvShape | None = None,
    task_episode: int | None = None,
) -> tuple[InstanceArrays, EnvParams]:
    """Episodes ``0 … episodes-1`` (or the listed ones) of ``seed``, batched and padded.

    ``shape`` defaults to the config's own sizes; ``task_episode`` fixes the task set as in
    :func:`fleetbid.sim.generator.generate`.
    """
    ids = range(episodes) if isinstance(episodes, int) else episodes
    instances = [generate(cfg, seed, e, task_episode=task_episode) for e in ids]
    if shape is None:
        shape = EnvShape(cfg.num_agents, cfg.num_tasks, cfg.lookahead, cfg.queue)
    b = len(instances)
    params = make_params(shape, [cfg.lookahead] * b, [cfg.queue] * b, [cfg.horizon] * b)
    return stack_instances(instances, shape), params


def unstack(tree: T, index: int) -> T:
    """Episode ``index`` of a batched pytree (state, view, instance arrays, params)."""
    return jax.tree_util.tree_map(lambda x: x[..., index], tree)


def to_leading(tree: T) -> T:
    """A batched pytree with its (last) batch axis moved to the front, as ``jax.vmap`` wants."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), tree)


def to_trailing(tree: T) -> T:
    """The inverse of :func:`to_leading`."""
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, -1), tree)


def to_auction_view(v: View) -> AuctionView:
    """A single episode's view as the NumPy :class:`AuctionView` (real agents and slots only)."""
    h = jax.device_get(v)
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
    )


def metrics(state: EnvState) -> dict[str, float]:
    """SPEC §4 metrics of one (finished or truncated) episode, as the reference computes them."""
    s = jax.device_get(state)
    if np.ndim(s.t):
        raise ValueError("metrics: expected one episode; use batch_metrics for a batch")
    agents, tasks = np.asarray(s.inst.agent_mask), np.asarray(s.inst.task_mask)
    return episode_metrics(
        reward=float(np.asarray(s.reward)[agents].sum()),
        distance=float(np.asarray(s.distance)[agents].sum()),
        start=np.asarray(s.inst.task_start)[tasks],
        end=np.asarray(s.inst.task_end)[tasks],
        create=np.asarray(s.inst.task_create)[tasks],
        deadline=np.asarray(s.inst.task_deadline)[tasks],
        assign=np.asarray(s.task_assign)[tasks],
        complete=np.asarray(s.task_complete)[tasks],
        steps=int(s.t),
        truncated=bool(s.truncated),
    )


def batch_metrics(state: EnvState) -> list[dict[str, float]]:
    """SPEC §4 metrics of every episode of a state with one (trailing) batch axis."""
    s = jax.device_get(state)
    if len(s.batch_shape) != 1:
        raise ValueError(f"batch_metrics: expected one batch axis, got {s.batch_shape}")
    return [metrics(unstack(s, i)) for i in range(s.batch_shape[0])]
