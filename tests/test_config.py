from __future__ import annotations

import tomllib

import pytest

from pbrcli.config import Config, config_to_toml, load_config
from pbrcli.errors import ConfigError


def test_defaults_are_the_authors_values() -> None:
    cfg = Config()
    assert cfg.points.m == 2000
    assert (cfg.points.depth_min, cfg.points.depth_max) == (3.0, 18.0)
    assert cfg.points.noise_std == 0.1
    assert (cfg.points.w1, cfg.points.w2) == (0.2, 0.8)
    assert cfg.points.h_c == 3.0 and cfg.points.kld_threshold == 0.01 and cfg.points.n_kld == 3
    # T_pts_missing: the authors' 10 iterations of a 2 Hz timer (5 s), as iterations of a 10 Hz detector.
    assert cfg.points.t_pts_missing == 50 and cfg.points.timer_hz == 2.0
    assert cfg.sort.iou_threshold == 0.3
    assert cfg.motion.r_m == 1.5 and cfg.motion.beta_deg == 40.0 and cfg.motion.waypoints_per_circle == 15
    assert cfg.reconstruction.compact_voxel == 0.05
    assert cfg.camera.extrinsic_translation == (0.10, 0.0, -0.01)


def test_toml_round_trip(tmp_path) -> None:
    cfg = load_config(None, ["points.m=500", "reconstruction.method=sfm", "points.h_c=2.65"])
    text = config_to_toml(cfg)
    tomllib.loads(text)  # valid TOML
    path = tmp_path / "c.toml"
    path.write_text(text)
    again = load_config(path)
    assert again == cfg
    assert again.points.m == 500 and again.reconstruction.method == "sfm"


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("points.nope=1", "unknown configuration key 'points.nope'"),
        ("nosection.m=1", "unknown configuration key 'nosection'"),
        ("points.m=5", "'points.m' = 5 is out of range: allowed [10, 1000000]"),
        ("points.m=1.5", "whole number"),
        ("motion.v_max=0", "'motion.v_max' = 0 is out of range: allowed (0.0, 100.0]"),
        ("reconstruction.method=nerf", "one of rgbd, sfm"),
        ("points.depth_min=20", "must be below 'points.depth_max'"),
        ("points.w1=0.5", "add up to 1"),
    ],
)
def test_bad_values_are_refused_naming_the_key(override: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(None, [override])
    assert words in str(info.value)


def test_bad_file_names_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[points]\nm = 'many'\n")
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    assert str(bad) in str(info.value) and "points.m" in str(info.value)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
