"""``fleetbid demo``'s task generator: it starts once the whole fleet (robot agents and
simulated VDA 5050 vehicles) is registered, and keeps every task the server refuses until it
is stored (issue 21)."""

from __future__ import annotations

import io
import logging
import threading
import urllib.error
from typing import Any

import pytest

from fleetbid.programs import demo as demo_module
from fleetbid.programs.demo import Demo
from fleetbid.service.settings import Settings
from support.common import wait_until


class FakeServer:
    """``_http`` of the demo against a fleet that registers the vehicles first and refuses
    the first ``refuse`` task posts with a 422."""

    def __init__(self, refuse: int) -> None:
        self.robots: list[dict[str, Any]] = [{"id": "vda-1"}, {"id": "vda-2"}]
        self.refuse = refuse
        self.posted: list[dict[str, Any]] = []
        self.tried: list[dict[str, Any]] = []
        self.fleet_at_first_post: int | None = None
        self.lock = threading.Lock()

    def __call__(
        self, method: str, url: str, body: dict[str, Any] | None = None, token: str | None = None
    ) -> Any:
        with self.lock:
            if method == "GET" and url.endswith("/api/robots"):
                return list(self.robots)
            assert method == "POST" and url.endswith("/api/tasks") and body is not None
            if self.fleet_at_first_post is None:
                self.fleet_at_first_post = len(self.robots)
            self.tried.append(body)
            if self.refuse > 0:
                self.refuse -= 1
                raise urllib.error.HTTPError(
                    url, 422, "Unprocessable", {},  # type: ignore[arg-type]
                    io.BytesIO(b'{"detail": "no registered robot has ability 1"}'),
                )  # fmt: skip
            self.posted.append(body)
            return {"id": len(self.posted)}


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> FakeServer:
    server = FakeServer(refuse=2)
    monkeypatch.setattr(demo_module, "_http", server)
    monkeypatch.setattr(demo_module, "RETRY_S", 0.05)
    return server


def test_demo__generator_waits_for_the_whole_fleet_and_loses_no_refused_task(
    fake: FakeServer, caplog: pytest.LogCaptureFixture, tmp_path: Any
) -> None:
    settings = Settings(db=f"sqlite:///{tmp_path / 'x.db'}")
    d = Demo(settings, robots=2, per_minute=600.0, seed=1, speed=1.0, vehicles=2)
    thread = threading.Thread(target=d.generator, args=(0.1, (10, 10), 600.0), daemon=True)
    caplog.set_level(logging.WARNING, logger="fleetbid.demo")
    thread.start()
    try:
        threading.Event().wait(0.5)
        assert fake.tried == [], "the generator started before the robot agents registered"
        with fake.lock:
            fake.robots += [{"id": "amr-1"}, {"id": "amr-2"}]
        wait_until(lambda: len(fake.posted) >= 8, 20, "eight tasks stored", every=0.05)
    finally:
        d.stop.set()
        thread.join(5)
    assert fake.fleet_at_first_post == 4
    # the two refused tasks were posted again: every generated task reached the server
    refused = fake.tried[:2]
    stored = [(t["start"], t["end"], t["ability"]) for t in fake.posted]
    for task in refused:
        assert (task["start"], task["end"], task["ability"]) in stored
    assert d.posted == len(fake.posted)
    refusals = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert refusals and "HTTP 422" in refusals[0] and "retrying" in refusals[0]
    assert any("posted on retry" in r.getMessage() for r in caplog.records)
