"""The monitor's HTTP side (aiohttp): the page, its live feed and its controls.

- ``GET /`` and ``/static/...``: the page; every asset ships in the package.
- ``GET /api/state``: the whole view as JSON (what the page shows).
- ``GET /api/stream``: the same, pushed as Server-Sent Events a few times a second.
- ``POST /api/command``: ``{"uav": ID|"all", "kind": "hold"|"land"|"rtl", "confirm": true}``.
- ``POST /api/task/validate``, ``/api/task/start``: ``{"name": FILE, "text": CONTENT}``.
- ``POST /api/task/control``: ``{"task": ID, "kind": "pause"|"resume"|"abort", "confirm": true}``.
- ``POST /api/gui/<app>/event``: an operator action on an application's widget.
- ``POST /api/settings``: ``{"tiles_url": URL|null}``.

Errors are JSON ``{"error": ..., "problems": [...]}`` with 400 (bad input), 404,
409 (needs confirmation) or 504 (no answer); the server keeps running.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
from collections.abc import Awaitable, Callable
from importlib import resources
from typing import Any

from aiohttp import web

from couav.errors import CouavError, UnknownUAV, ValidationError
from couav.monitor import controls
from couav.monitor.address import HttpAddress
from couav.monitor.feed import MonitorFeed
from couav.monitor.gui_spec import coerce_values, widget
from couav.monitor.state import MonitorState
from couav.transport.messages import GuiEvent

log = logging.getLogger("couav.monitor.server")

STREAM_PERIOD_S = 0.25
TILES_URL = re.compile(r"^(https?://[^\s\"'<>]+|/[^\s\"'<>]*)$")
TaskStarter = Callable[[Any], Awaitable[str]]


def _static_dir():
    return resources.files("couav.monitor") / "static"


class MonitorServer:
    """The aiohttp application around one :class:`MonitorState` and its :class:`MonitorFeed`."""

    def __init__(
        self, state: MonitorState, feed: MonitorFeed, task_starter: TaskStarter | None = None
    ) -> None:
        self.state, self.feed = state, feed
        self.task_starter = task_starter
        self.app = web.Application(client_max_size=4 * 1024 * 1024, middlewares=[self._errors])
        r = self.app.router
        r.add_get("/", self._index)
        r.add_get("/static/{name}", self._static)
        r.add_get("/api/state", self._state)
        r.add_get("/api/stream", self._stream)
        r.add_post("/api/command", self._command)
        r.add_post("/api/task/validate", self._task_validate)
        r.add_post("/api/task/start", self._task_start)
        r.add_post("/api/task/control", self._task_control)
        r.add_post("/api/gui/{app}/event", self._gui_event)
        r.add_post("/api/settings", self._settings)
        self._runner: web.AppRunner | None = None
        self._snap: tuple[float, bytes] | None = None
        self.url = ""

    # ------------------------------------------------------------------ lifecycle
    async def start(self, address: HttpAddress) -> str:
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
        self.url = f"http://{address.host}:{port}/"
        return self.url

    async def stop(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    # ------------------------------------------------------------------ plumbing
    @web.middleware
    async def _errors(self, request: web.Request, handler):
        try:
            return await handler(request)
        except web.HTTPException:
            raise
        except controls.NeedsConfirmation as e:
            return web.json_response({"error": str(e), "needs_confirmation": True}, status=409)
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
            body = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValidationError("request body is not JSON") from None
        if not isinstance(body, dict):
            raise ValidationError("request body must be a JSON object")
        return body

    # ------------------------------------------------------------------ page
    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(
            text=(_static_dir() / "index.html").read_text("utf-8"), content_type="text/html"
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

    def _snapshot(self) -> bytes:
        """The view as JSON, computed at most once per stream period however many pages watch."""
        now = time.monotonic()
        if self._snap is None or now - self._snap[0] >= STREAM_PERIOD_S * 0.8:
            self._snap = (
                now,
                json.dumps(self.state.to_json(), separators=(",", ":")).encode("utf-8"),
            )
        return self._snap[1]

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.state.to_json())

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache"}
        )
        await resp.prepare(request)
        try:
            while True:
                await resp.write(b"data: " + self._snapshot() + b"\n\n")
                await asyncio.sleep(STREAM_PERIOD_S)
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        return resp

    # ------------------------------------------------------------------ controls
    async def _command(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        kind, target = body.get("kind"), body.get("uav")
        if kind not in controls.UAV_COMMANDS:
            raise ValidationError(
                f"kind must be one of {', '.join(controls.UAV_COMMANDS)}, got {kind!r}", path="kind"
            )
        if not isinstance(target, str):
            raise ValidationError("uav must be a UAV id or 'all'", path="uav")
        sent = controls.send(self.feed, self.state, target, kind, body.get("confirm") is True)
        acks = await controls.wait_acks(self.state, sent, float(body.get("timeout", 3.0)))
        return web.json_response({"sent": [s.__dict__ for s in sent], "acks": acks})

    def _checked(self, body: dict) -> tuple[str, Any, list]:
        name, text = body.get("name", "task.json"), body.get("text")
        if not isinstance(name, str) or not isinstance(text, str):
            raise ValidationError("expected {name: string, text: string}")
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
        name, task, problems = self._checked(await self._body(request))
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
        name, task, problems = self._checked(body)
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
        if body.get("confirm") is not True:
            raise controls.NeedsConfirmation("starting a task moves UAVs: confirm it first")
        if self.task_starter is None:
            raise CouavError(
                "this monitor cannot start tasks (couav.swarm's Fleet is not available)"
            )
        task_id = await self.task_starter(task)
        self.state.log("monitor", "info", "task", f"started {name} as task {task_id}")
        return web.json_response({"ok": True, "task": task_id})

    async def _task_control(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        kind, task = body.get("kind"), body.get("task")
        if kind not in controls.TASK_COMMANDS:
            raise ValidationError(
                f"kind must be one of {', '.join(controls.TASK_COMMANDS)}", path="kind"
            )
        from couav.transport.keys import validate_task_id

        validate_task_id(task)
        known = self.state.task_members.get(task, set())
        if not known:
            raise ValidationError(f"no task {task!r} is known to the monitor", path="task")
        members = sorted(u for u in known if u in self.state.uavs and self.state.uavs[u].alive)
        if not members:
            raise CouavError(f"no member of task {task!r} is alive")
        if body.get("confirm") is not True:
            raise controls.NeedsConfirmation(f"{kind} changes what the UAVs do: confirm it first")
        if (
            kind == "abort"
        ):  # an agent ends its task when a hold takes over: everyone holds, the task stops
            sent = [
                controls.Sent(u, self.feed.send_command(u, "hold", {}, high=True), "hold")
                for u in members
            ]
            self.state.log(
                "monitor", "warning", "task", f"abort {task}: hold sent to {', '.join(members)}"
            )
        else:
            # pause/resume: each agent holds its task where it is / re-issues the suspended action
            sent = [
                controls.Sent(u, self.feed.send_command(u, kind, {"task": task}, high=True), kind)
                for u in members
            ]
        acks = await controls.wait_acks(self.state, sent, 3.0)
        return web.json_response({"sent": [s.__dict__ for s in sent], "acks": acks})

    async def _gui_event(self, request: web.Request) -> web.Response:
        app = request.match_info["app"]
        spec = self.state.gui.get(app)
        if spec is None:
            raise web.HTTPNotFound(
                text=json.dumps({"error": f"no application {app!r}"}),
                content_type="application/json",
            )
        body = await self._body(request)
        w = widget(spec, body.get("widget", ""))
        if w is None:
            raise ValidationError(f"{app} has no widget {body.get('widget')!r}", path="widget")
        values = body.get("values", {})
        if not isinstance(values, dict):
            raise ValidationError("values must be an object", path="values")
        values = coerce_values(spec, values)
        event = GuiEvent(
            app=app,
            widget=w["id"],
            kind="click" if w["type"] == "button" else "change",
            value=body.get("value"),
            values=values,
            t=time.time(),
        )
        reply = await asyncio.get_running_loop().run_in_executor(None, self.feed.gui_event, event)
        if not reply.ok:
            self.state.log(app, "warning", "gui", f"{w['id']}: {reply.message or 'failed'}"[:500])
        return web.json_response({"ok": reply.ok, "message": reply.message})

    async def _settings(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        url = body.get("tiles_url")
        if url is not None and (
            not isinstance(url, str)
            or not TILES_URL.match(url)
            or len(url) > 500
            or not all(k in url for k in ("{z}", "{x}", "{y}"))
        ):
            raise ValidationError(
                "tiles_url must be an http(s) URL with {z}, {x} and {y}", path="tiles_url"
            )
        self.state.tiles_url = url or None
        return web.json_response({"tiles_url": self.state.tiles_url})
