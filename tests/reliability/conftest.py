"""Fixtures of the bad-input, fault and security tests (defined in :mod:`support.reliability`):
a live server on real sockets (SQLite, uvicorn in a thread, ZeroMQ on loopback), optionally
with VDA 5050 master control on the local Mosquitto.

A broker that does not answer skips its tests with the reason, unless
``FLEETBID_REQUIRE_SERVICES`` is set, when it fails them. Only 127.0.0.1.
"""

from support.reliability import live, live_module, live_mqtt

__all__ = ["live", "live_module", "live_mqtt"]
