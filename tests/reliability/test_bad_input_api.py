"""Hand-picked bad REST input that the schema-driven fuzz cannot or did not generate (issue 8):
each was a 5xx or a stopped auctioneer before its fix; now a 4xx naming the field."""

from __future__ import annotations

import time
from typing import Any

import pytest

from support.reliability import Live, dispatch_one, reset

JSON = {"content-type": "application/json"}


def _field(r: Any) -> list[str]:
    return [str(p) for item in r.json()["detail"] for p in item["loc"]]


@pytest.mark.parametrize(
    ("method", "path", "body", "field"),
    [
        ("post", "/api/robots", {"id": "far", "position": [1e308, 1e308]}, "position"),
        ("post", "/api/robots", {"id": "neg", "position": [-5, -5]}, "position"),
        ("put", "/api/robots/base/state", {"position": [-1e308, 0]}, "position"),
        ("post", "/api/tasks", {"start": [1, 1], "end": [2, 2], "deadline": 10**30}, "deadline"),
        ("patch", "/api/auctioneer", {"tick_s": 1e300}, "tick_s"),
        ("patch", "/api/auctioneer", {"bid_window_s": 1e12}, "bid_window_s"),
        ("patch", "/api/auctioneer", {"lookahead": 10**20}, "lookahead"),
    ],
)
def test_out_of_range_values_are_422(
    live_module: Live, method: str, path: str, body: dict[str, Any], field: str
) -> None:
    live_module.client.post("/api/robots", json={"id": "base", "position": [0, 0]})
    r = live_module.client.request(method, path, json=body)
    assert r.status_code == 422, r.text
    assert field in _field(r), r.text


@pytest.mark.parametrize(
    "raw",
    [
        b'{"start": [NaN, 1], "end": [1, 2]}',  # Python's JSON reader takes NaN
        b'{"start": [1, 1], "end": [1, 2], "deadline": Infinity}',
        b'{"start": [1, 1], "end": [1, 2], "deadline": 1e400}',
    ],
)
def test_non_finite_numbers_are_422_not_500(live_module: Live, raw: bytes) -> None:
    r = live_module.client.post("/api/tasks", content=raw, headers=JSON)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][0] == "body"


def test_deeply_nested_body_and_huge_offset_are_4xx(live_module: Live) -> None:
    r = live_module.client.post("/api/tasks", content=b"[" * 100_000, headers=JSON)
    assert r.status_code == 400 and r.json()["detail"], r.text
    r = live_module.client.get("/api/tasks", params={"offset": 10**23})
    assert r.status_code == 422 and "offset" in _field(r), r.text


def test_still_dispatches_after_bad_input(live_module: Live) -> None:
    assert live_module.client.get("/api/health").status_code == 200
    reset(live_module)
    dispatch_one(live_module, "after-bad-input")


def test_tick_change_applies_at_once(live_module: Live) -> None:
    """A long tick set at run time (valid, up to an hour) no longer holds the auctioneer in its
    old wait once the tick is set back (found by the API fuzz: dispatch stalled)."""
    r = live_module.client.patch("/api/auctioneer", json={"tick_s": 3600})
    assert r.status_code == 200, r.text
    time.sleep(0.3)  # the auctioneer is now in its hour-long wait
    reset(live_module)  # tick back to 0.05 s
    dispatch_one(live_module, "after-long-tick")  # within its 10 s
