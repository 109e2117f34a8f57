"""The digest that ties a RUN and a ground-truth file to the log they describe."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path


def log_digest(paths: Sequence[str | Path]) -> str:
    """SHA-256 (hex) of a log's bytes: its files concatenated in the given order, a folder's files sorted by path.

    A ROS 2 bag folder therefore digests as its metadata and storage files in
    path order, whether it is named as the folder or as its files.
    """
    h = hashlib.sha256()
    for p in map(Path, paths):
        files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
        for f in files:
            with open(f, "rb") as fh:
                while chunk := fh.read(1 << 20):
                    h.update(chunk)
    return h.hexdigest()
