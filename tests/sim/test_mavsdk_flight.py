"""Real MAVSDK (native 4.x) flies ``couav sim`` vehicles the way it flies PX4.

One simulator process (8 vehicles, 10x speed-up) serves the module; each test takes its own
vehicle, so the tests do not share state.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.info import InfoError
from mavsdk.asyncio.plugins.mission import MissionError, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.param import ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from couav.geo import GeoPoint, LocalFrame

from .mavsdk_harness import connect, home_frame, local_position, run, start_sim, take_off

pytestmark = pytest.mark.slow
SPEEDUP = 10.0


@pytest.fixture(scope="module")
def sim():
    with start_sim(uavs=8, speedup=SPEEDUP) as s:
        yield s


async def _land_and_disarm(v) -> None:
    await v.action.land()

    async def landed():
        return not await v.telemetry.in_air() and not await v.telemetry.armed()

    await v.until(landed, 60, what="landed and auto-disarmed")


def test_vehicle_lines_name_every_address(sim):
    lines = [ln for ln in sim.lines if ln.startswith("uav")]
    assert len(lines) == 8
    assert lines[0] == f"uav1 system_id=1 udpin://127.0.0.1:{sim.base_port + 1}"
    assert lines[7].endswith(f"udpin://127.0.0.1:{sim.base_port + 8}")


def test_telemetry_at_rest(sim):
    async def body():
        async with connect(sim.url(1)) as v:
            assert await v.system.get_system_id() == 1
            pos = await v.telemetry.position()
            # PX4 SITL's default home; vehicle 1 is at the corner of the 3x3 grid, 5 m spacing.
            frame = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))
            e, n, u = frame.to_enu(pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
            assert math.hypot(e - (-5.0), n - (-5.0)) < 6.0  # within GPS bias of its start point
            assert abs(pos.relative_altitude_m) < 3.0
            bat = await v.telemetry.battery()
            assert 99.0 <= bat.remaining_percent <= 100.0
            assert 12.0 < bat.voltage_v < 12.8  # a full 3S pack at rest
            assert await v.telemetry.flight_mode() == FlightMode.HOLD
            assert await v.telemetry.armed() is False
            assert await v.telemetry.in_air() is False
            assert await v.telemetry.landed_state() == LandedState.ON_GROUND
            gps = await v.telemetry.gps_info()
            assert gps.num_satellites >= 8
            version = await v.info.get_version()
            assert (version.flight_sw_major, version.flight_sw_minor) == (1, 15)
            factors = []

            async def measured():
                # MAVSDK estimates it from vehicle timestamps against its wall clock
                try:
                    factors.append(await v.info.get_speed_factor())
                except InfoError:
                    return False
                return math.isfinite(factors[-1])

            await v.until(measured, 10, every=0.2, what="MAVSDK's speed-factor estimate")
            time.sleep(1.5)  # let its running estimate settle
            factors.append(await v.info.get_speed_factor())
            assert SPEEDUP * 0.3 < factors[-1] < SPEEDUP * 1.3, factors[
                -1
            ]  # slower only if the machine is loaded

    run(body())


def test_commands_the_vehicle_must_refuse(sim):
    async def body():
        async with connect(sim.url(2)) as v:
            with pytest.raises(ActionError) as e:
                await v.action.takeoff()  # disarmed
            assert e.value.result == ActionResult.COMMAND_DENIED
            with pytest.raises(ActionError) as e:
                await v.action.goto_location(47.3978, 8.5456, 500.0, 0.0)  # on the ground
            assert e.value.result == ActionResult.COMMAND_DENIED
            with pytest.raises(ActionError) as e:
                await v.action.do_orbit(10.0, 2.0, 0, 47.3978, 8.5456, 500.0)  # not simulated
            assert e.value.result == ActionResult.UNSUPPORTED
            with pytest.raises(MissionError):
                await v.mission.start_mission()  # no mission uploaded
            await take_off(v, 3.0)
            with pytest.raises(ActionError) as e:
                await v.action.disarm()  # in the air
            assert e.value.result == ActionResult.COMMAND_DENIED
            assert await v.telemetry.armed() is True
            await _land_and_disarm(v)

    run(body())


def test_takeoff_goto_hold_land(sim):
    async def body():
        async with connect(sim.url(3)) as v:
            await take_off(v, 5.0)
            assert await v.telemetry.in_air() is True
            frame = await home_frame(v)
            start = await local_position(v, frame)
            goal = start + np.array([12.0, 8.0, 3.0])
            lat, lon, alt = frame.to_geodetic(*goal)
            await v.action.goto_location(float(lat), float(lon), float(alt), 0.0)
            assert await v.telemetry.flight_mode() == FlightMode.HOLD  # PX4 repositions in Hold

            async def arrived():
                vel = await v.telemetry.velocity_ned()
                slow = math.hypot(vel.north_m_s, vel.east_m_s, vel.down_m_s) < 0.3
                return slow and np.linalg.norm(await local_position(v, frame) - goal) < 1.0

            await v.until(arrived, 60, what="arrival at the go-to point")
            await v.action.hold()
            p1 = await local_position(v, frame)
            time.sleep(0.5)  # 5 s of vehicle time
            p2 = await local_position(v, frame)
            assert np.linalg.norm(p2 - p1) < 1.0  # holds its position (within GPS noise)
            await _land_and_disarm(v)
            assert (
                np.linalg.norm((await local_position(v, frame))[:2] - goal[:2]) < 3.0
            )  # landed where it was
            assert await v.telemetry.flight_mode() == FlightMode.LAND

    run(body())


def test_exported_plan_upload_download_run_then_return(sim):
    """A ``couav plan`` QGroundControl file, read by MAVSDK's own QGC importer, flies here."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    from couav.plan import PlanningProblem, plan
    from couav.plan.export import qgc_plan

    async def body():
        async with connect(sim.url(4)) as v:
            await v.param.set_param_float("RTL_RETURN_ALT", 12.0)
            await v.param.set_param_float("RTL_DESCEND_ALT", 6.0)
            await v.action.arm()
            frame = await home_frame(v)  # home is set at arming; the plan is laid out from it
            problem = PlanningProblem([[30.0, 0.0], [30.0, 30.0], [0.0, 30.0]], 1, 50.0, speed=5.0)
            doc = qgc_plan(plan(problem, "greedy"), problem, 0, frame, altitude_m=8.0)
            raw = MissionRawAsync(v.system)
            imported = await raw.import_qgroundcontrol_mission_from_string(json.dumps(doc))
            items = imported.mission_items
            assert [it.command for it in items] == [it["command"] for it in doc["mission"]["items"]]
            await raw.upload_mission(items)
            got = await raw.download_mission()
            assert [(it.command, it.frame, it.x, it.y) for it in got] == [
                (it.command, it.frame, it.x, it.y) for it in items
            ]
            wps = [
                np.array(frame.to_enu(it.x * 1e-7, it.y * 1e-7, frame.origin.alt)[:2], float)
                for it in items
                if it.command == 16
            ]
            await raw.start_mission()
            track, peak, speeds = [], 0.0, []

            async def home_and_disarmed():
                nonlocal peak
                track.append((await local_position(v, frame))[:2])
                peak = max(peak, (await v.telemetry.position()).relative_altitude_m)
                vel = await v.telemetry.velocity_ned()
                speeds.append(math.hypot(vel.north_m_s, vel.east_m_s))
                return not await v.telemetry.armed()

            await v.until(home_and_disarmed, 120, what="mission, RTL landing and disarm")
            # through every waypoint, in order (MAVSDK's raw mission progress is not relied on: it
            # is not always updated)
            track, after = np.array(track), 0
            for w in wps:  # each waypoint passed within 3 m, after the one before
                gaps = np.linalg.norm(track[after:] - w, axis=1)
                assert gaps.min() < 3.0, (w, gaps.min())
                after += int(np.argmin(gaps))
            assert peak > 11.0  # the mission's RTL item climbed to RTL_RETURN_ALT
            assert max(speeds) > 4.0  # the plan's speed, not 1 m/s
            assert len(wps) >= 3
            # landed at home, where the route began; the estimate's GPS bias wanders on the ground
            assert np.linalg.norm((await local_position(v, frame))[:2]) < 4.0

    run(body())


def test_parameters_get_set_and_integer_encoding(sim):
    async def body():
        async with connect(sim.url(5)) as v:
            assert await v.param.get_param_int("NAV_DLL_ACT") == 0
            await v.param.set_param_int("NAV_DLL_ACT", 2)
            assert await v.param.get_param_int("NAV_DLL_ACT") == 2  # int32 bytes in the float field
            assert (
                await v.param.get_param_int("CAL_GYRO0_ID") == 1310988
            )  # a large int survives the encoding
            await v.param.set_param_float("MIS_TAKEOFF_ALT", 7.5)
            assert await v.param.get_param_float("MIS_TAKEOFF_ALT") == 7.5
            assert await v.action.get_takeoff_altitude() == 7.5
            await v.action.set_return_to_launch_altitude(25.0)  # MAVSDK writes RTL_RETURN_ALT
            assert await v.param.get_param_float("RTL_RETURN_ALT") == 25.0
            all_params = await v.param.get_all_params()
            names = {p.name for p in all_params.int_params} | {
                p.name for p in all_params.float_params
            }
            assert {"SIM_BAT_SOC", "SIM_GPS_FAIL", "SIM_LINK_OFF_S", "RTL_RETURN_ALT"} <= names
            with pytest.raises(ParamError) as e:
                await v.param.get_param_float("NO_SUCH_PARAM")
            assert e.value.result == ParamResult.DOES_NOT_EXIST
            with pytest.raises(ParamError):
                await v.param.set_param_float("MIS_TAKEOFF_ALT", -5.0)  # impossible: refused, kept
            assert await v.param.get_param_float("MIS_TAKEOFF_ALT") == 7.5
            with pytest.raises(ParamError):
                await v.param.set_param_float(
                    "NAV_DLL_ACT", 1.0
                )  # an INT32 parameter written as float
            assert await v.param.get_param_int("NAV_DLL_ACT") == 2

    run(body())


def test_fault_injection_battery_and_gps(sim):
    async def body():
        async with connect(sim.url(6)) as v:
            await v.param.set_param_float("SIM_BAT_SOC", 0.2)

            async def soc_20():
                return abs((await v.telemetry.battery()).remaining_percent - 20.0) <= 1.0

            await v.until(soc_20, 20, what="battery at 20 %")
            await v.param.set_param_float("SIM_BAT_SOC", 0.05)
            await v.until(lambda: _not_armable(v), 20, what="not armable on a critical battery")
            with pytest.raises(ActionError) as e:
                await v.action.arm()
            assert e.value.result == ActionResult.COMMAND_DENIED
            await v.param.set_param_float("SIM_BAT_SOC", 0.9)
            await v.param.set_param_int("SIM_GPS_FAIL", 1)

            async def gps_lost():
                return not (await v.telemetry.health()).is_global_position_ok

            await v.until(gps_lost, 20, what="global position reported lost")
            with pytest.raises(ActionError):
                await v.action.arm()
            await v.param.set_param_int("SIM_GPS_FAIL", 0)
            await v.until(lambda: _armable(v), 20, what="armable again")
            await v.action.arm()
            await v.action.disarm()

    run(body())


async def _mode_is(v, mode) -> bool:
    return await v.telemetry.flight_mode() == mode


async def _armable(v) -> bool:
    return (await v.telemetry.health()).is_armable


async def _not_armable(v) -> bool:
    return not (await v.telemetry.health()).is_armable


def test_geofence_upload_and_breach_holds(sim):
    async def body():
        async with connect(sim.url(7)) as v:
            frame = await home_frame(v)
            await v.param.set_param_int("GF_ACTION", 2)  # hold on breach
            corners = [(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)]
            pts = []
            for e, n in corners:
                lat, lon, _ = frame.to_geodetic(e, n, 0.0)
                pts.append(Point(float(lat), float(lon)))
            await v.geofence.upload_geofence(GeofenceData([Polygon(pts, FenceType.INCLUSION)], []))
            await take_off(v, 4.0)
            lat, lon, alt = frame.to_geodetic(60.0, 0.0, 4.0)
            await v.action.goto_location(float(lat), float(lon), float(alt), 0.0)

            async def stopped_at_fence():
                p = await local_position(v, frame)
                vel = await v.telemetry.velocity_ned()
                return p[0] > 19.0 and math.hypot(vel.north_m_s, vel.east_m_s) < 0.3

            await v.until(stopped_at_fence, 60, what="hold after the geofence breach")
            assert (await local_position(v, frame))[
                0
            ] < 30.0  # braked near the fence, far short of 60 m
            await v.geofence.clear_geofence()
            await _land_and_disarm(v)

    run(body())


def test_link_drop_is_seen_by_mavsdk_and_recovers(sim):
    async def body():
        async with connect(sim.url(8)) as v:
            states = []

            async def watch():
                async for c in v.system.is_connected_state():
                    states.append(c)

            import asyncio

            task = asyncio.create_task(watch())
            try:
                await take_off(v, 3.0)
                await v.param.set_param_float("SIM_LINK_OFF_S", 50.0)  # 5 s of wall time at 10x

                async def lost():
                    return not await v.system.is_connected()

                await v.until(
                    lost, 6, what="MAVSDK noticing the dropped link (3 s heartbeat timeout)"
                )

                async def back():
                    return await v.system.is_connected()

                await v.until(back, 30, what="the link coming back")
                assert False in states and states[-1] is True
                assert (
                    await v.param.get_param_float("SIM_LINK_OFF_S") == 0.0
                )  # reset when the link returns
                assert await v.telemetry.in_air() is True  # it kept flying (NAV_DLL_ACT 0)
                await _land_and_disarm(v)
            finally:
                task.cancel()

    run(body())


def test_mission_pause_resume_set_current_and_land_item(sim):
    async def body():
        async with connect(sim.url(2)) as v:  # vehicle 2 ended landed and disarmed
            frame = await home_frame(v)
            pts = [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)]
            items = []
            for k, (e, n) in enumerate(pts):
                lat, lon, _ = frame.to_geodetic(e, n, 0.0)
                action = (
                    MissionItem.VehicleAction.LAND
                    if k == len(pts) - 1
                    else MissionItem.VehicleAction.NONE
                )
                items.append(
                    MissionItem(
                        float(lat),
                        float(lon),
                        6.0,
                        5.0,
                        True,
                        acceptance_radius_m=1.5,
                        vehicle_action=action,
                    )
                )
            await v.mission.upload_mission(MissionPlan(items))
            await v.action.arm()
            await v.mission.start_mission()

            async def at_item(k):
                return (await v.mission.mission_progress()).current >= k

            await v.until(lambda: at_item(1), 45, what="first waypoint passed")
            await v.mission.pause_mission()
            await v.until(lambda: _mode_is(v, FlightMode.HOLD), 5, what="Hold on pause")
            await v.mission.set_current_mission_item(3)
            await v.mission.start_mission()
            await v.until(lambda: at_item(3), 10, what="jump to the last item")

            async def landed_finished():
                state.update(
                    finished=await v.mission.is_mission_finished(),
                    in_air=await v.telemetry.in_air(),
                    mode=await v.telemetry.flight_mode(),
                    progress=str(await v.mission.mission_progress()),
                    alt=(await v.telemetry.position()).relative_altitude_m,
                    armed=await v.telemetry.armed(),
                )
                return state["finished"] and not state["in_air"]

            state = {}
            try:
                await v.until(landed_finished, 90, what="mission ending with its landing")
            except AssertionError:
                raise AssertionError(f"mission did not end with its landing: {state}") from None
            assert (
                np.linalg.norm((await local_position(v, frame))[:2]) < 4.0
            )  # the landing item is at home

    run(body())


def test_offboard_position_and_velocity_setpoints(sim):
    from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw, VelocityNedYaw

    async def body():
        async with connect(sim.url(3)) as v:  # vehicle 3 ended landed and disarmed
            await take_off(v, 4.0)
            with pytest.raises(OffboardError):
                await v.offboard.start()  # no setpoint yet: PX4 refuses
            ned = await v.telemetry.position_velocity_ned()
            n0, e0 = ned.position.north_m, ned.position.east_m
            await v.offboard.set_position_ned(PositionNedYaw(n0 + 8.0, e0 - 6.0, -6.0, 0.0))
            await v.offboard.start()
            await v.until(lambda: _mode_is(v, FlightMode.OFFBOARD), 5, what="Offboard mode")

            async def at_setpoint():
                p = (await v.telemetry.position_velocity_ned()).position
                return (
                    math.hypot(p.north_m - n0 - 8.0, p.east_m - e0 + 6.0) < 0.7
                    and abs(p.down_m + 6.0) < 0.5
                )

            await v.until(at_setpoint, 60, what="the offboard position setpoint")
            await v.offboard.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 0.0))  # 2 m/s east

            async def moving_east():
                vel = await v.telemetry.velocity_ned()
                return abs(vel.east_m_s - 2.0) < 0.25 and abs(vel.north_m_s) < 0.25

            await v.until(moving_east, 30, what="2 m/s east under a velocity setpoint")
            await v.offboard.stop()  # MAVSDK switches to Hold
            await v.until(lambda: _mode_is(v, FlightMode.HOLD), 5, what="Hold after offboard")
            await _land_and_disarm(v)

    run(body())
