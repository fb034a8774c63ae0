"""Who may command through the monitor: a per-run secret, a JSON body and the monitor's own Origin.

The threats (docs/monitor.md, "Who may command"):

- a web page from another origin (another port on this machine, a site on the internet) that the
  operator's browser opens: it can send a ``no-cors`` POST with a ``text/plain`` body to
  ``http://127.0.0.1:8080/api/command`` and, without checks, make a UAV land. The browser says
  where the page came from in ``Origin`` (on every POST, ``no-cors`` included) and cannot send
  ``application/json`` or an ``Authorization`` header cross-origin without a CORS pre-flight,
  which this server never grants;
- a page that rebinds its own host name to 127.0.0.1 (DNS rebinding): its requests carry its
  own name in ``Host``, which a loopback monitor refuses even for read-only views;
- another process or user on the same host: it can reach the port but does not know the secret,
  which is printed only on the monitor's own terminal (or kept in the deployment file, readable
  by its owner).

So every state-changing request (every POST) needs all three: ``Content-Type:
application/json``, ``Origin`` absent (a non-browser client) or equal to the monitor's own, and
``Authorization: Bearer <secret>``. Read-only views (the page, ``/api/state``, the stream, tiles)
stay open when the monitor serves on loopback; served on any other address, ``/api/*`` needs the
secret too (as the header, or ``?token=`` for the page's EventSource, which cannot send headers).
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import secrets
from dataclasses import dataclass
from urllib.parse import urlsplit

from aiohttp import web

TOKEN_PARAM = "token"


def new_secret() -> str:
    """A fresh per-run secret (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _host_name(host_header: str) -> str:
    """``127.0.0.1:8080`` -> ``127.0.0.1``; ``[::1]:8080`` -> ``::1``."""
    try:
        return urlsplit("//" + host_header).hostname or ""
    except ValueError:
        return ""


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


class RequestRefused(web.HTTPException):
    """A request the access rules turn away, answered as JSON like every other error."""

    def __init__(self, status: int, message: str) -> None:
        self.status_code = status
        super().__init__(
            text=json.dumps({"error": message, "refused": True}), content_type="application/json"
        )


@dataclass(frozen=True)
class Access:
    """The access rules of one monitor: its secret and the host it serves on."""

    secret: str
    bind_host: str = "127.0.0.1"

    @property
    def reads_open(self) -> bool:
        """Read-only views need no secret when only this machine can reach them."""
        return is_loopback(self.bind_host)

    def _host_ok(self, request: web.Request) -> bool:
        """A loopback monitor answers only to names that cannot be rebound: IP literals,
        ``localhost`` and the name it was told to serve on."""
        if not self.reads_open:
            return True  # reads need the secret anyway
        name = _host_name(request.headers.get("Host", ""))
        return _is_ip(name) or name in ("localhost", self.bind_host)

    def _secret_ok(self, request: web.Request, allow_query: bool) -> str | None:
        """None if the request carries the secret, else why not."""
        auth = request.headers.get("Authorization", "")
        given = auth[7:].strip() if auth[:7].lower() == "bearer " else None
        if given is None and allow_query:
            given = request.query.get(TOKEN_PARAM)
        if not given:
            return "missing"
        return None if hmac.compare_digest(given.encode(), self.secret.encode()) else "wrong"

    def check(self, request: web.Request) -> None:
        """Raise :class:`RequestRefused` (4xx) unless ``request`` may do what it asks."""
        if not self._host_ok(request):
            raise RequestRefused(403, "unexpected Host header: open the monitor by its address")
        if request.method in ("GET", "HEAD"):
            if not self.reads_open and request.path.startswith("/api/"):
                why = self._secret_ok(request, allow_query=True)
                if why is not None:
                    raise RequestRefused(401, f"{why} secret: open the URL the monitor printed")
            return
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.headers.get('Host')}":
            raise RequestRefused(403, f"cross-origin request from {origin[:100]} refused")
        if request.headers.get("Sec-Fetch-Site", "same-origin") not in ("same-origin", "none"):
            raise RequestRefused(403, "cross-site request refused")
        if request.content_type != "application/json":
            raise RequestRefused(
                415, "the body must be JSON, sent as Content-Type: application/json"
            )
        why = self._secret_ok(request, allow_query=False)
        if why is not None:
            raise RequestRefused(
                401 if why == "missing" else 403,
                f"{why} secret: send Authorization: Bearer <the token in the monitor's URL>",
            )


SECURITY_HEADERS = {
    # the token travels in the page's first URL: never hand it to a tile server as a Referer
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",  # no clickjacking of the confirm buttons
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; connect-src 'self'; "
        "img-src 'self' data: http: https:; style-src 'self' 'unsafe-inline'; "
        "frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
    ),
}
