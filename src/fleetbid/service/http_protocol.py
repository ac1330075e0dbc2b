"""uvicorn's HTTP/1.1 protocol (h11) with a deadline on each request's arrival (slowloris).

uvicorn closes a keep-alive connection that stays silent between requests
(``timeout_keep_alive``), but nothing bounds the time a request itself takes to arrive: a
client that sends half a request head, or a body one byte now and then, holds its connection
(and a task waiting on the body) for ever, and a few hundred such clients hold the server.
:class:`DeadlineH11Protocol` starts a timer when a connection opens and when the first byte of
each further request arrives, stops it once the request (head and body) is complete, and
closes the connection when it fires (``request_timeout_s``). A response being sent, such as
the dashboard's endless live feed, is not bounded: its request is complete.
"""

from __future__ import annotations

import asyncio
import logging

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger("fleetbid.service.http")


class DeadlineH11Protocol(H11Protocol):
    """:class:`H11Protocol` whose requests must arrive within ``request_timeout_s``."""

    request_timeout_s = 20.0

    _request_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def data_received(self, data: bytes) -> None:
        if self._request_timer is None and self.conn.their_state is h11.IDLE:
            self._arm()  # the first bytes of the next request on a kept-alive connection
        super().data_received(data)
        if self.conn.their_state not in (h11.IDLE, h11.SEND_BODY):
            self._disarm()  # the request is in (or the connection is done)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm(self) -> None:
        self._disarm()
        self._request_timer = self.loop.call_later(self.request_timeout_s, self._expired)

    def _disarm(self) -> None:
        if self._request_timer is not None:
            self._request_timer.cancel()
            self._request_timer = None

    def _expired(self) -> None:
        self._request_timer = None
        if self.transport is None or self.transport.is_closing():
            return
        if self.conn.their_state in (h11.IDLE, h11.SEND_BODY):
            log.debug(
                "closing a connection from %s: its request did not arrive in %g s",
                self.client,
                self.request_timeout_s,
            )
            self.transport.close()


def protocol_class(request_timeout_s: float) -> type[DeadlineH11Protocol]:
    """The protocol class for uvicorn's ``http=`` with this deadline."""
    return type(
        "DeadlineH11Protocol",
        (DeadlineH11Protocol,),
        {"request_timeout_s": float(request_timeout_s)},
    )
