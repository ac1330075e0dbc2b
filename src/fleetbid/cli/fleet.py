"""The fleet commands: ``serve``, ``demo``, ``robot``, ``vda5050-sim`` and ``loadtest``.

Nothing heavy is imported here: a robot agent runs where neither JAX nor the research
libraries are installed. ``serve`` and ``demo`` share :data:`SERVER_OPTIONS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from fleetbid.cli.common import JsonFlag, Opt, Seed, alias_option, err, out, print_json
from fleetbid.cli.server_options import (
    SERVER_OPTIONS,
    MapFile,
    MqttPassword,
    MqttTls,
    MqttUser,
    PolicyDir,
    Speed,
    server_values,
    settings_of,
)
from fleetbid.contracts.errors import ConfigError

# ----------------------------------------------------------------------------- serve, demo


def serve(**options: Any) -> None:
    """Run the fleet-manager server: REST API, auctioneer, ZeroMQ brokers, database."""
    from fleetbid.core.bidders import load_bidder
    from fleetbid.service.server import serve as run_server

    settings = settings_of(**server_values(options))
    from fleetbid.service.db.session import normalize_url

    normalize_url(settings.db)  # a bad --db, --layout or --policy fails here, with one line
    if settings.layout is not None:
        from fleetbid.service.layouts import load_requested

        load_requested(settings.layout)
    load_bidder(settings.dispatcher if settings.policy is None else None, settings.policy)
    if settings.mqtt:
        from fleetbid.contracts.mqtt import parse_mqtt_url

        parse_mqtt_url(settings.mqtt)  # and a bad --mqtt

    def announce(fleet: Any, port: int) -> None:  # once bound: a port 0 shows the one it got
        web = f"{'https' if settings.ssl_certfile else 'http'}://{settings.host}:{port}"
        brokers = fleet.brokers.endpoints
        err.print(
            f"fleetbid serve: dashboard {web}/  API {web}/api (OpenAPI {web}/docs), "
            f"brokers: command {brokers['command']}, task {brokers['task']}, "
            f"bidding {brokers['bidding']}; "
            f"K={options['lookahead']} N={options['queue']}, auth {settings.auth}",
            highlight=False,
        )

    run_server(settings, announce)


def _demo_options() -> tuple[Opt, ...]:
    """``demo``'s own options, then the server's (the simulated vehicles after ``--runs``)."""
    own = (
        Opt("robots", int, 4, ("--robots",), "Simulated robot agents."),
        Opt(
            "tasks_per_minute",
            float | None,
            None,
            ("--tasks-per-minute",),
            "Task arrivals (default: SPEC §2 load 0.8; 0 = off).",
        ),
        alias_option("seed", Seed, 1),
        Opt(
            "keep",
            bool,
            False,
            ("--keep",),
            "Keep the demo's database (made in a temporary folder when no --db is given) "
            "after it stops; without it the folder is removed. A --db database is never removed.",
        ),
    )
    vehicles = Opt(
        "vda5050",
        int,
        0,
        ("--vda5050",),
        "Simulated VDA 5050 vehicles (needs --mqtt or a broker).",
        min=0,
    )
    at = [o.name for o in SERVER_OPTIONS].index("runs") + 1
    return own + SERVER_OPTIONS[:at] + (vehicles,) + SERVER_OPTIONS[at:]


DEMO_OPTIONS = _demo_options()


def demo(**options: Any) -> None:
    """Server on SQLite + N robot agents + a SPEC §2 task generator, with a live metrics line."""
    import shutil
    import tempfile

    from fleetbid.programs.demo import run_demo

    vda5050: int = options["vda5050"]
    values = server_values(options)
    values["mqtt"] = options["mqtt"] or ("mqtt://127.0.0.1:1883" if vda5050 else None)
    folder: Path | None = None
    if options["layout"] is not None:  # a bad --layout: one line, before anything is made
        from fleetbid.service.layouts import load_requested

        load_requested(options["layout"])
    if options["db"] is None:
        settings_of(**values)  # bad input fails before a folder is made
        folder = Path(tempfile.mkdtemp(prefix="fleetbid-demo-"))
        values["db"] = f"sqlite:///{folder / 'fleetbid.db'}"
    try:
        run_demo(
            settings_of(**values),
            options["robots"],
            options["tasks_per_minute"],
            options["seed"],
            options["speed"],
            vda5050=vda5050,
        )
    finally:
        if folder is not None and not options["keep"]:
            shutil.rmtree(folder, ignore_errors=True)
    if folder is not None:
        done = "kept" if options["keep"] else "removed (--keep keeps it)"
        print(f"fleetbid demo: database {folder / 'fleetbid.db'} {done}", flush=True)


# ----------------------------------------------------------------------------- robots, load


def default_robot_id() -> str:
    """``robot --id``'s default: this machine's host name (without its domain), which stays
    the same when the agent restarts, so the server knows the robot again."""
    import socket

    return socket.gethostname().split(".")[0][:64] or "robot"


def robot(
    robot_id: Annotated[
        str | None,
        typer.Option(
            "--id",
            help=(
                "Robot id, unique in the fleet (default: this machine's host name; give each "
                "agent its own --id when several run on one machine)."
            ),
        ),
    ] = None,
    server: Annotated[
        str, typer.Option("--server", help="The server's Command broker, tcp://HOST[:PORT].")
    ] = "tcp://127.0.0.1:5555",
    name: Annotated[str, typer.Option("--name", help="Display name.")] = "",
    ability: Annotated[int, typer.Option("--ability", help="Ability level 0, 1 or 2.")] = 0,
    position: Annotated[
        str, typer.Option("--position", help="Start cell X,Y of the simulated robot.")
    ] = "0,0",
    node: Annotated[
        str | None,
        typer.Option(
            "--node",
            help="On a server with a layout: the node id the simulated robot starts at "
            "(default: the node nearest --position, in metres).",
        ),
    ] = None,
    policy: PolicyDir = None,
    bidder: Annotated[
        str, typer.Option("--bidder", help="Bid rule when no --policy (a SPEC §5 name).")
    ] = "auction",
    server_bids: Annotated[
        bool, typer.Option("--server-bids", help="Do not bid on board; the server bids for it.")
    ] = False,
    driver: Annotated[str, typer.Option("--driver", help="Motion backend (sim).")] = "sim",
    speed: Speed = 0.26,
    cell_size: Annotated[float, typer.Option("--cell-size", help="Cell size [m].")] = 1.0,
    heartbeat: Annotated[float, typer.Option("--heartbeat", help="Heartbeat period [s].")] = 1.0,
    seed: Seed = 0,
    token_file: Annotated[
        Path | None,
        typer.Option(
            "--token-file",
            help="File holding the robot's token (else env FLEETBID_ROBOT_TOKEN); --auth tokens.",
        ),
    ] = None,
    server_key: Annotated[
        Path | None,
        typer.Option(
            "--server-key",
            help="CURVE: the server's public key file (fleetbid keys generate): encrypted links "
            "to that server only.",
        ),
    ] = None,
    client_key: Annotated[
        Path | None,
        typer.Option(
            "--client-key",
            help="CURVE: this robot's secret key file (default: a fresh key pair at start).",
        ),
    ] = None,
) -> None:
    """Run one robot agent: Controller, Receiver, Bid Generator and Driver."""
    import os

    from fleetbid.robot.controller import RobotConfig, run_robot

    robot_id = default_robot_id() if robot_id is None else robot_id
    token = os.environ.get("FLEETBID_ROBOT_TOKEN") or None
    if token_file is not None:
        try:
            token = token_file.read_text().strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError("--token-file", f"cannot read {token_file} ({exc})") from None
        if not token:
            raise ConfigError("--token-file", f"{token_file} is empty")

    from fleetbid.contracts import curve

    if client_key is not None and server_key is None:
        raise ConfigError("--client-key", "needs --server-key (the server's public key)")
    curve_server = None if server_key is None else curve.load_public(server_key, "--server-key")
    curve_client = None if client_key is None else curve.load_secret(client_key, "--client-key")
    try:
        px, py = (float(v) for v in position.split(","))
    except ValueError:
        raise ConfigError("--position", f"expected X,Y, got {position!r}") from None
    cfg = RobotConfig(
        id=robot_id,
        server=server,
        name=name,
        ability=ability,
        position=(px, py),
        node=node,
        policy=policy,
        bidder=bidder,
        server_bids=server_bids,
        driver=driver,
        speed=speed,
        cell_size=cell_size,
        heartbeat_s=heartbeat,
        seed=seed,
        token=token,
        server_key=curve_server,
        client_keys=curve_client,
    )
    from fleetbid.core.bidders import load_bidder

    load_bidder(cfg.bidder, cfg.policy)  # a bad --policy or --bidder fails here, with one line
    err.print(f"fleetbid robot: {robot_id} -> {cfg.server} (seed {seed})", highlight=False)
    run_robot(cfg)


def vda5050_sim(
    serial: Annotated[str, typer.Option("--serial", help="serialNumber of the vehicle.")],
    manufacturer: Annotated[
        str, typer.Option("--manufacturer", help="manufacturer of the vehicle.")
    ] = "fleetbid",
    mqtt: Annotated[
        str, typer.Option("--mqtt", help="MQTT broker mqtt://HOST:PORT.")
    ] = "mqtt://127.0.0.1:1883",
    mqtt_user: MqttUser = None,
    mqtt_password: MqttPassword = None,
    mqtt_tls: MqttTls = False,
    interface: Annotated[
        str, typer.Option("--interface", help="VDA 5050 interfaceName of the topics.")
    ] = "uagv",
    map_file: MapFile = None,
    position: Annotated[str, typer.Option("--position", help="Start cell X,Y.")] = "0,0",
    layout: Annotated[
        str | None,
        typer.Option(
            "--layout",
            help="The server's floor layout (grid:WxH, a shipped name or a file): start at its "
            "nodes, report its mapId. Excludes --map.",
        ),
    ] = None,
    node: Annotated[
        str | None,
        typer.Option("--node", help="With --layout: the node the (first) vehicle starts at."),
    ] = None,
    speed: Annotated[float, typer.Option("--speed", help="Speed [m/s].")] = 1.0,
    action_seconds: Annotated[
        float, typer.Option("--action-seconds", help="Duration of pick and drop [s].")
    ] = 1.0,
    state_interval: Annotated[
        float, typer.Option("--state-interval", help="Seconds between periodic states.")
    ] = 1.0,
    visualization_interval: Annotated[
        float, typer.Option("--visualization-interval", help="Seconds between visualizations.")
    ] = 1.0,
    count: Annotated[
        int, typer.Option("--count", help="Vehicles in this process (serials S-1 … S-N).")
    ] = 1,
    fail_action: Annotated[
        str | None, typer.Option("--fail-action", help="Fault: the first pick/drop/any fails.")
    ] = None,
    fatal_after: Annotated[
        float | None, typer.Option("--fatal-after", help="Fault: a FATAL error after S seconds.")
    ] = None,
    disconnect_after: Annotated[
        float | None,
        typer.Option("--disconnect-after", help="Fault: drop the connection after S seconds."),
    ] = None,
    reconnect_after: Annotated[
        float | None,
        typer.Option("--reconnect-after", help="With --disconnect-after: reconnect after S s."),
    ] = None,
) -> None:
    """A simulated VDA 5050 vehicle (or --count of them) that follows released orders."""
    import logging

    from fleetbid.contracts.mqtt import parse_mqtt_url
    from fleetbid.robot.vda5050_sim import SimConfig, run_sim

    parse_mqtt_url(mqtt)
    try:
        px, py = (int(v) for v in position.split(","))
    except ValueError:
        raise ConfigError("--position", f"expected X,Y cells, got {position!r}") from None
    if fail_action not in (None, "pick", "drop", "any"):
        raise ConfigError("--fail-action", f"expected pick, drop or any, got {fail_action!r}")
    if count < 1:
        raise ConfigError("--count", f"must be >= 1, got {count}")
    if layout is not None and map_file is not None:
        raise ConfigError("--layout", "excludes --map (a grid map is the layout grid:WxH)")
    if node is not None and layout is None:
        raise ConfigError("--node", "needs --layout")
    for flag, value in (("--speed", speed), ("--state-interval", state_interval)):
        if value <= 0:
            raise ConfigError(flag, f"must be > 0, got {value}")
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(message)s")
    cfg = SimConfig(
        serial=serial,
        manufacturer=manufacturer,
        mqtt=mqtt,
        user=mqtt_user,
        password=mqtt_password,
        tls=mqtt_tls,
        interface=interface,
        map=map_file,
        position=(px, py),
        speed=speed,
        action_s=action_seconds,
        state_s=state_interval,
        visualization_s=visualization_interval,
        count=count,
        fail_action=fail_action,
        fatal_after=fatal_after,
        disconnect_after=disconnect_after,
        reconnect_after=reconnect_after,
        layout=layout,
        node=node,
    )
    from fleetbid.robot.vda5050_sim import make_vehicles

    make_vehicles(cfg)  # a bad --map or --position fails here, with one line
    err.print(
        f"fleetbid vda5050-sim: {manufacturer}/{serial} x{count} -> {mqtt} "
        f"({interface}/v2/{manufacturer}/{serial}/…)",
        highlight=False,
    )
    run_sim(cfg)


def loadtest(
    url: Annotated[str, typer.Option("--url", help="The server's REST API.")] = (
        "http://127.0.0.1:8000"
    ),
    server: Annotated[
        str | None, typer.Option("--server", help="Command broker (default: from /api/health).")
    ] = None,
    robots: Annotated[int, typer.Option("--robots", help="Simulated robots (one process).")] = 100,
    rate: Annotated[float, typer.Option("--tasks-per-second", help="Tasks posted per s.")] = 10.0,
    duration: Annotated[float, typer.Option("--duration", help="Seconds of load.")] = 30.0,
    hz: Annotated[float, typer.Option("--hz", help="State reports per robot per s.")] = 1.0,
    cell_s: Annotated[float, typer.Option("--cell-seconds", help="Simulated s per cell.")] = 0.25,
    bidders: Annotated[str, typer.Option("--bidders", help="robot (on board) or server.")] = (
        "robot"
    ),
    drain: Annotated[float, typer.Option("--drain", help="Seconds to finish held tasks.")] = 60.0,
    db: Annotated[
        str | None, typer.Option("--db", help="The server's database: check the invariants.")
    ] = None,
    token: Annotated[str | None, typer.Option("--token", help="API token, if needed.")] = None,
    seed: Seed = 0,
    as_json: JsonFlag = False,
) -> None:
    """Drive a running server with N simulated robots and a task stream; report the figures."""
    from fleetbid.programs.loadtest import LoadConfig, render, run

    cfg = LoadConfig(
        url, server, robots, rate, duration, hz, cell_s, bidders, drain, db, token, seed
    )
    result = run(cfg, log=lambda line: err.print(line, highlight=False))
    out.print(render(result))
    if as_json:
        print_json(result)
    if not result["ok"]:
        raise typer.Exit(1)
