"""Minimum-distance matchings of one auction round, as observation features (NumPy).

The ``features+context+match`` observation tells each (agent, slot) pair what two central
matchings of the round would do:

- ``match_plain``: the minimum total distance matching of eligible agents to look-ahead tasks
  (the ``hungarian`` dispatcher's problem) gives this task to this agent;
- ``match_busy``: the same matching, but over eligible *and busy* agents, a busy agent costing
  its distance from its effective position plus :data:`MATCH_BUSY_OFFSET` steps, gives this task
  to this agent;
- ``match_to_busy``: that matching gives this task to a busy agent (an eligible agent that
  leaves it is waiting for a better-placed robot).

The learner decides what to make of them (follow a matching, wait for the busy robot, serve an
urgent task first). Both matchings maximise the number of matched tasks first, then minimise
the total cost, like ``hungarian``.

**The same in NumPy and JAX.** A matching problem can have several optima, and two solvers may
pick different ones. :func:`assign` is the shortest-augmenting-path Hungarian algorithm
(Kuhn–Munkres with potentials) on integer costs with fixed tie rules (the first minimum); the
trainer runs the very same steps in JAX (``fleetbid.learn.assign``), so the features are equal
bit for bit (tested), and so the exported policy bids on the server as it did in training.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

#: Steps a busy agent is assumed to need before it is free, in the ``match_busy`` costs.
MATCH_BUSY_OFFSET = 6
MATCH_FEATURES: tuple[str, ...] = ("match_plain", "match_busy", "match_to_busy")
#: "Infinity" of the reduced costs; every real cost of a round is far below it.
BIG = 1 << 30


def match_costs(xp: Any, dist: Any, feasible: Any, extra: Any, slot_valid: Any) -> Any:
    """The ``(K, A + K)`` integer cost matrix of one matching.

    Rows are look-ahead slots; columns ``0 … A-1`` agents (cost ``dist + extra`` where
    ``feasible``, ``(A, K)``), columns ``A … A+K-1`` "left unmatched" (cost ``U`` for a queued
    task, 0 for an empty slot). ``U`` exceeds any saving of distance, so the matching serves as
    many tasks as it can; an infeasible pair costs ``2U`` and is never part of an optimum.
    """
    num_slots = dist.shape[1]
    cost = dist + extra[:, None]
    top = xp.where(feasible, cost, 0).max()
    unmatched = (top + 1) * (num_slots + 1)
    infeasible = 2 * unmatched
    real = xp.where(feasible, cost, infeasible).T  # (K, A)
    dummy = xp.broadcast_to(xp.where(slot_valid, unmatched, 0)[:, None], (num_slots, num_slots))
    return xp.concatenate([real, dummy.astype(real.dtype)], axis=1)


def assign(cost: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """``(m,)``: the row (0-based) assigned to each column of the ``(n, m)`` integer ``cost``
    (``n <= m``) in a minimum-cost assignment of every row, −1 for a free column.

    The e-maxx formulation of the Hungarian algorithm; column 0 of the work arrays is virtual.
    ``fleetbid.learn.assign.assign`` is its JAX twin, step for step.
    """
    n, m = cost.shape
    u = np.zeros(n + 1, dtype=np.int64)
    v = np.zeros(m + 1, dtype=np.int64)
    p = np.zeros(m + 1, dtype=np.int64)  # p[j]: row (1-based) on column j, 0 for none
    way = np.zeros(m + 1, dtype=np.int64)
    a = np.concatenate([np.full((n, 1), BIG, dtype=np.int64), cost.astype(np.int64)], axis=1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, BIG, dtype=np.int64)
        used = np.zeros(m + 1, dtype=bool)
        while p[j0] != 0:
            used[j0] = True
            i0 = p[j0]
            cur = a[i0 - 1] - u[i0] - v
            better = ~used & (cur < minv)
            minv = np.where(better, cur, minv)
            way = np.where(better, j0, way)
            masked = np.where(used, BIG, minv)
            j1 = int(np.argmin(masked))
            delta = masked[j1]
            np.add.at(u, p, np.where(used, delta, 0))
            v = np.where(used, v - delta, v)
            minv = np.where(used, minv, minv - delta)
            j0 = j1
        while j0 != 0:
            j1 = int(way[j0])
            p[j0] = p[j1]
            j0 = j1
    return p[1:] - 1


def match_pairs(xp: Any, assigned: Any, feasible: Any) -> Any:
    """``(A, K)`` bool: agent ``j`` holds slot ``k`` in the matching ``assigned`` (the row on each
    column, as :func:`assign` returns it) — a feasible pair only."""
    num_agents, num_slots = feasible.shape
    rows = assigned[:num_agents]  # (A,) slot on each agent column, -1 for none
    return (rows[:, None] == xp.arange(num_slots)[None, :]) & feasible


def match_features(
    xp: Any,
    assign_fn: Any,
    dist: Any,
    capable: Any,
    agent_mask: Any,
    eligible: Any,
    slot_valid: Any,
) -> Any:
    """``(A, K, 3)`` float32 :data:`MATCH_FEATURES` of one round.

    ``dist`` ``(A, K)`` integer distances effective position → start, ``capable`` ``(A, K)``
    (valid slots only), ``agent_mask`` ``(A,)`` real agents, ``eligible`` ``(A,)``.
    ``assign_fn`` is :func:`assign` (NumPy) or its JAX twin.
    """
    real = agent_mask[:, None] & capable
    ok = real & eligible[:, None]  # the pairs an agent may bid on
    zero = xp.zeros_like(dist[:, 0])
    plain = match_pairs(xp, assign_fn(match_costs(xp, dist, ok, zero, slot_valid)), ok)
    extra = xp.where(eligible, zero, zero + MATCH_BUSY_OFFSET)
    busy_pairs = match_pairs(xp, assign_fn(match_costs(xp, dist, real, extra, slot_valid)), real)
    mine = busy_pairs & eligible[:, None]  # within ok
    to_busy = (busy_pairs & ~eligible[:, None]).any(axis=0)  # (K,)
    cols = [plain, mine, to_busy[None, :] & ok]
    return xp.stack([c.astype(xp.float32) for c in cols], axis=-1)


def match_features_numpy(
    dist: npt.NDArray[np.int64],
    capable: npt.NDArray[np.bool_],
    eligible: npt.NDArray[np.bool_],
    slot_valid: npt.NDArray[np.bool_],
) -> npt.NDArray[np.float32]:
    """:func:`match_features` of a NumPy round (every agent real)."""
    mask = np.ones(dist.shape[0], dtype=bool)
    out = match_features(np, assign, dist.astype(np.int64), capable, mask, eligible, slot_valid)
    return np.asarray(out, dtype=np.float32)


def busy_matching_bids(view: Any, rng: np.random.Generator) -> npt.NDArray[np.int64]:
    """The reference rule the ``fleetbid`` preset's matching prior comes from: level 10 where
    ``match_busy`` gives an eligible agent a task, 0 elsewhere (a ``Dispatcher``).

    Not one of SPEC §5's dispatchers: ``docs/learning.md`` compares the learner with it to show
    how much of the learned bidder's result the prior explains.
    """
    feats = match_features_numpy(
        view.distance_to_start(), view.capable(), view.agent_eligible, view.slot_valid
    )
    return np.where(feats[..., 1] > 0, 10, 0).astype(np.int64)
