"""Bid Generator: the bids a robot (or the server, for robots that cannot bid) gives a round.

A bidder is a :data:`fleetbid.core.dispatchers.Dispatcher`, ``(view, rng) -> A x K levels``,
so the robot-side and server-side paths share one interface and one award rule. Two kinds:

- a named rule of SPEC §5 (``auction``, the report's hand-made bid, is the robot default;
  the server may use any, e.g. ``hungarian``);
- an exported DQN policy folder (``policy.json`` + ``policy.npz``), read and run with NumPy by
  :mod:`fleetbid.core.policy` — the one loader the trainer's export is checked against. The
  policy sees the live round's view; the server's K may change at run time, so the K it was
  trained for is not enforced here.

:func:`load_bidder` is the one entry point for both the robot agent and the server; every
problem is a :class:`~fleetbid.contracts.errors.ConfigError` naming ``--policy`` or
``--dispatcher``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleetbid.contracts import protocol
from fleetbid.contracts.errors import ConfigError
from fleetbid.core.dispatchers import DISPATCHERS, Dispatcher
from fleetbid.core.types import AuctionView


def load_policy_bidder(folder: Path) -> Dispatcher:
    """The exported DQN policy in ``folder`` as a bidder (``ConfigError`` when unusable)."""
    try:
        from fleetbid.core.policy import PolicyError, load_policy
    except ImportError:  # the export is another issue; builds without it refuse cleanly
        raise ConfigError("--policy", "DQN policies are not supported by this build yet") from None
    if not Path(folder).is_dir():
        raise ConfigError(
            "--policy", f"{folder} is not a folder (expected policy.json + policy.npz)"
        )
    try:
        policy = load_policy(folder)
    except PolicyError as exc:
        raise ConfigError(exc.field, exc.reason) from None
    bidder: Dispatcher = policy
    return bidder


def load_bidder(name: str | None, policy: Path | None) -> Dispatcher:
    """The policy in ``policy`` if given, else the named SPEC §5 rule (or ``ConfigError``)."""
    if policy is not None:
        return load_policy_bidder(policy)
    name = name or "auction"
    if name not in DISPATCHERS:
        known = ", ".join(sorted(DISPATCHERS))
        raise ConfigError("--dispatcher", f"unknown bidder {name!r} (known: {known})")
    return DISPATCHERS[name]


def announce_view(
    msg: protocol.Announce,
    positions: list[tuple[int, int]],
    abilities: list[int],
    held: list[int],
) -> AuctionView:
    """The :class:`AuctionView` of a round announcement for some robots (their effective
    positions, abilities and numbers of tasks held): what an on-board bidder bids on. A robot
    that holds N + 1 tasks is not eligible."""
    a, k = len(positions), len(msg.tasks)
    held_arr = np.asarray(held, dtype=np.int64).reshape(a)
    return AuctionView(
        grid=msg.grid,
        t=msg.t,
        queue_capacity=msg.queue,
        agent_pos=np.asarray(positions, dtype=np.int64).reshape(a, 2),
        agent_ability=np.asarray(abilities, dtype=np.int64).reshape(a),
        agent_held=held_arr,
        agent_eligible=held_arr < msg.queue + 1,
        slot_valid=np.ones(k, dtype=bool),
        task_start=np.asarray([t.start for t in msg.tasks], dtype=np.int64).reshape(k, 2),
        task_end=np.asarray([t.end for t in msg.tasks], dtype=np.int64).reshape(k, 2),
        task_ability=np.asarray([t.ability for t in msg.tasks], dtype=np.int64),
        task_deadline=np.asarray([t.deadline for t in msg.tasks], dtype=np.int64),
        task_create=np.asarray([t.create for t in msg.tasks], dtype=np.int64),
        max_steps=msg.horizon,
    )
