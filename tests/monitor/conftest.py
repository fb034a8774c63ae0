"""Fixtures: a real `couav monitor` process and real Zenoh publishers in other processes."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
import zlib
from pathlib import Path

import pytest

from couav.supervise import free_udp_block
from couav.transport import free_port
from couav.transport.actions import parse as parse_action

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent


class Proc:
    """A child process in its own group, with stdin to steer it and its output kept."""

    def __init__(self, argv: list[str], log: Path) -> None:
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.log = open(log, "w")
        self.p = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
            cwd=REPO,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.p.stdout:
            self.log.write(line)
            self.log.flush()
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.cond.notify_all()

    def wait_for(self, pattern: str, timeout: float = 20.0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                if self.p.poll() is not None:
                    raise AssertionError(
                        f"process exited ({self.p.returncode}); output:\n"
                        + "\n".join(self.lines[-20:])
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"no /{pattern}/ within {timeout} s; output:\n"
                        + "\n".join(self.lines[-20:])
                    )
                self.cond.wait(min(left, 0.2))

    def matching(self, pattern: str) -> list[str]:
        rx = re.compile(pattern)
        with self.cond:
            return [line for line in self.lines if rx.search(line)]

    def send(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def stop(self) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
                self.p.wait(8)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(5)
            except ProcessLookupError:
                pass
        self.log.close()


class Monitor:
    """A running monitor: ``url`` is its base, ``page_url`` what the operator opens (with the
    secret), ``token`` the secret."""

    def __init__(self, proc: Proc, page_url: str, port: int) -> None:
        parts = urllib.parse.urlsplit(page_url)
        self.proc, self.page_url, self.zenoh_port = proc, page_url, port
        self.url = f"{parts.scheme}://{parts.netloc}/"
        self.token = urllib.parse.parse_qs(parts.query)["token"][0]

    def get(self, path: str) -> dict:
        with urllib.request.urlopen(self.url + path.lstrip("/"), timeout=5) as r:
            return json.loads(r.read())

    def post(self, path: str, body: dict) -> tuple[int, dict]:
        """A POST as the page sends it: JSON, with the secret."""
        return self.post_raw(
            path,
            json.dumps(body).encode(),
            {"Content-Type": "application/json", "Authorization": f"Bearer {self.token}"},
        )

    def post_raw(self, path: str, data: bytes, headers: dict) -> tuple[int, dict]:
        req = urllib.request.Request(
            self.url + path.lstrip("/"), data=data, headers=headers, method="POST"
        )
        try:
            with urllib.request.urlopen(req, timeout=45) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())

    def wait_state(self, pred, timeout: float = 15.0, what: str = "condition") -> dict:
        deadline = time.monotonic() + timeout
        state = None
        while time.monotonic() < deadline:
            state = self.get("/api/state")
            if pred(state):
                return state
            time.sleep(0.1)
        raise AssertionError(
            f"{what} not reached within {timeout} s; last state uavs: "
            f"{[(u['id'], u['lost_reason']) for u in state['uavs']] if state else None}"
        )


def has_widget(state: dict, app: str, widget_id: str) -> bool:
    """Does ``app``'s card on the monitor have ``widget_id`` yet (a card fills in as its
    application builds it)?"""
    spec = state["gui"].get(app)
    return spec is not None and any(
        w["id"] == widget_id for p in spec["panels"] for w in p["widgets"]
    )


def start_monitor(tmp: Path, *extra: str) -> Monitor:
    port = free_port()
    dep = tmp / "deploy.toml"
    dep.write_text(f'[bus]\nlisten = ["tcp/127.0.0.1:{port}"]\nrendezvous = "off"\n')
    proc = Proc(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "monitor",
            "--http",
            "127.0.0.1:0",
            "--config",
            str(dep),
            "--comm-range",
            "50",
            *extra,
        ],
        tmp / "monitor.log",
    )
    m = proc.wait_for(r"serving (http://\S+)", 30)
    return Monitor(proc, m.group(1), port)


def start_fakes(tmp: Path, port: int, uavs: str, name: str = "fakes", *extra: str) -> Proc:
    proc = Proc(
        [
            sys.executable,
            str(HERE / "fake_uavs.py"),
            "--connect",
            str(port),
            "--uavs",
            uavs,
            *extra,
        ],
        tmp / f"{name}.log",
    )
    proc.wait_for("fake uavs ready", 30)
    return proc


def start_app(tmp: Path, port: int, name: str = "testapp") -> Proc:
    proc = Proc(
        [sys.executable, str(HERE / "gui_test_app.py"), "--connect", str(port), "--name", name],
        tmp / f"app-{name}.log",
    )
    proc.wait_for("app ready", 30)
    return proc


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A monitor, two fake UAVs (uav1, uav2) and a GUI test application, each its own process."""
    tmp = tmp_path_factory.mktemp("monitor")
    procs: list[Proc] = []
    try:
        mon = start_monitor(tmp)
        procs.append(mon.proc)
        fakes = start_fakes(tmp, mon.zenoh_port, "uav1,uav2")
        procs.append(fakes)
        app = start_app(tmp, mon.zenoh_port)
        procs.append(app)
        mon.wait_state(
            lambda s: (
                {u["id"] for u in s["uavs"]} >= {"uav1", "uav2"} and has_widget(s, "testapp", "go")
            ),
            20,
            "both UAVs and the application on the monitor",
        )
        yield {"monitor": mon, "fakes": fakes, "app": app, "tmp": tmp}
    finally:
        for p in reversed(procs):
            p.stop()


def start_sim_and_agents(tmp: Path, zenoh_port: int, n: int, speedup: float = 5.0) -> list[Proc]:
    """`couav sim` with n vehicles and one `couav agent` per vehicle, on the monitor's bus."""
    peer = tmp / "peer.toml"
    peer.write_text(
        f'[bus]\nconnect = ["tcp/127.0.0.1:{zenoh_port}"]\nlisten = ["tcp/127.0.0.1:0"]\n'
        'rendezvous = "off"\n'
    )
    base = free_udp_block(n)
    procs = [
        Proc(
            [
                sys.executable,
                "-m",
                "couav.cli.main",
                "sim",
                "--uavs",
                str(n),
                "--base-port",
                str(base),
                "--speedup",
                str(speedup),
            ],
            tmp / "sim.log",
        )
    ]
    try:
        procs[0].wait_for(r"couav sim: \d+ vehicle", 30)
        for i in range(1, n + 1):
            procs.append(
                Proc(
                    [
                        sys.executable,
                        "-m",
                        "couav.cli.main",
                        "agent",
                        "--id",
                        f"uav{i}",
                        "--autopilot",
                        f"udpin://127.0.0.1:{base + i}",
                        "--config",
                        str(peer),
                    ],
                    tmp / f"agent{i}.log",
                )
            )
        for p in procs[1:]:
            p.wait_for("connected to", 40)
    except BaseException:
        for p in reversed(procs):
            p.stop()
        raise
    return procs


def send_commands(
    zenoh_port: int, commands: list[tuple[str, str, dict]], timeout: float = 20.0
) -> dict:
    """Send Commands from a test-side bus session; wait for each one's final ack. cmd_id ->
    state."""
    from couav.transport import Bus, BusConfig, keys
    from couav.transport.replay import SendSequence, sender_name
    from couav.transport.schemas import Ack, Command

    bus = Bus(BusConfig.for_test(None, [zenoh_port]))
    states: dict[str, str] = {}
    sender, seq = sender_name("test"), SendSequence()
    try:
        bus.subscribe(keys.all_acks(), Ack, lambda k, a: states.__setitem__(a.cmd_id, a.state))
        time.sleep(0.5)
        ids = []
        for i, (uav, kind, args) in enumerate(commands):
            cid = f"test.{kind}.{uav}.{i}"
            ids.append(cid)
            bus.put(
                keys.cmd(uav),
                Command(
                    cmd_id=cid,
                    action=parse_action(kind, args),
                    seq=seq.next(),
                    t=time.time(),
                    sender=sender,
                ),
            )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not all(
            states.get(c) in ("done", "rejected", "failed") for c in ids
        ):
            time.sleep(0.1)
        return {c: states.get(c, "none") for c in ids}
    finally:
        bus.close()


@pytest.fixture(scope="module")
def real_fleet(tmp_path_factory):
    """A monitor, `couav sim` with two vehicles and their agents, flying, and a GUI test
    application."""
    tmp = tmp_path_factory.mktemp("monitor-real")
    procs: list[Proc] = []
    try:
        mon = start_monitor(tmp)
        procs.append(mon.proc)
        procs += start_sim_and_agents(tmp, mon.zenoh_port, 2)
        app = start_app(tmp, mon.zenoh_port)
        procs.append(app)
        mon.wait_state(
            lambda s: (
                {u["id"] for u in s["uavs"] if not u["lost"] and u["gps_ok"]} == {"uav1", "uav2"}
                and has_widget(s, "testapp", "go")
            ),
            30,
            "both agents and the application on the monitor",
        )
        cmds = [
            (u, k, a)
            for u in ("uav1", "uav2")
            for k, a in (("arm", {}), ("takeoff", {"alt": 10.0}))
        ]
        states = send_commands(mon.zenoh_port, cmds, 40)
        assert all(s == "done" for s in states.values()), states
        # slow, long legs (100 s of vehicle time, 20 s at 5x) so the UAVs are still flying when the
        # page looks
        moves = send_commands(
            mon.zenoh_port,
            [
                ("uav1", "goby", {"north": 150.0, "east": 0.0, "speed": 1.5}),
                ("uav2", "goby", {"north": 0.0, "east": 150.0, "speed": 1.5}),
            ],
            1,
        )
        yield {"monitor": mon, "app": app, "tmp": tmp, "moves": moves}
    finally:
        for p in reversed(procs):
            p.stop()


# ---- the page in headless Chromium ---------------------------------------------------------------

CHROMIUM = os.environ.get("COUAV_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
]
ARTIFACTS = REPO / "artifacts"


@contextlib.contextmanager
def chromium(profile: Path, width: int = 1600, height: int = 950):
    """Debian's Chromium driven by Playwright with a fresh profile (Playwright's own browser is
    never downloaded); yields the browser context."""
    sync_api = pytest.importorskip("playwright.sync_api")
    if not shutil.which(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: run scripts/ensure-chromium.sh (make test does)")
    with sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": width, "height": height},
        )
        try:
            yield ctx
        finally:
            ctx.close()


def open_page(ctx, url: str):
    """A page on ``url`` that records console errors in ``page.errors``."""
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors  # type: ignore[attr-defined]
    pg.goto(url)
    return pg


def screenshot(page, name: str, selector: str | None = None) -> Path:
    """Keep what the page shows (or one element of it) as ``artifacts/<name>.png``."""
    ARTIFACTS.mkdir(exist_ok=True)
    out = ARTIFACTS / f"{name}.png"
    if selector:
        page.locator(selector).screenshot(path=str(out))
    else:
        page.screenshot(path=str(out))
    return out


def solid_png(rgb: tuple[int, int, int], size: int = 256) -> bytes:
    """A one-colour PNG (map tiles for the tests), written with zlib as the format says."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    row = b"\x00" + bytes(rgb) * size
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(row * size, 9))
        + chunk(b"IEND", b"")
    )
