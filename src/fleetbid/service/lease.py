"""The single-instance lease: one server at a time dispatches on a database.

Two servers on one database both ran rounds: the second failed each one on a duplicate
``auction_round`` key, logged a traceback a tick and its robots starved. Now the server that
holds the ``"dispatcher"`` row of ``service_lease`` runs the rounds, the offline sweep and the
lost-load alerts, and renews the row every third of ``lease_ttl_s``; any other server stands by
(it serves the API and its brokers but runs no round) and takes the lease over when its holder
releases it (a clean stop) or lets it expire (``--lease standby``, the default), or refuses to
start (``--lease refuse``).

Portable across SQLite, PostgreSQL and MariaDB: taking the lease is one conditional
``UPDATE … WHERE name = :name AND (holder = :me OR expires_at < :now)`` (the first row by
``INSERT``, whose primary key lets one of two racing servers win); whoever's statement changes
the row holds the lease. Every round's own transaction renews it with
``UPDATE … WHERE holder = :me`` (:meth:`Lease.fence`) and is rolled back when that changes no
row, so a server that stalled past its lease (stopped, swapped out) cannot store a round once
another has taken over. Times are each server's own clock: keep the clocks of servers that
share a database in step (NTP) to well within the TTL.

A holder on this host whose process is gone (killed with SIGKILL, so it never released) is
taken over at once rather than after the TTL: the holder names its host and process id
(``host:pid:random``).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import ColumnElement, CursorResult, case, delete, insert, literal, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from fleetbid.service.db.models import ServiceLease

log = logging.getLogger("fleetbid.service.lease")

DISPATCHER = "dispatcher"

_live_holders: set[str] = set()  # the leases' holder names of this process
_live_lock = threading.Lock()


class LeaseLost(RuntimeError):
    """Another server holds the lease now: the transaction that found it out is rolled back."""


@dataclass(frozen=True)
class Holder:
    holder: str
    acquired_at: float
    renewed_at: float
    expires_at: float


def new_holder_name() -> str:
    return f"{socket.gethostname()[:80]}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _process_gone(holder: str) -> bool:
    """True when ``holder`` names a process of this host that no longer runs."""
    host, _, rest = holder.partition(":")
    pid_s, _, _ = rest.partition(":")
    if host != socket.gethostname()[:80] or not pid_s.isdigit():
        return False
    pid = int(pid_s)
    if pid == os.getpid():
        with _live_lock:
            return holder not in _live_holders  # an earlier service of this process
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:  # e.g. another user's process: alive
        return False
    return False


class Lease:
    """One named lease held (or wanted) by this server; thread-safe."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        ttl_s: float,
        name: str = DISPATCHER,
        holder: str | None = None,
    ) -> None:
        self.sessions = sessions
        self.ttl_s = ttl_s
        self.name = name
        self.holder = holder or new_holder_name()
        self.held = False
        self._last_try = -1e18  # monotonic time of the last acquire or renew
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ reading

    def current(self) -> Holder | None:
        """The lease row as stored (``None``: nobody ever held it, or it was released)."""
        with self.sessions() as s:
            row = s.get(ServiceLease, self.name)
            if row is None:
                return None
            return Holder(row.holder, row.acquired_at, row.renewed_at, row.expires_at)

    # ------------------------------------------------------------------ taking and keeping

    def acquire(self) -> bool:
        """Take or renew the lease now; ``True`` when this server holds it afterwards."""
        with self._lock:
            with _live_lock:
                _live_holders.add(self.holder)
            self._last_try = time.monotonic()
            self.held = self._acquire(time.time())
            return self.held

    def _acquire(self, now: float) -> bool:
        # Each step its own short transaction that starts with its write (SQLite: no read
        # transaction to upgrade, which a concurrent writer would make fail at once).
        if self._update(
            now, (ServiceLease.holder == self.holder) | (ServiceLease.expires_at < now)
        ):
            return True
        with self.sessions() as s:
            old = s.scalar(select(ServiceLease.holder).where(ServiceLease.name == self.name))
        if old is None:
            with self.sessions() as s:
                try:
                    s.execute(
                        insert(ServiceLease).values(
                            name=self.name,
                            holder=self.holder,
                            acquired_at=now,
                            renewed_at=now,
                            expires_at=now + self.ttl_s,
                        )
                    )
                    s.commit()
                    return True
                except IntegrityError:  # another server inserted it first
                    s.rollback()
                    return False
        if old != self.holder and _process_gone(old):
            return self._update(now, ServiceLease.holder == old)
        return False

    def _update(self, now: float, condition: ColumnElement[bool]) -> bool:
        """Take or renew the lease where ``condition`` holds; did a row change?"""
        acquired = case(
            (ServiceLease.holder == self.holder, ServiceLease.acquired_at), else_=literal(now)
        )  # kept across renewals; a take-over sets it
        with self.sessions() as s:
            done = cast(
                CursorResult[Any],
                s.execute(
                    update(ServiceLease)
                    .where(ServiceLease.name == self.name, condition)
                    .ordered_values(  # acquired_at first: MySQL sets left to right
                        (ServiceLease.acquired_at, acquired),
                        (ServiceLease.holder, self.holder),
                        (ServiceLease.renewed_at, now),
                        (ServiceLease.expires_at, now + self.ttl_s),
                    )
                ),
            )
            s.commit()
            return bool(done.rowcount == 1)

    def keep(self) -> bool:
        """Renew the lease when a third of its TTL has passed (or try to take it, at most once
        a second while another server holds it); ``True`` while this server holds it."""
        every = self.ttl_s / 3 if self.held else min(1.0, self.ttl_s / 4)
        if time.monotonic() - self._last_try < every:
            return self.held
        return self.acquire()

    def fence(self, s: Session, now: float) -> None:
        """Renew the lease inside ``s``'s transaction; :class:`LeaseLost` (roll back) when
        another server holds it now."""
        done = cast(
            CursorResult[Any],
            s.execute(
                update(ServiceLease)
                .where(ServiceLease.name == self.name, ServiceLease.holder == self.holder)
                .values(renewed_at=now, expires_at=now + self.ttl_s)
            ),
        )
        if done.rowcount != 1:
            self.held = False
            raise LeaseLost(f"the {self.name} lease is no longer {self.holder}'s")
        self.held = True

    def release(self) -> None:
        """Give the lease up (a clean stop), so a standing-by server takes over at once."""
        with self._lock:
            with _live_lock:
                _live_holders.discard(self.holder)
            if not self.held:
                return
            self.held = False
            with self.sessions() as s:
                s.execute(
                    delete(ServiceLease).where(
                        ServiceLease.name == self.name, ServiceLease.holder == self.holder
                    )
                )
                s.commit()
