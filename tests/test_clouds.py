"""PLY and LAZ round trips, LAS header, atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pbrcli.io.clouds import (
    LAS_SCALE,
    Cloud,
    CloudFileError,
    las_offset,
    read_laz,
    read_ply,
    write_laz,
    write_ply,
)


def _cloud(n: int = 500, seed: int = 0) -> Cloud:
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 2, (n, 3)) + np.array([312.25, -48.5, 1601.0])
    return Cloud(pts, rng.integers(0, 256, (n, 3)).astype(np.uint8))


def test_ply_round_trip(tmp_path: Path) -> None:
    c = _cloud()
    write_ply(tmp_path / "a.ply", c)
    back = read_ply(tmp_path / "a.ply")
    np.testing.assert_allclose(back.points, c.points, atol=1e-9)
    assert back.colors is not None and c.colors is not None
    np.testing.assert_array_equal(back.colors, c.colors)
    assert [p.name for p in tmp_path.iterdir()] == ["a.ply"]  # no temporary left


def test_laz_round_trip_and_header(tmp_path: Path) -> None:
    import laspy

    c = _cloud()
    write_laz(tmp_path / "a.laz", c)
    raw = (tmp_path / "a.laz").read_bytes()
    assert raw[:4] == b"LASF"
    las = laspy.read(str(tmp_path / "a.laz"))
    assert las.header.point_format.id == 2
    assert str(las.header.version) == "1.2"
    np.testing.assert_allclose(las.header.scales, [LAS_SCALE] * 3)
    np.testing.assert_allclose(las.header.offsets, las_offset(c.points))
    assert las.header.point_count == len(c)
    np.testing.assert_allclose(las.header.mins, c.points.min(axis=0), atol=LAS_SCALE)
    back = read_laz(tmp_path / "a.laz")
    assert np.abs(back.points - c.points).max() <= LAS_SCALE / 2 + 1e-9
    assert back.colors is not None and c.colors is not None
    np.testing.assert_array_equal(back.colors, c.colors)
    # It is really compressed: smaller than uncompressed point records (20 B/point + header).
    assert len(raw) < 20 * len(c) + 227


def test_empty_cloud_writes(tmp_path: Path) -> None:
    c = Cloud(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    write_laz(tmp_path / "e.laz", c)
    write_ply(tmp_path / "e.ply", c)
    assert len(read_laz(tmp_path / "e.laz")) == 0


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    bad = Cloud(np.zeros((3, 3)), np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError):
        write_laz(tmp_path / "x.laz", bad)
    with pytest.raises(ValueError):
        write_ply(tmp_path / "x.ply", bad)
    assert list(tmp_path.iterdir()) == []


def test_missing_and_garbage_files(tmp_path: Path) -> None:
    with pytest.raises(CloudFileError):
        read_laz(tmp_path / "none.laz")
    (tmp_path / "junk.laz").write_bytes(b"not a las file at all")
    with pytest.raises(CloudFileError, match="junk.laz"):
        read_laz(tmp_path / "junk.laz")
