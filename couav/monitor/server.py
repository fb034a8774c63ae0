"""The monitor's HTTP side (aiohttp): the page, its live feed, its tiles and its controls.

- ``GET /`` and ``/static/...``: the page; every asset ships in the package.
- ``GET /api/state``: the whole view as JSON (what the page shows, with whole trails).
- ``GET /api/stream``: Server-Sent Events, a few times a second: the first frame the whole view,
  then only what changed (:mod:`couav.monitor.delta`).
- ``GET /tiles/{z}/{x}/{y}.png``: the local tile folder or MBTiles file, when given one.
- ``POST /api/command``: ``{"uav": ID|"all", "kind": "hold"|"land"|"rtl", "confirm": true}``.
- ``POST /api/task/validate``, ``/api/task/start``: ``{"name": FILE, "text": CONTENT}``.
- ``POST /api/task/control``: ``{"task": ID, "kind": "pause"|"resume"|"abort", "confirm": true}``.
- ``POST /api/gui/<app>/event``: an operator action on an application's widget.
- ``POST /api/settings``: ``{"tiles_url": URL|null}``.

Every POST needs the secret, a JSON body and the monitor's own Origin (:mod:`.security`).
Errors are JSON ``{"error": ..., "problems": [...]}`` with 400 (bad input), 401/403 (refused),
404, 409 (needs confirmation, or makes no sense now), 415 (not JSON) or 504 (no answer); the
server keeps running.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Awaitable, Callable, Mapping
from importlib import resources
from typing import Any

from aiohttp import web

from couav.errors import CouavError, Problem, UnknownUAV, ValidationError
from couav.monitor import controls
from couav.monitor.address import HttpAddress
from couav.monitor.delta import merge_patch
from couav.monitor.feed import MonitorFeed
from couav.monitor.gui_spec import coerce_values, widget
from couav.monitor.security import SECURITY_HEADERS, TOKEN_PARAM, Access, RequestRefused
from couav.monitor.state import MonitorState
from couav.monitor.tiles import LOCAL_URL, Tiles, check_online, content_type
from couav.transport.schemas import GuiEvent

log = logging.getLogger("couav.monitor.server")

STREAM_PERIOD_S = 0.25
KEEPALIVE_S = 15.0
TaskStarter = Callable[[Any], Awaitable[str]]
_JSON = {"separators": (",", ":")}


def _static_dir():
    return resources.files("couav.monitor") / "static"


def _dumps(o: Any) -> bytes:
    return json.dumps(o, **_JSON).encode("utf-8")


class MonitorServer:
    """The aiohttp application around one :class:`MonitorState` and its :class:`MonitorFeed`."""

    def __init__(
        self,
        state: MonitorState,
        feed: MonitorFeed,
        task_starter: TaskStarter | None = None,
        *,
        secret: str,
        tiles: Tiles | None = None,
    ) -> None:
        self.state, self.feed = state, feed
        self.task_starter = task_starter
        self.secret = secret
        self.tiles = tiles or Tiles()
        self.access = Access(secret)
        self.app = web.Application(
            client_max_size=4 * 1024 * 1024, middlewares=[self._headers, self._guard, self._errors]
        )
        r = self.app.router
        r.add_get("/", self._index)
        r.add_get("/static/{name}", self._static)
        r.add_get("/api/state", self._state)
        r.add_get("/api/stream", self._stream)
        r.add_get(r"/tiles/{z:\d+}/{x:\d+}/{y:\d+}.{ext:png|jpg|jpeg|webp}", self._tile)
        r.add_post("/api/command", self._command)
        r.add_post("/api/task/validate", self._task_validate)
        r.add_post("/api/task/start", self._task_start)
        r.add_post("/api/task/control", self._task_control)
        r.add_post("/api/gui/{app}/event", self._gui_event)
        r.add_post("/api/settings", self._settings)
        self._runner: web.AppRunner | None = None
        self._view: tuple[float, dict] | None = None
        self.base_url = ""
        self.url = ""
        state.tiles_url = self.tiles.url
        state.local_tiles = self.tiles.store is not None

    # ------------------------------------------------------------------ lifecycle
    async def start(self, address: HttpAddress) -> str:
        """Serve; returns the URL to open, with the secret (``?token=``) as the page needs it."""
        self.access = Access(self.secret, address.host)
        self._runner = web.AppRunner(self.app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, address.host, address.port)
        try:
            await site.start()
        except OSError as e:
            await self._runner.cleanup()
            raise CouavError(
                f"cannot serve on {address.host}:{address.port}: {e.strerror or e}"
            ) from None
        port = site._server.sockets[0].getsockname()[1]  # the real port when 0 was asked
        host = f"[{address.host}]" if ":" in address.host else address.host
        self.base_url = f"http://{host}:{port}/"
        self.url = f"{self.base_url}?{TOKEN_PARAM}={self.secret}"
        return self.url

    async def stop(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    # ------------------------------------------------------------------ plumbing
    @web.middleware
    async def _headers(self, request: web.Request, handler):
        try:
            resp = await handler(request)
        except web.HTTPException as e:
            e.headers.update(SECURITY_HEADERS)
            raise
        resp.headers.update(SECURITY_HEADERS)
        return resp

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        self.access.check(request)
        return await handler(request)

    @web.middleware
    async def _errors(self, request: web.Request, handler):
        try:
            return await handler(request)
        except (web.HTTPException, RequestRefused):
            raise
        except controls.NeedsConfirmation as e:
            return web.json_response({"error": str(e), "needs_confirmation": True}, status=409)
        except controls.Conflict as e:
            return web.json_response({"error": str(e)}, status=409)
        except UnknownUAV as e:
            return web.json_response({"error": str(e)}, status=404)
        except ValidationError as e:
            return web.json_response(
                {"error": str(e), "problems": [p.__dict__ for p in e.problems]}, status=400
            )
        except CouavError as e:
            return web.json_response(
                {"error": str(e)}, status=504 if "did not answer" in str(e) else 400
            )
        except Exception:
            log.exception("request %s %s failed", request.method, request.path)
            return web.json_response(
                {"error": "internal error (see the monitor's log)"}, status=500
            )

    @staticmethod
    async def _body(request: web.Request) -> dict:
        try:
            body = json.loads(await request.text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValidationError("request body is not JSON") from None
        if not isinstance(body, dict):
            raise ValidationError("request body must be a JSON object")
        return body

    # ------------------------------------------------------------------ page
    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(
            text=(_static_dir() / "index.html").read_text("utf-8"),
            content_type="text/html",
            headers={"Cache-Control": "no-cache"},
        )

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        types = {
            ".js": "application/javascript",
            ".css": "text/css",
            ".html": "text/html",
            ".svg": "image/svg+xml",
        }
        ext = name[name.rfind(".") :] if "." in name else ""
        if "/" in name or ".." in name or ext not in types:
            raise web.HTTPNotFound()
        f = _static_dir() / name
        if not f.is_file():
            raise web.HTTPNotFound()
        return web.Response(
            text=f.read_text("utf-8"),
            content_type=types[ext],
            headers={"Cache-Control": "no-cache"},
        )

    async def _tile(self, request: web.Request) -> web.Response:
        z, x, y = (int(request.match_info[k]) for k in ("z", "x", "y"))
        if self.tiles.store is None:
            return web.json_response(
                {"error": "this monitor has no local tiles: start it with --tiles DIR|FILE"},
                status=404,
            )
        data = await asyncio.get_running_loop().run_in_executor(None, self.tiles.get, z, x, y)
        if data is None:
            raise web.HTTPNotFound()
        return web.Response(
            body=data,
            content_type=content_type(data),
            headers={"Cache-Control": "max-age=86400"},
        )

    async def _state(self, request: web.Request) -> web.Response:
        return web.Response(body=_dumps(self.state.to_json()), content_type="application/json")

    def _shared_view(self) -> dict:
        """The live view, built at most once per stream period however many pages watch."""
        now = time.monotonic()
        if self._view is None or now - self._view[0] >= STREAM_PERIOD_S * 0.8:
            self._view = (now, self.state.stream_view())
        return self._view[1]

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={
                "Content-Type": "text/event-stream",
                "Cache-Control": "no-cache",
                **SECURITY_HEADERS,
            }
        )
        await resp.prepare(request)
        held: dict = {}  # what this page holds
        cursors: dict = {}
        first, quiet = True, 0.0
        try:
            while True:
                view = self._shared_view()
                frame: dict[str, Any] = {"full": True} if first else {}
                patch = merge_patch(held, view)
                if patch:
                    frame["patch"] = patch
                added = self.state.appended(cursors)
                if added:
                    frame["append"] = added
                held, first = view, False
                if frame:
                    await resp.write(b"data: " + _dumps(frame) + b"\n\n")
                    quiet = 0.0
                elif (quiet := quiet + STREAM_PERIOD_S) >= KEEPALIVE_S:
                    await resp.write(b": keep-alive\n\n")
                    quiet = 0.0
                await asyncio.sleep(STREAM_PERIOD_S)
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        return resp

    # ------------------------------------------------------------------ controls
    async def _command(self, request: web.Request) -> web.Response:
        control = controls.parse_uav_control(await self._body(request))
        sent = controls.send_uav_control(self.feed, self.state, control)
        acks = await controls.wait_acks(self.state, sent, control.timeout_s)
        return web.json_response({"sent": [s.__dict__ for s in sent], "acks": acks})

    async def _task_control(self, request: web.Request) -> web.Response:
        control = controls.parse_task_control(await self._body(request))
        sent = controls.send_task_control(self.feed, self.state, control)
        acks = await controls.wait_acks(self.state, sent, control.timeout_s)
        return web.json_response({"sent": [s.__dict__ for s in sent], "acks": acks})

    def _checked(self, body: Mapping, allowed: tuple[str, ...]) -> tuple[str, Any, list]:
        problems = [
            Problem(str(k)[:40], f"unknown field (known: {', '.join(allowed)})")
            for k in body
            if k not in allowed
        ]
        name, text = body.get("name", "task.json"), body.get("text")
        if not isinstance(name, str) or len(name) > 200:
            problems.append(Problem("name", "must be a file name (a string)"))
        if not isinstance(text, str):
            problems.append(Problem("text", "must be the file's content (a string)"))
        if problems:
            raise ValidationError(problems)
        task, problems = controls.check_task_text(text, name)
        self.state.set_task_errors(name, [p.__dict__ for p in problems], not problems)
        if problems:
            self.state.log(
                "monitor",
                "warning",
                "task",
                f"{name}: {len(problems)} problem(s); nothing was sent",
            )
        return name, task, problems

    async def _task_validate(self, request: web.Request) -> web.Response:
        name, task, problems = self._checked(await self._body(request), ("name", "text"))
        return web.json_response(
            {
                "ok": not problems,
                "file": name,
                "problems": [p.__dict__ for p in problems],
                "uavs": task.uavs if task is not None else [],
            }
        )

    async def _task_start(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        confirm = body.get("confirm", False)
        if not isinstance(confirm, bool):
            raise ValidationError(f"must be true or false, got {confirm!r}"[:100], path="confirm")
        name, task, problems = self._checked(body, ("name", "text", "confirm"))
        if problems:
            return web.json_response(
                {
                    "ok": False,
                    "file": name,
                    "problems": [p.__dict__ for p in problems],
                    "error": f"{len(problems)} problem(s) in {name}: nothing was sent",
                },
                status=400,
            )
        if not confirm:
            raise controls.NeedsConfirmation("starting a task moves UAVs: confirm it first")
        if self.task_starter is None:
            raise CouavError(
                "this monitor cannot start tasks (couav.swarm's Fleet is not available)"
            )
        task_id = await self.task_starter(task)
        self.state.log("monitor", "info", "task", f"started {name} as task {task_id}")
        return web.json_response({"ok": True, "task": task_id})

    async def _gui_event(self, request: web.Request) -> web.Response:
        app = request.match_info["app"]
        spec = self.state.gui.get(app)
        if spec is None:
            raise web.HTTPNotFound(
                text=json.dumps({"error": f"no application {app!r}"}),
                content_type="application/json",
            )
        body = await self._body(request)
        problems = [
            Problem(str(k)[:40], "unknown field (known: widget, value, values)")
            for k in body
            if k not in ("widget", "value", "values")
        ]
        w = widget(spec, body.get("widget", ""))
        if w is None:
            problems.append(Problem("widget", f"{app} has no widget {body.get('widget')!r}"[:200]))
        values = body.get("values", {})
        if not isinstance(values, dict):
            problems.append(Problem("values", "must be an object"))
        if problems:
            raise ValidationError(problems)
        values = coerce_values(spec, values)
        value = body.get("value")
        if value is not None and w["type"] != "button":
            value = coerce_values(spec, {w["id"]: value}).get(w["id"])
        event = GuiEvent(
            app=app,
            widget=w["id"],
            kind="click" if w["type"] == "button" else "change",
            value=None if w["type"] == "button" else value,
            values=values,
            t=time.time(),
        )
        reply = await asyncio.get_running_loop().run_in_executor(None, self.feed.gui_event, event)
        if not reply.ok:
            self.state.log(app, "warning", "gui", f"{w['id']}: {reply.message or 'failed'}"[:500])
        return web.json_response({"ok": reply.ok, "message": reply.message})

    async def _settings(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        unknown = [k for k in body if k != "tiles_url"]
        if unknown:
            raise ValidationError("unknown field (known: tiles_url)", path=str(unknown[0])[:40])
        url = body.get("tiles_url")
        if url is not None and url != LOCAL_URL:
            check_online(url, "tiles_url")
        if url == LOCAL_URL and self.tiles.store is None:
            raise ValidationError("this monitor has no local tiles (--tiles)", path="tiles_url")
        self.state.tiles_url = url or None
        return web.json_response({"tiles_url": self.state.tiles_url})
