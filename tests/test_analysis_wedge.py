"""The basal contact under a fused wedge: a TSDF closes the gap between a rock's underside and its seat.

Known answer: a convex block whose 0.25 x 0.25 m square base widens to
0.5 x 0.5 m over its lowest 0.15 m, then stands straight to 1.15 m, on flat
ground (its alpha from ``analysis_shapes.exact_alpha``, 11.67 degrees). The
fused cloud closes the narrow wedge between the tapering flank and the ground
with a flat skirt 2 cm above the ground reaching out to 0.2 m from the axis,
hiding the ground and the flank under it, as a TSDF does within a voxel or
two of the seat: taken at face value the contact band is the skirt. The same
block on a pedestal, cropped so that no terrain ring lies beyond the
pedestal, checks the lowest-surface ground.
"""

from __future__ import annotations

import numpy as np
import pytest
from analysis_shapes import box, exact_alpha, sample_cloud

from pbrcli.analysis.fragility import FragilityAnalyzer
from pbrcli.analysis.segmentation import Segmenter

BASE, TOP, TAPER, HEIGHT = 0.125, 0.25, 0.15, 1.15  # half-widths and heights, m
SKIRT, SKIRT_Z, SPACING = 0.2, 0.02, 0.012


def block() -> np.ndarray:
    """Vertices of the tapered block (m), base on z = 0, centred on the z axis."""
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    rings = [(BASE, 0.0), (TOP, TAPER), (TOP, HEIGHT)]
    return np.vstack([np.column_stack([half * sq, np.full(4, z)]) for half, z in rings])


def wedge_cloud(rng: np.random.Generator, wedge: bool = True) -> np.ndarray:
    """The block's clean cloud with ground; with ``wedge`` the fused skirt replaces what it hides."""
    cloud = sample_cloud(block(), rng, rock_spacing=SPACING)
    if not wedge:
        return cloud
    hidden = (np.abs(cloud[:, :2]).max(axis=1) <= SKIRT) & (cloud[:, 2] < SKIRT_Z)
    n = int((2 * SKIRT) ** 2 / SPACING**2)
    xy = rng.uniform(-SKIRT, SKIRT, (n, 2))
    flank = BASE + (TOP - BASE) * SKIRT_Z / TAPER  # the flank's half-width at the skirt's height
    xy = xy[np.abs(xy).max(axis=1) >= flank]
    return np.vstack([cloud[~hidden], np.column_stack([xy, np.full(len(xy), SKIRT_Z)])])


@pytest.mark.parametrize("wedge", [False, True])
def test_alpha_through_a_fused_wedge(wedge: bool) -> None:
    cloud = wedge_cloud(np.random.default_rng(3), wedge)
    r = FragilityAnalyzer(surface="convex_hull").step(cloud, np.random.default_rng(0))
    assert r.ok, r.reason
    assert r.alpha_deg == pytest.approx(np.degrees(exact_alpha(block())), abs=1.0)


def test_the_wedge_biases_the_plain_band() -> None:
    # Without the neck search the skirt is taken for the contact: the bias being fixed.
    cloud = wedge_cloud(np.random.default_rng(3))
    plain = Segmenter(wedge_band=0.0).step(cloud, np.random.default_rng(0))
    assert plain.status == "ok" and plain.contact_xy is not None
    assert float(np.abs(plain.contact_xy).max()) > BASE + 0.04
    fixed = Segmenter().step(cloud, np.random.default_rng(0))
    assert fixed.contact_xy is not None
    assert float(np.abs(fixed.contact_xy).max()) == pytest.approx(BASE, abs=0.015)


def cropped_pedestal_cloud(rng: np.random.Generator, crop: float) -> np.ndarray:
    """The block on a 0.9 x 0.9 x 0.4 m pedestal, cropped to ``crop`` (m) from the axis as a tight b-cylinder does."""
    ped = sample_cloud(box(0.9, 0.9, 0.4), rng, rock_spacing=SPACING)
    under = (np.abs(ped[:, :2]).max(axis=1) < BASE) & (ped[:, 2] > 0.39)  # the seat under the rock is hidden
    rock = sample_cloud(block(), rng, rock_spacing=SPACING, ground_spacing=10.0, offset=np.array([0.0, 0.0, 0.4]))
    cloud = np.vstack([ped[~under], rock])
    return cloud[np.linalg.norm(cloud[:, :2], axis=1) <= crop]


def test_ground_found_when_the_crop_holds_no_ring_beyond_the_pedestal() -> None:
    # The ring beyond the standing body (its corner at 0.64 m) is cut away at 0.68 m; the ground is
    # still seen along the pedestal's sides, and the rock on top of it is found at the neck.
    cloud = cropped_pedestal_cloud(np.random.default_rng(4), crop=0.68)
    ring_only = Segmenter()
    ring_only._envelope_ground = lambda *a: None  # type: ignore[method-assign]
    assert ring_only.step(cloud, np.random.default_rng(0)).status == "no_ground"
    r = FragilityAnalyzer(surface="convex_hull").step(cloud, np.random.default_rng(0))
    assert r.ok, r.reason
    assert r.on_pedestal
    assert r.contact_z == pytest.approx(0.4, abs=0.01)
    assert r.alpha_deg == pytest.approx(np.degrees(exact_alpha(block())), abs=1.0)
