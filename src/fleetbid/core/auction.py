"""The look-ahead auction of SPEC §3: the award rule every dispatcher goes through.

Bids are integer *levels* ``0 … 10`` (0.0 … 1.0 in steps of 0.1); level 0 means "no bid".

1. Look-ahead rule: each agent keeps only its highest bid; all its other bids become 0.
   Ties go to the earliest task in queue order.
2. Award: each task goes to its highest non-zero bidder; ties go to the lowest agent index.
   A task whose bids are all 0 is not awarded (-1).

Because step 1 leaves at most one non-zero bid per agent, each agent wins at most one task.

Example (report Table 1)::

    >>> import numpy as np
    >>> bids = np.array([[0, 0, 0, 0, 0],
    ...                  [1, 6, 1, 3, 2],
    ...                  [7, 0, 0, 1, 3],
    ...                  [4, 8, 0, 2, 0]])
    >>> lookahead_auction(bids).tolist()
    [2, 3, -1, -1, -1]
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

MAX_LEVEL = 10
NUM_LEVELS = MAX_LEVEL + 1


def _as_levels(bids: npt.ArrayLike) -> npt.NDArray[np.int64]:
    arr = np.asarray(bids)
    if arr.ndim != 2:
        raise ValueError(f"bids: expected an A x K array of levels, got shape {arr.shape}")
    if (
        arr.size
        and not np.issubdtype(arr.dtype, np.integer)
        and not np.all(np.equal(np.mod(arr, 1), 0))
    ):
        raise ValueError("bids: levels must be integers 0..10")
    levels = arr.astype(np.int64, copy=False)
    if levels.size and (levels.min() < 0 or levels.max() > MAX_LEVEL):
        raise ValueError(
            f"bids: levels must lie in 0..{MAX_LEVEL}, got {levels.min()}..{levels.max()}"
        )
    return levels


def apply_lookahead_rule(bids: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Keep each agent's highest bid (earliest task on ties) and zero the rest.

    Returns a new ``A x K`` array of levels.
    """
    levels = _as_levels(bids)
    num_agents, num_slots = levels.shape
    kept = np.zeros_like(levels)
    if num_agents == 0 or num_slots == 0:
        return kept
    best = np.argmax(levels, axis=1)  # first maximum = earliest task on ties
    rows = np.arange(num_agents)
    kept[rows, best] = levels[rows, best]
    return kept


def award(kept: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Award each task to its highest non-zero bidder (lowest agent index on ties), or -1."""
    levels = _as_levels(kept)
    num_agents, num_slots = levels.shape
    if num_agents == 0:
        return np.full(num_slots, -1, dtype=np.int64)
    winner = np.argmax(levels, axis=0)  # first maximum = lowest agent index on ties
    top = levels[winner, np.arange(num_slots)]
    return np.where(top > 0, winner, -1).astype(np.int64)


def lookahead_auction(bids: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """SPEC §3 award rule: ``bids`` is ``A x K`` levels; returns the winner per task or -1."""
    return award(apply_lookahead_rule(bids))
