"""Bad input to the VDA 5050 options exits 2 with one line naming the option (no broker needed)."""

from __future__ import annotations

import subprocess

import pytest

from support.common import fleetbid_cmd, free_port
from support.servers import FREE_BROKER_PORTS


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["vda5050-sim", "--serial", "x", "--position", "20,20"], "--position"),
        (["vda5050-sim", "--serial", "x", "--position", "a"], "--position"),
        (["vda5050-sim", "--serial", "x", "--fail-action", "nope"], "--fail-action"),
        (["vda5050-sim", "--serial", "x", "--mqtt", "http://h"], "--mqtt"),
        (["vda5050-sim", "--serial", "x", "--count", "0"], "--count"),
    ],
)
def test_cli__bad_input_exits_2_naming_the_option(args: list[str], flag: str) -> None:
    r = subprocess.run([*fleetbid_cmd(), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert f"error: {flag}" in r.stderr and "Traceback" not in r.stderr


def test_cli__serve_with_an_unreachable_broker_exits_2(tmp_path: object) -> None:
    cmd = [*fleetbid_cmd(), "serve", "--db", f"sqlite:///{tmp_path}/f.db"]
    cmd += [
        "--port",
        str(free_port()),
        *FREE_BROKER_PORTS,
        "--mqtt",
        f"mqtt://127.0.0.1:{free_port()}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "error: --mqtt: cannot reach the MQTT broker" in r.stderr
