from __future__ import annotations

import numpy as np
import pytest

from pbrcli.analysis.tipping import alpha_by_direction, min_tipping_angle


def test_box_standing_on_its_face() -> None:
    # 0.5 x 0.5 x 1.5 m box: centre of mass 0.75 m above a 0.5 m square contact.
    xy = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])
    r = min_tipping_angle(xy, np.array([0.0, 0.0, 0.75]), 0.0)
    assert np.degrees(r.alpha) == pytest.approx(np.degrees(np.arctan(0.25 / 0.75)), abs=1e-9)
    assert np.degrees(r.alpha) == pytest.approx(18.43, abs=0.01)
    assert r.plumb_inside
    assert r.toppling_acceleration == pytest.approx(9.80665 / 3, rel=1e-9)


def test_offset_centre_tips_towards_the_near_edge() -> None:
    xy = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [0.1, 0.0]])
    r = min_tipping_angle(xy, np.array([0.3, 0.0, 1.0]), 0.0)
    assert r.alpha == pytest.approx(np.arctan(0.2 / 1.0))
    assert r.direction == pytest.approx(0.0, abs=1e-9)  # towards +x


def test_disc_contact_by_direction_is_uniform() -> None:
    ang = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    xy = 0.3 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    com = np.array([0.0, 0.0, 0.6])
    r = min_tipping_angle(xy, com, 0.0)
    assert r.alpha == pytest.approx(np.arctan(0.3 / 0.6), abs=1e-3)
    _, alphas = alpha_by_direction(r, com, 0.0)
    assert np.ptp(alphas) < 1e-3


def test_plumb_outside_gives_zero() -> None:
    xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    r = min_tipping_angle(xy, np.array([2.0, 0.5, 1.0]), 0.0)
    assert r.alpha == 0.0 and not r.plumb_inside


def test_degenerate_contact_is_refused() -> None:
    with pytest.raises(ValueError):
        min_tipping_angle(np.array([[0, 0], [1, 1], [2, 2]], dtype=float), np.array([0, 0, 1.0]), 0.0)
