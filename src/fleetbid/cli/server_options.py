"""The options of ``fleetbid serve`` and ``fleetbid demo``, derived from the service's Settings.

:data:`SERVER_OPTIONS` is the one table of them: each row sets one
:class:`~fleetbid.service.settings.Settings` field and takes its type, default and help text
(the field's ``description``) from it; the aliases that the robot, VDA 5050 and token commands
share read the same descriptions. A new Settings field becomes an option ``--its-name`` on its
own unless :data:`NOT_OPTIONS` lists it.
:func:`settings` builds the Settings of a call and names the ``--flag`` of a bad value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from fleetbid.cli.common import Lookahead, Opt, Queue, alias_option, field_option
from fleetbid.contracts.errors import ConfigError
from fleetbid.service.settings import Settings

# ----------------------------------------------------------------------------- shared aliases


def _help(field: str) -> str:
    """The help text of an option that sets ``Settings.field``: the field's description."""
    return str(Settings.model_fields[field].description)


DbUrl = Annotated[
    str | None,
    typer.Option(
        "--db",
        envvar="FLEETBID_DB",
        help=_help("db"),
    ),
]
PolicyDir = Annotated[
    Path | None,
    typer.Option("--policy", help=_help("policy")),
]
MapFile = Annotated[
    Path | None,
    typer.Option("--map", help=_help("map")),
]
Speed = Annotated[float, typer.Option("--speed", help=_help("speed"))]
MqttUser = Annotated[str | None, typer.Option("--mqtt-user", help=_help("mqtt_user"))]
MqttPassword = Annotated[
    str | None,
    typer.Option("--mqtt-password", envvar="FLEETBID_MQTT_PASSWORD", help=_help("mqtt_password")),
]
MqttTls = Annotated[bool, typer.Option("--mqtt-tls", help=_help("mqtt_tls"))]
ConfigFile = Annotated[
    Path | None,
    typer.Option("--config", envvar="FLEETBID_CONFIG"),
]

# ----------------------------------------------------------------------------- the table


def _setting(
    field: str, *flags: str, name: str | None = None, like: Any = None, **changes: Any
) -> tuple[str, Opt]:
    """``(field, option)``: the option that sets ``Settings.field``; ``like``: a shared alias
    whose flags, help and type it takes."""
    if like is not None:
        shared = alias_option(field, like, None)
        changes = {"help": shared.help, "type": shared.type, "envvar": shared.envvar, **changes}
        flags = shared.flags
    return field, field_option(Settings, field, *flags, name=name or field, **changes)


_ROWS: tuple[tuple[str, Opt], ...] = (
    _setting("db", like=DbUrl, default=None),
    _setting("host"),
    _setting("port"),
    _setting("lookahead", like=Lookahead),
    _setting("queue", like=Queue),
    _setting("dispatcher", "--dispatcher", "-d"),
    _setting("policy", like=PolicyDir),
    _setting("tick_s", "--tick", name="tick"),
    _setting("bid_window_s", "--bid-window", name="bid_window"),
    _setting("heartbeat_timeout_s", "--heartbeat-timeout", name="heartbeat_timeout"),
    _setting("map", like=MapFile, name="map_file"),
    _setting("speed", like=Speed),
    _setting("step_s", "--step-seconds", name="step_seconds"),
    _setting("command_port"),
    _setting("task_port"),
    _setting("bidding_port"),
    _setting("runs"),
    _setting("mqtt"),
    _setting("mqtt_user", like=MqttUser),
    _setting("mqtt_password", like=MqttPassword),
    _setting("mqtt_tls", like=MqttTls),
    _setting("vda5050_interface"),
    _setting("vda5050_state_timeout_s", "--vda5050-state-timeout", name="vda5050_state_timeout"),
    _setting("vda5050_ability"),
    _setting("mqtt_ca"),
    _setting("auth"),
    _setting("insecure"),
    _setting("ssl_keyfile"),
    _setting("ssl_certfile"),
    _setting("task_rate"),
    _setting("task_burst"),
)

#: Settings fields that are no option: the environment or the ``--config`` file sets them.
NOT_OPTIONS = frozenset(
    {
        "seed",
        "default_slack",
        "horizon",
        "vda5050_major",
        "vda5050_version",
        "vda5050_vehicles",
        "token_pepper",  # a secret: never on a command line
    }
)
_listed = {field for field, _ in _ROWS} | NOT_OPTIONS
_ROWS += tuple(_setting(field) for field in Settings.model_fields if field not in _listed)
_ROWS += (("_env_file", alias_option("config", ConfigFile, None)),)  # pydantic-settings' dotenv

#: The options ``serve`` and ``demo`` share, in ``--help`` order.
SERVER_OPTIONS: tuple[Opt, ...] = tuple(opt for _, opt in _ROWS)
#: Parameter name → the Settings field it sets (``config``: the dotenv file).
SERVER_FIELDS: dict[str, str] = {opt.name: field for field, opt in _ROWS}

#: Settings field → the flag a validation error names. Fields that only the environment can
#: make invalid (a path, a name, a flag) keep their own name there.
_OWN_NAME = frozenset({"runs", "mqtt_user", "mqtt_password", "mqtt_tls", "_env_file"})
SETTINGS_FLAGS: dict[str, str] = {
    **{field: opt.flags[0] for field, opt in _ROWS if field not in _OWN_NAME},
    "token_pepper": "FLEETBID_TOKEN_PEPPER",
}


def server_values(options: dict[str, Any]) -> dict[str, Any]:
    """The Settings values of a ``serve``/``demo`` call, from its options."""
    return {field: options[name] for name, field in SERVER_FIELDS.items()}


def settings_of(**values: Any) -> Settings:
    """``Settings(**values)`` without the ``None`` values; a bad value names its ``--flag``."""
    from pydantic import ValidationError

    values = {k: v for k, v in values.items() if v is not None}
    config = values.get("_env_file")
    if config is not None and not Path(config).is_file():
        raise ConfigError("--config", f"no such file {str(config)!r}")
    try:
        return Settings(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = str(first["loc"][0]) if first["loc"] else ""
        msg = str(first["msg"]).removeprefix("Value error, ")
        if not field and ":" in msg:
            field, msg = (part.strip() for part in msg.split(":", 1))
        raise ConfigError(SETTINGS_FLAGS.get(field, field or "settings"), msg) from None
