"""Test-session setup: headless rendering and one thread per process (2-core machines).

MuJoCo picks its OpenGL backend when first imported, so MUJOCO_GL must be set
before any test module imports mujoco.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "osmesa"
if os.environ.get("MUJOCO_GL") == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
os.environ.setdefault("OMP_NUM_THREADS", "1")
