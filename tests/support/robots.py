"""Robots of the tests.

- ``RobotProcs``: ``fleetbid robot`` processes at a given speed (default 0.05 s per cell), of
  this environment or of another one (``command``), killed at :meth:`RobotProcs.close`;
- ``spawn_robot``: a fixture starting ``fleetbid robot`` processes (0.05 s per cell), all
  stopped at teardown;
- ``write_policy``: a small exported MLP policy (random weights).
"""

from __future__ import annotations

import json
import signal
import subprocess
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest

from support.common import fleetbid_cmd, popen_logged, stop_processes
from support.servers import CELL_S


class RobotProcs:
    """``fleetbid robot`` processes (``cell_s`` seconds per cell), logging to
    ``workdir/ROBOT.log``; killed at :meth:`close`. ``command``: the ``fleetbid`` argv to run
    (default: this environment's)."""

    def __init__(
        self, workdir: Path, cell_s: float = CELL_S, command: Sequence[str] | None = None
    ) -> None:
        self.workdir = workdir
        self.cell_s = cell_s
        self.fleetbid = list(command) if command is not None else fleetbid_cmd()
        self.procs: list[subprocess.Popen[bytes]] = []

    def spawn(
        self,
        server: str,
        robot_id: str,
        position: tuple[int, int] = (0, 0),
        *extra: str,
        ability: int = 0,
        env: Mapping[str, str] | None = None,
    ) -> subprocess.Popen[bytes]:
        """A robot on the Command broker ``server``; ``extra``: more options (a later one wins);
        ``env``: its whole environment (default: this one's)."""
        cmd = [*self.fleetbid, "robot", "--id", robot_id, "--server", server]
        cmd += ["--ability", str(ability), "--position", f"{position[0]},{position[1]}"]
        cmd += ["--speed", str(1.0 / self.cell_s), "--cell-size", "1.0", "--heartbeat", "0.2"]
        proc = popen_logged([*cmd, *extra], self.workdir / f"{robot_id}.log", append=True, env=env)
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait(5)


@pytest.fixture
def spawn_robot(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """``spawn(server, robot_id, ability=0, position=(0, 0), *extra)``: a ``fleetbid robot``
    process (0.05 s per cell); all are stopped at teardown."""
    robots = RobotProcs(tmp_path)

    def spawn(
        server: str,
        robot_id: str,
        ability: int = 0,
        position: tuple[int, int] = (0, 0),
        *extra: str,
    ) -> subprocess.Popen[bytes]:
        return robots.spawn(server, robot_id, position, *extra, ability=ability)

    yield spawn
    stop_processes(robots.procs)


def write_policy(folder: Path, *, zero_biases: bool = False, **meta: object) -> None:
    """A small MLP in the export format of ``fleetbid.core.policy`` (random weights; with
    ``zero_biases``, biases of zero); ``meta`` overrides fields of ``policy.json``."""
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
    arrays = {
        k: np.zeros(v, np.float32)
        if zero_biases and k.startswith("b")
        else rng.normal(size=v).astype(np.float32)
        for k, v in shapes.items()
    }
    np.savez(folder / "policy.npz", **arrays)  # type: ignore[arg-type]
    (folder / "policy.json").write_text(json.dumps(base))
