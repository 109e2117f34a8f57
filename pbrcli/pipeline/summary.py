"""The closing summary of a replay: run.json's ``summary`` and the text ``pbrmap replay`` prints."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

from pbrcli.pipeline.replay import ReplayCounts

STATE_ORDER = ("tracking", "converging", "converged", "mapped", "deregistered")


def summary_dict(counts: ReplayCounts, targets: Sequence[Mapping[str, Any]], duration_s: float,
                 elapsed_s: float | None = None) -> dict[str, Any]:
    """run.json's ``summary``: frames used and skipped (by reason), boxes, bad messages, targets per state.

    ``duration_s`` is the log's duration (s of log time); ``elapsed_s`` the
    wall time of the replay, kept out of run.json so that runs compare equal
    (the caller prints it).
    """
    by_state = Counter(str(t["state"]) for t in targets)
    out: dict[str, Any] = {
        "log_duration_s": duration_s,
        "messages": counts.messages,
        "poses": counts.poses,
        "detection_messages": counts.detection_messages,
        "frames_used": counts.frames_used,
        "frames_skipped": dict(sorted(counts.frames_skipped.items())),
        "boxes_used": counts.boxes_used,
        "boxes_tracked": counts.boxes_tracked,
        "boxes_dropped": dict(sorted(counts.boxes_dropped.items())),
        "bad_messages": dict(sorted(counts.bad_messages.items())),
        "images": counts.images,
        "images_bad_size": counts.images_bad_size,
        "timer_ticks": counts.ticks,
        "rangefinder_readings": counts.rangefinder_readings,
        "ground_points": counts.ground_points,
        "warnings": list(counts.warnings),
        "targets": len(targets),
        "targets_by_state": {s: by_state.get(s, 0) for s in STATE_ORDER},
    }
    if elapsed_s is not None:
        out["elapsed_s"] = elapsed_s
    return out


def _reasons(counter: Mapping[str, int]) -> str:
    if not counter:
        return "none"
    return ", ".join(f"{n} {reason.replace('_', ' ')}" for reason, n in counter.items())


def summary_text(summary: Mapping[str, Any], targets: Sequence[Mapping[str, Any]], run_dir: str) -> str:
    """The human summary ``pbrmap replay`` prints on stdout (a few lines)."""
    s = summary
    states = s["targets_by_state"]
    lines = [
        f"replayed {s['log_duration_s']:.1f} s of log into {run_dir}"
        + (f" in {s['elapsed_s']:.1f} s ({s['log_duration_s'] / s['elapsed_s']:.0f}x real time)"
           if s.get("elapsed_s") else ""),
        f"targets: {s['targets']} ("
        + ", ".join(f"{states[k]} {k}" for k in STATE_ORDER) + ")",
        f"frames: {s['frames_used']} used of {s['detection_messages']} detection messages; "
        f"skipped: {_reasons(s['frames_skipped'])}",
        f"boxes: {s['boxes_used']} used, {s['boxes_tracked']} passed on by SORT; "
        f"dropped: {_reasons(s['boxes_dropped'])}",
        f"bad messages: {_reasons(s['bad_messages'])}",
    ]
    if s.get("rangefinder_readings"):
        lines.append(f"rangefinder: {s['rangefinder_readings']} readings, {s['ground_points']} of the ground")
    if s.get("images"):
        lines.append(f"images: {s['images']} decoded, {s['images_bad_size']} of the wrong size")
    lines += [f"warning: {w}" for w in s.get("warnings", [])]
    for t in targets:
        if t["state"] in ("converged", "mapped"):
            c = t["centre"]
            lines.append(f"  target {t['id']}: {t['state']} at ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) m, "
                         f"{t['n_updates']} updates, {len(t.get('observations', []))} observations")
    return "\n".join(lines)
