"""Training checkpoints: written atomically, verified on load, corrupt ones refused clearly.

A checkpoint (``checkpoints/ckpt_<frames>.pt`` in the run dir, pointed to by
``checkpoints/latest.json`` which also holds its SHA-256) restores exactly:

* actor, critic (the PPO objective's state dict, ClipPPOLoss's parameter names) and Adam's
  state (moments, step);
* the ObservationNorm ``loc``/``scale`` (the collector's transform state dict:
  ObservationNorm, StepCounter, RewardSum) — frozen after initialisation;
* the frame count, batch count, accumulated wall time, evaluation history and
  the best evaluation so far (the learning-rate and curriculum schedules are
  functions of the frame count);
* every random state: Python ``random``, NumPy's global generator, torch's
  CPU generator, each vessel's start generator (NumPy ``PCG64`` states) and the
  failure-replay buffer of starts (``agents.seeding.rng_state``).

Periodic checkpoints are taken at deterministic frame counts and, in the
uninterrupted run too, are followed by a reset of every vessel (the episodes
in progress are cut there, as at a truncation: GAE bootstraps them). So a run
resumed from a periodic checkpoint reproduces the uninterrupted run batch for
batch (``tests/agents/test_train.py`` checks identical weights). What is *not*
restored: the physical state of episodes in progress (MuJoCo and hydrodynamic
memory) — that is why the periodic reset exists; an emergency checkpoint
(SIGINT/SIGTERM) is written without that reset (``episodes_cut`` False), so a
run resumed from it starts fresh episodes where the killed run would have
continued old ones: the same data volume, none lost or repeated, but not the
same trajectories.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from pathlib import Path

import torch

CHECKPOINT_FORMAT = "dockbench-ppo-checkpoint/1"
REQUIRED_KEYS = ("format", "config", "frames", "batches", "loss_state", "optim_state", "obs_loc", "obs_scale",
                 "rng", "collector_state")


class CorruptCheckpointError(ValueError):
    """The checkpoint file is truncated, altered or not a dockbench PPO checkpoint."""


def _ckpt_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def save_checkpoint(run_dir: str | Path, payload: dict, keep: int = 3) -> Path:
    """Write ``ckpt_<frames>.pt`` (tmp + rename), then ``latest.json`` (tmp + rename); prune old ones."""
    from common.io import write_atomic, write_json

    payload = {"format": CHECKPOINT_FORMAT, **payload}
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    d = _ckpt_dir(Path(run_dir))
    d.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    path = d / f"ckpt_{int(payload['frames']):012d}.pt"
    write_atomic(path, data)
    write_json(d / "latest.json", {"file": path.name, "frames": int(payload["frames"]),
                                   "sha256": hashlib.sha256(data).hexdigest(),
                                   "episodes_cut": bool(payload.get("episodes_cut", True))})
    periodic = sorted(d.glob("ckpt_*.pt"))
    for old in periodic[:-keep]:
        if old != path:
            old.unlink(missing_ok=True)
    return path


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    return sorted(_ckpt_dir(Path(run_dir)).glob("ckpt_*.pt"))


def latest_checkpoint(run_dir: str | Path) -> tuple[Path, str | None]:
    """(file, expected sha256) of the run's latest checkpoint."""
    d = _ckpt_dir(Path(run_dir))
    pointer = d / "latest.json"
    if pointer.is_file():
        try:
            info = json.loads(pointer.read_text())
            return d / info["file"], info.get("sha256")
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise CorruptCheckpointError(f"{pointer} is corrupt ({exc}); pass one of "
                                         f"{[p.name for p in list_checkpoints(run_dir)]} with --checkpoint") from None
    found = list_checkpoints(run_dir)
    if not found:
        raise FileNotFoundError(f"no checkpoint in {d} (is {run_dir} a training run directory?)")
    return found[-1], None


def load_checkpoint(path: str | Path, sha256: str | None = None) -> dict:
    """Load and validate; raises CorruptCheckpointError naming the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    data = path.read_bytes()
    others = [p.name for p in sorted(path.parent.glob("ckpt_*.pt")) if p != path]
    hint = f"; other checkpoints in {path.parent}: {others} (pass one with --checkpoint)" if others else ""
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise CorruptCheckpointError(f"checkpoint {path} is corrupt: its SHA-256 differs from the one recorded "
                                     f"in latest.json when it was written{hint}")
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CorruptCheckpointError(f"checkpoint {path} is corrupt or truncated "
                                     f"({type(exc).__name__}: {exc}){hint}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CorruptCheckpointError(f"{path} is not a dockbench PPO checkpoint (format {CHECKPOINT_FORMAT!r}){hint}")
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CorruptCheckpointError(f"checkpoint {path} lacks {missing}{hint}")
    return payload


def frames_of(path: Path) -> int:
    m = re.search(r"ckpt_(\d+)\.pt$", str(path))
    return int(m.group(1)) if m else -1
