from __future__ import annotations

import numpy as np
import pytest

from pbrcli.geometry.geo import (
    GeoError,
    GeoOrigin,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
)


def test_ecef_of_known_points() -> None:
    # On the equator at the prime meridian, ECEF x is the semi-major axis.
    assert np.allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [6378137.0, 0.0, 0.0])
    # At the north pole, z is the semi-minor axis b = a (1 - f).
    assert np.allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0.0, 0.0, 6356752.314245], atol=1e-3)


def test_enu_axes_point_east_north_up() -> None:
    o = GeoOrigin(34.6, -112.4, 1600.0)
    # 1e-5 deg of latitude north is ~1.11 m north and no east.
    e, n, u = geodetic_to_enu(34.6 + 1e-5, -112.4, 1600.0, o)
    assert abs(e) < 1e-6 and 1.10 < n < 1.12 and abs(u) < 1e-3
    e, n, u = geodetic_to_enu(34.6, -112.4 + 1e-5, 1600.0, o)
    # east step shrinks with cos(latitude): 1.113 m * cos(34.6 deg) ~ 0.917 m
    assert 0.90 < e < 0.93 and abs(n) < 1e-6
    assert np.allclose(geodetic_to_enu(34.6, -112.4, 1610.0, o), [0, 0, 10.0], atol=1e-6)


@pytest.mark.parametrize("lat,lon", [(0.0, 0.0), (34.6, -112.4), (-45.0, 170.0), (89.9, 10.0)])
def test_round_trip_is_millimetre_exact(lat: float, lon: float) -> None:
    o = GeoOrigin(lat, lon, 100.0)
    rng = np.random.default_rng(1)
    enu = rng.uniform(-2000, 2000, (50, 3))
    back = geodetic_to_enu(*enu_to_geodetic(enu, o).T, o)
    assert np.abs(back - enu).max() < 1e-3
    llh = ecef_to_geodetic(geodetic_to_ecef(lat, lon, 123.0))
    assert np.allclose(llh, [lat, lon, 123.0], atol=1e-7)


@pytest.mark.parametrize("text", ["91,0,0", "0,181,0", "nan,0,0", "1,2,3,4", "a,b"])
def test_bad_origin_is_refused(text: str) -> None:
    with pytest.raises(GeoError):
        GeoOrigin.parse(text)


def test_origin_from_run_json_dict() -> None:
    o = GeoOrigin.from_dict({"latitude": 1.0, "longitude": 2.0, "altitude": 3.0})
    assert o.to_dict() == {"latitude": 1.0, "longitude": 2.0, "altitude": 3.0}
    with pytest.raises(GeoError):
        GeoOrigin.from_dict({"latitude": 1.0})
