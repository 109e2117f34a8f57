from __future__ import annotations

import subprocess
import sys
import tomllib


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbrcli", *args], capture_output=True, text=True, timeout=120)


def test_config_prints_valid_toml() -> None:
    out = run("config", "--set", "points.m=777")
    assert out.returncode == 0, out.stderr
    assert tomllib.loads(out.stdout)["points"]["m"] == 777


def test_bad_config_value_is_one_line_exit_2() -> None:
    out = run("config", "--set", "points.m=-3")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "points.m" in lines[0] and "Traceback" not in out.stderr
