"""bench._results.write_atomic: whole files only, ordinary permissions, no temporary left behind."""

import os
import stat

import pytest

from bench._results import write_atomic, write_json


def test_write_atomic_content_mode_and_no_leftovers(tmp_path):
    path = tmp_path / "sub" / "table.md"
    write_atomic(path, "a\n")
    write_atomic(path, b"b\n")
    assert path.read_bytes() == b"b\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    write_json(tmp_path / "x.json", {"k": 1.5})
    assert (tmp_path / "x.json").read_text() == '{\n  "k": 1.5\n}\n'
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["table.md", "x.json"]


def test_write_atomic_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "keep.txt"
    write_atomic(path, "old")
    with pytest.raises(TypeError):
        write_atomic(path, 12345)  # neither str nor bytes
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]
