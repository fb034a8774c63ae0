"""Emergency search from the monitor's page: the operator sets the fleet and the area, the
application plans, shows the plan on the map, and flies it only when asked to.

Run beside a monitor and a fleet (for example the simulator with its agents)::

    couav monitor &                      # then open the URL it prints (with its ?token=)
    python examples/gui_search_app.py

The card "Emergency search" appears on the page. "Plan" draws random targets in the
square area around home, plans connected routes from where the UAVs stand (the live
fleet; without one, from home) with couav's best planner, and shows them on the map —
routes, targets, the area as a geofence — with a table of route lengths and predicted
energy. "Fly" asks for confirmation and hands the plan to the fleet as a task with
step synchronisation (``couav.swarm``), following it in the application's own thread.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import threading

import numpy as np

from couav.errors import CouavError
from couav.geo import GeoPoint, LocalFrame
from couav.monitor.gui_api import GuiApp
from couav.monitor.plan_view import PlanView, RouteView, route_energy
from couav.transport import bus_config_from_file

ALT_M = 15.0
LAYER_M = 2.0  # each UAV flies this much above the previous one
MARGIN_M = 4.0  # the planner keeps links this much under the range (GPS and tracking error)
VEHICLE = "quad-3s"


def live_fleet(
    bus_config, settle_s: float = 1.0
) -> tuple[list[str], GeoPoint | None, np.ndarray | None]:
    """The UAVs alive now (each with a status), the home of the first, and where they stand in its
    frame."""
    from couav.swarm.fleet import Fleet

    async def look():
        async with Fleet(bus_config, name="search-look", heartbeat_s=None) as fleet:
            await asyncio.sleep(settle_s)  # liveliness of the agents already up
            try:
                await fleet.until(
                    lambda: all(fleet.status(u) is not None for u in fleet.uavs), 3.0, "statuses"
                )
            except CouavError:
                pass  # a UAV without a status yet is left out
            return [(u, fleet.status(u)) for u in fleet.uavs]

    rows = sorted(
        (u, s) for u, s in asyncio.run(look()) if s is not None and s.home_lat is not None
    )
    if not rows:
        return [], None, None
    first = rows[0][1]
    home = GeoPoint(first.home_lat, first.home_lon, first.home_alt)
    frame = LocalFrame(home)
    starts = np.array([frame.to_enu(s.lat, s.lon, s.alt)[:2] for _, s in rows], float)
    return [u for u, _ in rows], home, starts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", metavar="FILE", help="deployment file (TOML) with a [bus] table")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO)
    bus_config = bus_config_from_file(args.config)

    from couav.plan import planners
    from couav.plan.handoff import flight_steps
    from couav.plan.problem import PlanningProblem, random_points

    try:  # imported now, not in the first callback (the flight model compiles on import)
        from couav.energy.feasibility import UAVRoute, predict_plan
    except ImportError:
        UAVRoute = predict_plan = None

    algos = planners.algorithms()
    with GuiApp("search", title="Emergency search", bus_config=bus_config) as app:
        last: dict = {}
        setup = app.panel("setup", "Search set-up")
        with app.batch():
            setup.number("uavs", "UAVs", value=4, min=1, max=12, step=1)
            setup.number("area", "Area side (m)", value=120, min=20, max=2000, step=10)
            setup.number("points", "Targets", value=30, min=1, max=500, step=1)
            setup.number("range", "Comm range (m)", value=40, min=10, max=1000, step=5)
            setup.number("speed", "Speed (m/s)", value=4, min=1, max=12, step=0.5)
            setup.number("seed", "Seed", value=1, min=0, max=10**6, step=1)
            setup.select("algo", "Planner", algos, value="best" if "best" in algos else algos[0])
            setup.label("summary", "Set the search up, then press Plan.")
            result = app.panel("result", "Plan")
            result.table(
                "routes", ["UAV", "route m", "waypoints", "predicted kJ", "left at landing"]
            )

        @setup.button("plan", "Plan", style="primary")
        def make_plan(values: dict) -> str:
            m, side, n = int(values["uavs"]), float(values["area"]), int(values["points"])
            rng, speed = float(values["range"]), float(values["speed"])
            ids, home, starts = live_fleet(bus_config)
            if ids and len(ids) < m:
                raise CouavError(f"{m} UAVs asked for, {len(ids)} alive: {', '.join(ids)}")
            if ids:
                ids, starts = ids[:m], starts[:m]
            else:  # planning ahead of the flight: from home
                ids, home, starts = [f"uav{i + 1}" for i in range(m)], None, np.zeros((m, 2))
            targets = random_points(n, side, int(values["seed"])) - side / 2  # centred on home
            problem = PlanningProblem(
                points=targets,
                n_uavs=m,
                comm_range=rng - MARGIN_M,
                speed=speed,
                starts=starts,
                return_to_depot=False,
            )
            plan = planners.plan(problem, values["algo"])
            steps = flight_steps(problem, plan.routes)
            energy = predict(ids, steps, starts, speed)
            half = (
                float(np.abs(np.vstack([targets] + [w[:, 1:] for w in steps.waypoints])).max())
                + 10.0
            )
            view = PlanView(
                name=f"search-{int(values['seed'])}",
                origin=home,
                comm_range_m=rng,
                targets=tuple((float(x), float(y)) for x, y in targets),
                geofence=((-half, -half), (half, -half), (half, half), (-half, half)),
                routes=tuple(
                    RouteView(
                        u,
                        tuple(
                            (float(x), float(y), ALT_M + j * LAYER_M)
                            for _, x, y in steps.routes[j].waypoints
                        ),
                        tuple(float(t) for t in steps.routes[j].waypoints[:, 0]),
                        energy[u][0] if energy else None,
                        *(energy[u][2] if energy else (None, None)),
                    )
                    for j, u in enumerate(ids)
                ),
            )
            last.update(
                problem=problem,
                plan=plan,
                steps=steps,
                view=view,
                ids=ids,
                home=home,
                energy=energy,
            )
            with app.batch():
                app.update(
                    "routes",
                    rows=[
                        [
                            u,
                            round(plan.routes[j].length, 1),
                            len(steps.waypoints[j]),
                            round(energy[u][0] / 1000, 1) if energy else None,
                            f"{energy[u][1]:.0f} %" if energy else None,
                        ]
                        for j, u in enumerate(ids)
                    ],
                )
                app.update(
                    "summary",
                    level="ok" if plan.verified else "warning",
                    text=f"{values['algo']}: longest route {plan.longest_route_m:.0f} m (proved "
                    "lower bound "
                    f"{plan.lower_bound_m:.0f} m), {len(steps.sync_points) - 1} synchronised "
                    "steps, "
                    f"{steps.duration_s:.0f} s; "
                    f"{'verified connected' if plan.verified else 'NOT verified'}"
                    + ("" if home else "; no live fleet: planned from home, cannot fly"),
                )
            app.show_plan(view)
            return f"planned {n} targets for {m} UAVs: longest route {plan.longest_route_m:.0f} m"

        def predict(ids, steps, starts, speed) -> dict | None:
            """Energy per UAV and battery left at landing (couav.energy), or None where
            unavailable."""
            if predict_plan is None:
                return None
            routes = [
                UAVRoute(
                    u,
                    VEHICLE,
                    [
                        [float(x - starts[j][0]), float(y - starts[j][1]), ALT_M + j * LAYER_M]
                        for _, x, y in steps.waypoints[j][1:]
                    ]
                    + [[0.0, 0.0, ALT_M + j * LAYER_M]],
                    speed_mps=speed,
                )
                for j, u in enumerate(ids)
            ]
            feas = predict_plan(routes)
            out = {}
            for j, v in enumerate(feas.uavs):  # the prediction flew from each UAV's start
                track = v.track.copy()
                track[:, 1:3] += starts[j]
                points = [(x, y) for _, x, y in steps.routes[j].waypoints]
                out[v.uav_id] = (v.energy_j, v.battery_left_pct, route_energy(points, track))
            return out

        @setup.button(
            "fly",
            "Fly",
            style="danger",
            confirm="Fly the plan shown on the map? The UAVs will take off.",
        )
        def fly(values: dict) -> str:
            if "plan" not in last:
                raise CouavError("plan first: there is nothing to fly")
            if last["home"] is None:
                raise CouavError(
                    "the plan was made without a live fleet: plan again with the UAVs up"
                )
            from couav.swarm.distribute import run_task
            from couav.swarm.fleet import Fleet
            from couav.swarm.plan_task import task_from_steps

            task = task_from_steps(
                last["steps"],
                last["ids"],
                last["home"],
                alt_m=ALT_M,
                layer_m=LAYER_M,
                name="search",
            )

            def run() -> None:
                async def go() -> None:
                    async with Fleet(bus_config, name="search-app", origin=last["home"]) as fleet:
                        await fleet.wait_for_uavs(last["ids"], timeout=15)
                        app.show_plan(last["view"], started=True)
                        rep = await run_task(fleet, task, timeout=3600)
                        app.update(
                            "summary",
                            level="ok" if rep.completed else "critical",
                            text=rep.summary().splitlines()[0],
                        )

                try:
                    asyncio.run(go())
                except CouavError as e:
                    app.update("summary", level="critical", text=f"flight failed: {e}")

            threading.Thread(target=run, name="fly", daemon=True).start()
            return f"task {task.name} sent to {', '.join(last['ids'])}"

        app.points("home", [(0.0, 0.0)], label="home", color="#ffffff")
        print("search application ready: open the monitor's page", flush=True)
        app.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
