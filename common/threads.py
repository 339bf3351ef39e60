"""How many threads a process computes on (machines of 2 cores, shared with other jobs).

torch, numba and numpy's BLAS size their thread pools from environment variables when
they load (``pin_env``; ``thread_env`` for a child process's environment), afterwards
only through their own calls (``set_threads``). ``OMP_WAIT_POLICY=PASSIVE``
(``passive_wait``) stops idle OpenMP threads spinning: with another busy process on 2
cores, torch's throughput collapses otherwise (batch-1 inference at 2 threads: 33 µs
becomes 8-17 ms).
"""

from __future__ import annotations

import os
import sys

#: The variables that size OpenMP's, OpenBLAS's, MKL's, numba's and Accelerate's pools.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")


#: Spins an idle OpenMP thread of the PPO learner makes before it sleeps: about 0.1 ms
#: (libgomp counts roughly 100 000 spins a millisecond).
LEARNER_SPINCOUNT = 10_000


def learner_wait() -> None:
    """``GOMP_SPINCOUNT`` (unless set) for a process whose multi-threaded torch work runs alone
    on its cores: the PPO learner. It overrides ``OMP_WAIT_POLICY=PASSIVE``'s zero spins: a
    minibatch is a few hundred short parallel ops, and waking sleeping threads for each one
    cost the learner about a fifth of its time (``results/ppo/bench_ppo.md`` measures both).
    Bounded, so that a process sharing the cores loses at most ~0.1 ms per op. Counts only
    before torch is imported."""
    os.environ.setdefault("GOMP_SPINCOUNT", str(LEARNER_SPINCOUNT))


def passive_wait() -> None:
    """``OMP_WAIT_POLICY=PASSIVE`` unless set; it counts only before torch is imported."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def thread_env(n: int = 1) -> dict[str, str]:
    """The environment that starts every pool at ``n`` threads, waiting passively."""
    return {**dict.fromkeys(THREAD_VARS, str(n)), "OMP_WAIT_POLICY": "PASSIVE"}


def pin_env(n: int = 1) -> None:
    """Put ``thread_env(n)`` into ``os.environ`` where a variable is not set already (the
    caller's setting wins). Call it before numpy, torch or numba is imported."""
    for key, value in thread_env(n).items():
        os.environ.setdefault(key, value)


def set_threads(n: int, *, numba: bool = False) -> None:
    """Run torch's intra-op work on ``n`` threads where this process has imported torch;
    with ``numba=True``, numba's parallel loops too where it has imported numba.

    Nothing is imported here: a library loaded later is sized by the environment
    (``pin_env``). numba is asked for, not implied: setting its count launches its
    threading layer, which starts threads and, with the OpenMP layer, makes a later
    ``fork()`` abort.
    """
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)
    nb = sys.modules.get("numba") if numba else None
    if nb is not None:
        try:
            nb.set_num_threads(n)
        except ValueError:  # no threading layer loads, or n above the pool's fixed size
            pass


def available_cores() -> int:
    """The cores this process may run on (its affinity mask; the CPU count where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def compute_threads() -> int:
    """Threads a process should compute on: the cores it may use, or fewer where its
    ``OMP_NUM_THREADS`` says so (``pin_env``/``thread_env`` set it for worker processes)."""
    cores = available_cores()
    try:
        pinned = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        return cores
    return max(1, min(cores, pinned))
