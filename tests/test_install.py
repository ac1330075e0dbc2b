"""The base install (``pip install fleetbid``, no extras) runs the fleet service and the robot
agent without JAX, Ray or OR-Tools: a fresh virtual environment gets the project from the
working tree with its base dependencies only, then its ``fleetbid serve`` (SQLite) and
``fleetbid robot`` register a robot and complete a task.

pip reads this machine's configuration (indexes, wheel folders, cache) as any install does.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import httpx
import pytest

from support.common import fleetbid_cmd, wait_until
from support.robots import RobotProcs
from support.servers import CELL_S, ServeProcess

ROOT = Path(__file__).resolve().parents[1]
#: Dependencies of training and the experiments only (the extras learn and experiments).
NOT_IN_BASE = ["jax", "optax", "ray", "ortools", "pyarrow", "gymnasium", "pettingzoo", "matplotlib"]

pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    """This process's environment without what would let the new environment see this one."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _project_copy(dest: Path) -> Path:
    """The project's sources in ``dest`` (pip builds there, not in the working tree)."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (ROOT / name).exists():
            shutil.copy2(ROOT / name, dest / name)
    shutil.copytree(
        ROOT / "src",
        dest / "src",
        ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc"),
    )
    return dest


@pytest.fixture(scope="module")
def base_env(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A new virtual environment with ``pip install <project>`` (base dependencies); its
    Python."""
    tmp = tmp_path_factory.mktemp("install")
    project = _project_copy(tmp / "project")
    venv.create(tmp / "venv", with_pip=True, symlinks=True)
    python = tmp / "venv" / "bin" / "python"
    done = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-input", str(project)],
        capture_output=True,
        text=True,
        timeout=600,
        env=_env(),
        check=False,
    )
    assert done.returncode == 0, (
        f"pip install failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    )
    return python


def test_install__base_has_no_jax_ray_or_ortools(base_env: Path) -> None:
    probe = "import importlib.util as u, sys; print(*(n for n in sys.argv[1:] if u.find_spec(n)))"
    done = subprocess.run(
        [str(base_env), "-c", probe, *NOT_IN_BASE],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(),
        check=True,
    )
    assert done.stdout.split() == []
    done = subprocess.run(
        [str(base_env), "-c", "import jax"], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert done.returncode != 0
    assert "No module named 'jax'" in done.stderr


def test_install__base_serve_and_robot_complete_a_task(base_env: Path, tmp_path: Path) -> None:
    assert base_env.parent != Path(sys.executable).parent  # not this environment
    command = fleetbid_cmd(base_env)
    assert Path(command[0]).parent == base_env.parent  # the new environment's fleetbid
    server = ServeProcess(
        f"sqlite:///{tmp_path / 'fleet.db'}",
        tmp_path,
        "--step-seconds",
        str(CELL_S),
        "--heartbeat-timeout",
        "5",
        tick=0.1,
        lookahead=5,
        command=command,
    )
    robots = RobotProcs(tmp_path, CELL_S, command=command)
    try:
        server.start()
        robots.spawn(server.command, "amr-1")
        http = httpx.Client(base_url=server.url, timeout=10)

        def registered() -> bool:
            return "amr-1" in [r["id"] for r in http.get("/api/robots").json()]

        wait_until(registered, 60, "the robot to register", every=0.2)
        r = http.post("/api/tasks", json={"start": [1, 1], "end": [2, 3]})
        assert r.status_code == 201, r.text
        task = r.json()["id"]

        def completed() -> bool:
            got = http.get(f"/api/tasks/{task}").json()
            return bool(got["status"] == "completed" and got["robot"] == "amr-1")

        wait_until(completed, 60, f"task {task} completed by amr-1", every=0.2)
        http.close()
    except AssertionError as exc:
        logs = "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in tmp_path.glob("*.log"))
        raise AssertionError(f"{exc}\nlogs of the base install's processes:\n{logs}") from exc
    finally:
        robots.close()
        server.stop()
