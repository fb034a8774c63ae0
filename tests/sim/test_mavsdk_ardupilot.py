"""Real MAVSDK (4.x native) against ``couav sim --autopilot ardupilot`` booted from the field log's
parameter file: MAVSDK takes it for ArduCopter and its Action, Telemetry, Param and MissionRaw
plugins work with ArduPilot's semantics (modes, typed parameters, mission item 0 as home)."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.param import ParamError
from mavsdk.plugins.telemetry import FlightMode

from .mavsdk_harness import REPO, connect, home_frame, local_position, run, start_sim

pytestmark = pytest.mark.slow
FIELD_PARAMS = REPO.parent / "shared" / "data" / "couav-field" / "d2p5_CID1_SPD4.param"


@pytest.fixture(scope="module")
def sim():
    with start_sim(
        1, speedup=10.0, extra=["--autopilot", "ardupilot", "--params", str(FIELD_PARAMS)]
    ) as s:
        yield s


def test_the_field_param_file_boots_an_arducopter(sim):
    assert any(
        line.startswith("parameters: 508 from") and "FS_BATT_ENABLE read as BATT_FS_LOW_ACT" in line
        for line in sim.lines
    ), sim.lines

    async def go():
        async with connect(sim.url(1)) as v:
            ver = await v.info.get_version()
            assert (ver.flight_sw_major, ver.flight_sw_minor) == (4, 0)
            assert await v.telemetry.flight_mode() == FlightMode.STABILIZED  # ArduCopter boots so
            assert await v.param.get_param_float("WPNAV_SPEED") == 400.0  # the log's, cm/s
            assert await v.param.get_param_int("RTL_ALT") == 1500  # an INT16, cm
            with pytest.raises(ParamError) as e:  # typed, as ArduPilot reports them
                await v.param.get_param_float("RTL_ALT")
            assert "WRONG_TYPE" in str(e.value)
            await v.param.set_param_int("RTL_ALT", 1200)
            await v.param.set_param_float("WPNAV_SPEED", 450.0)
            assert await v.param.get_param_int("RTL_ALT") == 1200
            assert await v.param.get_param_float("WPNAV_SPEED") == 450.0
            t0 = time.monotonic()
            with pytest.raises(ParamError) as e:  # 3.x's name: gone on 4.0, and no answer at all
                await v.param.get_param_int("FS_BATT_ENABLE")
            assert "TIMEOUT" in str(e.value) and time.monotonic() - t0 > 1.0
            assert await v.param.get_param_int("BATT_FS_LOW_ACT") == 2  # what it was read as

    run(go())


def test_mavsdk_flies_it_with_arducopters_rules(sim):
    async def go():
        async with connect(sim.url(1)) as v:
            raw, direct = MissionRawAsync(v.system), MavlinkDirectAsync(v.system)
            frame = await home_frame(v)
            await v.action.arm()
            await v.action.set_takeoff_altitude(8.0)
            await v.action.takeoff()  # MAVSDK switches ArduPilot to GUIDED first

            async def up():
                return (await v.telemetry.position()).relative_altitude_m > 7.5

            await v.until(up, 30, what="the take-off to 8 m")
            assert await v.telemetry.flight_mode() == FlightMode.OFFBOARD  # GUIDED, as MAVSDK says
            here = await v.telemetry.position()
            with pytest.raises(ActionError) as e:  # DO_REPOSITION came with ArduCopter 4.1
                await v.action.goto_location(
                    here.latitude_deg + 1e-4, here.longitude_deg, here.absolute_altitude_m, 0.0
                )
            assert e.value.result == ActionResult.UNSUPPORTED
            await v.action.hold()  # MAVSDK 4's Hold is ArduCopter's BRAKE (LOITER before)
            await v.until(lambda: _mode_is(v, FlightMode.HOLD), 10, what="BRAKE (MAVSDK's Hold)")
            # a mission through MissionRaw: item 0 is home, never flown
            lat, lon, _ = frame.to_geodetic(0.0, 30.0, 0.0)

            def item(seq, lat_, lon_, alt, cmd=16):
                return RawItem(
                    seq, 3, cmd, 1 if seq == 0 else 0, 1, 0, 0, 0, float("nan"),
                    int(lat_ * 1e7), int(lon_ * 1e7), alt, 0,
                )  # fmt: skip

            far_lat, far_lon, _ = frame.to_geodetic(800.0, 800.0, 0.0)
            await raw.upload_mission(
                [item(0, far_lat, far_lon, 0.0), item(1, lat, lon, 8.0), item(2, lat, lon, 12.0)]
            )
            got = await raw.download_mission()
            home = await v.telemetry.home()
            assert abs(got[0].x * 1e-7 - home.latitude_deg) < 1e-6  # item 0 comes back as home
            assert [it.seq for it in got] == [0, 1, 2]
            reached = []

            async def watch():
                async for m in direct.subscribe_message("MISSION_ITEM_REACHED"):
                    reached.append(json.loads(m.fields_json)["seq"])

            watcher = asyncio.create_task(watch())
            await raw.start_mission()  # MAVSDK's Mission mode is AUTO
            await v.until(lambda: _mode_is(v, FlightMode.MISSION), 10, what="AUTO")
            await v.until(lambda: _reached_both(reached), 60, what="items 1 and 2 reached")
            pos = await local_position(v, frame)  # reached: within WPNAV_RADIUS (2 m, in 3-D)
            assert np.linalg.norm(pos - [0.0, 30.0, 12.0]) < 2.3, pos
            watcher.cancel()
            result = await direct.send_command(
                MavlinkMessage(
                    "COMMAND_LONG", 245, 190, 1, 1,
                    json.dumps({"target_system": 1, "target_component": 1, "command": 22,
                                "param7": 10.0}),
                )
            )  # fmt: skip
            assert json.loads(result.fields_json)["result"] == 4  # NAV_TAKEOFF in AUTO: FAILED
            await v.action.return_to_launch()

            async def down():
                return not await v.telemetry.armed()

            await v.until(down, 90, what="RTL to land and disarm")
            assert await v.telemetry.flight_mode() == FlightMode.RETURN_TO_LAUNCH

    run(go())


async def _mode_is(v, mode) -> bool:
    return await v.telemetry.flight_mode() == mode


async def _reached_both(reached) -> bool:
    return 1 in reached and 2 in reached
