"""``pbrmap simulate SCENARIO -o LOG``: fly a simulated survey and write its log and ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from pbrcli.cli._common import build_config, config_options, progress_bar, quiet_option


@click.command("simulate")
@click.argument("scenario")
@click.option("-o", "--output", "log_path", required=True, type=click.Path(path_type=Path),
              help="The log to write (a .bag file for ros1, a bag folder for ros2-mcap).")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Ground-truth JSON (default: beside the log, <name>.truth.json).")
@click.option("--format", "fmt", type=click.Choice(["ros1", "ros2-mcap", "ros2-sqlite3"]), default="ros1",
              show_default=True, help="Log format: ROS 1 bag with the authors' topics, or a ROS 2 bag "
              "with RealSense-style topics and vision_msgs detections.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=None, help="Override the scenario's seed.")
@click.option("--precision", type=click.FloatRange(0.05, 1.0), default=None,
              help="Detector model's target precision (default: the scenario's, else 0.887).")
@click.option("--recall", type=click.FloatRange(0.0, 1.0), default=None,
              help="Detector model's target recall (default: the scenario's, else 0.783).")
@click.option("--closed-loop", is_flag=True,
              help="Run the replay pipeline live and fly what its motion supervisor decides (the authors' "
              "system); the decisions are written beside the log as <name>.decisions.jsonl.")
@config_options
@quiet_option
def command(scenario: str, log_path: Path, truth_path: Path | None, fmt: str, seed: int | None,
            precision: float | None, recall: float | None, closed_loop: bool, config_path: Path | None,
            overrides: tuple[str, ...], quiet: bool) -> None:
    """Simulate the scripted survey of SCENARIO (a TOML file, or a shipped name:
    granite_dells, blender_field) and write a flight log plus its ground truth.

    The flight takes off, searches the area on a lawn-mower, flies the
    estimation circle and the mapping circles of each PBR, and lands. The
    log holds poses, GPS, compressed colour and depth, camera info, the
    camera mount and a detector model's boxes; the truth file holds every
    PBR's centre, b-cylinder, volume, centre of mass, contact and minimum
    tipping angle, with one mesh per PBR and the true trajectory.

    With --closed-loop the UAV searches on the lawn-mower while the very
    pipeline of `pbrmap replay` runs on what it logs, and flies the
    estimation circles and mapping circles its motion supervisor decides;
    `pbrmap replay` of the log repeats those decisions at the same times.
    """
    from pbrcli.sim.scenario import load_scenario
    from pbrcli.sim.survey import simulate

    cfg = build_config(config_path, overrides)
    sc = load_scenario(scenario)
    if closed_loop:
        _closed_loop(sc, cfg, log_path, truth_path, fmt, seed, precision, recall, quiet)
        return
    with progress_bar("simulate", quiet, unit="tick") as progress:
        result = simulate(sc, cfg, log_path, truth_path, fmt, seed, precision, recall, progress)
    c = result.counts
    click.echo(f"{result.log}: {result.duration:.0f} s flight, {c['poses']} poses, {c['frames']} colour+depth "
               f"frames, {c['detections']} detection messages")
    click.echo(f"detector: precision {100 * result.precision:.1f} %, recall {100 * result.recall:.1f} % "
               f"(IoU > 0.5)")
    click.echo(f"truth: {result.truth}")


def _closed_loop(sc: Any, cfg: Any, log_path: Path, truth_path: Path | None, fmt: str, seed: int | None,
                 precision: float | None, recall: float | None, quiet: bool) -> None:
    """``--closed-loop``: fly, print what was decided and mapped."""
    from pbrcli.sim.closed_loop import simulate_closed_loop

    with progress_bar("closed loop", quiet, unit="s", bar_format="{desc}: {n:.0f} s flown [{elapsed}]") as progress:
        result = simulate_closed_loop(sc, cfg, log_path, truth_path, fmt, seed, precision, recall, progress)
    c = result.counts
    click.echo(f"{result.log}: {result.duration:.0f} s closed-loop flight, {c['poses']} poses, "
               f"{c['frames']} colour+depth frames, {c['detections']} detection messages")
    click.echo(f"detector: precision {100 * result.precision:.1f} %, recall {100 * result.recall:.1f} % "
               f"(IoU > 0.5)")
    mapped = ", ".join(str(i) for i in result.mapped) or "none"
    click.echo(f"motion: {len(result.decisions)} decisions, targets mapped: {mapped} "
               f"({result.decisions_path.name})")
    click.echo(f"truth: {result.truth}")
