"""Classical dispatchers of SPEC §5, each a function ``(view, rng) -> bids``.

Every dispatcher returns an ``A x K`` array of bid levels that then goes through the one
award rule, :func:`fleetbid.core.auction.lookahead_auction`, via :func:`dispatch_round`.
Centralised rules express their assignment as level 10 for chosen pairs and 0 elsewhere, so
the auction passes them through unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import linear_sum_assignment

from fleetbid.core.auction import MAX_LEVEL, NUM_LEVELS, _as_levels, lookahead_auction
from fleetbid.core.types import AuctionView, IntArray

Dispatcher = Callable[[AuctionView, np.random.Generator], IntArray]


def mask_bids(view: AuctionView, bids: IntArray) -> IntArray:
    """Zero the bids that cannot count: ineligible agents, empty slots, incapable agents.

    ``bids`` must be exactly ``A x K`` levels ``0 … 10``: a broadcastable shape (one row for
    all agents, one column for all slots) is refused rather than silently spread, and a bad
    level is refused even where it would be masked.
    """
    arr = _as_levels(bids)
    expected = (view.num_agents, view.num_slots)
    if arr.shape != expected:
        raise ValueError(f"bids: expected an A x K = {expected} array of levels, got {arr.shape}")
    return np.where(view.biddable(), arr, 0)


def dispatch_round(view: AuctionView, bids: IntArray) -> IntArray:
    """Mask ``bids`` by what §3 allows and run the look-ahead auction; winners per slot or -1."""
    return lookahead_auction(mask_bids(view, bids))


def random_bids(view: AuctionView, rng: np.random.Generator) -> IntArray:
    """Uniform random levels 0–10 (an untrained network's behaviour)."""
    return rng.integers(0, NUM_LEVELS, size=(view.num_agents, view.num_slots), dtype=np.int64)


def _pairs_to_bids(view: AuctionView, agents: list[int], slots: list[int]) -> IntArray:
    bids = np.zeros((view.num_agents, view.num_slots), dtype=np.int64)
    if agents:
        bids[np.asarray(agents), np.asarray(slots)] = MAX_LEVEL
    return bids


def fifo_bids(view: AuctionView, rng: np.random.Generator) -> IntArray:
    """Queue order; each task goes to the lowest-index eligible capable agent not yet used."""
    ok = view.biddable()
    free = np.ones(view.num_agents, dtype=bool)
    agents: list[int] = []
    slots: list[int] = []
    for k in range(view.num_slots):
        cand = np.flatnonzero(ok[:, k] & free)
        if cand.size:
            j = int(cand[0])
            free[j] = False
            agents.append(j)
            slots.append(k)
    return _pairs_to_bids(view, agents, slots)


def greedy_bids(view: AuctionView, rng: np.random.Generator) -> IntArray:
    """Queue order; each task to the nearest eligible capable unused agent (ties: lowest index)."""
    ok = view.biddable()
    dist = view.distance_to_start()
    free = np.ones(view.num_agents, dtype=bool)
    big = np.iinfo(np.int64).max
    agents: list[int] = []
    slots: list[int] = []
    for k in range(view.num_slots):
        cand = ok[:, k] & free
        if not cand.any():
            continue
        j = int(np.argmin(np.where(cand, dist[:, k], big)))  # first minimum = lowest index
        free[j] = False
        agents.append(j)
        slots.append(k)
    return _pairs_to_bids(view, agents, slots)


def hungarian_bids(view: AuctionView, rng: np.random.Generator) -> IntArray:
    """Minimum total distance matching of eligible agents to look-ahead tasks over feasible pairs.

    Infeasible pairs cost more than any set of feasible ones, so the matching first
    maximises the number of feasible pairs, then minimises their total distance.
    """
    ok = view.biddable()
    rows = np.flatnonzero(ok.any(axis=1))
    cols = np.flatnonzero(ok.any(axis=0))
    if rows.size == 0 or cols.size == 0:
        return np.zeros((view.num_agents, view.num_slots), dtype=np.int64)
    sub_ok = ok[np.ix_(rows, cols)]
    dist = view.distance_to_start()[np.ix_(rows, cols)]
    penalty = float(dist.max() + 1) * (min(rows.size, cols.size) + 1)
    cost = np.where(sub_ok, dist.astype(np.float64), penalty)
    r, c = linear_sum_assignment(cost)
    keep = sub_ok[r, c]
    return _pairs_to_bids(view, rows[r[keep]].tolist(), cols[c[keep]].tolist())


def auction_bids(view: AuctionView, rng: np.random.Generator) -> IntArray:
    """The report's auction with a hand-made bid: ``max(1, 10 - floor(10 d / (W + H - 2)))``
    (on a layout ``W + H − 2`` is the floor's largest travel time, :attr:`AuctionView.span`)."""
    span = view.span
    dist = view.distance_to_start()
    level = np.maximum(1, MAX_LEVEL - (MAX_LEVEL * dist) // span)
    return np.where(view.capable(), level, 0).astype(np.int64)


DISPATCHERS: dict[str, Dispatcher] = {
    "random": random_bids,
    "fifo": fifo_bids,
    "greedy": greedy_bids,
    "hungarian": hungarian_bids,
    "auction": auction_bids,
}


def get_dispatcher(name: str) -> Dispatcher:
    """The classical dispatcher called ``name``; ``KeyError`` lists the known names."""
    try:
        return DISPATCHERS[name]
    except KeyError:
        known = ", ".join(sorted(DISPATCHERS))
        raise KeyError(f"unknown dispatcher {name!r} (known: {known})") from None
