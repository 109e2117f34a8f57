"""The same cloud and the same seed give the same fragility, bit for bit (the report's alpha is reproducible)."""

from __future__ import annotations

import numpy as np
from analysis_shapes import sample_cloud, tilted_box

from pbrcli.analysis.fragility import FragilityAnalyzer


def test_analysis_twice_gives_identical_results() -> None:
    # Poisson surface (Open3D) and every RANSAC: the whole chain the report runs.
    cloud = sample_cloud(tilted_box(0.6, 0.4, 1.2, 15.0, 0.1), np.random.default_rng(5), noise=0.003)
    runs = [FragilityAnalyzer().step(cloud, np.random.default_rng([7, 4])) for _ in range(2)]
    a, b = runs
    assert a.ok and b.ok, (a.reason, b.reason)
    assert a.alpha == b.alpha and a.direction == b.direction
    assert a.alpha_half_tolerance == b.alpha_half_tolerance
    assert a.alpha_double_tolerance == b.alpha_double_tolerance
    assert a.volume == b.volume and a.surface_method == b.surface_method
    assert a.centre_of_mass is not None and b.centre_of_mass is not None
    assert np.array_equal(a.centre_of_mass, b.centre_of_mass)
    assert np.array_equal(a.labels, b.labels)
    assert a.contact_outline is not None and b.contact_outline is not None
    assert np.array_equal(a.contact_outline, b.contact_outline)
