"""In a real browser (Chromium): a page of another site cannot change the fleet's state on a
server with authentication off, a page that rebinds its name to the server cannot read it,
and the dashboard's own calls still pass the server's cross-site guard
(``fleetbid.service.http_guard``).

The foreign site is a small HTTP server on another port of 127.0.0.1 (another origin); DNS
rebinding is Chromium told that ``rebind.test`` is 127.0.0.1 (``--host-resolver-rules``).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from support.dashboard import CHROMIUM, CHROMIUM_ARGS
from support.servers import Live

ATTACK = """<!doctype html><title>elsewhere</title>
<iframe name="sink"></iframe>
<form id="f" method="post" target="sink" action="{api}/api/robots/amr-1/pause"></form>
<script>
(async () => {{
  const tries = [
    // CORS-simple requests: sent without a preflight
    fetch("{api}/api/robots/amr-1/pause", {{method: "POST", mode: "no-cors"}}),
    fetch("{api}/api/auctioneer/round", {{method: "POST", mode: "no-cors",
      headers: {{"Content-Type": "text/plain"}}, body: "{{}}"}}),
    fetch("{api}/api/tasks", {{method: "POST", mode: "no-cors",
      headers: {{"Content-Type": "text/plain"}}, body: '{{"start": [1, 1], "end": [2, 2]}}'}}),
    // not simple: the browser asks first (a preflight the server does not grant)
    fetch("{api}/api/robots/amr-1/pause", {{method: "POST",
      headers: {{"X-Fleetbid-Client": "x"}}}}),
  ];
  document.getElementById("f").submit();
  window.outcome = (await Promise.allSettled(tries)).map((r) => r.status);
}})();
</script>"""


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Live]:
    server = Live(f"sqlite:///{tmp_path / 'fleet.db'}")
    r = server.client.post("/api/robots", json={"id": "amr-1", "position": [0.0, 0.0]})
    assert r.status_code == 201, r.text
    yield server
    server.stop()


@pytest.fixture
def elsewhere(fleet: Live) -> Iterator[str]:
    """The URL of a page on another origin that attacks ``fleet``."""
    page = ATTACK.format(api=fleet.url).encode()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args: Any) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()
    httpd.server_close()


def test_origin__a_foreign_page_cannot_pause_the_fleet(
    browser: Any, fleet: Live, elsewhere: str
) -> None:
    ctx = browser.new_context()
    try:
        page = ctx.new_page()
        page.goto(elsewhere)
        page.wait_for_function("window.outcome !== undefined", timeout=15000)
        outcome = page.evaluate("window.outcome")
        page.wait_for_timeout(500)  # the form's POST
        assert outcome[3] == "rejected", outcome  # the preflighted one never got through
        robot = fleet.client.get("/api/robots/amr-1").json()
        assert robot["paused"] is False
        assert fleet.client.get("/api/auctioneer").json()["rounds"] == 0
        assert fleet.client.get("/api/tasks").json() == []

        # the dashboard (the server's own origin) changes state through the same API
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(fleet.url + "/")
        page.evaluate(
            """async () => {
                const m = await import("/dashboard/common.js");
                await m.api("POST", "/robots/amr-1/pause");
            }"""
        )
        assert fleet.client.get("/api/robots/amr-1").json()["paused"] is True
        page.evaluate(
            """async () => {
                const m = await import("/dashboard/common.js");
                await m.api("POST", "/robots/amr-1/resume");
                await m.api("PATCH", "/auctioneer", {lookahead: 3});
            }"""
        )
        assert fleet.client.get("/api/robots/amr-1").json()["paused"] is False
        assert fleet.client.get("/api/auctioneer").json()["lookahead"] == 3
        assert errors == []
    finally:
        ctx.close()


def test_origin__a_rebound_name_cannot_read_the_fleet(browser: Any, fleet: Live) -> None:
    port = fleet.url.rsplit(":", 1)[1]
    rebinding = browser.browser_type.launch(
        executable_path=CHROMIUM,
        args=[*CHROMIUM_ARGS, "--host-resolver-rules=MAP rebind.test 127.0.0.1"],
        headless=True,
    )
    try:
        page = rebinding.new_page()
        for path in ("/", "/api/robots", "/api/events"):
            answer = page.goto(f"http://rebind.test:{port}{path}")
            assert answer is not None and answer.status == 403, path
            assert "Host" in page.content()
        answer = page.goto(f"http://127.0.0.1:{port}/api/robots")  # the real name still works
        assert answer is not None and answer.status == 200
    finally:
        rebinding.close()
