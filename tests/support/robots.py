"""Robots of the tests.

- ``spawn_robot``: a fixture starting ``fleetbid robot`` processes (0.05 s per cell), all killed
  at teardown;
- ``RobotProcs``: ``fleetbid robot`` processes at a given speed, of this environment or of
  another one (``command``), killed at :meth:`RobotProcs.close`;
- ``write_policy``: a small exported MLP policy (random weights).
"""

from __future__ import annotations

import json
import signal
import subprocess
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest

from support.common import fleetbid_cmd, stop_processes
from support.servers import CELL_S


@pytest.fixture
def spawn_robot(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start ``fleetbid robot`` processes (0.05 s per cell); all are killed at teardown."""
    procs: list[subprocess.Popen[bytes]] = []

    def spawn(
        server: str,
        robot_id: str,
        ability: int = 0,
        position: tuple[int, int] = (0, 0),
        *extra: str,
    ) -> subprocess.Popen[bytes]:
        log = open(tmp_path / f"{robot_id}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            [
                *fleetbid_cmd(),
                "robot",
                "--id",
                robot_id,
                "--server",
                server,
                "--ability",
                str(ability),
                "--position",
                f"{position[0]},{position[1]}",
                "--speed",
                str(1.0 / CELL_S),
                "--cell-size",
                "1.0",
                "--heartbeat",
                "0.2",
                *extra,
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        procs.append(proc)
        return proc

    yield spawn
    stop_processes(procs)


class RobotProcs:
    """``fleetbid robot`` processes (``cell_s`` seconds per cell); killed at :meth:`close`.
    ``command``: the ``fleetbid`` argv to run (default: this environment's)."""

    def __init__(self, workdir: Path, cell_s: float, command: Sequence[str] | None = None) -> None:
        self.workdir = workdir
        self.cell_s = cell_s
        self.fleetbid = list(command) if command is not None else fleetbid_cmd()
        self.procs: list[subprocess.Popen[bytes]] = []

    def spawn(
        self, server: str, robot_id: str, position: tuple[int, int] = (0, 0)
    ) -> subprocess.Popen[bytes]:
        log = (self.workdir / f"{robot_id}.log").open("ab")
        cmd = [*self.fleetbid, "robot", "--id", robot_id, "--server", server]
        cmd += ["--position", f"{position[0]},{position[1]}", "--speed", str(1.0 / self.cell_s)]
        cmd += ["--cell-size", "1.0", "--heartbeat", "0.2"]
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait(5)


def write_policy(folder: Path, **meta: object) -> None:
    """A small MLP in the export format of ``fleetbid.core.policy`` (random weights)."""
    policy = pytest.importorskip("fleetbid.core.policy")
    from fleetbid.core import FEATURES

    base: dict[str, object] = {
        "format": "fleetbid-policy",
        "version": 1,
        "architecture": "mlp",
        "observation": "features",
        "features": list(FEATURES),
        "decoding": "slot",
        "lookahead": 3,
        "grid": [10, 10],
        "hidden": [8],
    }
    base.update(meta)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    shapes = policy.weight_shapes({**base, "features": list(FEATURES), "hidden": [8]})
    arrays = {k: rng.normal(size=v).astype(np.float32) for k, v in shapes.items()}
    np.savez(folder / "policy.npz", **arrays)  # type: ignore[arg-type]
    (folder / "policy.json").write_text(json.dumps(base))
