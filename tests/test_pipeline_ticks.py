"""Log-time timer ticks: fire only in periods without a detection message."""

from __future__ import annotations

import pytest

from pbrcli.pipeline.ticks import TickClock


def test_no_detections_ticks_every_period() -> None:
    clock = TickClock(2.0)
    ticks: list[float] = []
    for k in range(0, 41):  # messages every 0.1 s for 4 s, none a detection
        ticks += clock.step(10.0 + 0.1 * k, False)
    assert ticks == pytest.approx([10.5, 11.0, 11.5, 12.0, 12.5, 13.0, 13.5, 14.0])


def test_detections_suppress_ticks_until_they_stop() -> None:
    clock = TickClock(2.0)
    ticks: list[float] = []
    for k in range(0, 21):  # detections at 10 Hz for 2 s
        ticks += clock.step(0.1 * k, True)
    assert ticks == []
    for k in range(21, 41):  # then only poses
        ticks += clock.step(0.1 * k, False)
    # the firing at 2.0 runs before the detection at 2.0, which therefore counts
    # for the period (2.0, 2.5]: the first tick is at 3.0
    assert ticks == pytest.approx([3.0, 3.5, 4.0])


def test_a_long_silence_gives_every_missed_tick() -> None:
    clock = TickClock(2.0)
    clock.step(0.0, True)
    assert clock.step(3.2, False) == pytest.approx([1.0, 1.5, 2.0, 2.5, 3.0])  # (0, 0.5] had the first detection


def test_rate_must_be_positive() -> None:
    with pytest.raises(ValueError):
        TickClock(0.0)
