"""Policy replan: every survivor computes the same shares of a lost member's targets alone."""

from __future__ import annotations

import numpy as np
import shapely

from couav.agent.replan import share_of
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import MemberTargets, PlannedTarget

F = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))


def targets(*steps_en):
    out = []
    for step, e, n in steps_en:
        la, lo, _ = F.to_geodetic(e, n, 0.0)
        out.append(PlannedTarget(step, float(la), float(lo), 10.0))
    return tuple(out)


LOST = targets((1, 20, 40), (2, 20, 80), (3, 30, 120), (4, 10, 140))
PLAN = (
    MemberTargets(uav="uav1", targets=targets((1, 0, 40), (2, 0, 80))),
    MemberTargets(uav="uav2", targets=LOST),
    MemberTargets(uav="uav3", targets=targets((1, 40, 40), (2, 40, 80))),
)


def enu(points):
    return np.array([F.to_enu(la, lo, 488.0)[:2] for la, lo, _ in points], float)


def covered(shares, starts, lost_from_step):
    """Whether every lost target lies within 0.6 m of some survivor's legs (start, then its
    share's waypoints in order)."""
    legs = []
    for share, start in zip(shares, starts):
        xy = np.vstack([start, enu(share.points)]) if share.points else np.array([start])
        legs.append(shapely.LineString(xy) if len(xy) > 1 else shapely.Point(xy[0]))
    lost = [t for t in PLAN[1].targets if t.step >= lost_from_step]
    pts = enu([(t.lat, t.lon, t.alt) for t in lost])
    return all(min(g.distance(shapely.Point(p)) for g in legs) <= 0.6 for p in pts)


def test_each_survivor_computes_the_same_split_and_together_they_cover_every_target_left():
    a = share_of(PLAN, "uav2", 2, ["uav1", "uav3"], "uav1", 60.0)
    b = share_of(PLAN, "uav2", 2, ["uav3", "uav1"], "uav3", 60.0)  # its own view, another order
    assert a.targets == b.targets == 3 and a.survivors == b.survivors == ("uav1", "uav3")
    assert a.connected and b.connected
    assert a.points and b.points  # both take part in the sweep
    # the same inputs give the same answer, whoever computes it
    assert share_of(PLAN, "uav2", 2, ["uav1", "uav3"], "uav1", 60.0) == a
    assert covered([a, b], [[0, 80], [40, 80]], 2)  # from where uav1 and uav3 end
    # the target of step 1 was flown before the loss: not planned again
    assert share_of(PLAN, "uav2", 5, ["uav1", "uav3"], "uav1", 60.0).points == ()


def test_when_no_plan_keeps_the_fleet_connected_each_target_goes_to_the_nearest_survivor():
    a = share_of(PLAN, "uav2", 1, ["uav1", "uav3"], "uav1", 5.0)  # 40 m apart: never in range
    b = share_of(PLAN, "uav2", 1, ["uav1", "uav3"], "uav3", 5.0)
    assert not a.connected and "nearest survivor" in a.how
    assert len(a.points) + len(b.points) == 4
    assert covered([a, b], [[0, 80], [40, 80]], 1)


def test_a_survivor_without_targets_takes_no_share():
    plan = (*PLAN, MemberTargets(uav="uav4", targets=()))
    s = share_of(plan, "uav2", 1, ["uav1", "uav3", "uav4"], "uav4", 60.0)
    assert s.points == () and s.survivors == ("uav1", "uav3")


def _length(start, share) -> float:
    xy = np.vstack([start, enu(share.points)]) if share.points else np.array([start])
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def test_the_shares_make_no_detour():
    """The formation sweep that re-planned before first spread the survivors to the full range
    (hundreds of metres for three targets); a share is now no longer than one survivor flying every
    target alone, nearest first (an independent upper bound)."""
    starts = {"uav1": [0.0, 80.0], "uav3": [40.0, 80.0]}
    shares = {u: share_of(PLAN, "uav2", 2, ["uav1", "uav3"], u, 200.0) for u in starts}
    assert all(s.connected and s.how.startswith("best plan") for s in shares.values())
    assert covered(list(shares.values()), list(starts.values()), 2)
    pts = [np.array(p, float) for p in ([20, 80], [30, 120], [10, 140])]
    for u, start in starts.items():
        here, todo, alone = np.array(start), list(pts), 0.0
        while todo:
            k = min(range(len(todo)), key=lambda j: np.linalg.norm(todo[j] - here))
            alone += float(np.linalg.norm(todo[k] - here))
            here = todo.pop(k)
        assert _length(start, shares[u]) <= alone + 1.0, (u, shares[u].points)


def test_another_process_computes_the_same_share():
    """Survivors re-plan each in its own process (on its own companion computer): no wall-clock
    budget may make their answers differ."""
    import json
    import subprocess
    import sys

    code = (
        "import json, tests.agent.test_replan as t; from couav.agent.replan import share_of; "
        "print(json.dumps(share_of(t.PLAN, 'uav2', 2, ['uav1', 'uav3'], 'uav1', 60.0).points))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    here = share_of(PLAN, "uav2", 2, ["uav1", "uav3"], "uav1", 60.0).points
    assert [tuple(p) for p in json.loads(out.stdout)] == list(here)
