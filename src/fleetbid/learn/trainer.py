"""The compiled DQN trainer (SPEC §6): one Q-network shared by all robots, trained in ``jit``.

**The learning problem.** Every auction round, each eligible robot gives each of the K look-ahead
tasks a bid level ``0 … 10`` (11 discrete actions, one decision per (agent, slot)); the bids go
through the look-ahead auction of SPEC §3. A robot's decision is the bid that survives the
look-ahead rule (its highest bid on a task it can serve, earliest slot on ties; a robot that bids
0 everywhere decides "no bid" on its earliest biddable slot). Its transition is::

    (o, b, R, o', γ^τ, done)     R = Σ_{i<τ} γ^i r_{t+i}

where ``r`` is that robot's reward of SPEC §3 (shaped by :mod:`fleetbid.learn.shaping`), ``τ``
the number of steps until the next round in which the robot is eligible *and has a task it can
bid on* (a round with an empty look-ahead set is not a decision), ``o'`` the robot's ``(K, F)``
observation then with the mask of the slots it may bid on, and ``done`` whether the episode
terminated first (:mod:`fleetbid.learn.replay`). The target is
``R + γ^τ · max_{k', b'} Q_target(o'_{k'}, b')`` over the biddable slots ``k'``.

**Compiled.** One program runs a chunk of episodes: ``lax.scan`` over episodes, a
``lax.while_loop`` over environment steps, and inside each step the ε-greedy bids, the JAX
simulator of :mod:`fleetbid.sim.env`, the replay memory and the gradient step(s); ``jax.vmap``
runs independent seeds side by side (``--seeds 0,1,2,3`` trains four runs in one program).

The host side (instances, logs, checkpoints, export) is :mod:`fleetbid.learn.runner`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax
from jax.flatten_util import ravel_pytree

from fleetbid.core import policy as core_policy
from fleetbid.core.auction import NUM_LEVELS
from fleetbid.learn import networks as nets
from fleetbid.learn.config import DQNConfig
from fleetbid.learn.replay import (
    Pending,
    Replay,
    Transition,
    push,
    record_step,
    row_width,
    sample,
    step_uniform,
    uniform_int,
)
from fleetbid.learn.shaping import learning_reward, observe
from fleetbid.sim import env

Array = jax.Array


def epsilon(config: DQNConfig, episode: Array | int) -> Array:
    """ε of ``episode``: exponential decay from eps_start to eps_end, then constant."""
    span = max(config.eps_decay_fraction * config.episodes, 1.0)
    frac = jnp.minimum(jnp.asarray(episode, jnp.float32) / span, 1.0)
    if config.eps_end <= 0.0:
        return jnp.float32(config.eps_start) * (1.0 - frac)
    return jnp.float32(config.eps_start) * (config.eps_end / config.eps_start) ** frac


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
    floor = config.env_config().floor
    nodes = 0 if floor is None else floor.num_nodes
    return env.EnvShape(config.agents, config.tasks, config.lookahead, queue, nodes)


def make_trainer(config: DQNConfig, queue_max: int | None = None) -> Trainer:
    """Build ``init`` and ``run`` for one seed; ``jax.jit(jax.vmap(run))`` runs many seeds.

    ``queue_max`` pads the agents' queues to that N, so that runs of ``config`` with any
    N <= ``queue_max`` (given per member to ``run``) train in one program.
    """
    spec = config.net_spec()
    shape = env_shape(config, queue_max)
    cfg = config.env_config()
    params_env = env.make_params(shape, cfg.lookahead, cfg.queue, cfg.horizon, cfg.floor)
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


def index(tree: Any, i: int) -> Any:
    """Element ``i`` of the leading axis of every leaf (seeds, episodes, envs lead here)."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def init_states(config: DQNConfig, trainer: Trainer) -> TrainState:
    keys = jnp.stack([jax.random.PRNGKey(s) for s in config.seeds])
    return jax.jit(jax.vmap(trainer.init))(keys)


def abstract_states(config: DQNConfig) -> TrainState:
    """The shapes and dtypes of :func:`init_states` (nothing is computed)."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in config.seeds])
    return jax.eval_shape(jax.vmap(make_trainer(config).init), keys)
