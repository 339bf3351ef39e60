"""Fixed starts by seed: start k of ``draw_starts(env_id, n, seed)`` is exactly the start that
``gymnasium.make(env_id).reset(seed=seed + k)`` draws (the batched env seeds vessel i with
``seed + i``), so a recorded (env id, seed, n) names a start set."""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode


def draw_starts(env_id: str, n: int, seed: int, kwargs: dict | None = None, task: dict | None = None,
                chunk: int = 100) -> np.ndarray:
    """(n, 6) starts [x, y, ψ, u, v, r] of the id's env with DockingConfig ``kwargs`` and
    DockingTask overrides ``task``; drawn ``chunk`` vessels at a time (any chunk gives the same)."""
    import envs

    from .task import DockingTask

    if int(n) != n or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    kw = dict(kwargs or {})
    if task:
        kw["task"] = DockingTask(**task)
    out = []
    for lo in range(0, int(n), chunk):
        m = min(chunk, int(n) - lo)
        vec = envs.make_vec(m, env_id, autoreset_mode=AutoresetMode.DISABLED, **kw)
        _, info = vec.reset(seed=int(seed) + lo)
        out.append(np.asarray(info["start"], dtype=np.float64).copy())
        vec.close()
    return np.concatenate(out)
