"""The replay's wiring of the motion supervisor into the points tracker."""

from __future__ import annotations

from typing import Any

import numpy as np

from pbrcli.pipeline.motion_link import MotionLink


class _Supervisor:
    """Stands in for MotionSupervisor: no decisions, one duplicate found."""

    state = "search"

    def __init__(self) -> None:
        self.duplicates: dict[int, int] = {}

    def step(self, *args: Any, **kwargs: Any) -> list[Any]:
        self.duplicates[7] = 3
        return []


class _Target:
    def __init__(self, state: str) -> None:
        self.state = state
        self.centre = np.zeros(3)
        self.points = np.zeros((0, 3))


class _Points:
    def __init__(self) -> None:
        self.targets: dict[int, Any] = {3: _Target("converged"), 7: _Target("generated")}
        self.calls: list[tuple[int, int, float]] = []

    def mark_duplicate(self, tid: int, of: int, t: float) -> list[Any]:
        self.calls.append((tid, of, t))
        del self.targets[tid]
        return []


def test_a_duplicate_the_supervisor_found_is_deregistered_as_such_once() -> None:
    """Else the second target on a mapped rock stays converged: reconstructed and reported as a rock of its own."""
    points = _Points()
    link = MotionLink(_Supervisor())
    link.step(10.0, points.targets, {7}, np.zeros(3), points)
    link.step(11.0, points.targets, {3}, np.zeros(3), points)
    assert points.calls == [(7, 3, 10.0)]
