"""Atomic output: a file appears under its final name complete, or not at all.

Writers write to a temporary name in the same folder, flush and fsync, then
``os.replace`` it over the final name. An interrupted command (Ctrl-C, SIGKILL,
full disk) therefore never leaves a half file that a later command would
trust; a failed write removes its temporary file and raises
:class:`~pbrcli.errors.OutputError` naming the path.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from pbrcli.errors import OutputError


def _explain(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno is None and " requested and " in str(exc) and str(exc).endswith(" written"):
        # numpy's writers report a short fwrite without an errno ("6000 requested and 4064
        # written"): on a local file that is the device filling up.
        return f"no space left on the device ({exc})"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "permission denied (read-only folder?)"
    return exc.strerror or str(exc)


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


TEMPORARY_SUFFIX = ".tmp-pbrmap"


def is_temporary(name: str) -> bool:
    """True for the name of one of pbrmap's temporary files (``.<final name>.<random>.tmp-pbrmap``)."""
    return name.startswith(".") and name.endswith(TEMPORARY_SUFFIX)


def remove_temporaries(folder: Path) -> int:
    """Remove pbrmap's temporary files directly in ``folder`` (not below it); how many there were.

    Only a process killed outright (SIGKILL, power loss) leaves one: every
    other exit removes its own. A command that is about to rewrite a
    folder's outputs calls this first, so that a killed run's half files do
    not stay for ever. Two commands writing the same folder at once are not
    supported anyway.
    """
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if is_temporary(p.name) and p.is_file():
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    n += 1
    return n


def temporary_path(final: Path) -> Path:
    """A fresh temporary path beside ``final`` (same file system, so rename is atomic).

    mkstemp creates the file 0600; outputs are meant to be shared (a RUN folder
    is copied to other machines and users), so the mode follows the umask as
    for any file the user creates.
    """
    fd, name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=TEMPORARY_SUFFIX, dir=final.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(final: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it is fsynced and renamed to ``final``.

    For writers that want a path rather than a file object (rosbags, Open3D,
    laspy). On any exception the temporary file is removed.
    """
    final = Path(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = temporary_path(final)
    except OSError as exc:
        raise OutputError(_explain(exc), final) from exc
    try:
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, final)
        _fsync_dir(final.parent)
    except OSError as exc:
        _remove(tmp)
        raise OutputError(_explain(exc), final) from exc
    except BaseException:
        _remove(tmp)
        raise


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        if path.is_dir():
            import shutil

            shutil.rmtree(path)
        else:
            path.unlink()


@contextlib.contextmanager
def atomic_open(final: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open ``final`` for writing through a temporary file (text by default, ``"wb"`` for bytes)."""
    with atomic_path(final) as tmp:
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": encoding, "newline": "\n"}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_text(final: str | Path, text: str) -> None:
    """Write ``text`` to ``final`` atomically."""
    with atomic_open(final) as fh:
        fh.write(text)


def write_bytes(final: str | Path, data: bytes) -> None:
    """Write ``data`` to ``final`` atomically."""
    with atomic_open(final, "wb") as fh:
        fh.write(data)


def write_json(final: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (byte-identical for equal objects)."""
    write_text(final, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")
