"""``fleetbid keys``: ZeroMQ CURVE key pairs for the robot links (``serve --curve-secret-key``,
``robot --server-key``); the formats of ``zmq.auth`` (:mod:`fleetbid.contracts.curve`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fleetbid.cli.common import err
from fleetbid.contracts import curve
from fleetbid.contracts.errors import ConfigError

keys_app = typer.Typer(
    help="ZeroMQ CURVE keys of the robot links: generate the server's and the robots' pairs.",
    no_args_is_help=True,
)


@keys_app.command("generate")
def keys_generate(
    out_dir: Annotated[
        Path, typer.Option("--out", help="Folder to write the key files to (made if missing).")
    ],
    clients: Annotated[
        list[str] | None,
        typer.Option(
            "--client",
            help="A robot key pair OUT/clients/NAME.key, .key_secret (repeatable; default robot).",
        ),
    ] = None,
    server: Annotated[
        bool,
        typer.Option(
            "--server/--no-server",
            help="Write the server's pair OUT/server.key and OUT/server.key_secret.",
        ),
    ] = True,
    force: Annotated[bool, typer.Option("--force", help="Replace existing key files.")] = False,
) -> None:
    """Write CURVE key pairs: NAME.key (public) and NAME.key_secret (secret, mode 0600).

    The server takes OUT/server.key_secret (--curve-secret-key) and, to admit only known robots,
    the folder of their public keys (--curve-clients OUT/clients; only *.key files are read).
    Each robot takes OUT/server.key (--server-key) and its own clients/NAME.key_secret
    (--client-key)."""
    names = clients if clients else ([] if not server else ["robot"])
    if not server and not names:
        raise ConfigError("--client", "nothing to generate: give --client NAME or --server")
    pairs: list[tuple[Path, Path]] = []
    for name in names:  # check every name before writing any file
        if not name or "/" in name or name.startswith(".") or not name.isprintable():
            raise ConfigError("--client", f"not a file name: {name!r}")
    if server:
        pairs.append(curve.generate(out_dir, "server", force=force))
    for name in names:
        pairs.append(curve.generate(out_dir / "clients", name, force=force))
    for public, secret in pairs:
        err.print(f"fleetbid keys: wrote {public} and {secret} (0600)", highlight=False)
