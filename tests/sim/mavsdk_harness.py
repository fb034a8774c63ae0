"""Start ``couav sim`` in its own process on free UDP ports, and connect real MAVSDK to it.

Tests import the pieces they need: ``start_sim`` (a context manager that always stops the
process group it started), ``connect`` (an async context manager around one MAVSDK
instance and one vehicle), and the steps most tests share: ``take_off``, ``home_frame``,
``local_position``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.geofence import GeofenceAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from couav.geo import GeoPoint, LocalFrame
from couav.supervise import free_udp_block

REPO = Path(__file__).resolve().parents[2]


@dataclass
class SimProcess:
    proc: subprocess.Popen
    base_port: int
    uavs: int
    lines: list[str]

    def url(self, system_id: int) -> str:
        return f"udpin://127.0.0.1:{self.base_port + system_id}"

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM the process group, wait; SIGKILL if it does not stop. Returns the exit code."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        return self.proc.returncode


@contextlib.contextmanager
def start_sim(
    uavs: int = 1,
    speedup: float = 10.0,
    extra: list[str] | None = None,
    ready_timeout: float = 60.0,
):
    """``couav sim`` in a new process group; yields once it printed its vehicle lines."""
    base = free_udp_block(uavs)
    verbose = (
        ["-vv"] if os.environ.get("COUAV_SIM_DEBUG") else []
    )  # simulator debug log into its stderr file
    cmd = [
        sys.executable,
        "-m",
        "couav.cli.main",
        *verbose,
        "sim",
        "--uavs",
        str(uavs),
        "--base-port",
        str(base),
        "--speedup",
        str(speedup),
        "--seed",
        "1",
        *(extra or []),
    ]
    # stderr to a file, never an unread pipe: a full pipe would block the simulator mid-flight.
    err = tempfile.NamedTemporaryFile("w+", prefix="couav-sim-", suffix=".log", delete=False)
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=True
    )
    sim = SimProcess(proc, base, uavs, [])
    ok = False
    try:
        deadline = time.monotonic() + ready_timeout
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(
                    f"couav sim exited early ({proc.wait()}): {Path(err.name).read_text()[-2000:]}"
                )
            sim.lines.append(line.rstrip("\n"))
            if line.startswith("couav sim:"):
                break
        else:
            raise RuntimeError("couav sim did not get ready in time")
        yield sim
        ok = True
    finally:
        sim.stop()
        proc.stdout.close()
        err.close()
        if os.environ.get("COUAV_SIM_DEBUG"):
            import shutil

            shutil.copy(err.name, os.environ["COUAV_SIM_DEBUG"])
        if not ok:  # show what the simulator said, in the failing test's report
            print(
                f"--- couav sim stderr (tail) ---\n{Path(err.name).read_text()[-4000:]}",
                file=sys.stderr,
            )
        os.unlink(err.name)


@dataclass
class Vehicle:
    mavsdk: Mavsdk
    system: object
    action: ActionAsync
    telemetry: TelemetryAsync
    mission: MissionAsync
    param: ParamAsync
    info: InfoAsync
    geofence: GeofenceAsync
    offboard: OffboardAsync

    async def until(
        self, predicate, timeout: float = 20.0, every: float = 0.05, what: str = "condition"
    ):
        """Poll ``await predicate()`` until true; fail the test with ``what`` after ``timeout`` wall
        seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if await predicate():
                return
            await asyncio.sleep(every)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@contextlib.asynccontextmanager
async def connect(url: str, timeout: float = 30.0):
    """One MAVSDK instance listening on ``url``, with the plugins of its first autopilot."""
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout)
        assert system is not None, f"no autopilot on {url} within {timeout} s"
        v = Vehicle(
            mavsdk,
            system,
            ActionAsync(system),
            TelemetryAsync(system),
            MissionAsync(system),
            ParamAsync(system),
            InfoAsync(system),
            GeofenceAsync(system),
            OffboardAsync(system),
        )
        await v.until(lambda: _health_ok(v), 30.0, what="health all ok (position, home, armable)")
        yield v
    finally:
        mavsdk.destroy()


async def _health_ok(v: Vehicle) -> bool:
    h = await v.telemetry.health()
    return h.is_global_position_ok and h.is_home_position_ok and h.is_armable


async def take_off(v: Vehicle, alt: float, timeout: float = 45.0, *, in_hold: bool = True) -> None:
    """Arm and take off to ``alt`` m; returns once within 0.5 m of it and, with ``in_hold``, in
    Hold (how PX4 reports a finished take-off)."""
    await v.action.set_takeoff_altitude(alt)
    await v.action.arm()
    await v.action.takeoff()

    async def at_alt():
        p = await v.telemetry.position()
        return abs(p.relative_altitude_m - alt) < 0.5 and (
            not in_hold or await v.telemetry.flight_mode() == FlightMode.HOLD
        )

    await v.until(at_alt, timeout, what=f"hovering at {alt} m" + (" in Hold" if in_hold else ""))


async def home_frame(v: Vehicle) -> LocalFrame:
    """The local ENU frame at the vehicle's home."""
    h = await v.telemetry.home()
    return LocalFrame(GeoPoint(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m))


async def local_position(v: Vehicle, frame: LocalFrame) -> np.ndarray:
    """The vehicle's reported position in ``frame`` (east, north, up; m)."""
    p = await v.telemetry.position()
    return np.array(
        [float(c) for c in frame.to_enu(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)]
    )


def run(coro):
    return asyncio.run(coro)
