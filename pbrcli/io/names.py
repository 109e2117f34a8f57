"""Turning names taken from a log (topics, frame ids, class names) into safe file names.

A log is other people's data: a topic called ``../../etc/x`` must never become
a path outside the output folder. :func:`safe_name` keeps letters, digits,
``-``, ``_`` and ``.``, replaces everything else with ``_``, never returns a
name that is empty, ``.``/``..`` or starts with a dot, and caps the length.
"""

from __future__ import annotations

import hashlib
import re

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_name(name: str, max_length: int = 80) -> str:
    """A file-name-safe version of ``name`` (deterministic; distinct inputs that clash get a hash suffix)."""
    cleaned = _UNSAFE.sub("_", name).strip("._") or "unnamed"
    if cleaned != name or len(cleaned) > max_length:
        digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
        cleaned = f"{cleaned[: max_length - 9]}_{digest}"
    return cleaned
