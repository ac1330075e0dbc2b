"""The fault tests' helpers: the invariant check on the database and a throw-away database on
the shared PostgreSQL (a test that stops a database starts its own,
:class:`support.databases.PrivatePostgres`; server and robot processes are
:class:`support.servers.ServeProcess` and :class:`support.robots.RobotProcs`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

from support.databases import server_database


def assert_invariants(db: str, acknowledged: Iterable[str] = ()) -> None:
    from fleetbid.service.invariants import check

    problems = check(db, acknowledged)
    assert not problems, "task invariants violated:\n" + "\n".join(problems[:20])


@contextmanager
def shared_postgres_db() -> Iterator[str]:
    """A uniquely named database on the shared PostgreSQL, dropped afterwards (never stopped)."""
    with server_database("postgresql", prefix="fleetbid_fault_") as url:
        yield url
