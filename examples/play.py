"""Drive R/V Gunnerus by keyboard: gymnasium's ``play`` window on AsvDocking-v0.

    python examples/play.py [--env AsvDocking-v0] [--camera map|follow] [--size 480] [--zoom 1.5] [--seed 0]

Hold keys to command the vessel; each pressed key adds its share of the env's normalised action
``[f1, f2, f3, α1, α2]`` (the table in ``envs.docking.AsvDockingEnv``), opposite keys cancel, and
with no key pressed every command is 0 (thrust off, azimuths centred):

====  =================================  ==============================  ======================
key   does                               action                          physical command
====  =================================  ==============================  ======================
w     ahead on both azimuths             f1 = f2 = +0.5                  +50 kN each
s     astern on both azimuths            f1 = f2 = -0.5                  -35 kN each
a     steer: bow to port                 α1 = α2 = -1/3                  azimuths 30° to starboard
d     steer: bow to starboard            α1 = α2 = +1/3                  azimuths 30° to port
q     bow thruster: bow to port          f3 = +1                         +50 kN
e     bow thruster: bow to starboard     f3 = -1                         -50 kN
Esc   quit (or close the window)
====  =================================  ==============================  ======================

Steering turns the thrust of the aft azimuths, so ``a``/``d`` act only with ``w`` or ``s`` held;
the bow thruster turns the vessel on the spot. The env steps at its own rate (``render_fps``, one
0.25 s control step per frame: real time); an episode that ends (docked, crashed, out of time)
prints its outcome and starts again.

Needs pygame (gymnasium's ``play`` draws with it): ``pip install pygame-ce``, the build
``gymnasium[classic_control]`` installs; and a display (or ``SDL_VIDEODRIVER=dummy`` to run
without a window).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the ids)
from envs.episodes import ACTION_NAMES

THRUST = 0.5  # share of the azimuths' thrust range that w / s command
STEER = 1.0 / 3.0  # share of ±90° that a / d turn the azimuths (30°)


def _unit(**shares: float) -> np.ndarray:
    a = np.zeros(len(ACTION_NAMES), dtype=np.float32)
    for name, value in shares.items():
        a[ACTION_NAMES.index(name)] = value
    return a


KEYS = {
    "w": _unit(f1=THRUST, f2=THRUST),
    "s": _unit(f1=-THRUST, f2=-THRUST),
    "a": _unit(alpha1=-STEER, alpha2=-STEER),
    "d": _unit(alpha1=STEER, alpha2=STEER),
    "q": _unit(f3=1.0),
    "e": _unit(f3=-1.0),
}
NOOP = np.zeros(len(ACTION_NAMES), dtype=np.float32)

# ``play`` looks up the exact set of keys held, so every combination gets its entry: the sum of its
# keys' actions. float32, as the action space is: ``play`` refuses actions outside it.
KEYS_TO_ACTION = {
    combo: np.clip(sum(KEYS[k] for k in combo), -1.0, 1.0).astype(np.float32)
    for r in range(1, len(KEYS) + 1) for combo in itertools.combinations(sorted(KEYS), r)
}


def make_env(env_id: str = "AsvDocking-v0", camera: str = "map", size: int = 480, **kwargs) -> gym.Env:
    """The env as ``play`` needs it: ``rgb_array`` frames of ``camera``, ``size`` × ``size`` pixels."""
    return gym.make(env_id, render_mode="rgb_array", camera=camera, width=size, height=size, **kwargs)


def report_outcome(obs_t, obs_tp1, action, reward, terminated, truncated, info) -> None:
    """``play``'s per-step callback: print how an episode ended."""
    if terminated or truncated:
        print(f"{info['outcome']} after {info['steps']} steps ({info['berth_distance']:.1f} m from the berth)",
              flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="AsvDocking-v0", choices=sorted(envs.VARIANTS),
                   help="env id (default: %(default)s)")
    p.add_argument("--camera", default="map", choices=("map", "follow"),
                   help="map: the whole harbour; follow: behind the vessel (default: %(default)s)")
    p.add_argument("--size", type=int, default=480, help="frame width and height in pixels (default: %(default)s)")
    p.add_argument("--zoom", type=float, default=None, help="scale the window by this factor")
    p.add_argument("--seed", type=int, default=None, help="seed of every reset: the same start each episode")
    args = p.parse_args(argv)

    try:
        from gymnasium.utils.play import play
    except (ImportError, gym.error.DependencyNotInstalled) as e:
        print(f"examples/play.py needs pygame, which gymnasium's play window draws with: "
              f"pip install pygame-ce  ({e})", file=sys.stderr)
        return 2
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("SDL_VIDEODRIVER")
            or sys.platform in ("darwin", "win32")):
        print("examples/play.py opens a window and needs a display (neither DISPLAY nor WAYLAND_DISPLAY "
              "is set); SDL_VIDEODRIVER=dummy runs it without one", file=sys.stderr)
        return 2

    env = make_env(args.env, args.camera, args.size)
    try:
        play(env, keys_to_action=KEYS_TO_ACTION, noop=NOOP, zoom=args.zoom, seed=args.seed,
             callback=report_outcome)
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
