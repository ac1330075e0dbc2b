"""MQTT topics of VDA 5050 and the per-topic monotonic ``headerId``.

A topic is ``{interfaceName}/{majorVersion}/{manufacturer}/{serialNumber}/{topic}``."""

from __future__ import annotations

import threading
from dataclasses import dataclass

TOPICS = ("order", "instantActions", "state", "connection", "factsheet", "visualization")


@dataclass(frozen=True)
class Topics:
    interface: str = "uagv"
    major: str = "v2"

    def topic(self, manufacturer: str, serial: str, kind: str) -> str:
        return f"{self.interface}/{self.major}/{manufacturer}/{serial}/{kind}"

    def wildcard(self, kind: str) -> str:
        return f"{self.interface}/{self.major}/+/+/{kind}"

    def split(self, topic: str) -> tuple[str, str, str] | None:
        """``(manufacturer, serial, kind)`` of one of our topics, else ``None``."""
        parts = topic.split("/")
        if len(parts) != 5 or parts[0] != self.interface or parts[1] != self.major:
            return None
        if parts[4] not in TOPICS or not parts[2] or not parts[3]:
            return None
        return parts[2], parts[3], parts[4]


class HeaderIds:
    """``headerId`` per (vehicle, topic): 0, 1, 2, … for each message sent (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._next: dict[tuple[str, str, str], int] = {}

    def next(self, manufacturer: str, serial: str, kind: str) -> int:
        key = (manufacturer, serial, kind)
        with self._lock:
            value = self._next.get(key, 0)
            self._next[key] = value + 1
            return value
