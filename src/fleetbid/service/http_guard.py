"""The API's first checks, before a route reads anything (issue: fleet service hardening).

One ASGI middleware (:class:`HttpGuard`, installed by :func:`install`) answers before the
application sees a request:

- **Host** (DNS rebinding): the ``Host`` header must name this server — ``localhost``, a
  loopback address, the bound ``--host`` and ``--advertise-host``, the machine's own names
  and any address when bound to every interface (``0.0.0.0``, ``::``: an address in ``Host``
  cannot be a rebinding, which needs a name), or an ``--allowed-hosts`` entry (``NAME``,
  ``.SUFFIX``, ``*`` = any). Checked with ``--auth off``; with ``--auth tokens`` only when
  ``--allowed-hosts`` is given (a page that rebinds a name to the server has no token: the
  browser keeps the dashboard's token and cookie under the real name). Else 403.
- **Origin** (cross-site writes): a state-changing request (not ``GET``/``HEAD``/``OPTIONS``)
  that carries ``Origin`` must come from the server's own origin (the scheme and ``Host`` of
  the request) or an ``--allowed-origins`` entry; ``Origin: null`` is refused. Always on
  (no client of the API sends a foreign origin: the server answers no CORS preflight).
  Else 403.
- **Not CORS-simple** (``--auth off``): a state-changing request needs ``Content-Type:
  application/json`` or the header ``X-Fleetbid-Client`` (any value). A page of another site
  can send neither without a CORS preflight, which this server does not answer, so a bare
  ``POST …/pause`` from a foreign page never reaches a route even from a browser that sends
  no ``Origin``. With ``--auth tokens`` a write needs ``Authorization: Bearer``, which is not
  CORS-simple either (a write with the cookie alone is 401), so the rule is not applied.
  Else 403.
- **Body size**: a ``Content-Length`` over ``--max-body-bytes`` is 413 before a byte of the
  body is read; a body without one (chunked) is counted as the route reads it and refused
  with 413 as soon as it passes the limit, reading no further. Either way the connection is
  closed after the answer.

Every refusal is a JSON ``{"detail": "…"}`` naming the reason.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Iterable
from typing import TYPE_CHECKING

from starlette.exceptions import HTTPException

if TYPE_CHECKING:
    from fastapi import FastAPI
    from starlette.types import ASGIApp, Message, Receive, Scope, Send

    from fleetbid.service.settings import Settings

CLIENT_HEADER = "X-Fleetbid-Client"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::", "[::]"})
DEFAULT_PORTS = {"http": 80, "https": 443}


def split_list(value: str | None) -> list[str]:
    """``a, b,c`` → ``["a", "b", "c"]`` (lower case, empty entries dropped)."""
    return [part.strip().lower() for part in (value or "").split(",") if part.strip()]


def split_host(value: str) -> tuple[str, int | None]:
    """``Host`` (or an origin's authority) → (name without brackets or trailing dot, port)."""
    value = value.strip().lower()
    port: int | None = None
    if value.startswith("["):  # [::1]:8000
        name, _, rest = value[1:].partition("]")
        if rest.startswith(":") and rest[1:].isdigit():
            port = int(rest[1:])
    elif value.count(":") == 1:
        name, _, tail = value.partition(":")
        port = int(tail) if tail.isdigit() else None
    else:
        name = value
    return name.rstrip("."), port


def _ip(name: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(name)
    except ValueError:
        return None


class HostRule:
    """Which ``Host`` names this server answers to (see the module's docstring)."""

    def __init__(self, bound: str, extra: Iterable[str]) -> None:
        self.any = False
        self.names = {"localhost"}
        self.suffixes: list[str] = []
        bound_name, _ = split_host(bound) if bound.startswith("[") else (bound.lower(), None)
        self.any_address = bound_name in WILDCARD_HOSTS
        if self.any_address:
            for name in (socket.gethostname(), socket.getfqdn()):
                if name:
                    self.names.add(name.lower().rstrip("."))
        elif bound_name:
            self.names.add(bound_name.rstrip("."))
        for entry in extra:
            if entry == "*":
                self.any = True
            elif entry.startswith("."):
                self.suffixes.append(entry.rstrip("."))
            else:
                self.names.add(split_host(entry)[0])

    def allows(self, host: str) -> bool:
        if self.any:
            return True
        name, _ = split_host(host)
        if name in self.names:
            return True
        address = _ip(name)
        if address is not None and (address.is_loopback or self.any_address):
            return True
        return any(name == s[1:] or name.endswith(s) for s in self.suffixes)


def _origin_parts(origin: str) -> tuple[str, str, int] | None:
    """``scheme://host[:port]`` → (scheme, host, port with the scheme's default)."""
    scheme, sep, authority = origin.strip().lower().partition("://")
    if not sep or scheme not in DEFAULT_PORTS or not authority or "/" in authority:
        return None
    name, port = split_host(authority)
    return scheme, name, port if port is not None else DEFAULT_PORTS[scheme]


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope["headers"]:
        if key == name:
            return bytes(value).decode("latin-1")
    return None


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` when a streamed body passes the limit: FastAPI passes an
    ``HTTPException`` on, and Starlette answers it (413, JSON ``detail``)."""

    def __init__(self, limit: int) -> None:
        super().__init__(
            413,
            detail=f"request body too large: at most {limit} bytes (--max-body-bytes)",
            headers={"Connection": "close"},
        )


class HttpGuard:
    """The ASGI middleware of the module's docstring."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_body_bytes: int,
        hosts: HostRule | None,
        origins: Iterable[str] = (),
        require_client_header: bool = True,
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.hosts = hosts
        self.origins = {parts for o in origins if (parts := _origin_parts(o)) is not None}
        self.require_client_header = require_client_header

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        refusal = self.refusal(scope)
        if refusal is not None:
            await _answer(send, *refusal)
            return
        length = _header(scope, b"content-length")
        if length is not None and length.strip().isdigit() and int(length) > self.max_body_bytes:
            await _answer(send, 413, BodyTooLarge(self.max_body_bytes).detail, close=True)
            return
        await self._limited(scope, receive, send)

    def refusal(self, scope: Scope) -> tuple[int, str] | None:
        """(403, why) when the request is not let through, else ``None``."""
        host = _header(scope, b"host")
        if self.hosts is not None and host is not None and not self.hosts.allows(host):
            return 403, (
                f"forbidden: Host {host[:100]!r} is not a name of this server "
                "(add it with --allowed-hosts)"
            )
        if scope["method"] in SAFE_METHODS:
            return None
        origin = _header(scope, b"origin")
        if origin is not None and not self._origin_ok(scope, origin, host):
            return 403, (
                f"forbidden: cross-origin request from Origin {origin[:100]!r}; this server "
                "takes state changes from its own origin only (add others with --allowed-origins)"
            )
        if self.require_client_header and not _not_simple(scope):
            return 403, (
                "forbidden: a state-changing request needs 'Content-Type: application/json' "
                f"or the header '{CLIENT_HEADER}: <your client>' (cross-site request guard)"
            )
        return None

    def _origin_ok(self, scope: Scope, origin: str, host: str | None) -> bool:
        parts = _origin_parts(origin)
        if parts is None:  # "null" (a sandboxed or privacy-stripped page) and anything odd
            return False
        if parts in self.origins:
            return True
        if host is None:
            return False
        scheme = str(scope.get("scheme", "http"))
        name, port = split_host(host)
        own = (scheme, name, port if port is not None else DEFAULT_PORTS.get(scheme, 80))
        return parts == own

    async def _limited(self, scope: Scope, receive: Receive, send: Send) -> None:
        limit = self.max_body_bytes
        seen = 0
        exceeded = False
        started = False

        async def counted() -> Message:
            nonlocal seen, exceeded
            if exceeded:
                raise BodyTooLarge(limit)
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    exceeded = True
                    raise BodyTooLarge(limit)
            return message

        async def watched(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, watched)
        except BodyTooLarge as exc:  # raised where no handler answered it
            if started:
                raise
            await _answer(send, 413, str(exc.detail), close=True)


def _not_simple(scope: Scope) -> bool:
    """A request a foreign page cannot send without a CORS preflight: a JSON content type or
    the client header."""
    if _header(scope, CLIENT_HEADER.lower().encode()):
        return True
    media = (_header(scope, b"content-type") or "").split(";")[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


async def _answer(send: Send, status: int, detail: str, close: bool = False) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    if close:
        headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def install(app: FastAPI, settings: Settings) -> None:
    """Add :class:`HttpGuard` to ``app`` with the limits and rules of ``settings``."""
    auth_off = settings.auth == "off"
    extra_hosts = split_list(settings.allowed_hosts)
    advertised = split_list(getattr(settings, "advertise_host", None))  # robots' address
    hosts = HostRule(settings.host, extra_hosts + advertised) if auth_off or extra_hosts else None
    app.add_middleware(
        HttpGuard,
        max_body_bytes=settings.max_body_bytes,
        hosts=hosts,
        origins=split_list(settings.allowed_origins),
        require_client_header=auth_off,
    )
