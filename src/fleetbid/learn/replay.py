"""The replay memory and the §6 transitions of the DQN trainer (SPEC §6), all inside ``jit``.

A robot's transition is ``(o, b, R, o', γ^τ, done)``: the observation of its decision, the bid
level that survived the look-ahead rule, the discounted reward until its next decision (or the
episode's end), the observation and bid mask then, and ``γ^τ``. :func:`record_step` keeps each
robot's open transition and closes it; :class:`Replay` is the circular memory of packed rows
(:meth:`Transition.pack`); :func:`step_uniform` gives the trainer's per-step random numbers.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

Array = jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Transition:
    """A batch of §6 transitions ``(o, b, R, o', γ^τ, done)``, ``n`` rows."""

    obs: Array  # (n, F) float32, the decision's observation
    action: Array  # (n,) int32, the bid level b
    reward: Array  # (n,) float32, R: discounted reward until the next decision
    next_obs: Array  # (n, K, F) float32, the observation at the next decision
    next_ok: Array  # (n, K) bool, the slots the agent may bid on then
    discount: Array  # (n,) float32, γ^τ
    done: Array  # (n,) bool, the episode terminated before a next decision
    next_value: Array  # (n,) float32, max Q_target(o', ·) when cached (see make_trainer), else 0

    def pack(self) -> Array:
        """``(n, F + 5 + K + K·F)`` float32 rows (bid levels and flags are exact in float32):
        ``o, b, R, γ^τ, done, value`` first (all a gradient step needs when the values are
        cached, see :func:`make_trainer`), then the mask and observation of ``o'``."""
        n = self.action.shape[0]
        f32 = jnp.float32
        return jnp.concatenate(
            [
                self.obs.astype(f32),
                self.action.astype(f32)[:, None],
                self.reward.astype(f32)[:, None],
                self.discount.astype(f32)[:, None],
                self.done.astype(f32)[:, None],
                self.next_value.astype(f32)[:, None],
                self.next_ok.astype(f32),
                self.next_obs.astype(f32).reshape(n, -1),
            ],
            axis=1,
        )

    @staticmethod
    def unpack(rows: Array, lookahead: int, num_features: int) -> Transition:
        """The inverse of :meth:`pack`; rows cut after the value give empty ``o'`` fields."""
        f, k, n = num_features, lookahead, rows.shape[0]
        head = f + 5
        has_next = rows.shape[1] > head
        return Transition(
            obs=rows[:, :f],
            action=rows[:, f].astype(jnp.int32),
            reward=rows[:, f + 1],
            discount=rows[:, f + 2],
            done=rows[:, f + 3] > 0.5,
            next_value=rows[:, f + 4],
            next_ok=rows[:, head : head + k] > 0.5 if has_next else jnp.zeros((n, k), bool),
            next_obs=(rows[:, head + k :].reshape(n, k, f) if has_next else jnp.zeros((n, k, f))),
        )


def row_width(lookahead: int, num_features: int) -> int:
    return num_features + 5 + lookahead + lookahead * num_features


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Replay:
    """Circular replay memory: the last ``S`` = buffer_size packed :class:`Transition` rows."""

    rows: Array  # (S, W) float32
    ptr: Array  # () int32, next row to write
    size: Array  # () int32, rows held


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pending:
    """Each agent's open transition: decided, reward still accumulating (``E`` envs, ``A``)."""

    obs: Array  # (E, A, F)
    action: Array  # (E, A) int32
    ret: Array  # (E, A) float32, Σ γ^i r so far
    disc: Array  # (E, A) float32, γ^(steps so far)
    active: Array  # (E, A) bool


def surviving_decision(bids: Array, ok: Array) -> tuple[Array, Array]:
    """``(…, A, K)`` bids and bid mask → each agent's surviving slot and whether it decides.

    The slot is the agent's highest bid among the slots it may bid on, earliest on ties (the
    look-ahead rule of SPEC §3); an agent with no such slot makes no decision.
    """
    k = bids.shape[-1]
    order = bids * k + (k - 1 - jnp.arange(k, dtype=bids.dtype))
    slot = jnp.argmax(jnp.where(ok, order, -1), axis=-1)
    return slot, ok.any(axis=-1)


def push(rb: Replay, valid: Array, rows: Array) -> Replay:
    """Append the ``rows`` ``(…, n, W)`` where ``valid`` ``(…, n)`` to the circular memory.

    Leading axes are independent memories (one per seed): they are flattened into one index
    space so that the write is a single plain scatter (XLA's CPU backend turns a batched
    scatter into a loop over the whole memory).
    """
    lead, size = rb.ptr.shape, rb.rows.shape[-2]
    nb = math.prod(lead)
    valid = valid.reshape(nb, -1)
    rank = jnp.cumsum(valid, axis=1) - 1
    local = (rb.ptr.reshape(nb, 1) + rank) % size
    glob = jnp.where(valid, jnp.arange(nb)[:, None] * size + local, nb * size)  # beyond: dropped
    flat = rb.rows.reshape(nb * size, -1)
    flat = flat.at[glob.reshape(-1)].set(rows.reshape(glob.size, -1), mode="drop")
    count = valid.sum(axis=1, dtype=jnp.int32).reshape(lead)
    return Replay(
        rows=flat.reshape(rb.rows.shape),
        ptr=((rb.ptr + count) % size).astype(jnp.int32),
        size=jnp.minimum(rb.size + count, size).astype(jnp.int32),
    )


def sample(rb: Replay, u: Array, columns: int | None = None) -> Array:
    """``(…, B, W)`` rows drawn uniformly from each memory, given ``(…, B)`` uniforms; with
    ``columns``, only the first that many columns of each row are read."""
    lead, size = rb.ptr.shape, rb.rows.shape[-2]
    nb = math.prod(lead)
    batch_size = u.shape[-1]
    held = jnp.maximum(rb.size.reshape(nb, 1), 1)
    idx = uniform_int(u.reshape(nb, batch_size), held)
    glob = jnp.arange(nb)[:, None] * size + idx
    flat = rb.rows.reshape(nb * size, -1)
    rows = (flat if columns is None else flat[:, :columns])[glob.reshape(-1)]
    return rows.reshape((*lead, batch_size, rows.shape[-1]))


def step_uniform(key: Array, counter: Array, stream: int, shape: tuple[int, ...]) -> Array:
    """Uniform float32 numbers in ``[0, 1)`` for one step: a counter-based hash of the run's
    ``key`` (``(2,)`` uint32), the step ``counter`` and a ``stream`` number.

    ``jax.random`` inside the step loop costs more than the whole simulator step on CPUs (its
    threefry becomes small loops per call, and per seed under ``vmap``); two rounds of the
    murmur3 finaliser over distinct counters give well-mixed numbers for exploration and
    minibatch sampling at the price of a few integer operations.
    """
    n = math.prod(shape)
    x = jnp.arange(n, dtype=jnp.uint32).reshape(shape)
    salt = jnp.uint32((stream * 0x632BE5AB) & 0xFFFFFFFF)
    c = counter.astype(jnp.uint32) * jnp.uint32(0x9E3779B1) + salt
    x = x * jnp.uint32(0x85EBCA77) ^ c ^ key[0]
    for mix in (key[1], key[0] ^ jnp.uint32(0x27D4EB2F)):
        x = x ^ mix
        x = x ^ (x >> 16)
        x = x * jnp.uint32(0x85EBCA6B)
        x = x ^ (x >> 13)
        x = x * jnp.uint32(0xC2B2AE35)
        x = x ^ (x >> 16)
    return (x >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


def uniform_int(u: Array, high: Array | int) -> Array:
    """Integers uniform in ``[0, high)`` from uniforms ``u`` in ``[0, 1)``."""
    high = jnp.asarray(high)
    return jnp.minimum((u * high.astype(jnp.float32)).astype(jnp.int32), high - 1)


def record_step(
    pending: Pending,
    obs: Array,
    ok: Array,
    bids: Array,
    reward: Array,
    obs2: Array,
    ok2: Array,
    ended: Array,
    terminated: Array,
    live: Array,
    gamma: float,
) -> tuple[Pending, Transition, Array]:
    """The §6 bookkeeping of one environment step of ``E`` envs with ``A`` agents.

    ``obs``/``ok`` are the round's observations and bid masks ``(E, A, K, ·)``, ``bids`` the
    levels given, ``reward`` ``(E, A)`` the step's rewards, ``obs2``/``ok2`` the observations
    after the step, ``ended`` ``(E,)`` whether the episode ended in this step, ``terminated``
    ``(E,)`` whether it ended complete, ``live`` ``(E,)`` whether it was running.

    Returns the open transitions after the step and the ``2·E·A`` candidate transitions with
    the mask of those that closed: first the ones closed by a new decision in this round, then
    the ones the episode's end closed.
    """
    num_envs, num_agents = obs.shape[:2]
    ok = ok & live[:, None, None]
    slot, decide = surviving_decision(bids, ok)  # (E, A)
    o_dec = jnp.take_along_axis(obs, slot[..., None, None], axis=2)[:, :, 0, :]  # (E, A, F)
    b_dec = jnp.take_along_axis(bids, slot[..., None], axis=2)[..., 0]

    def flat(x: Array) -> Array:
        return x.reshape((num_envs * num_agents, *x.shape[2:]))

    # an open transition closes at the agent's next decision, with that round's observation
    close = pending.active & decide
    closed = Transition(
        obs=flat(pending.obs),
        action=flat(pending.action),
        reward=flat(pending.ret),
        next_obs=flat(obs),
        next_ok=flat(ok),
        discount=flat(pending.disc),
        done=jnp.zeros(num_envs * num_agents, dtype=bool),
        next_value=jnp.zeros(num_envs * num_agents, jnp.float32),
    )
    pending = Pending(
        obs=jnp.where(decide[..., None], o_dec, pending.obs),
        action=jnp.where(decide, b_dec, pending.action),
        ret=jnp.where(decide, 0.0, pending.ret),
        disc=jnp.where(decide, 1.0, pending.disc),
        active=pending.active | decide,
    )
    # the step's reward accrues to every open transition
    acc = pending.active & live[:, None]
    pending = dataclasses.replace(
        pending,
        ret=jnp.where(acc, pending.ret + pending.disc * reward, pending.ret),
        disc=jnp.where(acc, pending.disc * gamma, pending.disc),
    )
    # at the end of the episode every open transition closes
    flush = pending.active & ended[:, None]
    ended_tr = Transition(
        obs=flat(pending.obs),
        action=flat(pending.action),
        reward=flat(pending.ret),
        next_obs=flat(obs2),
        next_ok=flat(ok2 & ~terminated[:, None, None]),
        discount=flat(pending.disc),
        done=flat(jnp.broadcast_to(terminated[:, None], flush.shape)),
        next_value=jnp.zeros(num_envs * num_agents, jnp.float32),
    )
    pending = dataclasses.replace(pending, active=pending.active & ~flush)
    both = jax.tree_util.tree_map(lambda x, y: jnp.concatenate([x, y]), closed, ended_tr)
    return pending, both, jnp.concatenate([flat(close), flat(flush)])
