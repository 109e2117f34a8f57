"""Properties of SortTracker on random scenes, checked against oracles built from its outputs alone."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pbrcli.perception.sort import SortTracker


def scene(seed: int, n_frames: int) -> list[np.ndarray]:
    """A few boxes drifting at constant velocity, with dropouts and clutter."""
    rng = np.random.default_rng(seed)
    n_obj = int(rng.integers(1, 6))
    start = rng.uniform(0, 400, (n_obj, 2))
    vel = rng.uniform(-6, 6, (n_obj, 2))
    size = rng.uniform(15, 60, (n_obj, 2))
    frames = []
    for k in range(n_frames):
        xy = start + k * vel
        keep = rng.random(n_obj) > 0.2
        boxes = np.hstack([xy, xy + size])[keep]
        n_clutter = int(rng.integers(0, 3))
        c = rng.uniform(0, 450, (n_clutter, 2))
        clutter = np.hstack([c, c + rng.uniform(10, 40, (n_clutter, 2))])
        both = np.vstack([boxes, clutter])
        frames.append(both[rng.permutation(both.shape[0])])
    return frames


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), max_age=st.integers(0, 4), min_hits=st.integers(0, 4),
       iou=st.sampled_from([0.1, 0.3, 0.5]))
def test_outputs_are_consistent_with_sorts_rules(seed: int, max_age: int, min_hits: int, iou: float) -> None:
    tracker = SortTracker(max_age, min_hits, iou)
    born: dict[int, int] = {}
    seen: dict[int, list[int]] = {}
    for k, boxes in enumerate(scene(seed, 40)):
        out = tracker.step(boxes)
        # Every detection updates or starts exactly one track; newest first.
        assert sorted(out.detection_index.tolist()) == list(range(len(boxes)))
        assert np.all(np.diff(out.ids) < 0)
        assert np.all(out.ids < tracker.next_id)
        newest_before = max(born, default=0)
        for tid, reg in zip(out.ids.tolist(), out.registered.tolist(), strict=True):
            if tid not in born:
                assert tid > newest_before  # ids grow with creation
                born[tid] = k
            frames = seen.setdefault(tid, [])
            if frames:
                # A track unmatched for more than max_age frames is gone for good.
                assert k - frames[-1] - 1 <= max_age
            frames.append(k)
            # Oracle for the hit streak from the outputs: length of the present
            # run ending now, minus one if the run starts at the birth frame.
            run = 1
            while run < len(frames) and frames[-run - 1] == k - run:
                run += 1
            streak = run - 1 if frames[-run] == born[tid] else run
            assert reg == (streak >= min_hits)
    assert tracker.n_tracks <= sum(len(b) for b in scene(seed, 40))
