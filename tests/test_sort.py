"""SORT tracker on small hand-made inputs, the block Kalman filter against a full-matrix one."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.perception import kalman
from pbrcli.perception.sort import (
    SortTracker,
    associate,
    frames_from_seconds,
    iou_matrix,
    track_frames,
)


def box(x: float, y: float, w: float = 40.0, h: float = 80.0) -> np.ndarray:
    return np.array([[x, y, x + w, y + h]], dtype=np.float64)


def test_constant_velocity_box_keeps_one_id_and_is_predicted() -> None:
    tr = SortTracker(max_age=1, min_hits=3, iou_threshold=0.3)
    ids = set()
    for k in range(40):
        out = tr.step(box(100 + 5.0 * k, 50 + 2.0 * k))
        assert len(out) == 1
        ids.add(int(out.ids[0]))
    assert ids == {1}
    # After 40 frames the filter has learned the velocity: its prediction of
    # the next frame (before any update) is close to where the box will be.
    kalman.predict(tr._table)
    predicted = kalman.states_to_boxes(tr._table).T[0]
    np.testing.assert_allclose(predicted, box(100 + 5.0 * 40, 50 + 2.0 * 40)[0], atol=0.5)


def test_registered_after_min_hits_consecutive_hits_and_not_before() -> None:
    tr = SortTracker(max_age=1, min_hits=3, iou_threshold=0.3)
    flags = [bool(tr.step(box(10.0, 10.0)).registered[0]) for _ in range(6)]
    # Born in frame 1 (hit streak 0), matched in frames 2, 3, 4: registered at frame 4.
    assert flags == [False, False, False, True, True, True]


def test_startup_frames_quirk_reports_everything_in_first_min_hits_frames() -> None:
    tr = SortTracker(max_age=1, min_hits=3, iou_threshold=0.3, report_startup_frames=True)
    flags = [bool(tr.step(box(10.0, 10.0)).registered[0]) for _ in range(3)]
    assert flags == [True, True, True]
    # A track born in frame 4 is past the start-up window: not reported yet.
    out = tr.step(np.vstack([box(10.0, 10.0), box(300.0, 300.0)]))
    reg = dict(zip(out.ids.tolist(), out.registered.tolist(), strict=True))
    assert reg == {1: True, 2: False}


def test_dropped_after_max_age_missed_frames() -> None:
    empty = np.empty((0, 4))
    # Missing for exactly max_age frames: the track survives and keeps its id.
    tr = SortTracker(max_age=2, min_hits=1, iou_threshold=0.3)
    for _ in range(3):
        tr.step(box(10.0, 10.0))
    tr.step(empty)
    tr.step(empty)
    assert tr.n_tracks == 1
    assert tr.step(box(10.0, 10.0)).ids.tolist() == [1]
    # Missing for max_age + 1 frames: deleted, the box comes back as a new track.
    tr = SortTracker(max_age=2, min_hits=1, iou_threshold=0.3)
    for _ in range(3):
        tr.step(box(10.0, 10.0))
    for _ in range(3):
        tr.step(empty)
    assert tr.n_tracks == 0
    out = tr.step(box(10.0, 10.0))
    assert out.ids.tolist() == [2] and not out.registered[0]


def test_hit_streak_restarts_after_a_miss() -> None:
    tr = SortTracker(max_age=5, min_hits=2, iou_threshold=0.3)
    for _ in range(4):
        assert tr.step(box(10.0, 10.0)).ids.tolist() == [1]
    tr.step(np.empty((0, 4)))
    flags = [bool(tr.step(box(10.0, 10.0)).registered[0]) for _ in range(3)]
    assert flags == [False, True, True]


def test_two_crossing_boxes_keep_their_ids() -> None:
    tr = SortTracker(max_age=1, min_hits=1, iou_threshold=0.3)
    seen: dict[int, set[int]] = {0: set(), 1: set()}
    for k in range(30):
        # Nearly the same row, passing through each other around k = 14.5:
        # without the velocity the tracks would swap boxes after the crossing.
        a = box(0.0 + 8.0 * k, 100.0)
        b = box(232.0 - 8.0 * k, 104.0)
        dets = np.vstack([b, a]) if k % 2 else np.vstack([a, b])  # order must not matter
        out = tr.step(dets)
        for tid, di in zip(out.ids.tolist(), out.detection_index.tolist(), strict=True):
            seen[(di + k) % 2].add(tid)
    assert seen == {0: {1}, 1: {2}}


def test_every_detection_appears_once_newest_first() -> None:
    tr = SortTracker(max_age=3, min_hits=1, iou_threshold=0.3)
    tr.step(np.vstack([box(0, 0), box(100, 0)]))
    out = tr.step(np.vstack([box(200, 0), box(1, 0), box(101, 0)]))
    assert sorted(out.detection_index.tolist()) == [0, 1, 2]
    assert out.ids.tolist() == [3, 2, 1]  # newest first
    assert dict(zip(out.detection_index.tolist(), out.ids.tolist(), strict=True)) == {0: 3, 1: 1, 2: 2}
    reg = out.registered_only()
    assert reg.ids.tolist() == [2, 1]


def test_one_to_one_shortcut_is_sorts_rule_not_plain_hungarian() -> None:
    # Thresholded at 0.3 only (0, 0) survives: one-to-one, so it is the match,
    # although the IoU-maximising assignment would pair (0, 1) and (1, 0).
    iou = np.array([[0.5, 0.29], [0.29, 0.0]])
    d, t = associate(iou, 0.3)
    assert list(zip(d.tolist(), t.tolist(), strict=True)) == [(0, 0)]
    # Not one-to-one: solve, then keep pairs at or above the threshold.
    iou = np.array([[0.6, 0.5], [0.5, 0.0]])
    d, t = associate(iou, 0.3)
    assert sorted(zip(d.tolist(), t.tolist(), strict=True)) == [(0, 1), (1, 0)]
    iou = np.array([[0.9, 0.4], [0.35, 0.1]])
    d, t = associate(iou, 0.3)
    assert sorted(zip(d.tolist(), t.tolist(), strict=True)) == [(0, 0)]
    # Nothing strictly above, one pair exactly at the threshold: SORT's solver keeps it.
    d, t = associate(np.array([[0.3, 0.0]]), 0.3)
    assert (d.tolist(), t.tolist()) == ([0], [0])
    d, t = associate(np.array([[0.1, 0.0]]), 0.3)
    assert d.size == 0


def test_area_velocity_clamp() -> None:
    table = kalman.initial_table(np.array([[50.0, 50.0], [50.0, 50.0], [10.0, 10.0], [1.0, 1.0]]))
    table[kalman.AREA_VEL_ROW] = [-20.0, -5.0]
    kalman.predict(table)
    # s + ds <= 0: the area velocity is zeroed before predicting; otherwise applied.
    assert table[kalman.AREA_ROW].tolist() == [10.0, 5.0]
    assert table[kalman.AREA_VEL_ROW].tolist() == [0.0, -5.0]


def test_shrinking_box_track_never_gets_negative_area() -> None:
    tr = SortTracker(max_age=10, min_hits=1, iou_threshold=0.3)
    for k in range(8):
        w = 100.0 - 12.0 * k
        tr.step(np.array([[0.0, 0.0, w, w]]))
    for _ in range(10):
        tr.step(np.empty((0, 4)))
        assert np.all(tr._table[kalman.AREA_ROW] > 0.0)


def _full_filter() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    f = np.eye(7)
    f[0, 4] = f[1, 5] = f[2, 6] = 1.0
    h = np.eye(4, 7)
    r = np.eye(4)
    r[2:, 2:] *= 10.0
    p0 = np.eye(7)
    p0[4:, 4:] *= 1000.0
    p0 *= 10.0
    q = np.eye(7)
    q[-1, -1] *= 0.01
    q[4:, 4:] *= 0.01
    return f, h, r, p0, q


def test_block_filter_equals_full_matrix_kalman_filter() -> None:
    f, h, r, p0, q = _full_filter()
    rng = np.random.default_rng(7)
    n = 5
    z0 = np.column_stack([rng.uniform(0, 500, n), rng.uniform(0, 500, n),
                          rng.uniform(500, 5000, n), rng.uniform(0.3, 3, n)])
    xs = [np.concatenate([z, np.zeros(3)]) for z in z0]
    ps = [p0.copy() for _ in range(n)]
    table = kalman.initial_table(z0.T.copy())
    for step in range(25):
        for i in range(n):
            xs[i] = f @ xs[i]
            ps[i] = f @ ps[i] @ f.T + q
        kalman.predict(table)
        chosen = np.flatnonzero(rng.random(n) < 0.7)  # some tracks miss some frames
        z = z0[chosen] + rng.normal(0, 3, (chosen.size, 4)) * [1, 1, 50, 0.01] + step
        for zi, i in zip(z, chosen, strict=True):
            s = h @ ps[i] @ h.T + r
            k = ps[i] @ h.T @ np.linalg.inv(s)
            xs[i] = xs[i] + k @ (zi - h @ xs[i])
            ps[i] = (np.eye(7) - k @ h) @ ps[i]
        table[:, chosen] = kalman.update(table[:, chosen], z.T.copy())
    for i in range(n):
        np.testing.assert_allclose(table[0:7, i], xs[i], rtol=1e-9)
        p = ps[i]
        np.testing.assert_allclose(table[kalman.PPP, i], np.diag(p)[0:4], rtol=1e-9)
        np.testing.assert_allclose(table[kalman.PPV, i][:3], [p[0, 4], p[1, 5], p[2, 6]], rtol=1e-9)
        np.testing.assert_allclose(table[kalman.PVV, i][:3], np.diag(p)[4:7], rtol=1e-9)
        assert table[kalman.PPV, i][3] == 0.0 and table[kalman.PVV, i][3] == 0.0
        assert table[7, i] == 0.0  # r has no velocity


def test_iou_matrix_against_pairwise_formula() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 100, (6, 2))
    a = np.hstack([a, a + rng.uniform(1, 60, (6, 2))])
    b = rng.uniform(0, 100, (4, 2))
    b = np.hstack([b, b + rng.uniform(1, 60, (4, 2))])
    got = iou_matrix(a, b)
    for i in range(6):
        for j in range(4):
            iw = max(0.0, min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]))
            ih = max(0.0, min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]))
            inter = iw * ih
            union = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1]) + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - inter
            assert got[i, j] == pytest.approx(inter / union, abs=1e-12)
    assert iou_matrix(box(0, 0), box(500, 500))[0, 0] == 0.0
    assert iou_matrix(box(0, 0), box(0, 0))[0, 0] == pytest.approx(1.0)


def test_frames_from_seconds() -> None:
    assert frames_from_seconds(50 / 30, 30.0) == 50
    assert frames_from_seconds(50 / 30, 10.0) == 17
    assert frames_from_seconds(0.0, 30.0) == 1
    with pytest.raises(ValueError):
        frames_from_seconds(1.0, 0.0)
    with pytest.raises(ValueError):
        frames_from_seconds(-1.0, 10.0)


def test_ids_carry_over_with_first_id_and_scores_follow_detections() -> None:
    tr = SortTracker(max_age=1, min_hits=0, iou_threshold=0.3, first_id=41)
    out = tr.step(np.vstack([box(0, 0), box(200, 0)]), np.array([0.9, 0.4]))
    assert sorted(out.ids.tolist()) == [41, 42] and tr.next_id == 43
    assert dict(zip(out.detection_index.tolist(), out.scores.tolist(), strict=True)) == {0: 0.9, 1: 0.4}
    with pytest.raises(ValueError):
        tr.step(box(0, 0), np.array([0.1, 0.2]))


def test_track_frames_yields_registered_only() -> None:
    frames = [(f, box(10.0, 10.0), np.ones(1)) for f in range(1, 6)]
    got = [(f, len(t)) for f, t in track_frames(frames, SortTracker(1, 3, 0.3))]
    assert got == [(1, 0), (2, 0), (3, 0), (4, 1), (5, 1)]
