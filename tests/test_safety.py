"""Safe by construction: no unsafe deserialisation, eval or shell anywhere in the package."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pbrcli.io.names import safe_name

PACKAGE = Path(__file__).resolve().parents[1] / "pbrcli"

FORBIDDEN = {
    "pickle": re.compile(r"^\s*(import pickle|from pickle import)|\bpickle\.loads?\(", re.M),
    "eval/exec": re.compile(r"(?<![\w.])(eval|exec)\("),
    "shell=True": re.compile(r"shell\s*=\s*True"),
    "unsafe yaml": re.compile(r"yaml\.(load|unsafe_load|full_load)\("),
    "os.system": re.compile(r"\bos\.system\("),
    "np.load with pickles": re.compile(r"allow_pickle\s*=\s*True"),
}


def sources() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py"))


def test_package_has_sources() -> None:
    assert len(sources()) > 10


@pytest.mark.parametrize("what", sorted(FORBIDDEN))
def test_no_unsafe_constructs(what: str) -> None:
    pattern = FORBIDDEN[what]
    hits = [f"{p.relative_to(PACKAGE.parent)}:{text[: m.start()].count(chr(10)) + 1}"
            for p in sources() for text in [p.read_text(encoding="utf-8")] for m in pattern.finditer(text)]
    assert hits == [], f"{what} found at {hits}"


@pytest.mark.parametrize("name", ["../../etc/passwd", "/r200/rgb/image_raw", "..", ".", "", "a" * 300, "rock:1?*"])
def test_safe_name_never_escapes(name: str) -> None:
    out = safe_name(name)
    assert out and "/" not in out and "\\" not in out and not out.startswith(".")
    assert len(out) <= 80
    assert re.fullmatch(r"[A-Za-z0-9_.-]+", out)


def test_safe_name_keeps_plain_names_and_separates_clashes() -> None:
    assert safe_name("target_0001") == "target_0001"
    assert safe_name("a/b") != safe_name("a_b")
