"""``pbrmap evaluate RUN --truth T``: the paper's Table I and error figures from ground truth."""

from __future__ import annotations

from pathlib import Path

import click

from pbrcli.evaluation.evaluate import (
    MATCH_DISTANCE,
    check_truth_matches_run,
    evaluate,
    table_markdown,
)
from pbrcli.evaluation.truth import load_truth
from pbrcli.io.atomic import write_json, write_text


@click.command("evaluate")
@click.argument("run", type=click.Path(path_type=Path))
@click.option("--truth", "truth_path", required=True, type=click.Path(path_type=Path),
              help="Ground-truth file written by `pbrmap simulate` (truth.json).")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for evaluation.json and evaluation.md (default RUN/evaluation).")
@click.option("--max-distance", type=click.FloatRange(min=0.0, min_open=True), default=MATCH_DISTANCE,
              show_default=True, help="Largest horizontal distance (m) at which a target matches a true PBR.")
def command(run: Path, truth_path: Path, output: Path | None, max_distance: float) -> None:
    """Score a RUN against the simulator's ground truth, beside the paper's Table I."""
    from pbrcli.pipeline.run_folder import load_run

    folder = load_run(run)
    truth = load_truth(truth_path)
    check_truth_matches_run(truth, folder.info)
    detection = None
    topic = folder.info.get("roles", {}).get("detections")
    if truth.detection_frames_file is not None and topic and folder.log_paths:
        from pbrcli.evaluation.detections import load_true_frames, logged_frames, score_frames

        detection = score_frames(logged_frames(folder.log_paths, topic),
                                 load_true_frames(truth.detection_frames_file))
    fragility = None
    frag_file = folder.path / "report" / "fragility.json"
    if frag_file.is_file():
        import json

        try:
            fragility = json.loads(frag_file.read_text()).get("pbrs")
        except (OSError, ValueError, AttributeError):
            click.echo(f"note: {frag_file}: not a readable fragility.json, alpha not evaluated")
    result = evaluate(folder.targets, truth, max_distance, detection, fragility)
    out = output or (folder.path / "evaluation")
    md = table_markdown(result)
    write_json(out / "evaluation.json", result)
    write_text(out / "evaluation.md", md)
    if result["reason"]:
        click.echo(f"note: {result['reason']}: every figure is zero")
    click.echo(md, nl=False)
    click.echo(f"written: {out / 'evaluation.json'}, {out / 'evaluation.md'}")
