"""What a result was made from: command, exact code, machine and library versions."""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from common import paths


def _git(*args: str) -> bytes:
    """``git args`` in the project checkout (wherever the caller's cwd is); raises OSError (no
    git, or no checkout: an installed package names no revision) or CalledProcessError."""
    root = paths.checkout()
    if root is None:
        raise OSError("not running from a project checkout")
    return subprocess.run(["git", *args], cwd=root, capture_output=True, check=True).stdout


#: What a revision names: every tracked file but the generated results. A result written
#: under ``results/`` leaves the code clean for the next command of the same regeneration;
#: results that are inputs (the start sets) carry their own SHA-256, recorded by their readers.
_CODE = (".", ":(exclude)results")


def git_revision() -> str:
    """HEAD's hash; with ``+dirty.<hash>`` when tracked files outside ``results/`` differ from
    it, where <hash> is the first 12 hex digits of the SHA-256 of their ``git diff HEAD`` (so
    a result made from uncommitted code still names the exact code, given the diff)."""
    try:
        rev = _git("rev-parse", "HEAD").decode().strip()
        if not _git("status", "--porcelain", "--untracked-files=no", "--", *_CODE).strip():
            return rev
        return f"{rev}+dirty.{hashlib.sha256(_git('diff', 'HEAD', '--binary', '--', *_CODE)).hexdigest()[:12]}"
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def git_changes(*where: str, untracked: bool = True) -> list[str]:
    """``git status --porcelain`` lines for ``where`` (paths relative to the checkout's root;
    all of it when none are given), untracked files too unless ``untracked=False``; empty
    without git."""
    flags = () if untracked else ("--untracked-files=no",)
    try:
        return _git("status", "--porcelain", *flags, "--", *where).decode().splitlines()
    except (OSError, subprocess.CalledProcessError):
        return []


#: ISA extensions that change which kernels numpy, BLAS, torch and MuJoCo's C library run.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def parse_cpuinfo(text: str) -> tuple[str, set[str]]:
    """(model name, flags) of the first CPU in the text of ``/proc/cpuinfo``; "" and an empty
    set where it has no such lines."""
    name, flags = "", None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not name:
            name = value.strip()
        elif key == "flags" and flags is None:
            flags = set(value.split())
        if name and flags is not None:
            break
    return name, flags or set()


def cpu_generation(text: str) -> str:
    """"family F, model M" of the first CPU in the text of ``/proc/cpuinfo`` ("" without them).
    A virtual machine's model name can be as short as "AMD EPYC", the same for CPUs of
    different generations (AVX2-only Zen 3 is family 25, Zen 5 with AVX-512 family 26)."""
    ids = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("cpu family", "model") and key.strip() not in ids:
            ids[key.strip()] = value.strip()
        if len(ids) == 2:
            return f"family {ids['cpu family']}, model {ids['model']}"
    return ""


def cpu_info() -> dict:
    """The CPU a result was made on: model name (with its family and model numbers), the ISA
    flags of ``ISA_FLAGS`` it has, and numpy's SIMD dispatch level. Timings depend on all of
    them; exact results should not."""
    try:
        with open("/proc/cpuinfo") as fh:
            text = fh.read()
    except OSError:
        text = ""
    name, flags = parse_cpuinfo(text)
    model = platform.processor() or "unknown"
    if model in ("unknown", "", "x86_64"):  # platform names only the architecture on Linux
        model = name or model
    generation = cpu_generation(text)
    if generation:
        model = f"{model} ({generation})"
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
