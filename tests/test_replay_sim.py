"""Replay on a simulated survey (``pbrcli.sim``) with the paper's worst-case detector model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.config import Config
from pbrcli.pipeline.run_folder import load_run
from pbrcli.pipeline.source import replay_log

# a small world, like the simulator's own tests: one PBR, one distractor boulder. The rock is 2 m:
# the converged rule (KLD < 0.01 for three keyframe updates) is the authors', and the KLD that
# the 0.1 m update noise alone causes grows as the cloud shrinks (about 0.009 for a cloud of 0.3 m
# standard deviation), so a 1.2 m rock converges on some seeds only (1 of 5 measured, 5 of 5 at 2 m).
TINY = """
name = "tiny-replay"
seed = 5
[area]
min = [-6.0, -5.0]
max = [6.0, 5.0]
margin = 6.0
resolution = 0.3
[camera]
width = 320
height = 240
rate_hz = 1.0
estimation_rate_hz = 0.25
search_rate_hz = 0.1
[flight]
altitude = 8.0
[[pbr]]
position = [1.5, 0.5]
size = 2.0
pedestal_height = 0.6
[[distractor]]
position = [-3.5, 2.5]
size = 1.3
"""


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from pbrcli.sim.scenario import parse_scenario
    from pbrcli.sim.survey import simulate

    root = tmp_path_factory.mktemp("simreplay")
    sc = parse_scenario(TINY, root / "tiny.toml")
    result = simulate(sc, Config(), root / "tiny.bag")  # default detector: precision 88.7 %, recall 78.3 %
    truth = json.loads(Path(result.truth).read_text())
    replayed = replay_log([result.log], root / "RUN", Config(), record=False)
    return {"truth": truth, "result": replayed, "run": load_run(root / "RUN")}


@pytest.mark.slow
def test_replay_of_a_simulated_survey_finds_the_pbr_and_it_converges(simulated: dict[str, Any]) -> None:
    truth, run = simulated["truth"], simulated["run"]
    pbrs = [np.array(p["centre"]) for p in truth["pbrs"]]
    converged = [t for t in run.targets if t["state"] in ("converged", "mapped")]
    assert converged, [(t["id"], t["state"]) for t in run.targets]
    for c in pbrs:  # every PBR has a converged target over it
        d = [np.hypot(*(np.array(t["centre"][:2]) - c[:2])) for t in converged]
        assert min(d) < 0.7, (c, [t["centre"] for t in converged])
    for t in converged:  # and every converged target is a PBR (none born of false positives)
        assert min(np.hypot(*(np.array(t["centre"][:2]) - c[:2])) for c in pbrs) < 1.0
    s = run.info["summary"]
    assert s["frames_used"] == s["detection_messages"] and not s["bad_messages"]
    # the simulated camera is on a gimbal: its mount comes from /tf (docs/simulator.md)
    assert run.info["T_b_c_source"] == "tf" and run.info["mount"]["dynamic"] and run.info["ground_z"] is not None
    # targets not over a PBR ended deregistered
    for t in run.targets:
        if min(np.hypot(*(np.array(t["centre"][:2]) - c[:2])) for c in pbrs) > 1.5:
            assert t["state"] == "deregistered", t["id"]
