"""Message type stores: rosbags' built-in ROS types, pbrmap's shipped definitions, and a log's own.

A log is decoded with one :class:`rosbags.typesys.store.Typestore` built for
it by :func:`build_typestore`, layering (later wins):

1. the rosbags store of the log's ROS distribution (Noetic for ROS 1; the
   distribution named in a ROS 2 bag's metadata, else the latest LTS);
2. the definitions shipped in ``pbrcli/msgdefs`` (darknet_ros_msgs, MAVROS,
   geographic_msgs, and ``vision_msgs`` in the layout of that distribution);
3. the definitions stored in the log itself, which describe its bytes exactly.

``vision_msgs/Detection2DArray`` has four incompatible layouts under one name
(see ``pbrcli/msgdefs/README.md``), so a store holds exactly one of them.
"""

from __future__ import annotations

from functools import cache, lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

MSGDEFS = Path(__file__).resolve().parents[1] / "msgdefs"

#: The released layouts of vision_msgs, oldest first.
VISION_LAYOUTS: tuple[str, ...] = ("noetic", "foxy", "galactic", "humble")

#: rosbags' stores by ROS distribution name, as a ROS 2 bag's metadata spells it.
_DISTRO_STORES: dict[str, Stores] = {
    "noetic": Stores.ROS1_NOETIC,
    "dashing": Stores.ROS2_DASHING,
    "eloquent": Stores.ROS2_ELOQUENT,
    "foxy": Stores.ROS2_FOXY,
    "galactic": Stores.ROS2_GALACTIC,
    "humble": Stores.ROS2_HUMBLE,
    "iron": Stores.ROS2_IRON,
    "jazzy": Stores.ROS2_JAZZY,
}

Typesdict = dict[str, Any]


def vision_layout_for(distro: str | None, ros1: bool) -> str:
    """The vision_msgs layout a log of this ROS distribution most likely carries.

    ROS 1 logs use the Noetic layout; ROS 2 logs the layout released for their
    distribution (dashing/eloquent/foxy -> foxy, galactic -> galactic, anything
    later or unknown -> humble).
    """
    if ros1:
        return "noetic"
    name = (distro or "").lower()
    if name in ("dashing", "eloquent", "foxy"):
        return "foxy"
    if name == "galactic":
        return "galactic"
    return "humble"


def _parse_folder(folder: Path) -> Typesdict:
    typs: Typesdict = {}
    for msg in sorted(folder.glob("*/msg/*.msg")):
        name = f"{msg.parent.parent.name}/msg/{msg.stem}"
        typs.update(get_types_from_msg(msg.read_text(encoding="utf-8"), name))
    return typs


@cache
def _shipped(layout: str) -> tuple[tuple[str, Any], ...]:
    if layout not in VISION_LAYOUTS:
        raise ValueError(f"unknown vision_msgs layout {layout!r}; expected one of {VISION_LAYOUTS}")
    typs = _parse_folder(MSGDEFS / "common")
    typs.update(_parse_folder(MSGDEFS / f"vision_msgs_{layout}"))
    return tuple(sorted(typs.items()))


def shipped_types(vision_layout: str = "humble") -> Typesdict:
    """The parsed definitions shipped in ``pbrcli/msgdefs`` with one vision_msgs layout."""
    return dict(_shipped(vision_layout))


def base_store_for(distro: str | None, ros1: bool) -> Stores:
    """The rosbags built-in store matching a log (Noetic for ROS 1, else by distribution)."""
    if ros1:
        return Stores.ROS1_NOETIC
    return _DISTRO_STORES.get((distro or "").lower(), Stores.LATEST)


def parse_definition(msgtype: str, fmt: str, text: str) -> Typesdict:
    """Parse one stored message definition (``fmt`` "msg" or "idl"), with its dependencies.

    ``text`` may be the concatenated form ROS writes: the main type first, then
    ``====`` separators and ``MSG: pkg/Type`` (or ``IDL: ...``) sections.
    Raises rosbags' ``TypesysError`` (or ``ValueError``) on a malformed definition.
    """
    if fmt == "idl":
        sep = "=" * 80 + "\n"
        typs: Typesdict = {}
        if text.startswith(f"{sep}IDL: "):
            for part in text.split(sep)[1:]:
                typs.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            typs.update(get_types_from_idl(text))
        return typs
    return dict(get_types_from_msg(text, msgtype))


def build_typestore(
    *, ros1: bool, distro: str | None = None, embedded: Typesdict | None = None,
    vision_layout: str | None = None,
) -> Typestore:
    """A type store for one log: built-in types < shipped types < the log's own definitions.

    Parameters
    ----------
    ros1 : whether the log is ROS 1 (selects the Noetic store and layouts).
    distro : the ROS 2 distribution the log names, if any.
    embedded : definitions parsed from the log (see :func:`parse_definition`).
    vision_layout : force one vision_msgs layout (default: by distribution).

    Generating the code of ~150 message classes costs ~0.2 s, more than reading
    a short log, so the common case is kept cheap: rosbags' precompiled store
    plus only the types it lacks. Only a log whose stored definitions
    contradict the built-in ones pays for a full rebuild.
    """
    base = get_typestore(base_store_for(distro, ros1))
    layout = vision_layout or vision_layout_for(distro, ros1)
    extra: Typesdict = shipped_types(layout)
    extra.update(embedded or {})
    conflicts = [k for k, v in extra.items() if k in base.fielddefs and not _same_fields(base.fielddefs[k], v)]
    if not conflicts:
        new = {k: v for k, v in extra.items() if k not in base.fielddefs}
        if new:
            base.register(new)
        return base
    merged: Typesdict = dict(base.fielddefs)
    merged.update(extra)
    store = get_typestore(Stores.EMPTY)
    # The empty store already holds the builtin time types; register the rest at once.
    store.register({k: v for k, v in merged.items() if k not in store.fielddefs})
    return store


def _same_fields(have: Any, new: Any) -> bool:
    """Whether two parsed definitions have the same fields (names case-insensitive, as rosbags compares)."""
    return [(f[0].lower(), f[1]) for f in have[1]] == [(f[0].lower(), f[1]) for f in new[1]]


@lru_cache(maxsize=8)
def writer_typestore(ros1: bool, vision_layout: str) -> Typestore:
    """The (cached) store pbrmap's own writers use: built-in plus shipped types."""
    return build_typestore(ros1=ros1, vision_layout=vision_layout)
