"""Provenance and atomic writes for everything under ``results/``."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path


def git_revision() -> str:
    """HEAD's hash; with ``+dirty.<hash>`` when tracked files differ from it, where <hash>
    is the first 12 hex digits of the SHA-256 of ``git diff HEAD`` (so a result made from
    uncommitted code still names the exact code, given the diff)."""
    root = Path(__file__).resolve().parent.parent
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=root, capture_output=True, check=True).stdout
        rev = run("rev-parse", "HEAD").decode().strip()
        if not run("status", "--porcelain", "--untracked-files=no").strip():
            return rev
        return f"{rev}+dirty.{hashlib.sha256(run('diff', 'HEAD', '--binary')).hexdigest()[:12]}"
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


#: ISA extensions that change which kernels numpy, BLAS, torch and MuJoCo's C library run.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_info() -> dict:
    """The CPU a result was made on: model name, the ISA flags of ``ISA_FLAGS`` it has, and
    numpy's SIMD dispatch level. Timings depend on all of them; exact results should not."""
    model, flags = platform.processor() or "unknown", set()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and model in ("unknown", "", "x86_64"):
                    model = value.strip()
                elif key == "flags":
                    flags = set(value.split())
                if model not in ("unknown", "", "x86_64") and flags:
                    break
    except OSError:
        pass
    out = {"model": model, "isa": [f for f in ISA_FLAGS if f in flags], "machine": platform.machine()}
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats

        levels = [lvl for lvl in ("X86_V2", "X86_V3", "X86_V4") if feats.get(lvl)]
        out["numpy_simd"] = levels[-1] if levels else "baseline"
    except ImportError:  # another numpy layout: the flags above still tell
        pass
    return out


def provenance(command: list[str] | None = None, **extra) -> dict:
    """What a reader needs to regenerate a result: command, revision, machine, versions."""
    import numpy

    versions = {"python": platform.python_version(), "numpy": numpy.__version__}
    for name in ("mujoco", "gymnasium", "torch", "torchrl", "sklearn", "lightgbm"):
        mod = sys.modules.get(name)
        if mod is not None:
            versions[name] = getattr(mod, "__version__", "?")
    cmd = command if command is not None else [Path(sys.argv[0]).name, *sys.argv[1:]]
    return {
        "command": " ".join(shlex.quote(c) for c in cmd),
        "git_revision": git_revision(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "cpu": cpu_info()},
        "versions": versions,
        **extra,
    }


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write to a temporary file beside ``path`` and rename it over: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str | os.PathLike, obj) -> None:
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=False, default=float) + "\n")


def markdown_table(header: list[str], rows: list[list]) -> str:
    line = lambda cells: "| " + " | ".join(str(c) for c in cells) + " |"
    return "\n".join([line(header), line(["---"] * len(header)), *(line(r) for r in rows)])
