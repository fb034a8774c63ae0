"""The access rules on their own (aiohttp's test requests): what a monitor served on another
address than loopback asks of read-only views, which loopback does not; the live checks are in
test_monitor_api.py and test_monitor_display.py."""

from __future__ import annotations

import pytest
from aiohttp.test_utils import make_mocked_request

from couav.monitor.security import Access, RequestRefused

SECRET = "s3cret-of-this-run-0123"


def _req(method: str, path: str, **headers: str):
    return make_mocked_request(method, path, headers={"Host": "127.0.0.1:8080", **headers})


def _status(access: Access, req) -> int:
    try:
        access.check(req)
    except RequestRefused as e:
        return e.status
    return 200


def test_reads_are_open_on_loopback_but_not_to_a_rebound_name():
    a = Access(SECRET, "127.0.0.1")
    assert _status(a, _req("GET", "/api/state")) == 200
    assert _status(a, _req("GET", "/api/state", Host="localhost:8080")) == 200
    assert _status(a, _req("GET", "/api/state", Host="evil.example:8080")) == 403
    assert _status(a, _req("GET", "/", Host="evil.example:8080")) == 403


def test_served_beyond_loopback_every_api_read_needs_the_secret():
    a = Access(SECRET, "0.0.0.0")
    assert _status(a, _req("GET", "/", Host="gs.local:8080")) == 200  # the page's code
    assert _status(a, _req("GET", "/api/state", Host="gs.local:8080")) == 401
    assert _status(a, _req("GET", f"/api/stream?token={SECRET}", Host="gs.local:8080")) == 200
    assert _status(a, _req("GET", "/api/state?token=nope", Host="gs.local:8080")) == 401
    auth = {"Authorization": f"Bearer {SECRET}"}
    assert _status(a, _req("GET", "/api/state", Host="gs.local:8080", **auth)) == 200


@pytest.mark.parametrize(
    ("headers", "code"),
    [
        ({"Content-Type": "application/json", "Authorization": f"Bearer {SECRET}"}, 200),
        (
            {
                "Content-Type": "application/json",
                "Authorization": f"Bearer {SECRET}",
                "Origin": "http://127.0.0.1:8080",
            },
            200,
        ),
        ({"Content-Type": "application/json", "Authorization": f"bearer {SECRET}"}, 200),
        ({"Content-Type": "application/json"}, 401),
        ({"Content-Type": "application/json", "Authorization": f"Bearer {SECRET}x"}, 403),
        ({"Content-Type": "text/plain", "Authorization": f"Bearer {SECRET}"}, 415),
        (
            {
                "Content-Type": "application/json",
                "Authorization": f"Bearer {SECRET}",
                "Origin": "http://127.0.0.1:9999",
            },
            403,
        ),
        (
            {
                "Content-Type": "application/json",
                "Authorization": f"Bearer {SECRET}",
                "Origin": "null",
            },
            403,
        ),
    ],
)
def test_a_state_changing_request_needs_json_the_secret_and_the_monitors_origin(headers, code):
    a = Access(SECRET, "127.0.0.1")
    assert _status(a, _req("POST", "/api/command", **headers)) == code
