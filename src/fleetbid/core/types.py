"""Plain types shared by the simulator and the live service.

``AuctionView`` is everything a dispatcher may see in one auction round (SPEC §5): the
eligible agents, the look-ahead set, effective positions, abilities and the clock.
Multi-agent data are stacked arrays: ``(A, …)`` for agents, ``(K, …)`` for look-ahead slots.

Positions are cells ``(…, 2)`` on the report's grid (``floor`` None: distance is Manhattan)
and node indices ``(…, 1)`` on a layout (``floor`` given: distance is its travel time, SPEC §10).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from fleetbid.contracts.arrays import BoolArray, IntArray

if TYPE_CHECKING:
    from fleetbid.core.floor import Floor


@dataclass(frozen=True)
class AuctionView:
    """The state one auction round sees.

    The look-ahead set has ``K`` slots; slots past the end of the global queue are marked
    invalid in ``slot_valid`` and their task fields are zero.
    """

    grid: tuple[int, int]  # (W, H)
    t: int  # the clock
    queue_capacity: int  # N: an agent may hold N + 1 tasks (current + queue)
    agent_pos: IntArray  # (A, 2) effective position: end cell of the last held task, or own cell
    agent_ability: IntArray  # (A,)
    agent_held: IntArray  # (A,) tasks held (current + individual queue)
    agent_eligible: BoolArray  # (A,) held < N + 1
    slot_valid: BoolArray  # (K,) slot holds a queued task
    task_start: IntArray  # (K, 2)
    task_end: IntArray  # (K, 2)
    task_ability: IntArray  # (K,) required ability level
    task_deadline: IntArray  # (K,) absolute step
    task_create: IntArray  # (K,)
    max_steps: int = 1  # episode horizon, used to scale the clock in observations
    floor: Floor | None = None  # the layout's tables; None: the report's grid (SPEC §2)
    # on a layout, a fleet of mixed speeds: each agent's floor (its speed class, the clock of
    # ``floor``); None: every agent on ``floor``
    agent_floors: tuple[Floor, ...] | None = None

    @property
    def num_agents(self) -> int:
        return int(self.agent_pos.shape[0])

    @property
    def num_slots(self) -> int:
        return int(self.slot_valid.shape[0])

    def capable(self) -> BoolArray:
        """``(A, K)``: agent can serve the slot's task (``a_j >= r_i``) and the slot is valid."""
        return (self.agent_ability[:, None] >= self.task_ability[None, :]) & self.slot_valid[
            None, :
        ]

    def biddable(self) -> BoolArray:
        """``(A, K)``: pairs whose bid can count — eligible agent, valid slot, capable agent."""
        return self.capable() & self.agent_eligible[:, None]

    def distance(self, p: IntArray, q: IntArray) -> IntArray:
        """``d(p, q)`` of positions broadcast against each other: Manhattan on the grid, the
        travel time on a layout."""
        if self.floor is not None:
            return self.floor.distance(p, q)
        return np.abs(np.asarray(p) - np.asarray(q)).sum(axis=-1)

    def distance_to_start(self) -> IntArray:
        """``(A, K)`` distance from each effective position to each task start; with
        ``agent_floors``, each agent's travel time at its own speed."""
        if self.agent_floors is None:
            return self.distance(self.agent_pos[:, None, :], self.task_start[None, :, :])
        out = np.empty((self.num_agents, self.num_slots), dtype=np.int64)
        classes: dict[int, tuple[Floor, list[int]]] = {}
        for i, f in enumerate(self.agent_floors):
            classes.setdefault(id(f), (f, []))[1].append(i)
        for f, rows in classes.values():
            out[rows] = f.distance(self.agent_pos[rows, None, :], self.task_start[None, :, :])
        return out

    def task_length(self) -> IntArray:
        """``(K,)`` distance from each slot's start to its end (0 for empty slots' zeros)."""
        return self.distance(self.task_start, self.task_end)

    @property
    def span(self) -> int:
        """The scale of distances: ``W + H − 2`` on the grid, the floor's largest travel time
        on a layout (at least 1)."""
        if self.floor is not None:
            return self.floor.span
        width, height = self.grid
        return max(width + height - 2, 1)

    def scaled_positions(self, pos: IntArray) -> np.ndarray:
        """Positions as ``(…, 2)`` float coordinates in ``[0, 1]``: ``x / (W − 1)``,
        ``y / (H − 1)`` on the grid, the bounding box of the floor's nodes on a layout."""
        if self.floor is not None:
            return self.floor.scaled_xy(np.asarray(pos)[..., 0])
        width, height = self.grid
        scale = np.array([max(width - 1, 1), max(height - 1, 1)], dtype=np.float32)
        return np.asarray(pos).astype(np.float32) / scale


def manhattan(p: npt.ArrayLike, q: npt.ArrayLike) -> IntArray:
    """Manhattan distance along the last axis."""
    return np.abs(np.asarray(p) - np.asarray(q)).sum(axis=-1)
