"""The local frame's conversions are pymap3d's, to the last bit, whatever the frame keeps."""

import numpy as np
import pymap3d

from couav.geo import GeoPoint, LocalFrame


def test_to_enu_is_pymap3ds_geodetic2enu_bit_for_bit_for_scalars_and_arrays():
    rng = np.random.default_rng(17)
    for lat0, lon0, alt0 in [(47.397742, 8.545594, 488.0), (-33.9, 151.2, 5.0), (69.6, -18.9, 0.0)]:
        frame = LocalFrame(GeoPoint(lat0, lon0, alt0))
        lat = lat0 + rng.uniform(-0.01, 0.01, 200)
        lon = lon0 + rng.uniform(-0.01, 0.01, 200)
        alt = alt0 + rng.uniform(-20, 120, 200)
        for got, want in zip(
            frame.to_enu(lat, lon, alt), pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)
        ):
            assert np.array_equal(got, want)
        e, n, u = frame.to_enu(float(lat[0]), float(lon[0]), float(alt[0]))
        assert (e, n, u) == pymap3d.geodetic2enu(lat[0], lon[0], alt[0], lat0, lon0, alt0)
        back = frame.to_geodetic(*frame.to_enu(lat, lon, alt))
        assert np.allclose(back[0], lat, atol=1e-9) and np.allclose(back[2], alt, atol=1e-4)


def test_frames_of_one_origin_are_equal_and_hash_alike_after_use():
    a, b = LocalFrame(GeoPoint(47.0, 8.0, 400.0)), LocalFrame(GeoPoint(47.0, 8.0, 400.0))
    a.to_enu(47.001, 8.001, 410.0)  # a keeps its origin's ECEF; b has not computed it
    assert a == b and hash(a) == hash(b)
