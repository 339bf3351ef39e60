"""common: atomic writes (whole files only, ordinary permissions, no temporary left
behind), provenance, thread pinning, and the import rule that keeps common at the bottom."""

import ast
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from common.io import atomic_path, write_atomic, write_json
from common.threads import THREAD_VARS, pin_env, set_threads, thread_env

def _sources(repo: Path, package: str) -> list[Path]:
    """The package's source files, read as text by the rules below: never none, or a rule would
    pass without checking anything."""
    found = sorted((repo / package).rglob("*.py"))
    assert (repo / package / "__init__.py") in found, f"no package {package}/ under {repo}"
    return found


def _mode_of_new_files() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def test_write_atomic_content_mode_and_no_leftovers(tmp_path):
    path = tmp_path / "sub" / "table.md"
    write_atomic(path, "a\n")
    write_atomic(path, b"b\n")
    assert path.read_bytes() == b"b\n"
    assert stat.S_IMODE(path.stat().st_mode) == _mode_of_new_files()  # not mkstemp's 0600
    write_json(tmp_path / "x.json", {"k": 1.5})
    assert (tmp_path / "x.json").read_text() == '{\n  "k": 1.5\n}\n'
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["table.md", "x.json"]


def test_write_atomic_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "keep.txt"
    write_atomic(path, "old")
    with pytest.raises(TypeError):
        write_atomic(path, 12345)  # neither str nor bytes
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_atomic_path_renames_on_success(tmp_path):
    path = tmp_path / "new" / "fig.png"
    with atomic_path(path) as tmp:
        assert tmp.parent == path.parent and tmp != path and not path.exists()
        tmp.write_bytes(b"png")
    assert path.read_bytes() == b"png"
    assert stat.S_IMODE(path.stat().st_mode) == _mode_of_new_files()
    assert [p.name for p in path.parent.iterdir()] == ["fig.png"]


def test_atomic_path_leaves_nothing_behind_on_an_error(tmp_path):
    path = tmp_path / "fig.png"
    with pytest.raises(RuntimeError, match="writer failed"):
        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == []  # no target, no temporary
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            raise RuntimeError("writer failed")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_provenance_names_the_cpu_and_the_exact_code():
    import re

    from common.provenance import ISA_FLAGS, cpu_info, git_revision, provenance

    cpu = cpu_info()
    assert cpu["model"] and set(cpu["isa"]) <= set(ISA_FLAGS)
    assert ("avx2" in cpu["isa"]) == ("avx2" in open("/proc/cpuinfo").read().split())
    info = open("/proc/cpuinfo").read()
    family = next(line.split(":")[1].strip() for line in info.splitlines() if line.startswith("cpu family"))
    assert f"family {family}, model " in cpu["model"]
    rev = git_revision()
    # a clean tree: the commit; a dirty one: the commit and a hash of its diff
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty\.[0-9a-f]{12})?", rev), rev
    assert provenance(["x"])["machine"]["cpu"] == cpu


def test_git_revision_finds_the_repository_from_any_directory(tmp_path, monkeypatch):
    from common.provenance import git_changes, git_revision

    here = git_revision()
    monkeypatch.chdir(tmp_path)  # not a repository: git runs in common's own repository
    assert git_revision() == here
    assert isinstance(git_changes("common"), list)


# ---------------------------------------------------------------- where files are
def test_paths_packaged_data_committed_results_and_outputs(tmp_path, monkeypatch, repo):
    import agents
    import models
    from common import paths

    assert paths.checkout() == repo
    assert agents.DEFAULT_POLICY == paths.package_path("agents", "trained", "policy.pt")
    assert agents.DEFAULT_POLICY.is_file()
    assert paths.package_path("models", "xml") == models.XML_DIR and (models.XML_DIR / "scene.xml").is_file()
    monkeypatch.chdir(tmp_path)
    assert paths.committed("results", "starts") == repo / "results" / "starts"  # from anywhere
    assert paths.output("results", "ppo") == tmp_path / "results" / "ppo"  # where the command runs
    assert paths.shown(repo / "results" / "benchmark.md") == "results/benchmark.md"
    assert paths.shown(tmp_path / "x.md") == str(tmp_path / "x.md")


def test_paths_without_a_checkout(tmp_path, monkeypatch, repo):
    """An installed wheel: committed results come from the current directory, and no git
    revision is claimed (git would find whatever repository encloses site-packages)."""
    from common import paths, provenance

    monkeypatch.setattr(paths, "checkout", lambda: None)
    monkeypatch.chdir(tmp_path)
    assert paths.committed("results", "starts") == tmp_path / "results" / "starts"
    assert paths.shown(repo / "results" / "benchmark.md") == str(repo / "results" / "benchmark.md")
    assert provenance.git_revision() == "unknown" and provenance.git_changes() == []


def test_package_data_is_declared_for_a_wheel(repo):
    """What the code finds inside its packages is in pyproject's package-data, so a wheel has it."""
    import fnmatch
    import tomllib

    declared = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    needed = ["agents/trained/policy.pt", "models/xml/scene.xml", "models/xml/vessel.xml",
              "bench/peers/run_lineartree.py", "envs/_plugin/hydrodynamics.c"]
    for path in needed:
        package, _, rest = path.partition("/")
        assert (repo / path).is_file(), path
        assert any(fnmatch.fnmatch(rest, g) for g in declared.get(package, [])), f"{path} is not package data"


@pytest.mark.parametrize("package", ["agents", "bench", "common", "lmt"])
def test_no_paths_from_file_outside_common_paths(package, repo):
    """Paths come from common.paths, not from each module's own ``__file__``."""
    bad = []
    for path in _sources(repo, package):
        if path == repo / "common" / "paths.py":
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        bad += [f"{path.relative_to(repo)}:{n.lineno}" for n in ast.walk(tree)
                if isinstance(n, ast.Name) and n.id == "__file__"]
    assert not bad, "\n".join(bad)


def test_thread_env_and_pin_env(monkeypatch):
    env = thread_env(2)
    assert env == {**{v: "2" for v in THREAD_VARS}, "OMP_WAIT_POLICY": "PASSIVE"}
    for var in (*THREAD_VARS, "OMP_WAIT_POLICY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    pin_env(1)
    assert os.environ["OMP_NUM_THREADS"] == "1" and os.environ["NUMBA_NUM_THREADS"] == "1"
    assert os.environ["MKL_NUM_THREADS"] == "3"  # a variable set already wins
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"


def test_set_threads_sets_torch_where_imported():
    import torch

    before = torch.get_num_threads()
    try:
        set_threads(1)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_common_imports_nothing_heavy_and_set_threads_imports_nothing(repo):
    # A fresh interpreter: numba's threading layer, once launched, should not be in this
    # process (with its OpenMP layer a later fork() aborts).
    code = ("import sys, common, common.io, common.paths, common.provenance, common.threads as t\n"
            "t.set_threads(1, numba=True)\n"
            "assert not {'numpy', 'torch', 'numba'} & set(sys.modules), sys.modules.keys()\n"
            "import numba\n"
            "t.set_threads(1, numba=True)\n"
            "assert numba.get_num_threads() == 1\n")
    env = dict(os.environ, NUMBA_NUM_THREADS="2")
    r = subprocess.run([sys.executable, "-c", code], cwd=repo, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# ---------------------------------------------------------------- the import rule
# Imports point one way: envs <- agents <- bench; lmt standalone (it imports none of them, and
# agents' tree actor and bench use it as a library); common at the bottom.
PROJECT = {"common", "envs", "models", "agents", "lmt", "bench"}
FORBIDDEN = {
    "envs": {"agents", "bench", "lmt"},
    "agents": {"bench"},
    "lmt": {"envs", "agents", "bench", "common"},
    "common": PROJECT - {"common"},
}


def _imports(repo: Path, package: str):
    """(file:line, imported top-level package) for every absolute import under ``package``,
    including the ones inside functions."""
    for path in _sources(repo, package):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:  # relative imports stay inside the package
                continue
            for name in names:
                yield f"{path.relative_to(repo)}:{node.lineno}", name.split(".")[0]


@pytest.mark.parametrize("package", ["envs", "agents", "lmt", "common"])
def test_imports_point_one_way(package, repo):
    found = list(_imports(repo, package))
    assert found, f"no imports read under {package}/"  # the rule checked something
    bad = [f"{where} imports {top}" for where, top in found if top in FORBIDDEN[package]]
    assert not bad, "\n".join(bad)


def test_revision_is_dirty_for_code_changes_not_for_results(tmp_path, monkeypatch):
    """A regeneration writes results/ one command after another: those writes leave the code's
    revision clean; an edit anywhere else makes it ``+dirty.<hash of the diff>``."""
    import subprocess

    from common import provenance as pv

    git = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)
    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "r.json").write_text("{}\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    monkeypatch.setattr(pv.paths, "checkout", lambda: tmp_path)
    head = git("rev-parse", "HEAD").stdout.decode().strip()
    assert pv.git_revision() == head
    (tmp_path / "results" / "r.json").write_text('{"a": 1}\n')
    assert pv.git_revision() == head
    (tmp_path / "code.py").write_text("x = 2\n")
    first = pv.git_revision()
    assert first.startswith(head + "+dirty.") and len(first) == len(head) + 19
    (tmp_path / "code.py").write_text("x = 3\n")
    assert pv.git_revision() not in (first, head)  # the hash names the diff


_HEAP_CHURN = """
import resource, sys
import numpy as np
from common.memory import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
def churn():  # the learner's pattern: several few-MB blocks alive at once, freed, again
    for _ in range(30):
        blocks = [np.ones(400_000) for _ in range(6)]
        del blocks
churn()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
churn()
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def test_keep_freed_memory_stops_the_heap_churn_faulting_pages_in(repo):
    """In a fresh interpreter each (the setting is process-wide): with glibc's defaults the freed
    blocks go back to the kernel and come back as fresh pages; kept, the same churn faults none."""
    from common import memory

    if memory._glibc() is None:
        pytest.skip("not glibc: keep_freed_memory does nothing here")
    runs = {}
    for mode in ("default", "keep"):
        out = subprocess.run([sys.executable, "-c", _HEAP_CHURN, mode], cwd=repo, capture_output=True, text=True,
                             check=True).stdout.split()
        runs[mode] = (out[0], int(out[1]))
    assert runs["keep"][0] == "True"
    assert runs["default"][1] > 10_000  # 30 rounds of ~19 MB
    assert runs["keep"][1] < runs["default"][1] / 100


@pytest.mark.parametrize("limit", [-1, 2**31, 1.5, True, "1G"])
def test_keep_freed_memory_refuses_a_bad_limit(limit):
    from common.memory import keep_freed_memory

    with pytest.raises(ValueError, match=r"limit must be an int number of bytes in \[0, 2147483647\]"):
        keep_freed_memory(limit)
