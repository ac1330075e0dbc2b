"""The one settings object of the service (pydantic-settings; environment prefix ``FLEETBID_``).

``fleetbid serve`` builds it from its options; every field can also come from the environment,
e.g. ``FLEETBID_DB=postgresql://postgres@127.0.0.1/fleet``.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

TURTLEBOT3_SPEED = 0.26  # m/s, the report's TurtleBot3 Waffle Pi


class Settings(BaseSettings):
    """Everything ``fleetbid serve`` can be told."""

    model_config = SettingsConfigDict(env_prefix="FLEETBID_", extra="ignore")

    db: str = Field(
        "sqlite:///fleetbid.db",
        description="Database URL: sqlite:///file.db (default), mysql://…, postgresql://….",
    )
    host: str = Field("127.0.0.1", description="Address of the API and the brokers.")
    port: int = Field(8000, ge=0, le=65535, description="REST API port.")
    command_port: int = Field(
        5555,
        ge=0,
        le=65535,
        description="Command broker port (robots connect here).",
    )
    task_port: int = Field(5556, ge=0, le=65535, description="Task broker port (announcements).")
    bidding_port: int = Field(5557, ge=0, le=65535, description="Bidding broker port (bids).")
    lookahead: int = Field(5, ge=1, description="Look-ahead K (1 = none).")
    queue: int = Field(0, ge=0, description="Individual queue length N.")
    dispatcher: str = Field(
        "hungarian", description="Server-side bids for robots that cannot bid (a SPEC §5 rule)."
    )
    policy: Path | None = Field(
        None, description="Exported DQN policy folder (policy.json + policy.npz)."
    )
    seed: int = Field(0, description="Seed of the server-side random bidder.")
    runs: Path | None = Field(
        None, description="Folder of training runs (fleetbid train --out) for the dashboard."
    )
    tick_s: float = Field(0.5, gt=0, description="Seconds between auction rounds.")
    bid_window_s: float = Field(0.2, ge=0, description="Seconds a round waits for bids.")
    heartbeat_timeout_s: float = Field(
        5.0, gt=0, description="Silence [s] after which a robot is offline."
    )
    load_loss_timeout_s: float = Field(
        30.0,
        gt=0,
        description="Silence [s] of an offline robot carrying a load before an operator alert.",
    )
    lease: Literal["standby", "refuse"] = Field(
        "standby",
        description=(
            "Another server dispatching on the database: standby (run no rounds until its "
            "lease ends, then take over) or refuse (exit 2)."
        ),
    )
    lease_ttl_s: float = Field(
        10.0, gt=0, le=3600, description="Seconds the dispatcher lease lasts unless renewed."
    )
    map: Path | None = Field(
        None, description="Map JSON (grid, cell_size, stations); default 10 x 10."
    )
    layout: str | None = Field(
        None,
        description=(
            "Floor layout: grid:WxH, a shipped name (fleetbid-warehouse, mapd-warehouse) or a "
            "file (.json, LIF .json, MovingAI .map); stored in the database, which keeps it "
            "for later starts. Excludes --map."
        ),
    )
    speed: float = Field(
        TURTLEBOT3_SPEED, gt=0, description="Robot speed [m/s] (TurtleBot3: 0.26)."
    )
    step_s: float | None = Field(
        None, gt=0, description="Seconds per clock step (default cell size / speed)."
    )
    default_slack: int = Field(
        25, ge=0, description="Deadline slack [steps] when a task gives none."
    )
    horizon: int = Field(
        1000, ge=1, description="Steps that scale the clock in policy observations."
    )

    mqtt: str | None = Field(
        None, description="VDA 5050 master control: MQTT broker mqtt://HOST:PORT."
    )
    mqtt_user: str | None = Field(None, description="MQTT user name.")
    mqtt_password: SecretStr | None = Field(None, description="MQTT password.")
    mqtt_tls: bool = Field(False, description="Connect to the broker over TLS.")
    mqtt_ca: Path | None = Field(
        None, description="CA certificate(s) of the MQTT broker's TLS (default: system)."
    )
    vda5050_interface: str = Field("uagv", description="VDA 5050 interfaceName of the topics.")
    vda5050_major: str = Field("v2", description="VDA 5050 majorVersion of the topics.")
    vda5050_version: str = Field("2.0.0", description="VDA 5050 version in message headers.")
    vda5050_state_timeout_s: float = Field(
        35.0, gt=0, description="State silence [s] after which a vehicle is not used."
    )
    vda5050_ability: int = Field(
        0, ge=0, le=2, description="Ability level of VDA 5050 vehicles (0-2)."
    )
    vda5050_vehicles: str | None = Field(
        None, description="Only these vehicles join: MANUFACTURER/SERIAL,… (default: any)."
    )
    vda5050_manufacturers: str | None = Field(
        None, description="Only vehicles of these VDA 5050 manufacturers: A,B,… (default: any)."
    )
    vda5050_ability_by_load: str | None = Field(
        None,
        description="Ability from the factsheet's maxLoadMass: KG:LEVEL,… (e.g. 0:0,50:1,200:2).",
    )
    vda5050_lost_after_s: float = Field(
        60.0,
        ge=0,
        description="A vehicle whose connection broke keeps its tasks this long [s] (0: none).",
    )
    vda5050_max_rate: float = Field(
        100.0, ge=0, description="Messages/s a VDA 5050 sender may send; more dropped (0: off)."
    )

    # Security (issue 8, docs/service.md "Authentication")
    auth: Literal["off", "tokens"] = Field(
        "off", description="off (default, loopback only) or tokens (fleetbid token create)."
    )
    insecure: bool = Field(False, description="Allow a non-loopback --host with --auth off.")
    token_pepper: SecretStr | None = Field(
        None, description="Key of the tokens' HMAC-SHA256 hashes (a secret)."
    )
    ssl_keyfile: Path | None = Field(None, description="TLS private key: serve the API over HTTPS.")
    ssl_certfile: Path | None = Field(None, description="TLS certificate chain of the API.")
    task_rate: float = Field(
        0.0, ge=0, le=1e6, description="Task creations per second per token/client (0 = no limit)."
    )
    task_burst: int = Field(20, ge=1, le=1000000, description="Burst of --task-rate.")
    # HTTP limits and the cross-site guard (service/http_guard.py, service/http_protocol.py)
    max_body_bytes: int = Field(
        1_048_576, ge=1024, le=2**31, description="Largest HTTP request body [bytes]; more: 413."
    )
    request_timeout_s: float = Field(
        20.0,
        gt=0,
        le=3600,
        description="Seconds a request's head and body may take to arrive; then it is closed.",
    )
    allowed_hosts: str | None = Field(
        None,
        description="More Host names the API answers to: NAME,.SUFFIX,… (* = any).",
    )
    allowed_origins: str | None = Field(
        None,
        description="More web origins that may change state: https://HOST[:PORT],….",
    )

    # The ZeroMQ robot links (fleet service hardening; docs/reliability.md)
    advertise_host: str | None = Field(
        None,
        description=(
            "Address robots are told to reach the Task and Bidding brokers at (default: --host; "
            "with --host 0.0.0.0 this machine's address, logged)."
        ),
    )
    zmq_max_message_bytes: int = Field(
        8 * 1024 * 1024,
        ge=1024,
        le=2**31 - 1,
        description="Largest ZeroMQ frame taken [bytes]; a bigger one drops its connection.",
    )
    zmq_peer_rate: float = Field(
        200.0,
        ge=0,
        le=1e9,
        description="ZeroMQ messages per second per robot connection (0 = no limit).",
    )
    zmq_peer_burst: int = Field(
        1000, ge=1, le=10**9, description="Burst of --zmq-peer-rate [messages]."
    )
    zmq_reject_log_s: float = Field(
        10.0,
        gt=0,
        le=3600,
        description="Seconds between summaries (log line, event row) of dropped ZeroMQ messages.",
    )
    curve_secret_key: Path | None = Field(
        None,
        description="CURVE: the server's secret key file (fleetbid keys generate); encrypts links.",
    )
    curve_clients: Path | None = Field(
        None,
        description="CURVE: folder of allowed robots' public keys (*.key; default: any robot).",
    )

    @model_validator(mode="after")
    def _zmq_links(self) -> Settings:
        host = self.advertise_host
        if host is not None and (
            host in WILDCARD_HOSTS or not host.isprintable() or any(c in host for c in " /[]")
        ):
            raise ValueError(
                f"advertise_host: {host!r} is not an address robots can reach "
                "(a host name or an IP address)"
            )
        if self.curve_secret_key is not None and not Path(self.curve_secret_key).is_file():
            raise ValueError(f"curve_secret_key: no such file {str(self.curve_secret_key)!r}")
        if self.curve_clients is not None:
            if self.curve_secret_key is None:
                raise ValueError("curve_clients: needs --curve-secret-key (CURVE is off)")
            if not Path(self.curve_clients).is_dir():
                raise ValueError(f"curve_clients: no such folder {str(self.curve_clients)!r}")
        return self

    @model_validator(mode="after")
    def _one_floor(self) -> Settings:
        if self.layout is not None and self.map is not None:
            raise ValueError(
                "layout: excludes --map (a grid map is the layout grid:WxH): give one of them"
            )
        return self

    @model_validator(mode="after")
    def _exposure(self) -> Settings:
        if self.auth == "off" and not self.insecure and not is_loopback(self.host):
            raise ValueError(
                f"host: {self.host} is reachable from other machines but authentication is "
                "off; add --auth tokens (see docs/service.md) or --insecure"
            )
        if (self.ssl_keyfile is None) != (self.ssl_certfile is None):
            raise ValueError("ssl_certfile: HTTPS needs both --ssl-keyfile and --ssl-certfile")
        for name in ("ssl_keyfile", "ssl_certfile", "mqtt_ca"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{name}: no such file {str(path)!r}")
        return self

    def describe(self) -> dict[str, Any]:
        """The settings for logs and printouts: secrets as ``***``, the database password too."""
        from fleetbid.service.db.session import safe_url

        out: dict[str, Any] = {}
        for name, value in self.model_dump().items():
            if isinstance(value, SecretStr) or name in SECRET_FIELDS:
                value = None if value is None else "***"
            elif name == "db":
                try:
                    value = safe_url(value)
                except Exception:  # an unparsable URL: show nothing of it
                    value = "***"
            elif isinstance(value, Path):
                value = str(value)
            out[name] = value
        return out

    @model_validator(mode="after")
    def _bidder_known(self) -> Settings:
        if self.policy is None:
            from fleetbid.core.dispatchers import DISPATCHERS

            if self.dispatcher not in DISPATCHERS:
                known = ", ".join(sorted(DISPATCHERS))
                raise ValueError(f"dispatcher: unknown {self.dispatcher!r} (known: {known})")
        return self


SECRET_FIELDS = ("mqtt_password", "token_pepper")
#: Bind addresses meaning "every interface" (robots cannot be told to connect to one).
WILDCARD_HOSTS = frozenset({"0.0.0.0", "", "*", "::", "[::]"})


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def secret(value: SecretStr | None) -> str | None:
    return None if value is None else value.get_secret_value()
