"""Fixtures of the service tests (defined in :mod:`support`): real databases, a live server on
real sockets, robot processes.

- ``db_url`` is parametrised over SQLite, MariaDB and PostgreSQL; each test gets its own,
  uniquely named database, dropped afterwards (:mod:`support.databases`). A database server that
  does not answer skips the test with the reason, unless ``FLEETBID_REQUIRE_SERVICES`` is set:
  then it fails;
- ``live_factory`` starts servers in this process (a thread) on free ports, with short ticks
  and timeouts (:mod:`support.servers`); ``spawn_robot`` starts ``fleetbid robot`` processes
  (:mod:`support.robots`).
"""

from support.databases import db_url, sqlite_url
from support.robots import spawn_robot
from support.servers import live_factory

__all__ = ["db_url", "live_factory", "spawn_robot", "sqlite_url"]
