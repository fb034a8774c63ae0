"""Speed-up and lifecycle: MAVSDK stays connected at 1x and 20x; SIGTERM closes valid records."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from couav.records import read_record

from .mavsdk_harness import connect, run, start_sim, take_off

pytestmark = pytest.mark.slow


async def _stays_connected(v, wall_s: float) -> None:
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        assert await v.system.is_connected(), "MAVSDK lost the vehicle"
        await asyncio.sleep(0.25)


# real time is make test-extended's (11 s of make test's 20 min): 20x is the harder case
@pytest.mark.parametrize("speedup", [pytest.param(1.0, marks=pytest.mark.extended), 20.0])
def test_mavsdk_stays_connected_and_flies(speedup):
    with start_sim(uavs=1, speedup=speedup) as sim:

        async def body():
            async with connect(sim.url(1)) as v:
                await take_off(v, 2.0, 15 if speedup == 1 else 5)
                # MAVSDK's heartbeat timeout is 3 s of wall time: outlive it by far.
                await _stays_connected(v, 4.5)
                t0 = (await v.telemetry.position()).relative_altitude_m
                assert abs(t0 - 2.0) < 0.7

        run(body())


def test_sigterm_stops_cleanly_and_closes_records(tmp_path):
    with start_sim(uavs=2, speedup=10.0, extra=["--record", str(tmp_path)]) as sim:

        async def body():
            async with connect(sim.url(1)) as v:
                await take_off(v, 4.0, 10, in_hold=False)

        run(body())
        assert sim.stop() == 0
    measured = read_record(tmp_path / "uav1.csv")  # GPS, like a field log
    true = read_record(tmp_path / "uav1.truth.csv")
    other = read_record(tmp_path / "uav2.truth.csv")
    assert len(true) > 20 and len(measured) > 20 and len(other) > 20
    assert (
        true.meta.uav_type == "quad-3s"
        and true.meta.source == "sim"
        and true.meta.battery.cells == 3
    )
    assert true.frame == measured.frame == "local"
    assert measured.meta.extra["position"] == "gps" and true.meta.extra["position"] == "true"
    z = true.local_position()[:, 2]
    assert (
        z.max() > 3.5 and z[0] == 0.0
    )  # true altitude: from the ground to above the takeoff height
    assert set(true["mode"]) >= {"Hold", "Takeoff"}
    assert true["armed"].max() == 1.0 and other["armed"].max() == 0.0
    # Measured and true tracks are the same flight, apart by the GPS error.
    m = measured.local_position()
    tm = np.interp(measured.t, true.t, z)
    assert "airspeed" in true and "wind_x" in true
    assert np.median(np.abs(m[:, 2] - tm)) < 5.0
