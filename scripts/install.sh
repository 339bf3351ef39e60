#!/usr/bin/env bash
# Installs dockbench on a fresh Debian machine: the system libraries for
# headless MuJoCo rendering (OSMesa, software), then a virtual environment in
# .venv with the project and its test extras. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

# A C compiler for the hydrodynamics engine plugin (envs/_plugin/hydrodynamics.c).
if ! command -v "${CC:-cc}" >/dev/null && ! command -v gcc >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc libc6-dev >/dev/null
  fi
fi

if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 libgl1-mesa-dri >/dev/null
  else
    echo "warning: libOSMesa missing and cannot apt-get install it; rgb_array rendering will be unavailable" >&2
  fi
fi

# Optional: headless Chromium for the episode viewer's browser test and `dockbench view --check`
# (tests/bench/test_viewer.py skips without it). About 220 MB; DOCKBENCH_NO_CHROMIUM=1 leaves it out.
if [ -z "${DOCKBENCH_NO_CHROMIUM:-}" ] && ! command -v chromium-headless-shell >/dev/null \
    && ! command -v chromium >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        chromium-headless-shell fonts-dejavu-core >/dev/null; } \
      || echo "note: could not install chromium-headless-shell; the viewer's browser test will skip" >&2
  else
    echo "note: headless Chromium not installed (needs root and apt-get); the viewer's browser test will skip" >&2
  fi
fi

# Optional: Xvfb, a virtual display for the test of render_mode="human" (MuJoCo's viewer) and
# of examples/play.py (tests/envs/test_render.py skips without it).
if ! command -v xvfb-run >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        xvfb xauth >/dev/null; } \
      || echo "note: could not install xvfb; the human render mode's test will skip" >&2
  else
    echo "note: xvfb not installed (needs root and apt-get); the human render mode's test will skip" >&2
  fi
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# torch==2.13.0 is pinned in pyproject.toml: pip takes the local CPU wheel.
# The ray extra lets the tests run the matrix on a local Ray instance (~20 s more to install).
.venv/bin/python -m pip install -q -e ".[dev,bench,ray]"
# The MuJoCo engine plugin that applies the water forces inside mj_step. Without a compiler
# this says what to install, and the envs apply the forces with their compiled kernel instead.
.venv/bin/python -m envs plugin build || echo "warning: plugin not built; see the message above" >&2
echo "dockbench installed in .venv"
