"""Rendering on a real display (MuJoCo's viewer under Xvfb) and keyboard play (examples/play.py).

Both run in a child process: the viewer's exit is what is tested, and gymnasium's play module
switches matplotlib to TkAgg and pygame owns a window, which must not leak into this process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import runpy
import shutil
import signal
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from tests.envs.test_env import _osmesa_available

# Child: AsvDocking-v0 in human mode under Xvfb. Xvfb's screen (-br: black until a window draws) is
# read from its -fbdir file, so "drawn" means pixels of the viewer's window on the X screen.
HUMAN = r'''
import atexit, json, struct, sys, threading, time
import numpy as np, gymnasium as gym, envs

fbdir, steps, close = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "close"

def viewer_threads():
    return [t.name for t in threading.enumerate() if "_launch_internal" in t.name and t.is_alive()]

# registered before the viewer exists, so it runs last at exit (atexit is last in, first out)
atexit.register(lambda: print(json.dumps({"alive_at_exit": viewer_threads()}), flush=True))

def lit():
    """Non-black pixels on the X screen (an XWD image: header, colour map, pixels)."""
    raw = open(f"{fbdir}/Xvfb_screen0", "rb").read()
    h = struct.unpack(">25I", raw[:100])
    return int(np.count_nonzero(np.frombuffer(raw, np.uint8, h[12] * h[5], h[0] + 12 * h[19])))

out = {"lit_before": lit()}
env = gym.make("AsvDocking-v0", render_mode="human")
env.reset(seed=0)
for _ in range(steps):
    env.step(env.action_space.sample())
deadline = time.monotonic() + 30.0  # the viewer draws on its own thread, at its own pace
while lit() == 0 and time.monotonic() < deadline:
    time.sleep(0.1)
viewer = env.unwrapped._viewer
out.update(lit_open=lit(), syncs=viewer.syncs, running=viewer.is_running(), threads_open=viewer_threads())
if close:
    env.close()
    threads_closed = viewer_threads()
    # the thread has destroyed its window, but the X server repaints the root on its own schedule
    deadline = time.monotonic() + 10.0
    while lit() != 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    out.update(threads_closed=threads_closed, lit_closed=lit())
print(json.dumps(out), flush=True)
'''


def _run_human(tmp_path, close: bool, steps: int = 20) -> tuple[subprocess.CompletedProcess, dict, dict]:
    script = tmp_path / "human.py"
    script.write_text(HUMAN)
    fbdir = tmp_path / "fb"
    fbdir.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    cmd = ["xvfb-run", "-a", "-s", f"-screen 0 640x480x24 -br -fbdir {fbdir}",
           sys.executable, str(script), str(fbdir), str(steps), "close" if close else "keep"]
    # its own process group: a child hung at exit is killed with its Xvfb, not left behind
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                          start_new_session=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            stdout, stderr = proc.communicate()
            pytest.fail(f"the human-mode child hung (killed after 120 s)\n{stdout}\n{stderr[-3000:]}")
    lines = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    report = next((d for d in lines if "syncs" in d), {})
    at_exit = next((d for d in lines if "alive_at_exit" in d), {})
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), report, at_exit


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run not installed (apt-get install xvfb)")
@pytest.mark.parametrize("close", [True, False], ids=["closed", "left-open"])
def test_human_viewer_draws_and_the_process_exits_cleanly(tmp_path, close):
    """MuJoCo's viewer on a real (virtual) X display: it shows every reset and step, and the process
    exits with 0 whether the env is closed or left open: the viewer's thread has ended before
    MuJoCo's atexit ``glfw.terminate`` closes the display (it segfaulted or hung otherwise)."""
    steps = 20
    proc, report, at_exit = _run_human(tmp_path, close, steps)
    assert proc.returncode == 0, f"exit code {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert report["lit_before"] == 0
    assert report["syncs"] == 1 + steps and report["running"]  # one reset, every step
    assert report["lit_open"] > 0 and len(report["threads_open"]) == 1  # the window shows frames
    if close:
        assert report["threads_closed"] == [] and report["lit_closed"] == 0  # gone, window and thread
    assert at_exit == {"alive_at_exit": []}


# --- keyboard play ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def play_example(repo):
    """examples/play.py's namespace (loaded without running main)."""
    return runpy.run_path(str(repo / "examples" / "play.py"))


def test_play_key_table_sums_the_keys_held(play_example):
    keys, table, noop = play_example["KEYS"], play_example["KEYS_TO_ACTION"], play_example["NOOP"]
    space = gym.make("AsvDocking-v0").action_space
    assert sorted(keys) == ["a", "d", "e", "q", "s", "w"]
    assert len(table) == 2 ** len(keys) - 1  # every combination of held keys
    assert all(a in space for a in table.values()) and noop in space and not noop.any()
    t, s = play_example["THRUST"], play_example["STEER"]
    np.testing.assert_array_equal(table[("w",)], [t, t, 0, 0, 0])
    np.testing.assert_array_equal(table[("s",)], [-t, -t, 0, 0, 0])
    np.testing.assert_array_equal(table[("a",)], np.float32([0, 0, 0, -s, -s]))
    np.testing.assert_array_equal(table[("q",)], [0, 0, 1, 0, 0])
    np.testing.assert_array_equal(table[("s", "w")], np.zeros(5))  # opposites cancel
    np.testing.assert_array_equal(table[("a", "e", "w")], np.float32([t, t, -1, -s, -s]))


@pytest.mark.parametrize(("held", "turn"), [("aw", +1), ("dw", -1), ("q", +1), ("e", -1)])
def test_play_keys_turn_the_bow_the_way_their_table_says(play_example, held, turn):
    """a / q turn the bow to port (heading up: body y is to port), d / e to starboard."""
    env = gym.make("AsvDocking-v0")
    _, info = env.reset(seed=0, options={"start": [40.0, 310.0, 0.27, 0.0, 0.0, 0.0]})
    action = play_example["KEYS_TO_ACTION"][tuple(sorted(held))]
    for _ in range(40):
        _, _, term, trunc, info = env.step(action)
        assert not (term or trunc)
    assert np.sign(info["pose"][2] - 0.27) == turn and abs(info["pose"][2] - 0.27) > 0.05
    env.close()


def test_play_without_pygame_says_how_to_install_it(repo):
    code = ("import runpy, sys; sys.modules['pygame'] = None; sys.argv = ['play.py']; "
            f"runpy.run_path({str(repo / 'examples' / 'play.py')!r}, run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=repo)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "needs pygame" in proc.stderr and "pip install pygame-ce" in proc.stderr


# Child: gymnasium's play loop on the example's table, with key presses posted to pygame's queue
# (SDL's dummy video driver: no window). Each step's callback posts the next keys.
PLAY = r'''
import json, runpy, sys
import numpy as np, pygame
from gymnasium.utils.play import play

ns = runpy.run_path(sys.argv[1])
env = ns["make_env"](size=64)
frames = []
render = env.render
env.render = lambda: frames.append(render()) or frames[-1]
key = lambda kind, k: pygame.event.Event(kind, key=ord(k))
after_step = {1: [key(pygame.KEYDOWN, "w"), key(pygame.KEYDOWN, "q")], 3: [key(pygame.KEYUP, "w")],
              4: [key(pygame.KEYUP, "q"), key(pygame.KEYDOWN, "d"), key(pygame.KEYDOWN, "s")],
              5: [pygame.event.Event(pygame.QUIT)]}
log = []
def callback(obs_t, obs_tp1, action, reward, terminated, truncated, info):
    shown = pygame.surfarray.array3d(pygame.display.get_surface()).swapaxes(0, 1)
    log.append({"action": np.asarray(action).tolist(), "command": info["command"].tolist(),
                "steps": info["steps"], "pose": info["pose"].tolist(),
                "shows_last_frame": bool(np.array_equal(shown, frames[-1])), "frame_std": float(frames[-1].std())})
    for event in after_step.get(len(log), []):
        pygame.event.post(event)
play(env, keys_to_action=ns["KEYS_TO_ACTION"], noop=ns["NOOP"], fps=1000, seed=0, callback=callback)
env.close()
print(json.dumps(log), flush=True)
'''


@pytest.mark.skipif(importlib.util.find_spec("pygame") is None,
                    reason="pygame not installed (pip install pygame-ce): gymnasium.utils.play draws with it")
@pytest.mark.skipif(not _osmesa_available() and not os.environ.get("CI"),
                    reason="libOSMesa not installed (scripts/install.sh installs it; CI must not skip)")
def test_play_steps_the_env_with_the_keys_held(tmp_path, repo, play_example):
    """Keys pressed and released in gymnasium's play loop become the env's command, step by step,
    and the window shows the env's frames."""
    script = tmp_path / "play_child.py"
    script.write_text(PLAY)
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    proc = subprocess.run([sys.executable, str(script), str(repo / "examples" / "play.py")],
                          capture_output=True, text=True, timeout=180, env=env, cwd=repo)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = json.loads(proc.stdout.strip().splitlines()[-1])
    table, noop = play_example["KEYS_TO_ACTION"], play_example["NOOP"]
    held = [None, "qw", "qw", "q", "ds"]  # keys down during each step
    assert [s["steps"] for s in log] == [1, 2, 3, 4, 5]
    for step, keys in zip(log, held):
        want = noop if keys is None else table[tuple(keys)]
        np.testing.assert_array_equal(step["action"], want)
        # the env's physical command, from its action table: thrust [-70, 100] kN, bow ±50 kN, angles ±90°
        f = [a * (100e3 if a >= 0 else 70e3) for a in want[:2]]
        np.testing.assert_allclose(step["command"], [*f, want[2] * 50e3, *(want[3:] * np.pi / 2)], rtol=1e-6, atol=1e-9)
        assert step["shows_last_frame"] and step["frame_std"] > 0
    assert not np.allclose(log[0]["pose"], log[-1]["pose"])  # the vessel moved
