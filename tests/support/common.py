"""Helpers every group of tests shares.

- ``REQUIRE``: ``FLEETBID_REQUIRE_SERVICES`` is set (CI): a missing server fails its test
  instead of skipping it (:func:`unavailable`);
- ``free_port``: a free TCP port on 127.0.0.1; ``wait_port``: wait until one listens;
- ``wait_until``: poll a predicate until it is truthy, failing with what was awaited;
- ``fleetbid_cmd``: the argv that runs the ``fleetbid`` command of this environment;
- ``popen_logged``: a child process writing its output to a log file;
- ``stop_process``, ``stop_processes``: signal child processes to stop, killing those that do
  not exit.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import pytest

REQUIRE = bool(os.environ.get("FLEETBID_REQUIRE_SERVICES"))


def unavailable(reason: str, fix: str = "") -> NoReturn:
    """Skip the test for ``reason``; under ``FLEETBID_REQUIRE_SERVICES``, fail it (``fix``: what
    makes the missing piece available, appended to the failure)."""
    if REQUIRE:
        pytest.fail(f"FLEETBID_REQUIRE_SERVICES is set but {reason}" + (f"; {fix}" if fix else ""))
    pytest.skip(reason)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, every: float = 0.05) -> Any:
    """``predicate()``'s first truthy value, polled every ``every`` s; ``AssertionError`` naming
    ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


def wait_port(port: int, timeout: float, what: str) -> None:
    """Until something listens on 127.0.0.1:``port``; ``AssertionError`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"{what} did not listen on port {port}") from None
            time.sleep(0.05)


def fleetbid_cmd(python: str | Path | None = None) -> list[str]:
    """The ``fleetbid`` command of the environment of ``python`` (default: this one)."""
    python = Path(python or sys.executable)
    exe = shutil.which("fleetbid", path=str(python.parent))
    if exe:
        return [exe]
    return [str(python), "-c", "import sys; from fleetbid.cli import entry; entry()"]


def popen_logged(
    cmd: Sequence[str], log: Path, *, append: bool = False, env: Mapping[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """``cmd`` as a child process, its stdout and stderr written to ``log`` (appended to with
    ``append``, else replaced); ``env``: its whole environment (default: this one's)."""
    with log.open("ab" if append else "wb") as out:
        return subprocess.Popen(list(cmd), stdout=out, stderr=subprocess.STDOUT, env=env)


def _wait_or_kill(proc: subprocess.Popen[bytes], grace: float) -> None:
    try:
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def stop_process(
    proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM, grace: float = 20
) -> None:
    """Send ``sig`` if it still runs, wait ``grace`` s, then kill it."""
    if proc.poll() is None:
        proc.send_signal(sig)
    _wait_or_kill(proc, grace)


def stop_processes(procs: Iterable[subprocess.Popen[bytes]], grace: float = 5) -> None:
    """Terminate the running ones, wait ``grace`` s each, then kill what is left."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        _wait_or_kill(proc, grace)
