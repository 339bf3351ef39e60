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


def test_provenance_names_the_cpu_and_the_exact_code():
    import re

    from bench._results import ISA_FLAGS, cpu_info, git_revision, provenance

    cpu = cpu_info()
    assert cpu["model"] and set(cpu["isa"]) <= set(ISA_FLAGS)
    assert ("avx2" in cpu["isa"]) == ("avx2" in open("/proc/cpuinfo").read().split())
    rev = git_revision()
    # a clean tree: the commit; a dirty one: the commit and a hash of its diff
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty\.[0-9a-f]{12})?", rev), rev
    assert provenance(["x"])["machine"]["cpu"] == cpu
