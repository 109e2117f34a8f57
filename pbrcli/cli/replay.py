"""``pbrmap replay LOG... -o RUN``: the perception pipeline over a flight log, into a RUN folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from pbrcli.cli._common import build_config, config_options, progress_bar, quiet_option
from pbrcli.errors import UsageError


def _role_overrides(items: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        role, sep, name = item.partition("=")
        if not sep or not role.strip() or not name.strip():
            raise UsageError(f"--topic {item!r} must look like ROLE=TOPIC, e.g. --topic pose=/mavros/local_position/pose")
        out[role.strip()] = name.strip()
    return out


@click.command("replay")
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", "run_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="RUN folder to write (new, empty, or an earlier RUN to replace).")
@config_options
@click.option("--topic", "topics", multiple=True, metavar="ROLE=NAME",
              help="Use topic NAME for ROLE (pose, camera_info, color, depth, detections, gps, tf_static); repeatable.")
@click.option("--images", is_flag=True, help="Decode the colour images and put them in the recording (slower).")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=None,
              help="Seed of the run's random generator (overrides the configuration's seed).")
@click.option("--no-recording", is_flag=True, help="Do not write recording.rrd.")
@click.option("--detector", "detector_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Run this YOLO-style ONNX model on the logged colour images instead of reading logged boxes.")
@click.option("--detector-conf", type=click.FloatRange(0.0, 1.0), default=0.25, show_default=True,
              help="Detector confidence threshold.")
@click.option("--detector-nms", type=click.FloatRange(0.0, 1.0), default=0.45, show_default=True,
              help="Detector non-maximum suppression IoU threshold.")
@click.option("--detector-input", type=click.IntRange(32, 4096), default=640, show_default=True,
              help="Detector input size (px, square).")
@quiet_option
def command(logs: tuple[Path, ...], run_dir: Path, config_path: Path | None, overrides: tuple[str, ...],
            topics: tuple[str, ...], images: bool, seed: int | None, no_recording: bool,
            detector_path: Path | None, detector_conf: float, detector_nms: float, detector_input: int,
            quiet: bool) -> None:
    """Replay LOG (ROS 1 bags, a ROS 2 bag, or an MCAP file) through SORT and 3D points tracking.

    Writes RUN/targets.json, events.jsonl, poses.npy, points/, config.toml,
    run.json and recording.rrd (docs/run-folder.md), and prints a summary:
    targets per state, frames used and skipped and why, bad messages.
    """

    from pbrcli.pipeline.source import replay_log
    from pbrcli.pipeline.summary import summary_text

    cfg = build_config(config_path, overrides)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    roles = _role_overrides(topics)
    detector = None
    if detector_path is not None:
        from pbrcli.perception.detector import OnnxDetector

        detector = OnnxDetector(detector_path, detector_conf, detector_nms, detector_input)
    bar_format = "{desc}: {percentage:3.0f}% |{bar}| {n:.0f}/{total:.0f} s of log [{elapsed}<{remaining}]"
    with progress_bar("replay", quiet, unit="s", bar_format=bar_format) as progress:
        result = replay_log(list(logs), run_dir, cfg, role_overrides=roles, images=images,
                            record=not no_recording, progress=progress, detector=detector)
    summary = dict(result.info["summary"])
    summary["elapsed_s"] = result.elapsed_s
    click.echo(summary_text(summary, result.targets, str(run_dir)))
