"""Receiver: bids for one task at a time and moves to the next when outbid.

On each round announcement it builds the robot's own one-row :class:`AuctionView` (effective
position, ability, tasks held, the look-ahead set), asks the Bid Generator for levels, masks
them as SPEC §3 says and keeps only its best (the look-ahead rule, earliest task on ties): that
one bid is sent. When the result shows the task went to another robot, the Receiver is
"outbid" and bids on its best remaining task in the next round. Because the server applies
the same rule to what it receives, the awards equal ``lookahead_auction`` on the full bids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fleetbid.contracts import protocol
from fleetbid.core.auction import apply_lookahead_rule
from fleetbid.core.bidders import announce_view
from fleetbid.core.dispatchers import Dispatcher, mask_bids
from fleetbid.core.types import AuctionView

if TYPE_CHECKING:
    from fleetbid.core.floor import Floor


@dataclass
class Outcome:
    round: int
    task: str | None
    level: int
    won: bool | None = None  # None until the result is known


class Receiver:
    def __init__(self, robot_id: str, ability: int, bidder: Dispatcher, seed: int = 0) -> None:
        self.robot_id = robot_id
        self.ability = ability
        self.bidder = bidder
        self.rng = np.random.default_rng(seed)
        self.last: Outcome | None = None
        self.won = 0
        self.outbid = 0

    def view(self, msg: protocol.Announce, position: tuple[int, int], held: int) -> AuctionView:
        return announce_view(msg, [position], [self.ability], [held])

    def on_announce(
        self, msg: protocol.Announce, position: tuple[int, int], held: int
    ) -> protocol.BidMsg | None:
        """The one bid to send for this round (no entry: nothing servable), or ``None`` when the
        robot is not eligible (it holds N + 1 tasks)."""
        if not msg.tasks or held >= msg.queue + 1:
            return None
        view = self.view(msg, position, held)
        kept = apply_lookahead_rule(mask_bids(view, self.bidder(view, self.rng)))[0]
        k = int(np.argmax(kept))
        if kept[k] == 0:  # "no bid": said, so that the round need not wait out its window
            return protocol.BidMsg(robot=self.robot_id, round=msg.round, bids=[])
        task = msg.tasks[k].id
        self.last = Outcome(msg.round, task, int(kept[k]))
        return protocol.BidMsg(
            robot=self.robot_id,
            round=msg.round,
            bids=[protocol.BidEntry(task=task, level=int(kept[k]))],
        )

    def on_announce_layout(
        self, msg: protocol.Announce, floor: Floor, node: int, held: int
    ) -> protocol.BidMsg | None:
        """:meth:`on_announce` on a floor layout: positions are node indices and the bids
        use the floor's travel times (``AuctionView(floor=…)``, SPEC §10). A task whose node
        this robot's layout lacks gets no bid."""
        if not msg.tasks or held >= msg.queue + 1:
            return None
        view = layout_view(msg, floor, [node], [self.ability], [held])
        kept = apply_lookahead_rule(mask_bids(view, self.bidder(view, self.rng)))[0]
        return self._one_bid(msg, kept)

    def _one_bid(self, msg: protocol.Announce, kept: np.ndarray) -> protocol.BidMsg:
        k = int(np.argmax(kept))
        if kept[k] == 0:
            return protocol.BidMsg(robot=self.robot_id, round=msg.round, bids=[])
        task = msg.tasks[k].id
        self.last = Outcome(msg.round, task, int(kept[k]))
        return protocol.BidMsg(
            robot=self.robot_id,
            round=msg.round,
            bids=[protocol.BidEntry(task=task, level=int(kept[k]))],
        )

    def on_result(self, msg: protocol.Result) -> None:
        if self.last is None or self.last.round != msg.round or self.last.task is None:
            return
        self.last.won = msg.awards.get(self.last.task) == self.robot_id
        if self.last.won:
            self.won += 1
        else:
            self.outbid += 1  # next round: the best of what is left


def layout_view(
    msg: protocol.Announce, floor: Floor, nodes: list[int], abilities: list[int], held: list[int]
) -> AuctionView:
    """The :class:`AuctionView` of a round announcement on a layout: agents at node indices
    ``nodes``, tasks at their ``start_node``/``end_node`` (a slot whose nodes ``floor`` lacks
    is not valid)."""
    a, k = len(nodes), len(msg.tasks)
    index = floor.layout.index
    start = [index.get(t.start_node or "", -1) for t in msg.tasks]
    end = [index.get(t.end_node or "", -1) for t in msg.tasks]
    valid = np.array([s >= 0 and e >= 0 for s, e in zip(start, end, strict=True)], dtype=bool)
    held_arr = np.asarray(held, dtype=np.int64).reshape(a)
    return AuctionView(
        grid=msg.grid,
        t=msg.t,
        queue_capacity=msg.queue,
        agent_pos=np.asarray(nodes, dtype=np.int64).reshape(a, 1),
        agent_ability=np.asarray(abilities, dtype=np.int64).reshape(a),
        agent_held=held_arr,
        agent_eligible=held_arr < msg.queue + 1,
        slot_valid=valid.reshape(k),
        task_start=np.maximum(np.asarray(start, dtype=np.int64), 0).reshape(k, 1),
        task_end=np.maximum(np.asarray(end, dtype=np.int64), 0).reshape(k, 1),
        task_ability=np.asarray([t.ability for t in msg.tasks], dtype=np.int64),
        task_deadline=np.asarray([t.deadline for t in msg.tasks], dtype=np.int64),
        task_create=np.asarray([t.create for t in msg.tasks], dtype=np.int64),
        max_steps=msg.horizon,
        floor=floor,
    )
