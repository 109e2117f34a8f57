from __future__ import annotations

import os

import pytest

from pbrcli.errors import OutputError
from pbrcli.io.atomic import atomic_open, write_json


def test_interrupted_write_leaves_no_file(tmp_path) -> None:
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError), atomic_open(target) as fh:
        fh.write("half")
        raise RuntimeError("boom")
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_write_json_is_deterministic(tmp_path) -> None:
    write_json(tmp_path / "a.json", {"b": 1, "a": [1.5, 2]})
    write_json(tmp_path / "b.json", {"a": [1.5, 2], "b": 1})
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_unwritable_destination_names_the_path(tmp_path) -> None:
    # A file where a folder should be fails for root too (unlike chmod).
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    with pytest.raises(OutputError) as info:
        write_json(blocker / "x.json", {})
    assert str(blocker / "x.json") in str(info.value)


def test_outputs_follow_the_umask(tmp_path) -> None:
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "m.json", {})
    finally:
        os.umask(old)
    assert (tmp_path / "m.json").stat().st_mode & 0o777 == 0o644
