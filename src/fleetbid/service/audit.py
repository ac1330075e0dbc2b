"""The audit log of operator actions: who did what, when (every state-changing API request).

Every ``POST``, ``PUT``, ``PATCH`` and ``DELETE`` the API answers — accepted, refused (401,
403, 404, 422, 429) or failed — becomes one row of the ``audit`` table: the time it arrived,
the actor (the token's name, ``anonymous`` with auth off, ``unauthenticated`` without a valid
token), the role, the method, the path, the status code and a bounded ``detail`` (JSON: the
query string, the body's size and SHA-256, and the body itself canonicalised and cut to
:data:`BODY_CHARS` characters; values of fields named like secrets and anything that looks
like a token are replaced by ``***``, the ``Authorization`` header is never read into it).

The request path only appends to a bounded in-memory queue (:class:`AuditLog.record`, no
database work on the event loop); a thread writes the queue in batches of at most
:data:`BATCH` rows, each in one short transaction of its own (on SQLite under the fleet's write
lock, for the few milliseconds of one insert, since SQLite has one writer; on PostgreSQL and
MariaDB without it). While the database is unavailable (``service/db_health.py``) the rows stay
queued and the thread retries with a growing pause (at most :data:`MAX_PAUSE_S`); the API
itself answers as it would without the audit log. The queue holds at most :data:`CAPACITY`
rows: beyond it new rows are dropped and counted (``dropped`` on ``GET /api/audit``, one
WARNING line). ``GET /api/audit`` (admins) writes what is queued before reading, so it shows
every request answered before it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel
from sqlalchemy import insert, select

from fleetbid.service.db.models import ApiToken, Audit
from fleetbid.service.db_health import _Throttle, is_unavailable

if TYPE_CHECKING:
    from fleetbid.service.auth import Authenticator
    from fleetbid.service.fleet import Fleet

log = logging.getLogger("fleetbid.service.audit")

WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})
CAPACITY = 10000  # rows queued at most (a database outage); beyond: dropped and counted
BATCH = 500  # rows per insert
EVERY_S = 0.25  # the writer's pause between batches
MAX_PAUSE_S = 5.0  # its longest pause while the database is unavailable
KEEP_BYTES = 8192  # of a request body, read into the canonical form
BODY_CHARS = 512  # of the canonical body, kept in ``detail``
QUERY_CHARS = 256
SECRET_KEYS = re.compile(r"token|password|secret|pepper|authorization|cookie", re.IGNORECASE)
TOKEN_LIKE = re.compile(r"fbt_[A-Za-z0-9_\-]+")
MASK = "***"

UNAUTHENTICATED = "unauthenticated"  # the actor of a request without a valid token
UNKNOWN_TOKEN = "unknown token"  # the actor of a request whose token is in no row


# ----------------------------------------------------------------------------- one entry


@dataclass(slots=True)
class Entry:
    """One audited request, as queued (``token_hash``: a token to name at write time)."""

    at: float
    actor: str
    role: str
    action: str
    target: str
    status: int
    detail: str | None
    token_hash: str | None = None


def _redact(value: Any) -> Any:
    if isinstance(value, dict):
        return {
            str(k): MASK if SECRET_KEYS.search(str(k)) else _redact(v) for k, v in value.items()
        }
    if isinstance(value, list):
        return [_redact(v) for v in value]
    if isinstance(value, str):
        return TOKEN_LIKE.sub(MASK, value)
    return value


def _cut(text: str, limit: int) -> tuple[str, bool]:
    return (text, False) if len(text) <= limit else (text[: limit - 1] + "…", True)


def describe(query: bytes, body: bytes, size: int, digest: str) -> str | None:
    """The ``detail`` of a request: its query, and its body's size, SHA-256 and canonical
    form (sorted keys, no spaces, secrets masked, cut to :data:`BODY_CHARS`); JSON."""
    out: dict[str, Any] = {}
    if query:
        text, cut = _cut(TOKEN_LIKE.sub(MASK, query.decode("latin-1")), QUERY_CHARS)
        out["query"] = text
        if cut:
            out["query_truncated"] = True
    if size:
        out["bytes"] = size
        out["sha256"] = digest
        canonical: str | None = None
        if size <= len(body):  # the whole body was kept: canonical JSON, or nothing
            try:
                parsed = json.loads(body)
            except (ValueError, RecursionError):
                parsed = None
            else:
                canonical = json.dumps(
                    _redact(parsed), sort_keys=True, separators=(",", ":"), ensure_ascii=False
                )
        if canonical is not None:
            out["body"], cut = _cut(canonical, BODY_CHARS)
            if cut:
                out["body_truncated"] = True
    return json.dumps(out, sort_keys=True) if out else None


# ----------------------------------------------------------------------------- the writer


class AuditLog:
    """A bounded queue of :class:`Entry` and the thread that writes it to the ``audit`` table."""

    def __init__(self, fleet: Fleet, capacity: int = CAPACITY, batch: int = BATCH) -> None:
        self.fleet = fleet
        self.capacity = capacity
        self.batch = batch
        self.dropped = 0
        self.written = 0
        self._queue: deque[Entry] = deque()
        self._lock = threading.Lock()  # the queue
        self._flushing = threading.Lock()  # one writer at a time (the thread, GET /api/audit)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._outage = _Throttle()
        self._full_warned = -1e9

    @property
    def pending(self) -> int:
        return len(self._queue)

    def record(self, entry: Entry) -> None:
        """Queue one entry (any thread, the event loop included: no I/O)."""
        with self._lock:
            if len(self._queue) >= self.capacity:
                self.dropped += 1
                full = True
            else:
                self._queue.append(entry)
                full = False
            wake = len(self._queue) >= self.batch
        if full:
            now = time.monotonic()
            if now - self._full_warned >= 30.0:
                self._full_warned = now
                log.warning(
                    "audit: the queue is full (%d rows, the database unavailable?): "
                    "new entries are dropped (%d so far)",
                    self.capacity,
                    self.dropped,
                )
        if wake:
            self._wake.set()

    # -------------------------------------------------------------- writing

    @contextmanager
    def _write_lock(self) -> Iterator[None]:
        """The fleet's write lock on SQLite (one writer: a concurrent insert would make a
        handler's transaction fail as locked); nothing elsewhere."""
        sqlite = self.fleet.engine.dialect.name == "sqlite"
        with self.fleet.lock if sqlite else nullcontext():
            yield

    def _write(self, batch: list[Entry]) -> None:
        names: dict[str, tuple[str, str]] = {}
        hashes = {e.token_hash for e in batch if e.token_hash}
        if hashes:  # a read of its own: the insert's transaction below starts as a write
            with self.fleet.session() as s:
                found = s.execute(
                    select(ApiToken.hash, ApiToken.name, ApiToken.role).where(
                        ApiToken.hash.in_(hashes)
                    )
                )
                names = {h: (n, r) for h, n, r in found}
        rows = []
        for e in batch:
            actor, role = e.actor, e.role
            if e.token_hash:  # a token refused (or checked only after this answer)
                actor, role = names.get(e.token_hash, (UNKNOWN_TOKEN, "-"))
            rows.append(
                {
                    "at": e.at,
                    "actor": actor[:128],
                    "role": role[:16],
                    "action": e.action[:16],
                    "target": e.target[:255],
                    "status": e.status,
                    "detail": e.detail,
                }
            )
        with self._write_lock(), self.fleet.session() as s:
            s.execute(insert(Audit), rows)
            s.commit()

    def flush(self) -> int:
        """Write everything queued now; returns the rows written. A database outage is raised
        (the rows stay queued); any other error drops the failing batch (logged, counted)."""
        total = 0
        with self._flushing:
            while True:
                with self._lock:
                    batch = [
                        self._queue.popleft() for _ in range(min(self.batch, len(self._queue)))
                    ]
                if not batch:
                    return total
                try:
                    self._write(batch)
                except Exception as exc:
                    if is_unavailable(exc):
                        with self._lock:
                            self._queue.extendleft(reversed(batch))
                        raise
                    log.exception("audit: %d entries could not be written (dropped)", len(batch))
                    with self._lock:
                        self.dropped += len(batch)
                    continue
                total += len(batch)
                self.written += len(batch)

    # -------------------------------------------------------------- the thread

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fleetbid-audit", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pause = EVERY_S
        while not self._stop.is_set():
            self._wake.wait(pause)
            self._wake.clear()
            try:
                self.flush()
                pause = EVERY_S
            except Exception as exc:  # flush raises only outages
                self._outage.warn("the audit log's writer", exc)
                pause = min(MAX_PAUSE_S, pause * 2)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread and write what is left (a last try; an outage loses it, logged)."""
        if self._thread is not None:
            self._stop.set()
            self._wake.set()
            self._thread.join(timeout)
            self._thread = None
        try:
            self.flush()
        except Exception as exc:
            log.warning("audit: %d entries not written at shutdown (%s)", self.pending, exc)

    def health(self) -> dict[str, int]:
        return {"pending": self.pending, "written": self.written, "dropped": self.dropped}


# ----------------------------------------------------------------------------- the middleware


class AuditMiddleware:
    """Pure ASGI middleware: queues an :class:`Entry` for every state-changing request.

    It reads the request body as the route does (a copy of at most :data:`KEEP_BYTES`, and a
    running SHA-256), the status of the answer, and the principal that the route's ``Require``
    rule left on the request's state."""

    def __init__(self, app: Any, audit: AuditLog, auth: Authenticator) -> None:
        self.app = app
        self.audit = audit
        self.auth = auth

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] not in WRITES:
            await self.app(scope, receive, send)
            return
        at = time.time()
        state = scope.setdefault("state", {})
        kept = bytearray()
        digest = hashlib.sha256()
        size = 0
        status = 500  # an exception without an answer: the server error it becomes

        async def receive_copy() -> Any:
            nonlocal size
            message = await receive()
            if message["type"] == "http.request":
                chunk = message.get("body", b"")
                size += len(chunk)
                digest.update(chunk)
                if len(kept) < KEEP_BYTES:
                    kept.extend(chunk[: KEEP_BYTES - len(kept)])
            return message

        async def send_status(message: Any) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive_copy, send_status)
        finally:
            try:
                self._record(scope, state, at, status, bytes(kept), size, digest.hexdigest())
            except Exception:  # never fail a request for its audit entry
                log.exception("audit: could not queue the entry of %s", scope.get("path"))

    def _record(
        self, scope: Any, state: Any, at: float, status: int, body: bytes, size: int, digest: str
    ) -> None:
        principal = state.get("principal") if isinstance(state, dict) else None
        token_hash = None
        if principal is not None:
            actor, role = principal.name, principal.role
        elif not self.auth.enabled:
            actor, role = "anonymous", "admin"
        else:
            actor, role = UNAUTHENTICATED, "-"
            token = _bearer(scope)
            if token and token.startswith("fbt_") and len(token) <= 128:
                token_hash = self.auth.hash(token)  # named by the writer, never stored
        try:
            detail = describe(scope.get("query_string", b""), body, size, digest)
        except Exception:  # never fail a request for its audit detail
            detail = json.dumps({"bytes": size, "sha256": digest})
        self.audit.record(
            Entry(
                at=at,
                actor=actor,
                role=role,
                action=scope["method"],
                target=TOKEN_LIKE.sub(MASK, str(scope.get("path", "")))[:255],
                status=status,
                detail=detail,
                token_hash=token_hash,
            )
        )


def _bearer(scope: Any) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == b"authorization":
            scheme, _, token = value.decode("latin-1").partition(" ")
            return token.strip() if scheme.lower() == "bearer" else None
    return None


# ----------------------------------------------------------------------------- reading


class AuditRecord(BaseModel):
    """One audited request (``GET /api/audit``)."""

    id: int
    at: datetime
    actor: str
    role: str
    action: str
    target: str
    status: int
    detail: dict[str, Any] | None


class AuditPage(BaseModel):
    """A page of the audit log, newest first; ``next_before``: the ``before`` of the next page
    (``None`` on the last); ``pending``/``dropped``: rows queued, rows lost to a full queue."""

    entries: list[AuditRecord]
    next_before: int | None
    pending: int
    dropped: int


def _ts(when: datetime) -> float:
    return (when if when.tzinfo else when.replace(tzinfo=UTC)).timestamp()


def _parsed(detail: str | None) -> dict[str, Any] | None:
    if detail is None:
        return None
    try:
        value = json.loads(detail)
    except ValueError:
        return {"text": detail}
    return value if isinstance(value, dict) else {"value": value}


def read(
    fleet: Fleet,
    audit: AuditLog,
    *,
    since: datetime | None = None,
    until: datetime | None = None,
    actor: str | None = None,
    action: str | None = None,
    status: int | None = None,
    limit: int = 100,
    before: int | None = None,
) -> AuditPage:
    """A page of the audit log, newest first (writes what is queued first)."""
    try:
        audit.flush()
    except Exception as exc:
        if is_unavailable(exc):
            raise  # the read below would fail too: 503 (db_health)
    q = select(Audit).order_by(Audit.id.desc()).limit(limit + 1)
    if since is not None:
        q = q.where(Audit.at >= _ts(since))
    if until is not None:
        q = q.where(Audit.at < _ts(until))
    if actor is not None:
        q = q.where(Audit.actor == actor)
    if action is not None:
        q = q.where(Audit.action == action)
    if status is not None:
        q = q.where(Audit.status == status)
    if before is not None:
        q = q.where(Audit.id < before)
    with fleet.session() as s:
        rows = list(s.scalars(q))
    more = len(rows) > limit
    rows = rows[:limit]
    return AuditPage(
        entries=[
            AuditRecord(
                id=r.id,
                at=datetime.fromtimestamp(r.at, tz=UTC),
                actor=r.actor,
                role=r.role,
                action=r.action,
                target=r.target,
                status=r.status,
                detail=_parsed(r.detail),
            )
            for r in rows
        ],
        next_before=rows[-1].id if more and rows else None,
        pending=audit.pending,
        dropped=audit.dropped,
    )
