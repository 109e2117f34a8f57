"""``pbrmap view RUN``: open a replay's Rerun recording."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import click

from pbrcli.errors import RunFolderError


def has_display() -> bool:
    """True when a graphical session is reachable ($DISPLAY or $WAYLAND_DISPLAY set, or macOS/Windows)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str | None:
    """The ``rerun`` viewer beside this Python (the rerun-sdk installs it), else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


@click.command("view")
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option("--print-only", is_flag=True, help="Only print how to open the recording.")
def command(run_dir: Path, print_only: bool) -> None:
    """Open RUN/recording.rrd in the Rerun viewer (or say how to, without a display)."""
    rrd = run_dir / "recording.rrd"
    if not run_dir.is_dir():
        raise RunFolderError("not a folder (expected a RUN folder made by pbrmap replay)", run_dir)
    if not rrd.is_file():
        raise RunFolderError("no recording.rrd in this RUN (was it replayed with --no-recording?)", run_dir)
    exe = rerun_executable()
    how = f"rerun {rrd}"
    if print_only or not has_display() or exe is None:
        reason = "no display ($DISPLAY / $WAYLAND_DISPLAY unset)" if not has_display() else (
            "the rerun viewer is not installed" if exe is None else "as asked")
        click.echo(f"recording: {rrd}\nopen it with:  {how}\n({reason}; on another machine: pip install rerun-sdk)")
        return
    click.echo(f"opening {rrd} in the Rerun viewer")
    # a list argv, no shell: the path is the user's own
    subprocess.run([exe, str(rrd)], check=False)
