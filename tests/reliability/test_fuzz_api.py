"""Property-based fuzzing of the REST API from its own OpenAPI schema (schemathesis; issue 8).

Every operation under ``/api`` (but the endless ``/api/events`` stream) gets schemathesis'
generated requests, valid and invalid, against a live server on SQLite. Checks: no 5xx, and
every 4xx carries a JSON body whose ``detail`` says what is wrong (a message, or FastAPI's
list of ``{loc, msg, type}`` naming the field). Bounded: ``MAX_EXAMPLES`` per operation.
"""

from __future__ import annotations

from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis import Case
from schemathesis.checks import not_a_server_error

from fleetbid.service.app import create_app
from fleetbid.service.assembly import FleetService
from fleetbid.service.settings import Settings
from support.reliability import Live, dispatch_one, reset
from support.servers import CLIENT_HEADER

MAX_EXAMPLES = 25
# an exception that ends a server thread (the auctioneer, the brokers) fails the test
pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")


def openapi() -> dict[str, Any]:
    """The served OpenAPI document, built from the app itself (no server needed to collect)."""
    fleet = FleetService(Settings(db="sqlite://"))
    document: dict[str, Any] = create_app(fleet, start=False).openapi()
    fleet.engine.dispose()
    return document


# the dashboard's server-sent events never end: not a request/response operation
schema = (
    schemathesis.openapi.from_dict(openapi())
    .include(path_regex="^/api/")
    .exclude(path="/api/events")
)


def detail_names_problem(response: Any) -> str | None:
    """None when a 4xx body says what is wrong, else why not."""
    try:
        body = response.json()
    except ValueError:
        return f"not JSON: {response.text[:200]!r}"
    if not isinstance(body, dict) or "detail" not in body:
        return f"no 'detail' in {body!r:.200}"
    detail = body["detail"]
    if isinstance(detail, str):
        return None if detail.strip() else "empty detail"
    if isinstance(detail, list) and detail:
        for item in detail:
            if not (isinstance(item, dict) and item.get("msg") and item.get("loc")):
                return f"detail item without loc and msg: {item!r:.200}"
        return None
    return f"detail is neither a message nor a list of errors: {detail!r:.200}"


@schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_api_fuzz(case: Case, live_module: Live) -> None:
    # the header of the API's own clients, so body-less writes reach their routes
    response = case.call(base_url=live_module.url, headers=CLIENT_HEADER, timeout=20)
    case.validate_response(response, checks=[not_a_server_error])
    if 400 <= response.status_code < 500:
        problem = detail_names_problem(response)
        assert problem is None, (
            f"{case.method} {case.formatted_path} → {response.status_code}: {problem}"
        )


def test_api_still_serves_after_fuzz(live_module: Live) -> None:
    """After the fuzz (runs after it in this module): healthy, and a task goes end to end."""
    r = live_module.client.get("/api/health")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "ok"
    reset(live_module)
    dispatch_one(live_module, "after-api-fuzz")
