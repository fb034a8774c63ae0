"""Emergency search from the monitor's page: the operator sets the fleet and the area, the
application plans, shows the plan on the map, and flies it only when asked to.

Run beside a monitor (``couav monitor``; then open http://127.0.0.1:8080/)::

    python examples/gui_search_app.py

The panel "Emergency search" appears on the page. "Plan" draws random targets in
the square area, plans connected routes with couav's planner, and shows them
(routes, targets, the area as a geofence) with a table of route lengths. "Fly"
asks for confirmation and hands the plan to the fleet (``couav.Fleet``).
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from couav.errors import CouavError
from couav.monitor.gui_api import GuiApp
from couav.monitor.plan_view import plan_view_from_routes
from couav.transport import bus_config_from_file

ALT_M = 15.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zenoh", metavar="CONFIG", help="deployment file (TOML) with a [bus] table")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO)

    from couav.plan import base as planning
    from couav.plan.problem import Problem, random_points

    planning._load()
    algos = sorted(planning.REGISTRY)
    with GuiApp("search", title="Emergency search", bus_config=bus_config_from_file(args.zenoh)) as app:
        last: dict = {}
        setup = app.panel("setup", "Search set-up")
        with app.batch():
            setup.number("uavs", "UAVs", value=4, min=1, max=12, step=1)
            setup.number("area", "Area side (m)", value=120, min=20, max=2000, step=10)
            setup.number("points", "Targets", value=30, min=1, max=500, step=1)
            setup.number("range", "Comm range (m)", value=40, min=5, max=1000, step=5)
            setup.number("seed", "Seed", value=1, min=0, max=10**6, step=1)
            setup.select("algo", "Planner", algos, value="best" if "best" in algos else algos[0])
            setup.label("summary", "Set the search up, then press Plan.")
            result = app.panel("result", "Plan")
            result.table("routes", ["UAV", "route m", "waypoints", "duration s"])

        @setup.button("plan", "Plan", style="primary")
        def make_plan(values: dict) -> str:
            m, side, n = int(values["uavs"]), float(values["area"]), int(values["points"])
            targets = random_points(n, side, int(values["seed"])) - side / 2  # centred on home
            problem = Problem(points=targets, n_uavs=m, comm_range=float(values["range"]), speed=4.0)
            plan = planning.plan(problem, values["algo"])
            ids = [f"uav{i + 1}" for i in range(m)]
            half = side / 2 + 10
            view = plan_view_from_routes(plan.routes, targets, ids, alt=ALT_M, name=f"search-{values['seed']:g}",
                                         geofence=[(-half, -half), (half, -half), (half, half), (-half, half)],
                                         comm_range_m=problem.comm_range)
            last.update(plan=plan, view=view, ids=ids)
            with app.batch():
                app.update("routes", rows=[[u, round(r.length, 1), len(r.waypoints), round(r.end_time, 1)]
                                           for u, r in zip(ids, plan.routes)])
                app.update("summary", level="ok" if plan.verified else "warning",
                           text=f"{values['algo']}: longest route {plan.longest_route_m:.0f} m "
                                f"(lower bound {plan.lower_bound_m:.0f} m), {plan.duration_s:.0f} s at 4 m/s, "
                                f"{'verified connected' if plan.verified else 'NOT verified'}")
            app.show_plan(view)
            return f"planned {n} targets for {m} UAVs: longest route {plan.longest_route_m:.0f} m"

        @setup.button("fly", "Fly", style="danger", confirm="Fly the plan shown on the map? The UAVs will take off.")
        def fly(values: dict) -> str:
            if "plan" not in last:
                raise CouavError("plan first: there is nothing to fly")
            try:
                from couav.swarm.fleet import Fleet  # noqa: F401
            except ImportError:
                raise CouavError("flying needs couav.swarm's Fleet, which this installation lacks") from None
            from couav.swarm.planned import task_from_plan  # the swarm's plan -> task conversion

            task = task_from_plan(last["plan"], last["ids"], alt=ALT_M)
            import asyncio
            import threading

            def run() -> None:
                async def go() -> None:
                    async with Fleet() as fleet:
                        app.show_plan(last["view"], started=True)
                        await fleet.run(task)
                asyncio.run(go())

            threading.Thread(target=run, name="fly", daemon=True).start()
            return f"task {task.name} sent to {', '.join(last['ids'])}"

        # a marker at home, so the operator sees the frame before planning
        app.points("home", [(0.0, 0.0)], label="home", color="#ffffff")
        print("search application ready: open the monitor's page", flush=True)
        app.wait()
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
