"""What the learner sees of a round: its observation and its shaped reward (``reward_mode``,
the wait, match and regret penalties, the bid cost of :class:`~fleetbid.learn.config.DQNConfig`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from fleetbid.core import policy as core_policy
from fleetbid.core.matching import match_features
from fleetbid.learn.assign import assign
from fleetbid.learn.config import DQNConfig
from fleetbid.sim import env
from fleetbid.sim.reference import TEAM_REWARD

Array = jax.Array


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
