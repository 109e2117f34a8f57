"""Figures of the report, drawn with matplotlib's Agg canvas and embedded as PNG data URIs.

Every function returns ``data:image/png;base64,...`` text for an ``<img>``,
so the report is one self-contained file. Figures are built on
:class:`matplotlib.figure.Figure` directly (no pyplot state). Lengths are
metres in the world (local ENU) frame, angles degrees, directions measured
from east counter-clockwise (matplotlib's polar convention is the same).
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

STATE_COLOURS = {
    "tracking": "#8d99ae", "converging": "#f4a259", "converged": "#2a9d8f",
    "mapped": "#1d4e89", "deregistered": "#c8553d",
}
INK, MUTED, ACCENT, CONTACT = "#1f2933", "#7b8794", "#1d4e89", "#d62828"
DPI = 110


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    fig.patch.set_facecolor("white")
    return fig


def _style(ax: object) -> None:
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)  # type: ignore[attr-defined]
    ax.tick_params(labelsize=8, colors=INK)  # type: ignore[attr-defined]


def to_data_uri(fig: Figure) -> str:
    """The figure as a PNG ``data:`` URI."""
    buf = io.BytesIO()
    fig.tight_layout(pad=0.6)
    fig.savefig(buf, format="png", dpi=DPI, facecolor="white")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def state_colour(state: str) -> str:
    """The colour of a target state, shared by the map, the timelines and the HTML."""
    return STATE_COLOURS.get(state, MUTED)


def site_map(poses: FloatArray, targets: Sequence[tuple[int, FloatArray, str]],
             lonlat_per_metre: tuple[float, float, float, float] | None = None) -> str:
    """Plan view: the flight trace (poses (N, 8)), the area flown, every target coloured by state (ids on all but the deregistered).

    ``lonlat_per_metre`` = (lon0, dlon/dx, lat0, dlat/dy) adds longitude and
    latitude axes (a local linear map, exact to millimetres over a survey).
    """
    fig = _figure(8.0, 6.0)
    ax = fig.add_subplot(1, 1, 1)
    if len(poses):
        xy = poses[:, 1:3]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        ax.fill([lo[0], hi[0], hi[0], lo[0]], [lo[1], lo[1], hi[1], hi[1]], color="#eef2f7", zorder=0,
                label="area flown")
        ax.plot(xy[:, 0], xy[:, 1], color=MUTED, lw=0.8, zorder=1, label="flight trace")
        ax.plot(*xy[0], marker="o", color=INK, ms=5, zorder=3, ls="none", label="start")
        ax.plot(*xy[-1], marker="s", color=INK, ms=5, zorder=3, ls="none", label="end")
    seen: set[str] = set()
    # Deregistered targets first, small and unlabelled: a survey leaves dozens of them around
    # each PBR (born on passes that carried the rock out of view), and their ids buried the PBRs'.
    for tid, centre, state in sorted(targets, key=lambda t: t[2] != "deregistered"):
        if not np.all(np.isfinite(centre[:2])):
            continue
        label = state if state not in seen else None
        seen.add(state)
        dropped = state == "deregistered"
        ax.scatter([centre[0]], [centre[1]], s=25 if dropped else 70, color=state_colour(state),
                   edgecolor="white", lw=0.6 if dropped else 1.0, alpha=0.7 if dropped else 1.0,
                   zorder=3.5 if dropped else 4, label=label)
        if not dropped:
            ax.annotate(str(tid), (centre[0], centre[1]), xytext=(5, 5), textcoords="offset points",
                        fontsize=9, fontweight="bold", color=INK, zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)", fontsize=9)
    ax.set_ylabel("north (m)", fontsize=9)
    ax.grid(True, color="#e4e7eb", lw=0.6)
    _style(ax)
    if lonlat_per_metre is not None:
        lon0, dlon, lat0, dlat = lonlat_per_metre

        def to_lon(x: Any) -> Any:
            return lon0 + np.asarray(x) * dlon

        def from_lon(v: Any) -> Any:
            return (np.asarray(v) - lon0) / dlon

        def to_lat(y: Any) -> Any:
            return lat0 + np.asarray(y) * dlat

        def from_lat(v: Any) -> Any:
            return (np.asarray(v) - lat0) / dlat

        top = ax.secondary_xaxis("top", functions=(to_lon, from_lon))
        right = ax.secondary_yaxis("right", functions=(to_lat, from_lat))
        top.set_xlabel("longitude (deg)", fontsize=9)
        right.set_ylabel("latitude (deg)", fontsize=9)
        top.xaxis.set_major_formatter(ScalarFormatter(useOffset=False))
        right.yaxis.set_major_formatter(ScalarFormatter(useOffset=False))
        for sec in (top, right):
            sec.tick_params(labelsize=7)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=7, frameon=False)
    return to_data_uri(fig)


def cloud_views(points: FloatArray, labels: NDArray[np.int8] | None, com: FloatArray | None,
                contact_z: float | None, max_points: int = 6000) -> str:
    """Three orthographic views of a PBR cloud (top, looking north, looking east).

    Rock points are coloured by height, ground grey, pedestal tan, the basal
    contact red; the centre of mass is a star and the contact plane a dashed line.
    """
    fig = _figure(10.5, 3.6)
    pts = np.asarray(points, dtype=float)
    lab = np.zeros(len(pts), dtype=np.int8) if labels is None else np.asarray(labels)
    if len(pts) > max_points:  # evenly spaced, deterministic
        keep = np.linspace(0, len(pts) - 1, max_points).astype(int)
        pts, lab = pts[keep], lab[keep]
    views = (("top (plan)", 0, 1, "east (m)", "north (m)"), ("looking north", 0, 2, "east (m)", "up (m)"),
             ("looking east", 1, 2, "north (m)", "up (m)"))
    z = pts[:, 2] if len(pts) else np.zeros(0)
    for k, (title, i, j, xl, yl) in enumerate(views):
        ax = fig.add_subplot(1, 3, k + 1)
        # Draw far points first: high last from above, near (south / west) last from the side.
        order = np.argsort(z) if k == 0 else np.argsort(-pts[:, 3 - i - j])
        p, lb = pts[order], lab[order]
        other = lb <= 1
        ax.scatter(p[other, i], p[other, j], s=1.0, color="#c3c9d0", lw=0)
        ped = lb == 2
        ax.scatter(p[ped, i], p[ped, j], s=1.2, color="#c9a66b", lw=0)
        rock = lb >= 3
        if rock.any():
            ax.scatter(p[rock, i], p[rock, j], s=1.2, c=p[rock, 2], cmap="viridis", lw=0)
        con = lb == 4
        ax.scatter(p[con, i], p[con, j], s=2.0, color=CONTACT, lw=0)
        if com is not None:
            ax.plot(com[i], com[j], marker="*", ms=12, color="#ffb703", mec=INK, mew=0.8, ls="none")
        if contact_z is not None and k > 0:
            ax.axhline(contact_z, color=CONTACT, lw=0.8, ls="--")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title, fontsize=9, color=INK)
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel(yl, fontsize=8)
        _style(ax)
    return to_data_uri(fig)


def contact_figure(outline: FloatArray, contact_xy: FloatArray, com: FloatArray,
                   direction: float, alpha_deg: float) -> str:
    """The basal contact seen from above: points, convex outline, plumb point of the COM, tipping direction."""
    fig = _figure(4.2, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    ring = np.vstack([outline, outline[:1]])
    ax.fill(ring[:, 0], ring[:, 1], color="#fde2e2", zorder=0)
    ax.plot(ring[:, 0], ring[:, 1], color=CONTACT, lw=1.4, label="contact outline")
    ax.scatter(contact_xy[:, 0], contact_xy[:, 1], s=3, color="#9b2226", lw=0, label="contact points")
    ax.plot(com[0], com[1], marker="+", ms=14, mew=2, color=INK, ls="none", label="COM plumb point")
    span = float(np.ptp(outline, axis=0).max()) if len(outline) else 1.0
    u = np.array([np.cos(direction), np.sin(direction)]) * 0.35 * span
    ax.annotate("", xy=(com[0] + u[0], com[1] + u[1]), xytext=(com[0], com[1]),
                arrowprops={"arrowstyle": "->", "color": ACCENT, "lw": 1.6})
    ax.text(com[0] + u[0], com[1] + u[1], f" tips here\n alpha {alpha_deg:.1f} deg", fontsize=8, color=ACCENT)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)", fontsize=8)
    ax.set_ylabel("north (m)", fontsize=8)
    ax.grid(True, color="#eef0f2", lw=0.6)
    ax.legend(fontsize=7, loc="lower left", framealpha=0.9)
    _style(ax)
    return to_data_uri(fig)


def alpha_polar(theta: FloatArray, alpha_theta: FloatArray, alpha: float, direction: float) -> str:
    """Tipping angle (deg) against the direction of the push, as a polar plot (east = 0, north = 90)."""
    fig = _figure(4.0, 4.0)
    ax: Any = fig.add_subplot(1, 1, 1, projection="polar")
    t = np.append(theta, theta[0])
    a = np.degrees(np.append(alpha_theta, alpha_theta[0]))
    ax.plot(t, a, color=ACCENT, lw=1.6)
    ax.fill(t, a, color=ACCENT, alpha=0.12)
    ax.plot([direction], [np.degrees(alpha)], marker="o", color=CONTACT, ms=7, ls="none")
    ax.set_xticks(np.radians([0, 90, 180, 270]), ["E", "N", "W", "S"], fontsize=9)
    ax.set_rlabel_position(112.5)
    ax.tick_params(axis="y", labelsize=7)
    ax.set_title("alpha by direction (deg)", fontsize=9, color=INK, pad=12)
    return to_data_uri(fig)


def state_timeline(states: Sequence[tuple[float, str]], seen_t: Sequence[float], t0: float, t1: float) -> str:
    """The target's states over log time (s from the start), with a tick for every frame that saw it."""
    fig = _figure(8.0, 1.35)
    ax = fig.add_subplot(1, 1, 1)
    ends = [t for t, _ in states[1:]] + [t1]
    for (t, state), end in zip(states, ends, strict=True):
        ax.barh(0.6, max(end - t, 0.0), left=t - t0, height=0.5, color=state_colour(state), edgecolor="white")
        if end - t > 0.08 * max(t1 - t0, 1e-9):
            ax.text(t - t0 + 0.5 * (end - t), 0.6, state, ha="center", va="center", fontsize=7, color="white")
    if len(seen_t):
        ax.vlines(np.asarray(seen_t) - t0, 0.0, 0.25, color=INK, lw=0.5)
    ax.set_xlim(0, max(t1 - t0, 1e-9))
    ax.set_ylim(-0.05, 0.95)
    ax.set_yticks([0.12, 0.6], ["frames", "state"], fontsize=7)
    ax.set_xlabel("log time from start (s)", fontsize=8)
    _style(ax)
    return to_data_uri(fig)


def fragility_histograms(alpha_deg: Sequence[float], accel_g: Sequence[float]) -> str:
    """The site's distribution of minimum tipping angles (deg) and toppling accelerations (g)."""
    fig = _figure(9.0, 3.0)
    for k, (values, xl, colour) in enumerate(((alpha_deg, "minimum tipping angle alpha (deg)", ACCENT),
                                              (accel_g, "toppling acceleration g tan(alpha) (g)", "#2a9d8f"))):
        ax = fig.add_subplot(1, 2, k + 1)
        v = np.asarray(values, dtype=float)
        if len(v):
            bins = np.histogram_bin_edges(v, bins=min(12, max(4, len(v))))
            ax.hist(v, bins=[float(b) for b in bins], color=colour, edgecolor="white")
        else:
            ax.text(0.5, 0.5, "no PBR with a computed alpha", ha="center", va="center",
                    transform=ax.transAxes, fontsize=9, color=MUTED)
        ax.set_xlabel(xl, fontsize=8)
        ax.set_ylabel("PBRs", fontsize=8)
        _style(ax)
    return to_data_uri(fig)
