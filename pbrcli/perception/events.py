"""What 3D points tracking reports: one :class:`TargetEvent` per thing that happened to a target.

The replay pipeline writes them to RUN/events.jsonl (docs/run-folder.md) and
the motion supervisor reacts to the ``target_state`` ones. Kinds and their
``data`` keys:

- ``target_created``: track_id, box, d_min, d_max (generation depth range, m), n_points
- ``target_state``: from, to
- ``target_associated``: track_id, inside (points of the target inside the box), box
- ``target_update``: n_updates, entropy, kld, centre
- ``target_miss``: reason (``zero_weights``)
- ``target_deregistered``: reason (``missing``, ``duplicate`` or the caller's)
- ``target_duplicate``: of (id of the mapped target)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

EVENT_KINDS = (
    "target_created", "target_state", "target_associated", "target_update",
    "target_miss", "target_deregistered", "target_duplicate",
)


@dataclass(frozen=True)
class TargetEvent:
    """Something that happened to target ``target_id`` at log time ``t`` (s); ``kind`` is one of :data:`EVENT_KINDS`."""

    t: float
    kind: str
    target_id: int
    data: Mapping[str, Any] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """The events.jsonl object: ``{"t", "kind", "id", **data}``; non-finite floats become None."""
        out: dict[str, Any] = {"t": self.t, "kind": self.kind, "id": self.target_id}
        for key, value in self.data.items():
            out[key] = None if isinstance(value, float) and not math.isfinite(value) else value
        return out
