"""``fleetbid serve``: the fleet-manager server on uvicorn."""

from __future__ import annotations

import logging
import signal
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from fleetbid.contracts.errors import ConfigError
from fleetbid.service.settings import Settings, is_loopback

if TYPE_CHECKING:
    import uvicorn

    from fleetbid.service.assembly import FleetService


@contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """SIGTERM raises ``KeyboardInterrupt`` (as Ctrl-C does), so clean-up code runs.

    uvicorn shuts down gracefully on SIGTERM and then raises the signal again under the
    handler that was in place before it; with the default handler that would end the process
    before the caller's ``finally`` (robots of a demo would be left running)."""

    def _raise(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def check_port(host: str, port: int) -> None:
    """``ConfigError`` now, rather than a log line later, when the API port is taken."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise ConfigError(
                "--port", f"cannot listen on {host}:{port} ({exc.strerror})"
            ) from None


def build_server(settings: Settings) -> tuple[FleetService, uvicorn.Server]:
    """A started :class:`FleetService` and a uvicorn ``Server`` for its app (``ConfigError`` on
    bad input)."""
    import uvicorn

    from fleetbid.service.app import create_app
    from fleetbid.service.assembly import FleetService
    from fleetbid.service.http_protocol import protocol_class

    check_port(settings.host, settings.port)
    fleet = FleetService(settings)
    fleet.start()
    config = uvicorn.Config(
        create_app(fleet, start=False),
        host=settings.host,
        port=settings.port,
        log_level="warning",
        access_log=False,
        timeout_graceful_shutdown=2,  # an open dashboard stream must not hold a shutdown
        # h11 with a deadline on each request's head and body (slowloris): --request-timeout-s
        http=protocol_class(settings.request_timeout_s),
        ssl_keyfile=str(settings.ssl_keyfile) if settings.ssl_keyfile else None,
        ssl_certfile=str(settings.ssl_certfile) if settings.ssl_certfile else None,
    )
    return fleet, uvicorn.Server(config)


def freeze_startup_heap() -> None:
    """Move every object alive after start-up (modules, the app, the ORM's registries) out of
    the garbage collector's sight (``gc.freeze``): full collections then walk only what the
    running service allocates, instead of ~150 000 long-lived objects, and stop costing tens
    of milliseconds in the middle of a dispatch round."""
    import gc

    gc.collect()
    gc.freeze()


def listen_socket(settings: Settings) -> socket.socket:
    """The API's listening socket, bound here (``port=0``: a free port, no window in which
    another socket takes it); ``ConfigError`` when the port is taken."""
    family = socket.AF_INET6 if ":" in settings.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # Accepted connections inherit it: without it each response waited out the client's
    # 40 ms delayed ACK (uvicorn sets it only on sockets it makes itself).
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        sock.bind((settings.host, settings.port))
    except OSError as exc:
        sock.close()
        raise ConfigError(
            "--port", f"cannot listen on {settings.host}:{settings.port} ({exc.strerror})"
        ) from None
    return sock


def serve(settings: Settings, announce: Callable[[FleetService, int], None] | None = None) -> None:
    """Run until interrupted; Ctrl-C (or SIGTERM) stops everything cleanly.

    ``announce(fleet, port)`` runs once every port is bound: the API's ``port`` and the
    brokers' (``fleet.brokers.endpoints``), so that a port 0 is shown as the one it got."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    # Secrets (token pepper, MQTT and database passwords) are shown as *** (issue 8).
    logging.getLogger("fleetbid.service").info("settings: %s", settings.describe())
    if settings.auth == "off" and not is_loopback(settings.host):  # --insecure
        logging.getLogger("fleetbid.service").warning(
            "authentication is off: anyone who reaches %s may use the API and the brokers",
            settings.host,
        )
    sock = listen_socket(settings)
    port = int(sock.getsockname()[1])
    try:
        fleet, server = build_server(settings.model_copy(update={"port": port}))
    except BaseException:
        sock.close()
        raise
    # Listening from here on (uvicorn listens again, harmlessly): a client that connects after
    # the start line, printed before uvicorn's loop runs, waits in the backlog, not refused.
    sock.listen(2048)
    if announce is not None:
        announce(fleet, port)
    freeze_startup_heap()
    try:
        with interrupt_on_sigterm():
            server.run(sockets=[sock])
    except KeyboardInterrupt:
        pass
    finally:
        fleet.stop()


class Background:
    """A server in a thread of this process (tests and benchmarks): real sockets, one process.

    It binds its listening socket itself and hands it to uvicorn, so ``port=0`` takes a free
    port with no window in which another socket can take it (``url`` says which)."""

    def __init__(self, settings: Settings) -> None:
        import threading
        import time

        sock = listen_socket(settings)
        port = int(sock.getsockname()[1])
        self.fleet, self.server = build_server(settings.model_copy(update={"port": port}))
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [sock]}, name="uvicorn", daemon=True
        )
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                self.stop()
                raise RuntimeError("the API server did not start")
            time.sleep(0.02)
        scheme = "https" if settings.ssl_certfile else "http"
        self.url = f"{scheme}://{settings.host}:{port}"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)
        self.fleet.stop()
