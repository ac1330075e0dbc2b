"""MQTT broker URLs and client construction, shared by the VDA 5050 master and the simulated
vehicles (paho-mqtt is imported only when a client is made)."""

from __future__ import annotations

import ssl
from typing import Any
from urllib.parse import urlparse

from fleetbid.contracts.errors import ConfigError


def parse_mqtt_url(url: str) -> tuple[str, int, bool]:
    """``mqtt://HOST[:PORT]`` or ``mqtts://…`` → ``(host, port, tls)``; ``ConfigError``."""
    u = urlparse(url)
    if u.scheme not in ("mqtt", "mqtts", "tcp", "ssl") or not u.hostname:
        raise ConfigError("--mqtt", f"expected mqtt://HOST:PORT, got {url!r}")
    tls = u.scheme in ("mqtts", "ssl")
    try:
        port = u.port or (8883 if tls else 1883)
    except ValueError:
        raise ConfigError("--mqtt", f"bad port in {url!r}") from None
    return u.hostname, port, tls


def make_client(
    client_id: str, user: str | None, password: str | None, tls: bool, ca: str | None = None
) -> Any:
    import paho.mqtt.client as mqtt

    client = mqtt.Client(
        mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv311
    )
    if user:
        client.username_pw_set(user, password)
    if tls:
        client.tls_set(ca_certs=ca, cert_reqs=ssl.CERT_REQUIRED)
    client.reconnect_delay_set(min_delay=1, max_delay=2)
    return client
