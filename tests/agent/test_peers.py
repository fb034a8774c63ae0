"""The peers' table an agent decides from: who is in a snapshot, and where, in its frame."""

import time

import numpy as np
import pymap3d

from couav.agent.services.peers import PeerTable
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import Status

HOME = (47.397742, 8.545594, 488.0)


def status(uid: str, north_deg: float, **kw) -> Status:
    base = dict(
        id=uid, t=time.time(), vt=1.0, lat=HOME[0] + north_deg, lon=HOME[1], alt=HOME[2] + 10,
        rel_alt=10.0, vx=0.0, vy=0.0, vz=0.0, heading=0.0, armed=True, mode="HOLD", in_air=True,
    )  # fmt: skip
    return Status(**{**base, **kw})


def test_a_snapshot_leaves_out_itself_the_stale_and_the_gone_and_converts_the_rest():
    table, frame = PeerTable(capacity=2), LocalFrame(GeoPoint(*HOME))
    b_target = (HOME[0], HOME[1] + 1e-3, HOME[2] + 20)
    table.update("k", status("old", 0.0))
    time.sleep(0.3)  # "old" is 0.3 s old: stale at stale_s=0.2
    table.update("k", status("me", 1e-4))
    table.update("k", status("gone", 2e-4))
    table.update("k", status("a", 3e-4))
    table.update(
        "k",
        status(
            "b",
            4e-4,
            vx=2.0,
            target_lat=b_target[0],
            target_lon=b_target[1],
            target_alt=b_target[2],
        ),
    )
    table.forget("gone")
    table.update("k", status("c", 5e-4))  # takes the row "gone" left (the table grew to 8)

    p = table.snapshot("me", frame, rate=1.0, stale_s=0.2)
    assert sorted(p.ids) == ["a", "b", "c"]
    i = {u: p.ids.index(u) for u in p.ids}
    for u, north in (("a", 3e-4), ("c", 5e-4)):
        want = pymap3d.geodetic2enu(HOME[0] + north, HOME[1], HOME[2] + 10, *HOME)
        assert np.allclose(p.pos[i[u]], want, atol=1e-6)
    # b flies east at 2 m/s: carried forward by its status's age
    want_b = np.array(pymap3d.geodetic2enu(HOME[0] + 4e-4, HOME[1], HOME[2] + 10, *HOME))
    assert 0.0 <= p.pos[i["b"]][0] - want_b[0] <= 2.0 * 0.2 + 1e-9
    assert np.isnan(p.target[i["a"]]).all() and np.isnan(p.target[i["c"]]).all()  # none
    assert np.allclose(p.target[i["b"]], pymap3d.geodetic2enu(*b_target, *HOME), atol=1e-6)
    assert p.in_air.all() and not p.held.any()

    assert table.snapshot("me", frame, 1.0, 0.2).n == 3  # again: nothing consumed
    assert table.snapshot("nobody", frame, 1.0, 10.0).n == 5  # old, me, a, b, c
    table.forget("a")
    table.forget("b")
    table.forget("c")
    table.forget("old")
    assert table.snapshot("me", frame, 1.0, 10.0).n == 0
