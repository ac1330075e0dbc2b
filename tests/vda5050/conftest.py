"""Fixtures of the VDA 5050 tests (defined in :mod:`support`): the real Mosquitto broker, a live
server with master control, simulated vehicles as real processes, and a spy that validates
every message against the official VDA 5050 JSON schemas (``schemas/``).

The broker is ``FLEETBID_TEST_MQTT`` (default ``mqtt://127.0.0.1:1883``, which
``scripts/ensure-mqtt.sh`` starts). When it does not answer the tests skip with the reason,
unless ``FLEETBID_REQUIRE_SERVICES`` is set: then they fail. Each test uses its own
interfaceName, so tests (and demos) sharing the broker do not see each other.
"""

from support.mqtt import broker
from support.vda5050 import interface, spawn_vehicle, spy, vda_live_factory

__all__ = ["broker", "interface", "spawn_vehicle", "spy", "vda_live_factory"]
