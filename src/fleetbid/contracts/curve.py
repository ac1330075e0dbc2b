"""ZeroMQ CURVE keys of the robot links: files, loading, and the socket options of each side.

Key files have the format of ``zmq.auth`` (czmq's ZPL certificates): ``NAME.key`` holds the
public key, ``NAME.key_secret`` the public and the secret key (mode 0600). ``fleetbid keys
generate --out DIR`` writes ``server.key``/``server.key_secret`` and one pair per client name;
``zmq.auth.load_certificate`` reads them, and so does :func:`load_public` / :func:`load_secret`.

- The server (``--curve-secret-key DIR/server.key_secret``) runs its three sockets as CURVE
  servers; with ``--curve-clients DIR`` only clients whose public key is a ``*.key`` file in that
  folder are let in (the folder is read again every few seconds, so a key can be added or removed
  while the server runs).
- A robot (``fleetbid robot --server-key DIR/server.key [--client-key DIR/NAME.key_secret]``)
  connects as a CURVE client and so authenticates the server: with a wrong server key its
  handshake fails and nothing it sends is delivered. Without ``--client-key`` it makes a fresh
  key pair at start (accepted only by a server without an allow-list).

Only the standard library and pyzmq: both the server and the robot agent use this module.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path

import zmq

from fleetbid.contracts.errors import ConfigError

PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"
_BANNER = (
    "#   ****  Generated on {0} by fleetbid keys  ****\n"
    "#   ZeroMQ CURVE {1} Certificate\n"
    "#   {2}\n\n"
)


def available() -> bool:
    """Does this libzmq support CURVE (built with libsodium or tweetnacl)?"""
    return bool(zmq.has("curve"))


def _write(path: Path, text: str, mode: int) -> None:
    """Write ``text`` to a new file created with ``mode`` (never readable by others, even for
    a moment, when ``mode`` is 0600); an existing file is replaced."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(tmp, mode)  # whatever the umask was
    os.replace(tmp, path)


def _certificate(public: bytes, secret: bytes | None, kind: str) -> str:
    now = datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()
    note = "THIS FILE IS SECRET: keep it private (mode 0600)" if secret else "Public key: share it"
    text = _BANNER.format(now, kind, note) + "metadata\ncurve\n"
    text += f'    public-key = "{public.decode()}"\n'
    if secret is not None:
        text += f'    secret-key = "{secret.decode()}"\n'
    return text


def generate(folder: Path, name: str, *, force: bool = False) -> tuple[Path, Path]:
    """A new key pair ``folder/NAME.key`` (public, 0644) and ``folder/NAME.key_secret`` (0600);
    an existing pair is kept (``ConfigError``) unless ``force``."""
    if not name or "/" in name or name.startswith(".") or not name.isprintable():
        raise ConfigError("--name", f"not a file name: {name!r}")
    if not available():
        raise ConfigError("keys", "this libzmq has no CURVE support (needs libsodium)")
    folder.mkdir(parents=True, exist_ok=True)
    public_path, secret_path = folder / f"{name}{PUBLIC_SUFFIX}", folder / f"{name}{SECRET_SUFFIX}"
    if not force and (public_path.exists() or secret_path.exists()):
        raise ConfigError("--out", f"{public_path} exists (--force replaces it)")
    public, secret = zmq.curve_keypair()
    _write(secret_path, _certificate(public, secret, "Secret"), 0o600)
    _write(public_path, _certificate(public, None, "Public"), 0o644)
    return public_path, secret_path


def _read(path: Path, flag: str) -> tuple[bytes | None, bytes | None]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(flag, f"cannot read {path} ({exc.strerror or exc})") from None
    public = secret = None
    for line in raw.splitlines():
        line = line.strip()
        if line.startswith(b"#"):
            continue
        if line.startswith(b"public-key"):
            public = line.split(b"=", 1)[1].strip(b" \t'\"")
        elif line.startswith(b"secret-key"):
            secret = line.split(b"=", 1)[1].strip(b" \t'\"")
    for key, what in ((public, "public"), (secret, "secret")):
        if key is not None and len(key) != 40:
            raise ConfigError(flag, f"{path}: the {what} key is not 40 Z85 characters")
    return public, secret


def load_public(path: Path, flag: str = "--server-key") -> bytes:
    """The Z85 public key of a ``.key`` (or ``.key_secret``) file; ``ConfigError`` naming
    ``flag`` if it cannot be read or holds none."""
    public, _ = _read(Path(path), flag)
    if public is None:
        raise ConfigError(flag, f"{path}: no public-key line (a file of fleetbid keys generate)")
    return public


def load_secret(path: Path, flag: str = "--client-key") -> tuple[bytes, bytes]:
    """``(public, secret)`` of a ``.key_secret`` file; ``ConfigError`` naming ``flag``."""
    public, secret = _read(Path(path), flag)
    if public is None or secret is None:
        raise ConfigError(
            flag, f"{path}: not a secret key file (NAME{SECRET_SUFFIX} of fleetbid keys generate)"
        )
    return public, secret


def load_allowed(folder: Path, flag: str = "--curve-clients") -> frozenset[bytes]:
    """The Z85 public keys of every ``*.key`` file in ``folder`` (the allow-list)."""
    if not Path(folder).is_dir():
        raise ConfigError(flag, f"no such folder {str(folder)!r}")
    return frozenset(
        load_public(p, flag) for p in sorted(Path(folder).glob(f"*{PUBLIC_SUFFIX}")) if p.is_file()
    )


def make_server(sock: zmq.Socket[bytes], public: bytes, secret: bytes) -> None:
    """Make ``sock`` (before it binds) a CURVE server with this key pair."""
    sock.setsockopt(zmq.CURVE_SERVER, 1)
    sock.setsockopt(zmq.CURVE_PUBLICKEY, public)
    sock.setsockopt(zmq.CURVE_SECRETKEY, secret)


def make_client(
    sock: zmq.Socket[bytes], server_public: bytes, keys: tuple[bytes, bytes] | None = None
) -> None:
    """Make ``sock`` (before it connects) a CURVE client of the server whose public key is
    ``server_public``, with ``keys`` (``(public, secret)``; default: a fresh pair)."""
    public, secret = keys if keys is not None else zmq.curve_keypair()
    sock.setsockopt(zmq.CURVE_SERVERKEY, server_public)
    sock.setsockopt(zmq.CURVE_PUBLICKEY, public)
    sock.setsockopt(zmq.CURVE_SECRETKEY, secret)
