"""Helpers and fixtures of the dashboard tests (``tests/dashboard/conftest.py`` registers the
fixtures; the test modules import the helpers from here): a real ``fleetbid demo`` (server,
robot processes, task generator) on free ports, a hand-made runs folder, and the Debian
Chromium driven by Playwright.

Chromium is ``/usr/bin/chromium`` (``scripts/ensure-browser.sh`` installs it; Playwright's own
browser downloads are not used). Without it, or without Playwright, the browser tests are
skipped with the reason, unless ``FLEETBID_REQUIRE_SERVICES`` is set: then they fail.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.common import (
    fleetbid_cmd,
    free_port,
    popen_logged,
    stop_process,
    unavailable,
    wait_until,
)
from support.robots import write_policy
from support.servers import CLIENT_HEADER, FREE_BROKER_PORTS

CHROMIUM = os.environ.get("FLEETBID_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
SHOTS = Path(__file__).resolve().parents[2] / "docs" / "img"
DESKTOP = {"width": 1360, "height": 1000}
PHONE = {"width": 390, "height": 844}
ROBOTS = 6


def _unavailable(reason: str) -> None:
    unavailable(reason, "run scripts/ensure-browser.sh")


# ----------------------------------------------------------------------------- runs folder


def _write_run(folder: Path, rows: list[dict[str, Any]], config: dict[str, Any]) -> None:
    folder.mkdir(parents=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (folder / "config.json").write_text(json.dumps(config))


def _tiny_policy(folder: Path) -> bool:
    """A valid (untrained) exported MLP policy in ``folder``; False where this build has none."""
    try:
        write_policy(folder, lookahead=5, zero_biases=True)
        from fleetbid.core.bidders import load_bidder
        from fleetbid.sim.types import ConfigError
    except (ImportError, pytest.skip.Exception):
        return False
    try:
        load_bidder(None, folder)
    except ConfigError:  # the export format moved on: no policy rather than a broken one
        (folder / "policy.json").unlink()
        (folder / "policy.npz").unlink()
        return False
    return True


@pytest.fixture(scope="package")
def runs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two hand-made runs: ``dqn-small`` with every column and a policy, ``partial`` with
    missing columns and blank cells (the CSV is read by column name)."""
    root = tmp_path_factory.mktemp("runs")
    rows = []
    for e in range(120):
        rows.append(
            {
                "episode": e,
                "reward": round(-4000 + 30 * e + 400 * math.sin(e / 3), 2),
                "delay_mean": round(30 - 0.2 * e + 4 * math.cos(e / 2), 3),
                "leadtime_mean": round(60 - 0.25 * e + 5 * math.sin(e / 4), 3),
                "norm_distance": round(2.2 - 0.006 * e, 4),
                "epsilon": round(max(0.05, 1 - e / 80), 3),
                "loss": round(3 / (1 + e / 10), 4),
            }
        )
    _write_run(root / "dqn-small", rows, {"lookahead": 5, "episodes": 120, "seed": 0})
    (root / "dqn-small" / "HAS_POLICY").write_text(str(_tiny_policy(root / "dqn-small")))
    partial = [{"episode": e, "reward": ("" if e == 3 else -100 + e)} for e in range(10)]
    _write_run(root / "partial", partial, {"seed": 1})
    return root


# ----------------------------------------------------------------------------- the demo


class DemoProcess:
    """``fleetbid demo ARGS`` on a free HTTP port (its brokers on ports the system picks), with
    SQLite in ``folder`` and its output in ``folder/demo.log``; :meth:`stop` ends it."""

    def __init__(self, folder: Path, *args: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = folder / "demo.log"
        cmd = [*fleetbid_cmd(), "demo", "--port", str(self.port), *FREE_BROKER_PORTS]
        cmd += ["--db", f"sqlite:///{folder / 'fleet.db'}", *args]
        self.proc = popen_logged(cmd, self.log)

    def running(self) -> bool:
        """True while it runs; once it has exited, ``AssertionError`` with the end of its log."""
        if self.proc.poll() is not None:
            raise AssertionError(f"fleetbid demo exited: {self.log.read_text()[-2000:]}")
        return True

    def stop(self) -> None:
        stop_process(self.proc)


class Demo(DemoProcess):
    """A :class:`DemoProcess` with a client of its API."""

    def __init__(self, folder: Path, *args: str) -> None:
        super().__init__(folder, *args)
        self.http = httpx.Client(base_url=self.url, timeout=10, headers=CLIENT_HEADER)

    def get(self, path: str) -> Any:
        r = self.http.get(f"/api{path}")
        r.raise_for_status()
        return r.json()

    def patch(self, body: dict[str, Any]) -> httpx.Response:
        return self.http.patch("/api/auctioneer", json=body)

    def stop(self) -> None:
        super().stop()
        self.http.close()


@pytest.fixture(scope="package")
def demo(tmp_path_factory: pytest.TempPathFactory, runs_dir: Path) -> Iterator[Demo]:
    """``fleetbid demo`` with 6 robots at ten times the TurtleBot3's speed (a step is 0.38 s)."""
    d = Demo(
        tmp_path_factory.mktemp("demo"),
        *("--robots", str(ROBOTS), "--tasks-per-minute", "30", "--speed", "2.6"),
        *("--runs", str(runs_dir)),
    )

    def ready() -> bool:
        d.running()
        try:
            return len(d.get("/robots")) >= ROBOTS
        except httpx.HTTPError:
            return False

    try:
        wait_until(ready, 60, "the demo's robots")
        yield d
    finally:
        d.stop()


# ----------------------------------------------------------------------------- the browser


@pytest.fixture(scope="package")
def browser() -> Iterator[Any]:
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        _unavailable(f"{CHROMIUM} is missing")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("Playwright for Python is not installed (pip install playwright)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


class Page:
    """A Playwright page that records console errors and page errors."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.errors: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(str(e)))

    def shot(self, name: str, full: bool = False) -> Path:
        SHOTS.mkdir(parents=True, exist_ok=True)
        path = SHOTS / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=full)
        return path


@pytest.fixture
def page(browser: Any, demo: Demo) -> Iterator[Page]:
    ctx = browser.new_context(viewport=DESKTOP, base_url=demo.url)
    try:
        yield Page(ctx.new_page())
    finally:
        ctx.close()


@pytest.fixture
def phone(browser: Any, demo: Demo) -> Iterator[Page]:
    ctx = browser.new_context(
        viewport=PHONE, base_url=demo.url, device_scale_factor=2, is_mobile=True, has_touch=True
    )
    try:
        yield Page(ctx.new_page())
    finally:
        ctx.close()
