"""DQN bidder: one Q-network shared by all robots, trained inside ``jit`` (SPEC §6).

Read top to bottom: the config (:class:`DQNConfig`, its presets), the §6 transition, the
compiled trainer (:func:`make_train`), then the host-side runner (:func:`run_training`) that
logs, checkpoints and exports.

**The learning problem.** Every auction round, each eligible robot gives each of the K look-ahead
tasks a bid level ``0 … 10`` (11 discrete actions, one decision per (agent, slot)); the bids go
through the look-ahead auction of SPEC §3. A robot's decision is the bid that survives the
look-ahead rule (its highest bid on a task it can serve, earliest slot on ties; a robot that bids
0 everywhere decides "no bid" on its earliest biddable slot). Its transition is::

    (o, b, R, o', γ^τ, done)     R = Σ_{i<τ} γ^i r_{t+i}

where ``r`` is that robot's reward of SPEC §3, ``τ`` the number of steps until the next round in
which the robot is eligible *and has a task it can bid on* (a round with an empty look-ahead set
is not a decision), ``o'`` the robot's ``(K, F)`` observation then with the mask of the slots it
may bid on, and ``done`` whether the episode terminated first. The target is
``R + γ^τ · max_{k', b'} Q_target(o'_{k'}, b')`` over the biddable slots ``k'``.

**Compiled.** One program runs a chunk of episodes: ``lax.scan`` over episodes, a
``lax.while_loop`` over environment steps, and inside each step the ε-greedy bids, the JAX
simulator of :mod:`fleetbid.sim.env`, the replay memory and the gradient step(s); ``jax.vmap``
runs independent seeds side by side (``--seeds 0,1,2,3`` trains four runs in one program).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax
from jax.flatten_util import ravel_pytree

from fleetbid.contracts.errors import ConfigError
from fleetbid.core import policy as core_policy
from fleetbid.core.auction import NUM_LEVELS
from fleetbid.core.matching import match_features
from fleetbid.learn import networks as nets
from fleetbid.learn.assign import assign
from fleetbid.learn.config import CHECKPOINT as CHECKPOINT  # re-exported: dqn.make_config etc.
from fleetbid.learn.config import CONFIG as CONFIG
from fleetbid.learn.config import PRESETS as PRESETS
from fleetbid.learn.config import SUMMARY as SUMMARY
from fleetbid.learn.config import DQNConfig as DQNConfig
from fleetbid.learn.config import default_episodes as default_episodes
from fleetbid.learn.config import load_config as load_config
from fleetbid.learn.config import make_config as make_config
from fleetbid.learn.config import parse_overrides as parse_overrides
from fleetbid.learn.config import parse_seeds as parse_seeds
from fleetbid.learn.tensorboard import SummaryWriter
from fleetbid.sim import env
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import METRICS
from fleetbid.sim.reference import TEAM_REWARD

Array = jax.Array


def select_device(name: str) -> str:
    """Make ``cpu``, ``gpu`` or ``auto`` (a GPU when JAX finds one) JAX's default device."""
    if name not in ("cpu", "gpu", "auto"):
        raise ConfigError("--device", f"unknown device {name!r} (known: cpu, gpu, auto)")
    if name == "cpu":
        jax.config.update("jax_platforms", "cpu")  # before JAX starts: no GPU memory taken
        jax.config.update("jax_default_device", jax.devices("cpu")[0])  # after: still CPU
        return "cpu"
    try:
        gpus = jax.devices("gpu")
    except RuntimeError:
        gpus = []
    if not gpus:
        if name == "gpu":
            raise ConfigError("--device", "JAX finds no GPU here (install jax[cuda]); use cpu")
        return "cpu (no GPU found)"
    jax.config.update("jax_default_device", gpus[0])
    return f"gpu ({gpus[0].device_kind})"


def epsilon(config: DQNConfig, episode: Array | int) -> Array:
    """ε of ``episode``: exponential decay from eps_start to eps_end, then constant."""
    span = max(config.eps_decay_fraction * config.episodes, 1.0)
    frac = jnp.minimum(jnp.asarray(episode, jnp.float32) / span, 1.0)
    if config.eps_end <= 0.0:
        return jnp.float32(config.eps_start) * (1.0 - frac)
    return jnp.float32(config.eps_start) * (config.eps_end / config.eps_start) ** frac


# --------------------------------------------------------------------------- state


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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TrainState:
    params: dict[str, Array]
    target: dict[str, Array]
    opt_state: Any
    replay: Replay
    key: Array  # (2,) uint32, the run's key: with ``draws`` it seeds every step's numbers
    draws: Array  # () int32, steps drawn so far (the counter of the step generator)
    episode: Array  # () int32, episodes done
    updates: Array  # () int32, gradient steps done


class Carry(NamedTuple):
    """The loop state of one seed's episode (``E`` envs)."""

    ts: TrainState
    env: env.EnvState  # (E, …)
    obs: Array  # (E, A, K, F) the coming round's observations
    ok: Array  # (E, A, K) and bid masks
    pending: Pending
    eps: Array  # () this episode's ε
    loss_sum: Array
    q_sum: Array
    updates: Array
    transitions: Array
    env_steps: Array


class Learner(NamedTuple):
    """The part of the state a gradient step changes."""

    params: dict[str, Array]
    target: dict[str, Array]
    opt_state: Any
    updates: Array


class EpisodeOut(NamedTuple):
    final: env.EnvState  # (E, …) the finished episodes
    epsilon: Array  # ()
    loss: Array  # () mean TD loss over the episode's gradient steps (NaN if none)
    q_mean: Array  # () mean Q(o, b) of the sampled transitions
    updates: Array  # () gradient steps
    transitions: Array  # () transitions stored
    env_steps: Array  # () environment steps (summed over the E envs)


# --------------------------------------------------------------------------- observation, §6


def observe(v: env.View, observation: str) -> tuple[Array, Array]:
    """``(A, K, F)`` observation of ``observation``'s layout and the ``(A, K)`` bid mask."""
    obs = env.observe_view(v)
    ok = v.agent_eligible[:, None] & v.capable()
    if observation == "features":
        return obs, ok
    f32 = jnp.float32
    inv_a = f32(1.0) / jnp.maximum(v.agent_mask.sum(), 1).astype(f32)
    inv_k = f32(1.0) / jnp.maximum(v.num_slots, 1).astype(f32)
    ctx = core_policy.context_features(
        jnp, obs, v.agent_mask, v.agent_eligible, v.capable(), v.slot_valid, inv_a, inv_k
    )
    parts = [obs, ctx]
    if observation == "features+context+match":
        parts.append(round_matches(v))
    return jnp.concatenate(parts, axis=-1), ok


def round_matches(v: env.View) -> Array:
    """``(A, K, 3)`` the matching features of the round (``fleetbid.core.matching``)."""
    return match_features(
        jnp,
        assign,
        v.distance_to_start(),
        v.capable(),
        v.agent_mask,
        v.agent_eligible,
        v.slot_valid,
    )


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


def learning_reward(
    config: DQNConfig,
    s: env.EnvState,
    s2: env.EnvState,
    reward: Array,
    bids: Array,
    ok: Array,
    obs: Array | None = None,
) -> Array:
    """``(E, A)`` rewards the learner sees for the step ``s → s2`` (see ``reward_mode``).

    ``obs`` ``(E, A, K, F)``, the round's observations, lends its ``match_busy`` column when
    the observation has one (the matching is not solved twice)."""

    def matched() -> Array:
        if obs is not None and config.observation == "features+context+match":
            return obs[..., _MATCH_BUSY] > 0
        return jax.vmap(matched_agents)(s)

    real = s.inst.agent_mask
    if config.reward_mode == "team":
        team = (reward * real).sum(axis=1, keepdims=True) / real.sum(axis=1, keepdims=True)
        reward = jnp.where(real, team, 0.0)
    elif config.reward_mode == "own":
        finished = (s2.completed - s.completed).astype(jnp.float32)  # (E,)
        reward = jnp.where(real, reward - TEAM_REWARD * finished[:, None], 0.0)
    if config.wait_penalty:
        waited = ok.any(axis=-1) & (jnp.where(ok, bids, 0).max(axis=-1) == 0) & ~s.done[:, None]
        if config.wait_rule == "matched":
            waited = waited & matched().any(axis=-1)
        reward = reward - config.wait_penalty * waited
    if config.match_penalty:
        levels = jnp.where(ok, bids, 0)
        chosen = ok & (levels == levels.max(axis=-1, keepdims=True)) & (levels > 0)
        first = jnp.cumsum(chosen, axis=-1) == 1
        decision = chosen & first  # the surviving bid (earliest of the highest), if any
        deviates = (decision != matched()).any(axis=-1) & ok.any(axis=-1)
        reward = reward - config.match_penalty * (deviates & ~s.done[:, None])
    if config.regret_penalty or config.bid_cost:
        regret, price = jax.vmap(lambda st, b, o: allocation_costs(st, b, o, config.busy_offset))(
            s, bids, ok
        )
        reward = reward - config.regret_penalty * regret - config.bid_cost * price
    return reward * config.reward_scale


_MATCH_BUSY = core_policy.OBSERVATIONS["features+context+match"].index("match_busy")


def matched_agents(s: env.EnvState) -> Array:
    """``(A, K)`` bool: the busy-aware matching of the round gives the agent this task. One
    episode."""
    return round_matches(env.view(s))[..., 1] > 0


def allocation_costs(
    s: env.EnvState, bids: Array, ok: Array, busy_offset: float
) -> tuple[Array, Array]:
    """``(A,)`` regret and price of each agent's award in the round (0 for non-winners).

    The regret is the cells by which the winner is farther from the task's start than the
    best-placed agent: an eligible one, or a busy one (from its effective position) plus
    ``busy_offset`` steps; the price is the winning level. One episode; ``ok`` is the round's
    ``(A, K)`` bid mask.
    """
    v = env.view(s)
    dist = v.distance_to_start().astype(jnp.float32)  # (A, K)
    levels = jnp.where(ok, bids, 0)
    winners = env.lookahead_auction_jax(levels)  # (K,)
    wins = winners[None, :] == jnp.arange(dist.shape[0])[:, None]
    big = jnp.float32(1e6)
    busy = (v.agent_mask & ~v.agent_eligible)[:, None] & v.capable()
    best = jnp.minimum(
        jnp.where(ok, dist, big).min(axis=0), jnp.where(busy, dist + busy_offset, big).min(axis=0)
    )
    regret = jnp.maximum(dist - best[None, :], 0.0)
    price = levels.astype(jnp.float32)
    return jnp.where(wins, regret, 0.0).sum(axis=1), jnp.where(wins, price, 0.0).sum(axis=1)


# --------------------------------------------------------------------------- the trainer


class Trainer(NamedTuple):
    """The pieces: ``init(key)`` for one seed and ``make_run(seeds)`` (see there)."""

    init: Callable[[Array], TrainState]
    make_run: Callable[..., Callable[..., tuple[TrainState, EpisodeOut]]]
    update: Callable[[Learner, Array, Array], tuple[Learner, Array, Array]]  # one gradient step
    spec: nets.NetSpec
    params: env.EnvParams


def make_optimizer(config: DQNConfig) -> optax.GradientTransformation:
    adam = optax.adam(config.learning_rate, config.adam_b1, config.adam_b2, config.adam_eps)
    if config.max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)
    return adam


def env_shape(config: DQNConfig, queue_max: int | None = None) -> env.EnvShape:
    """The padded shape of ``config``'s episodes; ``queue_max``: queues padded to that N
    (runs that differ only in N share one program)."""
    queue = config.queue if queue_max is None else max(config.queue, queue_max)
    return env.EnvShape(config.agents, config.tasks, config.lookahead, queue)


def make_trainer(config: DQNConfig, queue_max: int | None = None) -> Trainer:
    """Build ``init`` and ``run`` for one seed; ``jax.jit(jax.vmap(run))`` runs many seeds.

    ``queue_max`` pads the agents' queues to that N, so that runs of ``config`` with any
    N <= ``queue_max`` (given per member to ``run``) train in one program.
    """
    spec = config.net_spec()
    shape = env_shape(config, queue_max)
    cfg = config.env_config()
    params_env = env.make_params(shape, cfg.lookahead, cfg.queue, cfg.horizon)
    n_envs, n_agents, k, n_feat = (
        config.num_envs,
        shape.num_agents,
        shape.lookahead,
        spec.num_features,
    )
    opt = make_optimizer(config)
    gamma = float(config.gamma)

    def init(key: Array) -> TrainState:
        key, sub = jax.random.split(key)
        params = nets.init_params(spec, sub)
        s = config.buffer_size
        replay = Replay(
            rows=jnp.zeros((s, row_width(k, n_feat)), jnp.float32),
            ptr=jnp.zeros((), jnp.int32),
            size=jnp.zeros((), jnp.int32),
        )
        return TrainState(
            params=params,
            target=jax.tree_util.tree_map(jnp.copy, params),
            opt_state=opt.init(ravel_pytree(params)[0]),
            replay=replay,
            key=key,
            draws=jnp.zeros((), jnp.int32),
            episode=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32),
        )

    # With the target network fixed between copies (no Double DQN, copies per episode), the
    # bootstrap value of a transition does not change until the next copy: it is computed once
    # when the transition is stored and for the whole memory at each copy, instead of K
    # forward passes per sampled transition and gradient step (the same targets, 3x fewer
    # FLOPs per step on the report preset).
    cache_values = not config.double_dqn and config.target_update_steps == 0

    def next_values(target: nets.Params, tr: Transition, online: nets.Params | None) -> Array:
        """``(n,)`` bootstrap values ``max_{k', b'} Q_target(o'_{k'}, b')`` over the decisions
        of ``o'`` (Double DQN: the online network's choice, valued by the target); 0 where the
        episode terminated or ``o'`` offers no decision."""
        n = tr.action.shape[0]
        q_next = nets.q_values(spec, target, tr.next_obs).reshape(n, -1)
        mask = core_policy.decision_mask(jnp, tr.next_ok).reshape(q_next.shape)  # slot-major
        if config.double_dqn and online is not None:
            chooser = nets.q_values(spec, online, tr.next_obs).reshape(q_next.shape)
            best = jnp.argmax(jnp.where(mask, chooser, -jnp.inf), axis=-1)
            value = jnp.take_along_axis(q_next, best[:, None], axis=1)[:, 0]
        else:
            value = jnp.where(mask, q_next, -jnp.inf).max(axis=-1)
        return jnp.where(mask.any(axis=-1) & ~tr.done, value, 0.0)

    def td_loss(
        params: nets.Params, target: nets.Params, batch: Transition, key: Array
    ) -> tuple[Array, Array]:
        q = nets.q_values(spec, params, batch.obs, key)
        q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=1)[:, 0]
        value = batch.next_value if cache_values else next_values(target, batch, params)
        y = lax.stop_gradient(batch.reward + batch.discount * value)
        td = q_taken - y
        if config.loss == "huber":
            loss = optax.huber_loss(td, delta=1.0).mean()
        else:
            loss = jnp.mean(td**2)
        return loss, q_taken.mean()

    def update(learner: Learner, rows: Array, key: Array) -> tuple[Learner, Array, Array]:
        """One gradient step on the sampled ``(B, W)`` rows."""
        batch = Transition.unpack(rows, k, n_feat)
        (loss, q_mean), grads = jax.value_and_grad(td_loss, has_aux=True)(
            learner.params, learner.target, batch, key
        )
        # Adam on one flat vector: the same arithmetic as per array, in a few fused loops
        # instead of a few per parameter array
        flat, unravel = ravel_pytree(learner.params)
        updates, opt_state = opt.update(ravel_pytree(grads)[0], learner.opt_state, flat)
        params = unravel(optax.apply_updates(flat, updates))
        n = learner.updates + 1
        target = learner.target
        if config.target_update_steps > 0:
            copy = n % config.target_update_steps == 0
            target = jax.tree_util.tree_map(lambda t, p: jnp.where(copy, p, t), target, params)
        return Learner(params, target, opt_state, n), loss, q_mean

    def maybe_update(
        can: Array, learner: Learner, rows: Array, key: Array
    ) -> tuple[Learner, Array, Array]:
        # under vmap the cond becomes a select of both branches: only the learner is carried
        zero = jnp.zeros((), jnp.float32)
        return lax.cond(can, lambda lr: update(lr, rows, key), lambda lr: (lr, zero, zero), learner)

    def act(ts: TrainState, obs: Array, ok: Array, eps: Array) -> Array:
        """ε-greedy bids ``(E, A, K)``: per (agent, slot) for ``slot`` decoding (Algorithm 3),
        per agent (a random level, on a random biddable slot) for ``joint``."""
        # the fast evaluation; q_exact (what export and validation use) agrees to float32
        # rounding, and ε-greedy exploration does not need the bit-exact argmax
        q = nets.q_values(spec, ts.params, obs)
        greedy = core_policy.decode(jnp, q, ok, config.decoding).astype(jnp.int32)
        shape = greedy.shape
        if config.decoding == "slot":
            rand = uniform_int(step_uniform(ts.key, ts.draws, 0, shape), NUM_LEVELS)
            explore = step_uniform(ts.key, ts.draws, 1, shape) < eps
        else:
            level = uniform_int(step_uniform(ts.key, ts.draws, 0, shape[:-1]), NUM_LEVELS)
            pick = step_uniform(ts.key, ts.draws, 2, shape)
            slot = jnp.argmax(jnp.where(ok, pick, -1.0), axis=-1)
            chosen = jnp.arange(shape[-1]) == slot[..., None]
            rand = jnp.where(chosen & ok, level[..., None], 0)
            explore = step_uniform(ts.key, ts.draws, 1, shape[:-1])[..., None] < eps
        return jnp.where(explore, rand, greedy).astype(jnp.int32)

    observe_all = jax.vmap(lambda s: observe(env.view(s), config.observation))
    reset_all = jax.vmap(env.reset, in_axes=(0, None))
    step_all = jax.vmap(env.step)

    def start(ts: TrainState, inst: env.InstanceArrays, queue: Array | None) -> Carry:
        """Reset ``E`` episodes (queues of ``queue`` tasks, the config's N if ``None``); copy
        the target network every ``target_update_episodes``."""
        if config.target_update_episodes > 0:
            copy = ts.episode % config.target_update_episodes == 0
            target = jax.tree_util.tree_map(
                lambda t, p: jnp.where(copy, p, t), ts.target, ts.params
            )
            ts = dataclasses.replace(ts, target=target)
            if cache_values:

                def refresh(rows: Array) -> Array:
                    values = next_values(target, Transition.unpack(rows, k, n_feat), None)
                    col = n_feat + 4  # the value column of Transition.pack
                    return jnp.concatenate(
                        [rows[:, :col], values[:, None], rows[:, col + 1 :]], axis=1
                    )

                rows = lax.cond(copy, refresh, lambda r: r, ts.replay.rows)
                ts = dataclasses.replace(ts, replay=dataclasses.replace(ts.replay, rows=rows))
        p = params_env if queue is None else dataclasses.replace(params_env, queue=queue)
        s = reset_all(inst, p)
        obs, ok = observe_all(s)
        pending = Pending(
            obs=jnp.zeros((n_envs, n_agents, n_feat), jnp.float32),
            action=jnp.zeros((n_envs, n_agents), jnp.int32),
            ret=jnp.zeros((n_envs, n_agents), jnp.float32),
            disc=jnp.ones((n_envs, n_agents), jnp.float32),
            active=jnp.zeros((n_envs, n_agents), bool),
        )
        zf, zi = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        return Carry(ts, s, obs, ok, pending, epsilon(config, ts.episode), zf, zf, zi, zi, zi)

    def env_part(c: Carry) -> tuple[Carry, Array, Array, Array]:
        """Bids, one environment step and the §6 bookkeeping for one seed's ``E`` episodes."""
        live = ~c.env.done
        running = live.any()
        bids = act(c.ts, c.obs, c.ok, c.eps)
        s2, reward = step_all(c.env, bids)
        reward = learning_reward(config, c.env, s2, reward, bids, c.ok, c.obs)
        obs2, ok2 = observe_all(s2)
        pending, rows, valid = record_step(
            c.pending,
            c.obs,
            c.ok,
            bids,
            reward,
            obs2,
            ok2,
            s2.done & live,
            s2.terminated,
            live,
            gamma,
        )
        c = c._replace(
            ts=c.ts,
            env=s2,
            obs=obs2,
            ok=ok2,
            pending=pending,
            transitions=c.transitions + valid.sum(dtype=jnp.int32),
            env_steps=c.env_steps + live.sum(dtype=jnp.int32),
        )
        if cache_values:
            rows = dataclasses.replace(rows, next_value=next_values(c.ts.target, rows, None))
        return c, rows.pack(), valid, running

    def body(c: Carry, smap: Callable[[Callable[..., Any]], Callable[..., Any]]) -> Carry:
        """One step of every seed (``smap`` maps over seeds, or is the identity for one).

        A seed whose episodes have all ended is left exactly as it is (its key included), so
        each seed's run does not depend on which other seeds share the program.
        """
        c, rows, valid, running = smap(env_part)(c)
        rb = push(c.ts.replay, valid, rows)
        can = running & (rb.size >= config.learning_starts)
        ts = c.ts
        learner = Learner(ts.params, ts.target, ts.opt_state, ts.updates)
        loss = q = jnp.zeros(can.shape, jnp.float32)
        b = config.batch_size
        for u in range(config.updates_per_step):
            picks = smap(lambda t, u=u: step_uniform(t.key, t.draws, 8 + u, (b,)))(ts)
            batch = sample(rb, picks, n_feat + 5 if cache_values else None)
            # dropout (CNN only) takes a jax.random key; for the MLP this is dead code
            drop = smap(lambda t, u=u: jax.random.fold_in(t.key, t.draws * 16 + u))(ts)
            learner, l1, q1 = smap(maybe_update)(can, learner, batch, drop)
            loss, q = loss + l1, q + q1
        ts = TrainState(
            params=learner.params,
            target=learner.target,
            opt_state=learner.opt_state,
            replay=rb,
            key=ts.key,
            draws=ts.draws + running.astype(jnp.int32),
            episode=ts.episode,
            updates=learner.updates,
        )
        n_upd = jnp.where(can, config.updates_per_step, 0).astype(jnp.int32)
        return c._replace(
            ts=ts,
            loss_sum=c.loss_sum + loss,
            q_sum=c.q_sum + q,
            updates=c.updates + n_upd,
        )

    def finish(c: Carry) -> tuple[TrainState, EpisodeOut]:
        ts = dataclasses.replace(c.ts, episode=c.ts.episode + 1)
        denom = jnp.maximum(c.updates, 1).astype(jnp.float32)
        nan = jnp.float32(jnp.nan)
        return ts, EpisodeOut(
            final=c.env,
            epsilon=c.eps,
            loss=jnp.where(c.updates > 0, c.loss_sum / denom, nan),
            q_mean=jnp.where(c.updates > 0, c.q_sum / denom, nan),
            updates=c.updates,
            transitions=c.transitions,
            env_steps=c.env_steps,
        )

    def make_run(
        seeds: int | None, batched: bool = False
    ) -> Callable[..., tuple[TrainState, EpisodeOut]]:
        """``run(state, instances, queues=None)`` over a chunk: instances ``(C, E, …)`` for one
        seed (``seeds=None``) or ``(S, C, E, …)`` with a state for ``S`` members (seeds, or
        runs that differ only in N: ``queues`` ``(S,)`` int32 gives each member's N).

        The step loop sits outside the seed ``vmap`` (it runs until every member's episodes
        have ended), so that the batched loop does not select between old and new replay
        memories every step; with one seed no ``vmap`` is used at all (unless ``batched``), as
        XLA's CPU backend runs batched matrix products (batch size 1 included) about twice
        slower than plain ones. The batched program gives a member the same result whatever
        the other members are (bit for bit); the plain one can differ from it in the last
        bits of the float32 arithmetic.
        """
        if seeds is None or (seeds == 1 and not batched):
            smap: Callable[[Callable[..., Any]], Callable[..., Any]] = lambda f: f  # noqa: E731
        else:
            smap = jax.vmap

        def squeeze(x: Any) -> Any:
            return jax.tree_util.tree_map(lambda a: a[0], x)

        def expand(x: Any) -> Any:
            return jax.tree_util.tree_map(lambda a: a[None], x)

        def episode(
            ts: TrainState, inst: env.InstanceArrays, queue: Array | None
        ) -> tuple[TrainState, EpisodeOut]:
            c = smap(start)(ts, inst, queue)
            c = lax.while_loop(lambda c: ~c.env.done.all(), lambda c: body(c, smap), c)
            return smap(finish)(c)

        def run(
            ts: TrainState, insts: env.InstanceArrays, queues: Array | None = None
        ) -> tuple[TrainState, EpisodeOut]:
            plain = seeds == 1 and not batched
            queue = queues[0] if plain and queues is not None else queues

            def play(ts: TrainState, inst: env.InstanceArrays) -> tuple[TrainState, EpisodeOut]:
                return episode(ts, inst, queue)

            if seeds is None:
                return lax.scan(play, ts, insts)
            if plain:
                ts, out = lax.scan(play, squeeze(ts), squeeze(insts))
                return expand(ts), expand(out)
            per_episode = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), insts)
            ts, out = lax.scan(play, ts, per_episode)  # out: (C, S, …)
            return ts, jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), out)

        return run

    return Trainer(init=init, make_run=make_run, update=update, spec=spec, params=params_env)


def make_train(
    config: DQNConfig,
) -> Callable[[Array, env.InstanceArrays], tuple[TrainState, EpisodeOut]]:
    """The whole run of one seed as a pure function ``train(key, instances)``, instances
    ``(episodes, E, …)``; ``jax.jit(jax.vmap(make_train(config)))(keys, instances)`` trains
    one run per key. (:func:`run_training` runs chunks of the same episode function, with
    the seed ``vmap`` inside the step loop, which is faster on CPUs.)
    """
    trainer = make_trainer(config)
    run = trainer.make_run(None)

    def train(key: Array, insts: env.InstanceArrays) -> tuple[TrainState, EpisodeOut]:
        return run(trainer.init(key), insts)

    return train


# --------------------------------------------------------------------------- episodes on the host


def episode_instances(config: DQNConfig, seed: int, first: int, count: int) -> env.InstanceArrays:
    """Episodes ``first … first+count-1`` of ``seed`` as ``(count, E, …)`` arrays.

    Env ``i`` of episode ``e`` plays generator episode ``e·E + i``; with ``same_task_set`` every
    episode keeps the task set of generator episode 0 and draws fresh initial positions.
    """
    cfg = config.env_config()
    task_episode = 0 if config.same_task_set else None
    e_n = config.num_envs
    insts = [
        generate(cfg, seed, e * e_n + i, task_episode=task_episode)
        for e in range(first, first + count)
        for i in range(e_n)
    ]
    stacked = env.stack_instances(insts, env_shape(config))  # batch axis trailing
    return jax.tree_util.tree_map(
        lambda x: np.moveaxis(np.asarray(x), -1, 0).reshape((count, e_n, *x.shape[:-1])), stacked
    )


def index(tree: Any, i: int) -> Any:
    """Element ``i`` of the leading axis of every leaf (seeds, episodes, envs lead here)."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def seeds_instances(config: DQNConfig, first: int, count: int) -> env.InstanceArrays:
    per_seed = [episode_instances(config, s, first, count) for s in config.seeds]
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *per_seed)


def init_states(config: DQNConfig, trainer: Trainer) -> TrainState:
    keys = jnp.stack([jax.random.PRNGKey(s) for s in config.seeds])
    return jax.jit(jax.vmap(trainer.init))(keys)


def abstract_states(config: DQNConfig) -> TrainState:
    """The shapes and dtypes of :func:`init_states` (nothing is computed)."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in config.seeds])
    return jax.eval_shape(jax.vmap(make_trainer(config).init), keys)


# --------------------------------------------------------------------------- checkpoints


def save_checkpoint(path: Path, ts: TrainState) -> None:
    """All seeds' training state (atomic: a temporary file, then a rename)."""
    leaves = jax.tree_util.tree_leaves(jax.device_get(ts))
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        arrays: dict[str, Any] = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
        np.savez(f, **arrays)
    os.replace(tmp, path)


def load_checkpoint(path: Path, like: TrainState) -> TrainState:
    """Read a checkpoint into the structure of ``like`` (arrays or :func:`abstract_states`);
    ``ConfigError`` if it is missing, corrupt or of another configuration."""
    where = "--resume"
    if not path.is_file():
        raise ConfigError(where, f"{path} is missing (no checkpoint to resume from)")
    leaves, treedef = jax.tree_util.tree_flatten(like)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = [np.asarray(npz[f"leaf_{i:04d}"]) for i in range(len(leaves))]
            extra = len(npz.files) - len(leaves)
    except Exception as exc:  # zip, CRC, missing members: a corrupt or foreign file
        raise ConfigError(
            where, f"{path} is corrupt or not a fleetbid checkpoint ({exc})"
        ) from None
    if extra:
        raise ConfigError(where, f"{path} does not match this run's configuration")
    for i, (a, ref) in enumerate(zip(arrays, leaves, strict=True)):
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise ConfigError(
                where,
                f"{path}: array {i} is {a.dtype}{list(a.shape)}, expected "
                f"{ref.dtype}{list(ref.shape)} (checkpoint of another configuration?)",
            )
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])


# --------------------------------------------------------------------------- logs

TASK_COLUMNS = (
    "episode",
    "id",
    "start_x",
    "start_y",
    "end_x",
    "end_y",
    "create",
    "deadline",
    "ability",
    "assign",
    "pickup",
    "complete",
    "agent",
    "agent_x",
    "agent_y",
)
METRIC_COLUMNS = (
    "episode",
    "wall_time_s",
    "epsilon",
    "loss",
    "q_mean",
    "updates",
    "transitions",
    "env_steps",
    *METRICS,
)


def _nan_mean(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if arr.size else math.nan


def task_rows(final: env.EnvState, episode: int) -> list[list[int]]:
    """tasks.csv rows of one finished episode (report Tables 9–10)."""
    s = final
    rows = []
    for i in range(int(np.sum(s.inst.task_mask))):
        rows.append(
            [
                episode,
                int(s.inst.task_id[i]),
                *(int(v) for v in s.inst.task_start[i]),
                *(int(v) for v in s.inst.task_end[i]),
                int(s.inst.task_create[i]),
                int(s.inst.task_deadline[i]),
                int(s.inst.task_ability[i]),
                int(s.task_assign[i]),
                int(s.task_pickup[i]),
                int(s.task_complete[i]),
                int(s.task_agent[i]),
                *(int(v) for v in s.task_agent_pos[i]),
            ]
        )
    return rows


class RunLogs:
    """Per-seed TensorBoard writer, metrics.csv and tasks.csv of one run folder."""

    def __init__(self, out: Path, seeds: Sequence[int], keep_before: int | None) -> None:
        self.dirs = [out / f"seed_{s}" for s in seeds]
        self.writers: list[SummaryWriter] = []
        self.metrics: list[Any] = []
        self.tasks: list[Any] = []
        self._files: list[Any] = []
        for d in self.dirs:
            d.mkdir(parents=True, exist_ok=True)
            if keep_before is None:  # a fresh run: no events of an earlier run in the same folder
                for old in d.glob("events.out.tfevents.*"):
                    old.unlink()
            for name, cols in (("metrics.csv", METRIC_COLUMNS), ("tasks.csv", TASK_COLUMNS)):
                path = d / name
                kept: list[list[str]] = []
                if keep_before is not None and path.is_file():
                    with path.open(newline="") as f:
                        rows = list(csv.reader(f))[1:]
                    kept = [r for r in rows if r and int(r[0]) < keep_before]
                f = path.open("w", newline="")
                w = csv.writer(f)
                w.writerow(cols)
                w.writerows(kept)
                self._files.append(f)
                (self.metrics if name == "metrics.csv" else self.tasks).append(w)
            self.writers.append(SummaryWriter(d))

    def write(
        self, seed_index: int, episode: int, row: dict[str, float], tasks: list[list[int]]
    ) -> None:
        self.metrics[seed_index].writerow([row.get(c, "") for c in METRIC_COLUMNS])
        self.tasks[seed_index].writerows(tasks)
        scalars = {f"charts/{m}": row[m] for m in METRICS}
        scalars["charts/epsilon"] = row["epsilon"]
        scalars["charts/wall_time_s"] = row["wall_time_s"]
        scalars["charts/env_steps"] = row["env_steps"]
        scalars["charts/transitions"] = row["transitions"]
        scalars["losses/td_loss"] = row["loss"]
        scalars["losses/q_values"] = row["q_mean"]
        self.writers[seed_index].add_scalars(scalars, episode)

    def flush(self) -> None:
        for f in self._files:
            f.flush()
        for w in self.writers:
            w.flush()

    def close(self) -> None:
        for f in self._files:
            f.close()
        for w in self.writers:
            w.close()


def log_chunk(
    logs: RunLogs,
    config: DQNConfig,
    outs: EpisodeOut,
    first: int,
    times: tuple[float, float],
) -> list[dict[str, float]]:
    """Write the chunk's episodes (``outs`` on the host, ``(S, C, …)``) to every seed's logs;
    returns each seed's row of the chunk's last episode. Wall times are spread over the chunk."""
    count = int(np.asarray(outs.epsilon).shape[1])
    t_start, t_end = times
    last = []
    for si in range(len(config.seeds)):
        for c in range(count):
            finals = index(index(outs.final, si), c)
            per = [env.metrics(index(finals, e)) for e in range(config.num_envs)]
            row: dict[str, float] = {m: _nan_mean([p[m] for p in per]) for m in METRICS}
            row.update(
                episode=first + c,
                wall_time_s=t_start + (t_end - t_start) * (c + 1) / count,
                epsilon=float(outs.epsilon[si, c]),
                loss=float(outs.loss[si, c]),
                q_mean=float(outs.q_mean[si, c]),
                updates=int(outs.updates[si, c]),
                transitions=int(outs.transitions[si, c]),
                env_steps=int(outs.env_steps[si, c]),
            )
            logs.write(si, first + c, row, task_rows(index(finals, 0), first + c))
        last.append(row)
    logs.flush()
    return last


# --------------------------------------------------------------------------- the runner


@dataclasses.dataclass
class ChunkReport:
    """What the progress display gets after each chunk."""

    episode: int  # episodes done
    total: int
    reward: float  # mean episode reward of the chunk's last episode, over seeds
    epsilon: float
    leadtime: float


def greedy_policy(spec: nets.NetSpec, params: nets.Params, observation: str) -> env.Policy:
    """The ε = 0 bidder as an :data:`fleetbid.sim.env.Policy` (exact network evaluation)."""

    def policy(key: Array, v: env.View) -> Array:
        obs, ok = observe(v, observation)
        q = nets.q_exact(spec, params, obs)
        return core_policy.decode(jnp, q, ok, spec.decoding).astype(jnp.int32)

    return policy


def validate(config: DQNConfig, spec: nets.NetSpec, params: Any) -> list[dict[str, float]]:
    """Greedy §4 means of each seed's network on ``val_episodes`` fresh episodes of val_seed."""
    cfg = config.env_config()
    inst, p = env.generate_batch(cfg, config.val_seed, config.val_episodes, shape=env_shape(config))
    inst, p = env.to_leading(inst), env.to_leading(p)

    def one(params: nets.Params) -> env.EnvState:
        pol = greedy_policy(spec, params, config.observation)
        state = jax.vmap(env.reset)(inst, p)
        keys = jax.random.split(jax.random.PRNGKey(0), config.val_episodes)
        return jax.vmap(lambda s, k: env.run_episode(pol, s, k))(state, keys)

    finals = jax.device_get(jax.jit(jax.vmap(one))(params))
    out = []
    for i in range(len(config.seeds)):
        seed_finals = index(finals, i)
        per = [env.metrics(index(seed_finals, e)) for e in range(config.val_episodes)]
        out.append({m: _nan_mean([e[m] for e in per]) for m in METRICS})
    return out


def describe(config: DQNConfig) -> str:
    """The configuration, one ``key=value`` per field, as printed at the start of a run."""
    return " ".join(f"{k}={v}" for k, v in config.to_json().items())


def run_training(
    config: DQNConfig,
    out: Path,
    resume: bool = False,
    on_chunk: Callable[[ChunkReport], None] | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train (or continue) the run in ``out``; write logs, checkpoint, policy; return a summary.

    A ``KeyboardInterrupt`` writes the checkpoint of the last finished chunk before it is
    re-raised, so ``resume=True`` continues the run exactly.
    """
    return run_group([config], [out], resume=resume, on_chunk=on_chunk, log=log)[0]


def mergeable_key(config: DQNConfig) -> str:
    """Runs with equal keys differ at most in N: :func:`run_group` trains them together."""
    data = config.to_json()
    data.pop("queue")
    return json.dumps(data, sort_keys=True)


def _members(tree: Any, lo: int, hi: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[lo:hi], tree)


def _concat(trees: Sequence[Any]) -> Any:
    if len(trees) == 1:
        return trees[0]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *trees)


def run_group(
    configs: Sequence[DQNConfig],
    outs: Sequence[Path],
    resume: bool = False,
    on_chunk: Callable[[ChunkReport], None] | None = None,
    log: Callable[[str], None] = print,
    batched: bool | None = None,
) -> list[dict[str, Any]]:
    """Train runs that differ only in N (:func:`mergeable_key`) in one compiled program, each
    into its own folder exactly as :func:`run_training` does (logs, checkpoint, policy,
    summary); returns their summaries.

    The program's members are every run's seeds; queues are padded to the largest N. With
    ``resume`` every run continues from its checkpoint (all at the same episode). ``batched``
    (default: more than one member) runs even a single member in the batched program, whose
    result does not depend on the other members (see :meth:`Trainer.make_run`).
    """
    from fleetbid.learn.export import export_policy

    if not configs or len(configs) != len(outs):
        raise ValueError("run_group needs one output folder per configuration")
    keys = {mergeable_key(c) for c in configs}
    if len(keys) > 1:
        raise ValueError("run_group trains runs that differ only in N (queue) together")
    first_config = configs[0]
    queue_max = max(c.queue for c in configs)
    trainer = make_trainer(first_config, queue_max)
    sizes = [len(c.seeds) for c in configs]
    bounds_m = [(sum(sizes[:i]), sum(sizes[: i + 1])) for i in range(len(configs))]
    members = sum(sizes)
    for config, out in zip(configs, outs, strict=True):
        out.mkdir(parents=True, exist_ok=True)
        (out / CONFIG).write_text(json.dumps(config.to_json(), indent=1) + "\n")
    states = [init_states(c, trainer) for c in configs]
    if resume:
        states = [load_checkpoint(o / CHECKPOINT, t) for o, t in zip(outs, states, strict=True)]
    starts = {int(np.asarray(t.episode)[0]) for t in states}
    if len(starts) > 1:
        raise ConfigError("--resume", f"the runs of one group are at different episodes {starts}")
    start = starts.pop()
    episodes = first_config.episodes
    if start > episodes:
        raise ConfigError("--episodes", f"the run in {outs[0]} already has {start} episodes")
    queues = jnp.asarray(np.repeat([c.queue for c in configs], sizes).astype(np.int32))
    batched = members > 1 if batched is None else batched
    run = jax.jit(trainer.make_run(members, batched=batched))
    logs = [
        RunLogs(o, c.seeds, keep_before=start if resume else None)
        for c, o in zip(configs, outs, strict=True)
    ]
    t0 = time.perf_counter()
    steps_total = [0] * len(configs)
    log(f"training from episode {start} to {episodes}")
    chunk = first_config.chunk
    bounds = [(first, min(chunk, episodes - first)) for first in range(start, episodes, chunk)]
    done_ts = _concat(states)

    def instances(first: int, count: int) -> env.InstanceArrays:
        return _concat([seeds_instances(c, first, count) for c in configs])

    def checkpoint() -> None:
        for out, (lo, hi) in zip(outs, bounds_m, strict=True):
            save_checkpoint(out / CHECKPOINT, _members(done_ts, lo, hi))

    try:
        insts = instances(*bounds[0]) if bounds else None
        for i, (first, count) in enumerate(bounds):
            t_start = time.perf_counter() - t0
            new_ts, chunk_out = run(done_ts, insts, queues)  # dispatched: the host goes on
            insts = instances(*bounds[i + 1]) if i + 1 < len(bounds) else None
            chunk_out = jax.device_get(chunk_out)
            times = (t_start, time.perf_counter() - t0)
            last = []
            for r, (lo, hi) in enumerate(bounds_m):
                part = _members(chunk_out, lo, hi)
                last += log_chunk(logs[r], configs[r], part, first, times)
                steps_total[r] += int(np.asarray(part.env_steps).sum())
            done_ts = new_ts
            if (i + 1) % first_config.checkpoint_every == 0 or i + 1 == len(bounds):
                checkpoint()
            if on_chunk is not None:
                on_chunk(
                    ChunkReport(
                        episode=first + count,
                        total=episodes,
                        reward=_nan_mean([r["reward"] for r in last]),
                        epsilon=_nan_mean([r["epsilon"] for r in last]),
                        leadtime=_nan_mean([r["leadtime_mean"] for r in last]),
                    )
                )
    except KeyboardInterrupt:
        checkpoint()
        for lg in logs:
            lg.close()
        done = int(np.asarray(done_ts.episode)[0])
        for out in outs:
            log(
                f"interrupted: checkpoint at episode {done} in {out / CHECKPOINT}; "
                f"continue with: fleetbid train --resume {out}"
            )
        raise
    for lg in logs:
        lg.close()
    wall = time.perf_counter() - t0
    spec = trainer.spec
    names = [c.run_name for c in configs]
    summaries = []
    for r, (config, out) in enumerate(zip(configs, outs, strict=True)):
        lo, hi = bounds_m[r]
        member_params = _members(done_ts.params, lo, hi)
        params = jax.device_get(member_params)
        val = validate(config, spec, member_params) if config.val_episodes > 0 else []
        best = int(np.argmin([v["leadtime_mean"] for v in val])) if val else 0
        for si, s in enumerate(config.seeds):
            export_policy(
                out / f"seed_{s}",
                spec,
                jax.tree_util.tree_map(lambda x, i=si: np.asarray(x[i]), params),
                config,
            )
        export_policy(
            out, spec, jax.tree_util.tree_map(lambda x, b=best: np.asarray(x[b]), params), config
        )
        tail = max(1, config.episodes // 10)
        training = []
        for d in logs[r].dirs:
            with (d / "metrics.csv").open(newline="") as f:
                rows = list(csv.DictReader(f))[-tail:]
            training.append({m: _nan_mean([float(row[m]) for row in rows]) for m in METRICS})
        summary = {
            "scenario": config.run_name,
            "preset": config.preset,
            "network": config.network,
            "episodes": config.episodes,
            "seeds": list(config.seeds),
            "out": str(out),
            "wall_s": wall,
            "env_steps": steps_total[r],
            "env_steps_per_s": steps_total[r] / wall if wall > 0 else math.nan,
            "validation": [{"seed": s, **v} for s, v in zip(config.seeds, val, strict=False)],
            "training_last_10pct": [
                {"seed": s, **v} for s, v in zip(config.seeds, training, strict=True)
            ],
            "policy_seed": config.seeds[best],
            "trained_with": names,  # the runs of the one program (wall_s is the program's)
            "batched": batched,
        }
        (out / SUMMARY).write_text(json.dumps(summary, indent=1, allow_nan=True) + "\n")
        summaries.append(summary)
    return summaries


def summary_json(summary: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object of ``fleetbid train``: SPEC §8 keys plus the run's details.

    ``metrics`` are the greedy validation means of the exported policy (its seed),
    ``per_episode`` that seed's training episodes are in ``seed_S/metrics.csv``.
    """
    best = summary["policy_seed"]
    val = {v["seed"]: v for v in summary["validation"]}
    metrics = {m: val[best][m] for m in METRICS} if best in val else {}

    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return clean(
        {
            "scenario": summary["scenario"],
            "dispatcher": "dqn",
            "preset": summary["preset"],
            "episodes": summary["episodes"],
            "seed": summary["seeds"][0],
            "seeds": summary["seeds"],
            "metrics": metrics,
            **{k: v for k, v in summary.items() if k not in ("scenario", "preset", "episodes")},
        }
    )
