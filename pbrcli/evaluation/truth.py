"""Reading a simulator's ground-truth file (``truth.json``) for evaluation.

Only the fields evaluation needs are checked; a missing one is refused with a
:class:`~pbrcli.errors.PbrmapError` naming the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.errors import PbrmapError

FloatArray = NDArray[np.float64]


class TruthError(PbrmapError):
    """A truth file that is missing, malformed, or belongs to another log."""


@dataclass(frozen=True)
class TruePBR:
    """One true PBR: centre of mass of the balanced rock (m), its cylinder, alpha (deg), mesh files."""

    id: int
    centre: FloatArray
    cylinder_centre: FloatArray
    cylinder_radius: float
    z_min: float
    z_max: float
    alpha_deg: float | None
    mesh_file: Path | None
    rock_mesh_file: Path | None
    contact_z: float | None


@dataclass(frozen=True)
class Truth:
    """A ground-truth file: its PBRs, the digest of the log it describes, and optional extras."""

    path: Path
    pbrs: tuple[TruePBR, ...]
    log_sha256: str | None
    detection_frames_file: Path | None
    raw: dict[str, Any]

    @property
    def centres(self) -> FloatArray:
        """(M, 3) centres of the true PBRs (m)."""
        return np.array([p.centre for p in self.pbrs], dtype=float).reshape(-1, 3)


def _need(obj: Any, key: str, where: str, path: Path) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        raise TruthError(f"missing field '{where}{key}'", path)
    return obj[key]


def _vector(value: Any, n: int, field: str, path: Path) -> FloatArray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise TruthError(f"field '{field}' must be {n} finite numbers", path)
    return arr


def load_truth(path: str | Path) -> Truth:
    """Read and check a truth file; relative mesh and side files resolve beside it."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TruthError("truth file not found", p) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TruthError(f"not a JSON file ({exc})", p) from None
    pbrs = _need(data, "pbrs", "", p)
    if not isinstance(pbrs, list):
        raise TruthError("field 'pbrs' must be a list", p)
    out = []
    for i, rec in enumerate(pbrs):
        where = f"pbrs[{i}]."
        centre = _vector(_need(rec, "centre", where, p), 3, where + "centre", p)
        cyl = _need(rec, "b_cylinder", where, p)
        raw_cc = np.asarray(_need(cyl, "centre", where + "b_cylinder.", p), dtype=float).reshape(-1)
        cc = _vector(raw_cc[:2], 2, where + "b_cylinder.centre", p)
        alpha = rec.get("alpha_deg")
        out.append(TruePBR(
            id=int(rec.get("id", i + 1)),
            centre=centre,
            cylinder_centre=cc,
            cylinder_radius=float(_need(cyl, "radius", where + "b_cylinder.", p)),
            z_min=float(_need(cyl, "z_min", where + "b_cylinder.", p)),
            z_max=float(_need(cyl, "z_max", where + "b_cylinder.", p)),
            alpha_deg=None if alpha is None else float(alpha),
            mesh_file=(p.parent / rec["mesh_file"]) if rec.get("mesh_file") else None,
            rock_mesh_file=(p.parent / rec["rock_mesh_file"]) if rec.get("rock_mesh_file") else None,
            contact_z=None if rec.get("contact_z") is None else float(rec["contact_z"]),
        ))
    log = data.get("log") if isinstance(data.get("log"), dict) else {}
    frames = data.get("detection_frames_file")
    return Truth(
        path=p,
        pbrs=tuple(out),
        log_sha256=log.get("sha256"),
        detection_frames_file=(p.parent / frames) if frames else None,
        raw=data,
    )
