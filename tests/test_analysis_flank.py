"""The contact from the rock's lower flank carried down to the seat, under a fused wedge.

Known answer: a spheroid-bottomed rock (an ellipsoid of semi-axes A, B, C cut
flat at ``z = -Z_CUT`` below its centre, so its contact is an ellipse of
semi-axes ``A s``, ``B s`` with ``s = sqrt(1 - (Z_CUT / C)^2)``) standing on
flat ground. Its underside rises only slowly from the contact (the gap is
about ``(r^2 - r0^2) / 2R``), so a fused surface closes it over several
centimetres: the points within ``FUSED`` of the ground under the rock are
replaced by a 45-degree fillet from the flank down to the ground, as a TSDF
at 1 cm voxels does, and the true contact line is never seen. Exact alpha:
the centre of mass of the cut ellipsoid, ``z_c = int z A(z) dz / int A(z) dz``
with ``A(z) = pi A B (1 - z^2 / C^2)``, over the contact's smaller semi-axis.
"""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.analysis.contact import flank_contact, radial_function
from pbrcli.analysis.fragility import FragilityAnalyzer
from pbrcli.analysis.segmentation import Segmenter

A, B, C, Z_CUT = 0.45, 0.35, 0.55, 0.50  # m
FUSED, SPACING = 0.02, 0.01  # m


def exact() -> tuple[float, float, float]:
    """Contact semi-axes (m) and alpha (deg) of the cut ellipsoid, its contact on z = 0."""
    s = np.sqrt(1.0 - (Z_CUT / C) ** 2)
    # int z (1 - z^2/C^2) dz and int (1 - z^2/C^2) dz from -Z_CUT to C.
    m1 = (C**2 / 2 - C**2 / 4) - (Z_CUT**2 / 2 - Z_CUT**4 / (4 * C**2))
    m0 = (C - C / 3) - (-Z_CUT + Z_CUT**3 / (3 * C**2))
    height = m1 / m0 + Z_CUT
    return A * s, B * s, float(np.degrees(np.arctan(B * s / height)))


def rock_cloud(rng: np.random.Generator, fused: bool = True) -> np.ndarray:
    """The cut ellipsoid's surface (no seat face) on a ground disc, contact on z = 0; optionally fused."""
    n = int(4 * np.pi * ((A * B) ** 1.6 + (A * C) ** 1.6 + (B * C) ** 1.6) ** (1 / 1.6) / 3 / SPACING**2)
    d = rng.normal(size=(2 * n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    p = d * np.array([A, B, C])
    p = p[p[:, 2] > -Z_CUT]
    p[:, 2] += Z_CUT
    g = rng.uniform(-1.5, 1.5, size=(int(9.0 / SPACING**2), 2))
    inside = (g[:, 0] / A) ** 2 + (g[:, 1] / B) ** 2 < 1.0 - ((-Z_CUT) / C) ** 2
    g = g[~inside & (np.linalg.norm(g, axis=1) < 1.5)]
    ground = np.column_stack([g, np.zeros(len(g))])
    if not fused:
        return np.vstack([p, ground])
    # Height of the underside above each ground point (the ellipsoid's lower surface there).
    q = 1.0 - (g[:, 0] / A) ** 2 - (g[:, 1] / B) ** 2
    under = np.where(q > 0, Z_CUT - C * np.sqrt(np.clip(q, 0, 1)), np.inf)
    # The fillet: from the flank at FUSED down at 45 degrees to the ground; what it covers is not seen.
    rock_up = p[p[:, 2] >= FUSED]
    band = p[(p[:, 2] >= FUSED) & (p[:, 2] < FUSED + 0.01), :2]
    scale = np.sqrt((band[:, 0] / A) ** 2 + (band[:, 1] / B) ** 2).mean()  # the flank's ellipse at FUSED
    rr = np.sqrt((g[:, 0] / A) ** 2 + (g[:, 1] / B) ** 2)
    reach = FUSED / min(A, B)  # 45 degrees, in the normalised radius
    covered = (under < FUSED) | (rr < scale + reach)
    web = g[covered & (rr >= scale)]
    web_z = np.clip(FUSED - (rr[covered & (rr >= scale)] - scale) * min(A, B), 0.0, FUSED)
    return np.vstack([rock_up, ground[~covered], np.column_stack([web, web_z])])


def test_exact_contact_of_the_cut_ellipsoid() -> None:
    a, b, alpha = exact()
    assert a == pytest.approx(0.1875, abs=1e-4) and b == pytest.approx(0.1458, abs=1e-4)
    assert 10.0 < alpha < 20.0


def test_radial_function_of_a_square() -> None:
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    r = radial_function(sq, np.zeros(2), np.array([0.0, np.pi / 4, np.pi / 2]))
    np.testing.assert_allclose(r, [1.0, np.sqrt(2.0), 1.0], atol=1e-12)
    assert np.isnan(radial_function(sq, np.array([3.0, 0.0]), np.array([0.0]))).all()


def test_flank_carried_down_finds_the_round_bottoms_contact() -> None:
    # Flank points only from 2 cm up: the sqrt-like section of a round bottom extrapolated to 0.
    rng = np.random.default_rng(0)
    cloud = rock_cloud(rng, fused=False)
    rock = cloud[cloud[:, 2] >= FUSED]
    xy = flank_contact(rock[:, :2], rock[:, 2], FUSED, FUSED + 0.10, SPACING)
    a, b, _ = exact()
    assert len(xy) >= 40
    r_true = 1.0 / np.sqrt((np.cos(np.arctan2(*xy.T[::-1])) / a) ** 2 + (np.sin(np.arctan2(*xy.T[::-1])) / b) ** 2)
    # A straight line through the flank's lowest points would put it 2 cm out or more.
    err = np.abs(np.linalg.norm(xy, axis=1) - r_true)
    assert float(np.median(err)) < 0.007 and float(err.max()) < 0.015  # measured 5 mm, 13 mm


@pytest.mark.parametrize("fused", [False, True])
def test_alpha_of_a_round_bottom_under_a_fused_wedge(fused: bool) -> None:
    _, _, alpha = exact()
    r = FragilityAnalyzer(surface="convex_hull").step(rock_cloud(np.random.default_rng(1), fused),
                                                      np.random.default_rng(0))
    assert r.ok, r.reason
    assert r.alpha_deg == pytest.approx(alpha, abs=1.5)


def test_the_band_rule_is_biased_by_the_fused_wedge() -> None:
    # The former rule (contact band a tolerance above the seat) takes the fillet for the contact.
    cloud = rock_cloud(np.random.default_rng(1))
    band = Segmenter(flank_band=0.0, wedge_band=0.0).step(cloud, np.random.default_rng(0))
    flank = Segmenter().step(cloud, np.random.default_rng(0))
    assert band.contact_xy is not None and flank.contact_xy is not None
    _, b, _ = exact()
    assert float(np.abs(band.contact_xy[:, 1]).max()) > b + 0.015
    assert float(np.abs(flank.contact_xy[:, 1]).max()) == pytest.approx(b, abs=0.015)
