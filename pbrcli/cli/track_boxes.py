"""``pbrmap track-boxes``: the SORT stage alone, MOT-Challenge detections in, tracks out.

One file: ``pbrmap track-boxes det.txt -o tracks.txt``. A folder: every
``*.txt`` in it (or every ``<SEQ>/det/det.txt`` of a MOT-Challenge tree) is
tracked, in sorted name order, and written as ``OUT/<SEQ>.txt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from pbrcli.errors import UsageError
from pbrcli.io.mot import format_tracks, read_detections, write_tracks
from pbrcli.perception.sort import SortTracker, track_frames


def _sequences(source: Path) -> list[tuple[str, Path]]:
    """(name, det file) pairs of a folder: flat ``*.txt`` files or a MOT ``<SEQ>/det/det.txt`` tree."""
    flat = sorted(p for p in source.glob("*.txt") if p.is_file())
    if flat:
        return [(p.stem, p) for p in flat]
    tree = sorted(source.glob("*/det/det.txt"))
    return [(p.parent.parent.name, p) for p in tree]


@click.command("track-boxes")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", "output_arg", type=click.Path(), required=True,
              help="Track file, or folder (when SOURCE is a folder, OUTPUT is an existing "
                   "folder or ends with /).")
@click.option("--max-age", type=click.IntRange(min=0), default=1, show_default=True,
              help="T_bbox_missing: frames a track may go unmatched before it is dropped.")
@click.option("--min-hits", type=click.IntRange(min=0), default=3, show_default=True,
              help="T_bbox_hit: consecutive matched frames before a track is reported.")
@click.option("--iou-threshold", type=click.FloatRange(0.0, 1.0), default=0.3, show_default=True,
              help="Minimum IoU of a detection-track match.")
@click.option("--startup-frames/--no-startup-frames", default=True, show_default=True,
              help="Like the original SORT, report every matched track during the first "
                   "min-hits frames of a sequence.")
@click.option("--carry-ids", is_flag=True,
              help="With a folder: continue the id counter from one sequence to the next "
                   "(the original SORT does) instead of starting each at 1.")
def command(source: Path, output_arg: str, max_age: int, min_hits: int, iou_threshold: float,
            startup_frames: bool, carry_ids: bool) -> None:
    """Track MOT-Challenge detections (frame,id,x,y,w,h,score,...) with SORT.

    Every frame from 1 to the last one in a file is processed, empty frames
    too. Output rows are frame,id,x,y,w,h,1,-1,-1,-1 (the Kalman estimate,
    %.2f), newest track first within a frame. Defaults are the original
    SORT's (max-age 1, min-hits 3, IoU 0.3).
    """
    output = Path(output_arg)
    as_folder = output.is_dir() or output_arg.endswith(("/", "\\"))
    if source.is_dir():
        jobs = _sequences(source)
        if not jobs:
            raise UsageError("folder holds no *.txt detection files (nor <SEQ>/det/det.txt)", source)
        if output.exists() and not output.is_dir():
            raise UsageError("SOURCE is a folder, so -o must be a folder", output)
        targets = [(name, det, output / f"{name}.txt") for name, det in jobs]
    else:
        dest = output / f"{source.stem}.txt" if as_folder else output
        targets = [(source.stem, source, dest)]

    next_id = 1
    frames = rows = 0
    seconds = 0.0
    for _name, det, dest in targets:
        detections = read_detections(det)
        tracker = SortTracker(max_age, min_hits, iou_threshold,
                              report_startup_frames=startup_frames,
                              first_id=next_id if carry_ids else 1)
        t0 = time.perf_counter()
        lines: list[str] = []
        for frame, tracked in track_frames(detections.by_frame(), tracker):
            lines += format_tracks(frame, tracked.ids, tracked.boxes)
        seconds += time.perf_counter() - t0
        write_tracks(dest, lines)
        next_id = tracker.next_id
        frames += detections.last_frame
        rows += len(lines)
    rate = f", {frames / seconds:.0f} frames/s tracked" if seconds > 0 else ""
    where = targets[0][2] if len(targets) == 1 else output
    click.echo(f"{len(targets)} sequence(s), {frames} frames, {rows} track rows -> {where}{rate}")
