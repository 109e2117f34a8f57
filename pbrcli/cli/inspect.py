"""``pbrmap inspect LOG...``: what is in a flight log, which topic plays which role, what replay can do."""

from __future__ import annotations

import json
import warnings
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import click

from pbrcli.data import TopicRoles
from pbrcli.errors import LogError, PbrmapError, UsageError
from pbrcli.io.logs import LogReader, LogWarning, open_log
from pbrcli.io.roles import ROLES, capabilities, find_roles


def parse_topic_overrides(values: tuple[str, ...]) -> dict[str, str]:
    """``("pose=/a", ...)`` -> ``{"pose": "/a"}``; UsageError for a malformed item or unknown role."""
    out: dict[str, str] = {}
    for item in values:
        role, sep, name = item.partition("=")
        if not sep or not role or not name:
            raise UsageError(f"--topic {item}: expected ROLE=NAME (roles: {', '.join(ROLES)})")
        out[role.strip()] = name.strip()
    return out


def probe_roles(log: LogReader, roles: TopicRoles) -> dict[str, str]:
    """Decode and convert the first message of each role's topic; a one-line summary (or problem) each.

    Reads only the first message of each role topic.
    """
    from pbrcli.io import messages as conv

    out: dict[str, str] = {}
    for role in ROLES:
        topic = getattr(roles, role)
        if not topic or role in out:
            continue
        # One topic at a time: a role topic that starts late must not make us read every image before it.
        msg = next(iter(log.messages([topic])), None)
        if msg is None:
            out[role] = "no message could be read"
            continue
        try:
            obj = msg.decode()
            if role == "pose":
                p = conv.to_pose(obj, msg.msgtype)
                out[role] = f"first at ({p.position[0]:.2f}, {p.position[1]:.2f}, {p.position[2]:.2f}) m"
            elif role == "camera_info":
                c = conv.to_camera_model(obj)
                out[role] = f"{c.width}x{c.height}, fx={c.fx:.1f} fy={c.fy:.1f} px"
            elif role in ("color", "depth"):
                im = conv.to_image(obj, msg.msgtype)
                out[role] = f"{im.width}x{im.height} {im.source_encoding}"
            elif role == "detections":
                d = conv.to_detections(obj, msg.msgtype)
                out[role] = f"first message: {len(d)} boxes"
            elif role == "gps":
                g = conv.to_gps(obj)
                out[role] = f"first fix {g.latitude:.6f}, {g.longitude:.6f}, {g.altitude:.1f} m"
            else:
                out[role] = f"{len(conv.to_transforms(obj))} transforms"
        except PbrmapError as exc:
            out[role] = f"cannot use: {exc.message}"
    return out


def _time(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + f" UTC ({t:.3f})"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"


def report(log: LogReader, roles: TopicRoles, probes: dict[str, str]) -> dict[str, Any]:
    """Everything inspect prints, as one JSON-ready dict."""
    return {
        "files": [str(p) for p in log.paths], "size_bytes": log.size_bytes, "storage": log.storage,
        "duration": log.duration, "start": log.start, "end": log.end, "message_count": log.message_count,
        "topics": [{"name": t.name, "type": t.msgtype, "count": t.count, "rate_hz": t.rate_hz,
                    "serialization": t.serialization, "definition_available": t.definition_available}
                   for t in log.topics.values()],
        "roles": {r: getattr(roles, r) for r in ROLES},
        "reasons": dict(roles.reasons), "probes": probes,
        "capabilities": capabilities(roles), "warnings": list(log.warnings),
    }


def render_text(rep: dict[str, Any]) -> str:
    """The human-readable form of :func:`report` (``ros2 bag info`` layout, then roles)."""
    lines = [f"Files:             {rep['files'][0]}"] + [f"                   {f}" for f in rep["files"][1:]]
    lines += [
        f"Bag size:          {_size(rep['size_bytes'])}",
        f"Storage id:        {rep['storage']}",
        f"Duration:          {rep['duration']:.3f} s",
        f"Start:             {_time(rep['start'])}",
        f"End:               {_time(rep['end'])}",
        f"Messages:          {rep['message_count']}",
        "Topic information:",
    ]
    topics = rep["topics"]
    wn = max([len(t["name"]) for t in topics] + [5])
    wt = max([len(t["type"]) for t in topics] + [4])
    lines.append(f"  {'Topic':<{wn}}  {'Type':<{wt}}  {'Count':>8}  {'Rate':>10}")
    for t in topics:
        note = "" if t["definition_available"] else "  (no definition: cannot decode)"
        lines.append(f"  {t['name']:<{wn}}  {t['type']:<{wt}}  {t['count']:>8}  {t['rate_hz']:>7.2f} Hz{note}")
    lines.append("Roles:")
    for role in ROLES:
        topic = rep["roles"][role]
        why = rep["reasons"].get(role, "")
        if topic is None:
            lines.append(f"  {role:<12} -            ({why})")
        else:
            detail = rep["probes"].get(role)
            lines.append(f"  {role:<12} {topic}" + (f"  [{detail}]" if detail else ""))
            lines.append(f"  {'':<12}   why: {why.split(': ', 1)[1] if ': ' in why else why}")
    lines.append("Replay:")
    lines += [f"  - {c}" for c in rep["capabilities"]]
    return "\n".join(lines)


@click.command("inspect")
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the same information as JSON.")
@click.option("--topic", "topics", multiple=True, metavar="ROLE=NAME",
              help=f"Force the topic of a role (roles: {', '.join(ROLES)}); repeatable.")
def command(logs: tuple[Path, ...], as_json: bool, topics: tuple[str, ...]) -> None:
    """Show a log's files, topics and the topic of each role (pose, camera, detections...).

    Several ROS 1 bags given together are read as one log, merged in time.
    """
    overrides = parse_topic_overrides(topics)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        with open_log(list(logs)) as log:
            if log.message_count == 0:
                raise LogError("the log holds no messages: nothing to inspect or replay", log.path)
            roles = find_roles(log.topics, overrides)
            probes = probe_roles(log, roles)
            rep = report(log, roles, probes)
    # LogWarnings already name the file; keep each once, in order.
    rep["warnings"] = list(dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, LogWarning)))
    for text in rep["warnings"]:
        click.echo(f"pbrmap: warning: {text}", err=True)
    if as_json:
        click.echo(json.dumps(rep, indent=2, sort_keys=True))
    else:
        click.echo(render_text(rep))
