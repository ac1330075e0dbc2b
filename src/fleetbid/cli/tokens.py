"""``fleetbid token``: create, list and revoke the API and robot tokens (``--auth tokens``)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from fleetbid.cli.common import JsonFlag, err, out, print_json
from fleetbid.cli.server_options import ConfigFile, DbUrl, settings_of
from fleetbid.contracts.errors import ConfigError

token_app = typer.Typer(
    help="API and robot tokens (--auth tokens): create (printed once), list, revoke.",
    no_args_is_help=True,
)


def _token_db(db: str | None, config: Path | None) -> Any:
    """Settings (database, pepper) and a migrated engine for the token commands."""
    from fleetbid.service.db.session import make_engine, normalize_url, upgrade

    settings = settings_of(db=db, _env_file=config)
    normalize_url(settings.db)
    engine = make_engine(settings.db)
    try:
        upgrade(engine)
    except Exception as exc:
        engine.dispose()
        raise ConfigError("--db", f"cannot use the database ({str(exc).splitlines()[0]})") from None
    return settings, engine


@token_app.command("create")
def token_create(
    role: Annotated[str, typer.Option("--role", help="viewer, operator, admin or robot.")],
    name: Annotated[str, typer.Option("--name", help="A label (default: the role).")] = "",
    robot_id: Annotated[
        str | None, typer.Option("--robot", help="The robot id of a robot token.")
    ] = None,
    expires_in: Annotated[
        str | None,
        typer.Option(
            "--expires-in",
            help="Expire after this long: 30d, 12h, 15m or 90s (default: never, until revoked).",
        ),
    ] = None,
    db: DbUrl = None,
    config: ConfigFile = None,
) -> None:
    """Issue a token and print it (only now: the database keeps its hash)."""
    import time

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import create_token, iso, parse_duration
    from fleetbid.service.settings import secret

    seconds = None
    if expires_in is not None:
        try:
            seconds = parse_duration(expires_in)
        except ValueError as exc:
            raise ConfigError("--expires-in", str(exc)) from None
    settings, engine = _token_db(db, config)
    try:
        with Session(engine) as s:
            try:
                row, token = create_token(
                    s, role, name, robot_id, secret(settings.token_pepper), time.time(), seconds
                )
            except ValueError as exc:
                field, _, msg = str(exc).partition(": ")
                raise ConfigError(f"--{field}", msg) from None
            s.commit()
            err.print(
                f"fleetbid token: created token {row.id} ({row.role}"
                + (f" of robot {row.robot_id}" if row.robot_id else "")
                + (f", expires {iso(row.expires_at)}" if row.expires_at is not None else "")
                + "); it is shown only this once:",
                highlight=False,
            )
    finally:
        engine.dispose()
    sys.stdout.write(token + "\n")


@token_app.command("list")
def token_list(db: DbUrl = None, config: ConfigFile = None, as_json: JsonFlag = False) -> None:
    """The tokens: id, name, role, robot, first characters, created, revoked, expires."""
    import time
    from datetime import UTC, datetime

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import is_expired, list_tokens

    def iso(ts: float | None) -> str | None:
        return None if ts is None else datetime.fromtimestamp(ts, tz=UTC).isoformat()

    _, engine = _token_db(db, config)
    now = time.time()
    try:
        with Session(engine) as s:
            rows = [
                {
                    "id": r.id,
                    "name": r.name,
                    "role": r.role,
                    "robot": r.robot_id,
                    "hint": r.hint + "…",
                    "created": iso(r.created_at),
                    "revoked": iso(r.revoked_at),
                    "expires": iso(r.expires_at),
                    "expired": is_expired(r, now),
                }
                for r in list_tokens(s)
            ]
    finally:
        engine.dispose()
    if as_json:
        print_json({"tokens": rows})
        return
    table = Table(title="tokens")
    for col in ("id", "name", "role", "robot", "hint", "created", "revoked", "expires"):
        table.add_column(col)
    for r in rows:
        expires = str(r["expires"] or "") + (" (expired)" if r["expired"] else "")
        table.add_row(
            *[str(r[c] or "") for c in ("id", "name", "role", "robot", "hint")],
            str(r["created"]),
            str(r["revoked"] or ""),
            expires,
        )
    out.print(table)


@token_app.command("revoke")
def token_revoke(
    token_id: Annotated[int, typer.Argument(help="The token's id (fleetbid token list).")],
    db: DbUrl = None,
    config: ConfigFile = None,
) -> None:
    """Revoke a token: the API refuses it at once, the brokers within 5 s."""
    import time

    from sqlalchemy.orm import Session

    from fleetbid.service.auth import revoke_token

    if not 1 <= token_id < 2**31:
        raise ConfigError("TOKEN_ID", f"no token {token_id}")
    _, engine = _token_db(db, config)
    try:
        with Session(engine) as s:
            row = revoke_token(s, token_id, time.time())
            if row is None:
                raise ConfigError("TOKEN_ID", f"no token {token_id}")
            s.commit()
            err.print(f"fleetbid token: revoked token {row.id} ({row.name})", highlight=False)
    finally:
        engine.dispose()
