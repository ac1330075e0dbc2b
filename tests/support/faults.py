"""The fault tests' helpers: the invariant check on the database (throw-away databases are
:func:`support.databases.fresh_database`; a test that stops a database starts its own,
:class:`support.databases.PrivatePostgres`; server and robot processes are
:class:`support.servers.ServeProcess` and :class:`support.robots.RobotProcs`).
"""

from __future__ import annotations

from collections.abc import Iterable


def assert_invariants(db: str, acknowledged: Iterable[str] = ()) -> None:
    from fleetbid.service.invariants import check

    problems = check(db, acknowledged)
    assert not problems, "task invariants violated:\n" + "\n".join(problems[:20])
