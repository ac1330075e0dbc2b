"""The Ray backend of ``fleetbid sweep``: each run one Ray task on an existing cluster.

Every run is :func:`fleetbid.experiments.train_task.train_run` as a task with ``num_cpus=1`` and
``max_retries`` (Ray starts a task again when its worker process dies; an exception of the
training itself comes back as a failed status and is not retried, as it would fail again).
Results stream back as they finish (``ray.wait``); the sweep writes ``sweep.json`` after each.

The cluster must see the same fleetbid installation (the same virtual environment, or the same
package version on every node) and the sweep folder (the runs write there: one machine, or a
shared file system).

:class:`LocalCluster` starts a private one-machine cluster with ``ray start --head`` on loopback
(its own ports and temporary folder) and stops exactly the processes it started; the tests and
``bench/bench_sweep.py`` use it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.experiments.train_task import train_run
from fleetbid.experiments.worker import worker_env

CONNECT_TIMEOUT_S = 10.0


def resolve_address(address: str, timeout: float = CONNECT_TIMEOUT_S) -> str:
    """``auto`` or ``HOST:PORT`` → the cluster's ``HOST:PORT``, checked to answer within
    ``timeout`` seconds; ``ConfigError`` naming ``--address`` otherwise (``ray.init`` itself
    would keep retrying a dead address for a minute or more)."""
    target = address
    if address == "auto":
        try:
            from ray._private.services import canonicalize_bootstrap_address_or_die

            target = canonicalize_bootstrap_address_or_die("auto")
        except (ImportError, AttributeError):
            target = os.environ.get("RAY_ADDRESS", "")
        except Exception as exc:  # ConnectionError: no cluster started on this machine
            raise ConfigError("--address", f"auto: no running Ray cluster found ({exc})") from None
    host, sep, port_text = target.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise ConfigError("--address", f"expected auto or HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host, int(port_text)), timeout=timeout):
            pass
    except OSError as exc:
        raise ConfigError(
            "--address", f"no Ray cluster answers at {target} within {timeout:g} s ({exc})"
        ) from None
    return target


def run_ray(address: str, max_retries: int = 2, timeout: float = CONNECT_TIMEOUT_S) -> Any:
    """A sweep backend that sends each run to the Ray cluster at ``address`` as one task."""
    target = resolve_address(address, timeout)

    def backend(tasks: list[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        import ray
        from ray.exceptions import RayError

        ray.init(
            address=target,
            logging_level=logging.WARNING,
            log_to_driver=False,
            configure_logging=True,
        )
        try:
            remote = ray.remote(
                num_cpus=1,
                max_retries=max_retries,
                runtime_env={"env_vars": worker_env()},  # XLA on one thread, as locally
            )(train_run)
            refs = {remote.remote(t): t for t in tasks}
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1)
                for ref in ready:
                    task = refs.pop(ref)
                    try:
                        result = ray.get(ref)
                    except RayError as exc:  # the worker died more than max_retries times
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                        result = {
                            "name": task["name"],
                            "status": "failed",
                            "error": f"{type(exc).__name__}: {first}",
                            "wall_s": 0.0,
                        }
                    on_result(result)
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        finally:
            ray.shutdown()

    return backend


# --------------------------------------------------------------------------- a private cluster


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalCluster:
    """``ray start --head`` on 127.0.0.1 with ``num_cpus`` CPUs, its own free ports and a
    temporary folder, in a new process session; :meth:`stop` ends that session's processes (by
    its process group id) and removes the folder. Usable as a context manager.

    The cluster uses Ray's token authentication with a token of its own (``client_env``: the
    ``RAY_AUTH_MODE`` and ``RAY_AUTH_TOKEN`` a driver needs to connect), whatever the calling
    process's environment says: a local ``ray.init()`` earlier in the same process turns token
    mode on in ``os.environ`` without a token file, and a ``ray start`` inheriting that fails.
    """

    def __init__(self, num_cpus: int = 2, ray: str | None = None, timeout: float = 60.0) -> None:
        self.num_cpus = num_cpus
        exe = ray or str(Path(sys.executable).with_name("ray"))
        self.ray = exe if Path(exe).exists() else (shutil.which("ray") or "ray")
        self.timeout = timeout
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.temp_dir = tempfile.mkdtemp(prefix="fbray", dir="/tmp")  # short: socket paths
        self.proc: subprocess.Popen[bytes] | None = None
        self.client_env = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}

    def start(self) -> LocalCluster:
        ports = {
            "--port": self.port,
            "--dashboard-port": free_port(),
            "--dashboard-agent-listen-port": free_port(),
            "--dashboard-agent-grpc-port": free_port(),
            "--metrics-export-port": free_port(),
            "--node-manager-port": free_port(),
            "--object-manager-port": free_port(),
            "--runtime-env-agent-port": free_port(),
        }
        argv = [self.ray, "start", "--head", "--block", "--node-ip-address", "127.0.0.1"]
        argv += ["--num-cpus", str(self.num_cpus), "--temp-dir", self.temp_dir]
        argv += ["--include-dashboard", "false", "--disable-usage-stats"]
        for flag, port in ports.items():
            argv += [flag, str(port)]
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", **self.client_env}
        env.pop("RAY_ADDRESS", None)
        env.pop("RAY_AUTH_TOKEN_PATH", None)
        log = open(Path(self.temp_dir) / "ray_start.log", "wb")  # noqa: SIM115 (child owns it)
        self.proc = subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        log.close()
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                text = self.log_tail()
                self.stop()
                raise RuntimeError(f"ray start exited with {self.proc.returncode}: {text}")
            try:
                resolve_address(self.address, timeout=1.0)
                if self._ready():
                    return self
            except ConfigError:
                pass
            time.sleep(0.5)
        text = self.log_tail()
        self.stop()
        raise RuntimeError(f"the Ray cluster did not start within {self.timeout:g} s: {text}")

    def _ready(self) -> bool:
        try:
            text = (Path(self.temp_dir) / "ray_start.log").read_text(errors="replace")
        except OSError:
            return False
        return "Ray runtime started" in text

    def log_tail(self, lines: int = 5) -> str:
        try:
            text = (Path(self.temp_dir) / "ray_start.log").read_text(errors="replace")
        except OSError:
            return ""
        return " | ".join(text.strip().splitlines()[-lines:])

    def processes(self) -> list[int]:
        """The live processes of the cluster's process group."""
        if self.proc is None:
            return []
        pgid = self.proc.pid
        out = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[-1].split()
            if len(fields) > 2 and int(fields[2]) == pgid and fields[0] != "Z":
                out.append(int(entry.name))
        return out

    def stop(self) -> None:
        if self.proc is not None:
            pgid = self.proc.pid  # the session leader: its pid is the group id
            for sig, wait_s in ((signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
                try:
                    os.killpg(pgid, sig)
                except ProcessLookupError:
                    break
                deadline = time.monotonic() + wait_s
                while time.monotonic() < deadline and self.processes():
                    self.proc.poll()  # reap the leader once it exits
                    time.sleep(0.2)
                if not self.processes():
                    break
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=5)
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
