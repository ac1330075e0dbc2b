"""The dashboard with ``--auth tokens`` (issue 8): it asks for a token, then works as without.

A real ``fleetbid demo --auth tokens`` (its robot agents authenticate with the robot tokens
the demo issues) and Chromium: the page shows the sign-in form, takes the demo's operator
token, and then receives the live feed (server-sent events, authenticated by the cookie) and
creates a task (``Authorization: Bearer``).
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from support.common import wait_until
from support.dashboard import DESKTOP, DemoProcess, Page


@pytest.fixture
def secure_demo(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """``fleetbid demo --auth tokens`` with 2 robots: ``(url, operator token)``."""
    demo = DemoProcess(
        tmp_path, "--auth", "tokens", "--robots", "2", "--speed", "2.6", "--tasks-per-minute", "0"
    )
    url = demo.url

    def token() -> str | None:
        demo.running()
        found = re.search(r"dashboard token \(operator\): (fbt_\S+)", demo.log.read_text())
        return found.group(1) if found else None

    try:
        tok = wait_until(token, 60, "the demo's token line")
        headers = {"Authorization": f"Bearer {tok}"}

        def robots() -> bool:
            r = httpx.get(f"{url}/api/robots", headers=headers, timeout=10)
            return r.status_code == 200 and len(r.json()) == 2

        wait_until(robots, 60, "the demo's 2 robots (with their robot tokens)")
        assert httpx.get(f"{url}/api/robots", timeout=10).status_code == 401
        yield url, tok
    finally:
        demo.stop()


def test_dashboard__asks_for_a_token_then_works(browser: Any, secure_demo: tuple[str, str]) -> None:
    url, token = secure_demo
    ctx = browser.new_context(viewport=DESKTOP, base_url=url)
    try:
        p = Page(ctx.new_page())
        pg = p.page
        pg.goto("/")
        form = pg.get_by_role("form", name="API token needed")
        form.wait_for(timeout=15000)
        assert "authentication required" in pg.locator("#token-help").inner_text()
        assert pg.evaluate("() => document.body.dataset.updates") is None  # no feed yet
        pg.get_by_role("textbox", name="Token").fill(token)
        pg.get_by_role("button", name="Use token").click()
        pg.wait_for_function("() => +(document.body.dataset.updates || 0) >= 2", timeout=15000)
        assert pg.locator("#token-form").count() == 0
        pg.wait_for_selector("g.robot", state="attached", timeout=10000)
        # an operator's call: create a task from the form
        for field, value in (("sx", "1"), ("sy", "1"), ("ex", "3"), ("ey", "2")):
            pg.locator(f"#{field}").fill(value)
        pg.get_by_role("button", name="Create task").click()
        pg.wait_for_function("() => document.getElementById('create-msg').dataset.task")
        tid = pg.locator("#create-msg").get_attribute("data-task")
        r = httpx.get(
            f"{url}/api/tasks/{tid}", headers={"Authorization": f"Bearer {token}"}, timeout=10
        )
        assert r.status_code == 200 and r.json()["start"] == [1, 1]
        # the training view shares the token
        pg.goto("/training")
        time.sleep(0.5)
        assert pg.locator("#token-form").count() == 0
        assert [e for e in p.errors if "status of 401" not in e] == []  # the first load
    finally:
        ctx.close()
