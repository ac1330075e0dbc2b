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

import numpy as np

from fleetbid.contracts import protocol
from fleetbid.core.auction import apply_lookahead_rule
from fleetbid.core.bidders import announce_view
from fleetbid.core.dispatchers import Dispatcher, mask_bids
from fleetbid.core.types import AuctionView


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

    def on_result(self, msg: protocol.Result) -> None:
        if self.last is None or self.last.round != msg.round or self.last.task is None:
            return
        self.last.won = msg.awards.get(self.last.task) == self.robot_id
        if self.last.won:
            self.won += 1
        else:
            self.outbid += 1  # next round: the best of what is left
