"""The batched AsvDocking env: N vessels in a few MuJoCo models, one call steps all.

Route: hulls share MuJoCo models (``compose.build_scene(n_hulls=K)``) with
hull-hull contacts disabled and the hydrodynamics applied to every hull of a
model inside its physics step, so a physics step costs one ``mj_step`` per model.
A model holds at most ``hulls_per_model`` hulls (default 16): each thruster is a
site transmission whose ``mj_transmission`` cost grows with the model's dof
count, so one model of N hulls costs O(N²) per step (measured: 2-3 µs per hull
at 16 hulls, 18-30 µs at 256); N vessels use ceil(N / hulls_per_model) models,
and the models step in parallel on ``threads`` threads (more, smaller models
share the cores more evenly). By default their substeps are ``mujoco.batch``'s
(the engine plugin applies the water forces inside each ``mj_step``) and the
compiled kernel does the commands, sensing and task around them. Each vessel keeps its own random generator, seeded ``seed + i`` as
gymnasium's own vector envs do, so vessel i reproduces the single env reset
with ``seed + i`` step for step (tested).

Autoreset follows gymnasium 1.x (``autoreset_mode``): ``NEXT_STEP`` (default:
the step after an episode ends resets that vessel and its action is ignored),
``SAME_STEP`` (reset at once, last observation in ``info["final_obs"]``) or
``DISABLED`` (call ``reset(options={"reset_mask": mask})``; what TorchRL's
``GymWrapper`` wants).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from common.threads import compute_threads

from . import task as task_lib
from . import _kernels, plugin
from .episodes import CompiledModels, DockingConfig, StepResult, check_actions, parse_start


_OUTCOME_NAMES = np.array(task_lib.OUTCOME_NAMES, dtype=object)


class AsvDockingVectorEnv(gym.vector.VectorEnv):
    """N AsvDocking vessels stepped together; API of ``gymnasium.vector.VectorEnv``.

    ``options`` of ``reset``: ``reset_mask`` (bool (N,), which vessels to reset;
    others keep going), ``starts`` ((N, 6) array or list with None for "draw at
    random", in the single env's [x, y, psi, u, v, r] format, checked and refused
    with a ``ValueError`` as the single env's ``options["start"]`` is). Keyword
    arguments are those of ``AsvDockingEnv`` (``DockingConfig``), and:

    * ``hulls_per_model``: vessels per MuJoCo model (the models are the unit of parallel work);
    * ``threads``: models stepped at once, each on its own thread (default: the cores this
      process may use, ``common.threads.compute_threads``); any count gives the same bits;
    * ``physics``: ``"batch"`` (the engine plugin applies the water forces and ``mujoco.batch``
      runs every model's substeps on the env's threads: ``episodes.CompiledModels.use_batch``),
      ``"plugin"`` (the plugin, each model's substeps on its own MjData), ``"kernel"`` (the
      compiled kernel applies the forces) or ``"auto"`` (``"batch"`` where the plugin and the
      compiled step exist, else the kernel); the same bits;
    * ``mix``: a list of keyword-argument dicts, one per variant (``envs.make_mixed_vec``):
      model k is built with ``mix[k % len(mix)]`` under the other keyword arguments, so
      the vessels are split evenly across the variants, one whole model each (domain
      randomisation; a model's hulls share its harbour, berth, sensors and faults).
    """

    def __init__(self, num_envs: int, *, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, hulls_per_model: int = 16, threads: int | None = None,
                 physics: str = "auto", mix: list[dict] | None = None, **kwargs):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, "
                             f"got {autoreset_mode!r}") from None
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if int(hulls_per_model) != hulls_per_model or hulls_per_model < 1:
            raise ValueError(f"hulls_per_model must be an integer >= 1, got {hulls_per_model!r}")
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ValueError(f"threads must be None (common.threads.compute_threads) or an integer >= 1, "
                             f"got {threads!r}")
        self.num_envs = int(num_envs)
        k = int(hulls_per_model)
        bounds = list(range(0, self.num_envs, k)) + [self.num_envs]
        self.slices = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
        variants = self._variant_configs(mix, kwargs, k)
        self.config = variants[0]
        #: the DockingConfig each model (chunk) was built from
        self.chunk_configs = [variants[i % len(variants)] for i in range(len(self.slices))]
        if physics == "auto" and plugin.AVAILABLE and _kernels.STEP_AVAILABLE:
            physics = "batch"
        if physics == "batch" and not _kernels.STEP_AVAILABLE:
            raise ValueError("physics 'batch' needs the compiled step (envs._kernels.STEP_AVAILABLE is False)")
        self.chunks = [c.build(sl.stop - sl.start, physics) for c, sl in zip(self.chunk_configs, self.slices)]
        #: (N,) the chunk (model) each vessel lives in
        self.chunk_of = np.repeat(np.arange(len(self.slices)), [sl.stop - sl.start for sl in self.slices])
        # Models step on a pool of threads: each has its own MjModel and MjData, and the compiled
        # control step releases the GIL, so the chunks run in parallel; each one's arithmetic is
        # unchanged, so the trajectories are the same for any thread count.
        self.threads = min(len(self.chunks), compute_threads() if threads is None else int(threads))
        self._pool, self._pool_pid = None, None
        # With the compiled step, each thread steps its share of the models (i, i + threads, ...)
        # in one kernel call a step.
        self._compiled = CompiledModels(self.chunks, self.slices) if _kernels.STEP_AVAILABLE else None
        self._shares = [np.arange(i, len(self.chunks), self.threads, dtype=np.int64) for i in range(self.threads)]
        #: whether the substeps run through mujoco.batch (physics "batch")
        self.batched_physics = physics == "batch"
        if self.batched_physics:
            self._compiled.use_batch(self._shares)
        self._layout = None  # (row shape, dtype, byte offset, bytes) of each StepResult field, from the first step
        self.sim = self.chunks[0].sim  # the first model: rendering, geometry
        self.single_observation_space, self.single_action_space = self.config.spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": mode, "render_modes": ["rgb_array"], "render_fps": 4}
        self.render_mode = render_mode
        self.autoreset_mode = mode
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._needs_reset = np.ones(self.num_envs, dtype=bool)
        self._renderer = None

    def _variant_configs(self, mix, kwargs: dict, hulls_per_model: int) -> list[DockingConfig]:
        if mix is None:
            return [DockingConfig.from_kwargs(**kwargs)]
        if not isinstance(mix, (list, tuple)) or not mix or not all(isinstance(m, dict) for m in mix):
            raise ValueError(f"mix must be a non-empty list of keyword-argument dicts, got {mix!r}")
        if self.num_envs % (hulls_per_model * len(mix)):
            raise ValueError(f"num_envs must be a multiple of hulls_per_model x len(mix) = "
                             f"{hulls_per_model} x {len(mix)} (one whole model per variant and round), "
                             f"got {self.num_envs}")
        configs = [DockingConfig.from_kwargs(**{**m, **kwargs}) for m in mix]  # the caller's keywords win, as in make_vec
        spaces = [c.spaces()[0] for c in configs]
        if any(sp != spaces[0] for sp in spaces):
            raise ValueError("the variants of a mix must share one observation space (task and sensor range)")
        if len({c.frame_skip for c in configs}) != 1:
            raise ValueError("the variants of a mix must share one control step (frame_skip)")
        return configs

    def vessel_harbour(self, i: int):
        """The harbour (with its active berth) vessel ``i`` docks in."""
        return self.chunks[int(self.chunk_of[i])].sim.harbour

    def vessel_config(self, i: int) -> DockingConfig:
        """The DockingConfig of vessel ``i``'s model."""
        return self.chunk_configs[int(self.chunk_of[i])]

    @property
    def dt(self) -> float:
        return self.sim.control_dt

    def _seed(self, seed) -> None:
        n = self.num_envs
        if seed is None:
            return
        seeds = [seed + i for i in range(n)] if isinstance(seed, (int, np.integer)) else list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed must be an int or a list of {n} ints, got {len(seeds)} seeds")
        # The same construction as gymnasium.utils.seeding.np_random, per vessel.
        self._rngs = [gym.utils.seeding.np_random(int(s))[0] for s in seeds]

    def reset(self, *, seed=None, options: dict | None = None):
        self._seed(seed)
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - {"reset_mask", "starts"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: ['reset_mask', 'starts']")
        n = self.num_envs
        mask = np.ones(n, dtype=bool)
        if "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != bool:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},), "
                                 f"got {mask.dtype} {mask.shape}")
        starts = None
        if "starts" in options:
            given = options["starts"]
            if len(given) != n:
                raise ValueError(f"options['starts'] must have one entry per vessel ({n}), got {len(given)}")
            starts = [None if s is None else parse_start(s, f"options['starts'][{i}]")
                      for i, s in enumerate(given)]
        if starts is not None:
            # every given start of every model is checked before any hull is reset, so a
            # refused start leaves all vessels as they were (the resets below skip the check)
            for sl, ep in zip(self.slices, self.chunks):
                ep.check_starts([(int(h), starts[h + sl.start]) for h in np.flatnonzero(mask[sl])
                                 if starts[h + sl.start] is not None])
        obs = np.zeros((n, 9))
        for sl, ep in zip(self.slices, self.chunks):
            hulls = np.flatnonzero(mask[sl])
            if hulls.size:
                glob = hulls + sl.start
                self._reset_chunk(ep, hulls, glob, None if starts is None else [starts[h] for h in glob])
            obs[sl] = ep.observation()
        self._needs_reset[mask] = False
        info = {"start": self.starts, "_start": mask.copy()}
        return obs.astype(np.float32), info

    @property
    def starts(self) -> np.ndarray:
        """(N, 6) start [x, y, psi, u, v, r] of each vessel's current episode."""
        return np.concatenate([ep.starts for ep in self.chunks])

    @property
    def steps(self) -> np.ndarray:
        """(N,) control steps taken in each vessel's current episode."""
        return np.concatenate([ep.steps for ep in self.chunks])

    def set_max_start_distance(self, metres) -> None:
        """Curriculum hook: later random starts lie at most ``metres`` from the berth (≥ min + 1 m).

        ``metres`` is one distance for every vessel or an (N,) array, one per vessel
        (e.g. a share of the vessels keeps practising short approaches).
        """
        m = np.broadcast_to(np.asarray(metres, dtype=np.float64), (self.num_envs,)).copy() \
            if np.ndim(metres) == 0 else np.asarray(metres, dtype=np.float64)
        if m.shape != (self.num_envs,):
            raise ValueError(f"max start distance must be a number or an array of shape ({self.num_envs},), "
                             f"got shape {m.shape}")
        if not (np.all(np.isfinite(m)) and np.all(m > 0)):
            raise ValueError(f"max start distance must be finite and > 0 m, got {metres!r}")
        self._max_start = m

    def _reset_chunk(self, ep, hulls: np.ndarray, glob: np.ndarray, starts=None):
        """Reset ``hulls`` (chunk-local; global ``glob``) of one chunk, drawing random starts
        within each vessel's max start distance (set_max_start_distance); given starts are checked by
        ``reset`` before any chunk is reset."""
        limits = getattr(self, "_max_start", None)
        if limits is None or starts is not None and all(s is not None for s in starts):
            return ep.reset(hulls, [self._rngs[h] for h in glob], starts, checked=True)
        lo = ep.start_kwargs["min_distance"]
        sensed = None
        for value in np.unique(limits[glob]):
            pick = limits[glob] == value
            ep.start_kwargs["max_distance"] = float(max(value, lo + 1.0))
            sensed = ep.reset(hulls[pick], [self._rngs[h] for h in glob[pick]],
                              None if starts is None else [s for s, k in zip(starts, pick) if k], checked=True)
        return sensed

    def poses(self) -> np.ndarray:
        """(N, 3) world pose [x, y, psi] of each vessel."""
        return np.concatenate([ep.sim.pose() for ep in self.chunks])

    def _reset_hulls(self, glob: np.ndarray, obs: np.ndarray) -> None:
        """Autoreset the vessels ``glob`` (global indices) from their own generators; write their obs."""
        glob = np.sort(glob)
        models = self.chunk_of[glob]
        for k in np.unique(models):  # only the models that have vessels to reset
            sl, sel = self.slices[k], glob[models == k]
            sensed = self._reset_chunk(self.chunks[k], sel - sl.start, sel)
            obs[sel] = sensed["obs"][sel - sl.start]

    def step(self, actions):
        a = check_actions(actions, (self.num_envs, 5))
        n = self.num_envs
        pending = np.flatnonzero(self._needs_reset)
        if self.autoreset_mode == AutoresetMode.DISABLED and pending.size:
            raise RuntimeError(f"vessels {pending.tolist()} ended their episodes; reset them with "
                               "reset(options={'reset_mask': mask}) before stepping (autoreset DISABLED)")
        res = self.chunks[0].step(a) if len(self.chunks) == 1 else self._step_chunks(a)
        obs, reward, terminated, truncated = res.obs, res.reward, res.terminated, res.truncated
        outcome = res.outcome
        info = {f"reward_{k}": res.terms[:, j] for j, k in enumerate(task_lib.REWARD_TERMS)}
        info.update(left_area=res.left_area, berth_distance=res.berth_distance, command=res.command,
                    thrusters=res.thrusters, pose=res.pose, steps=res.steps)
        info["outcome"] = _OUTCOME_NAMES[outcome]  # a new object array of the names
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and pending.size:
            # Those vessels were done at the previous step: this step only resets them.
            self._reset_hulls(pending, obs)
            reward[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
            info["outcome"][pending] = "running"
        done = terminated | truncated
        self._needs_reset = done.copy()
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            ended = np.flatnonzero(done)
            info["final_obs"] = np.where(done[:, None], obs, 0.0).astype(np.float32)
            info["_final_obs"] = done.copy()
            info["final_info"] = {"outcome": info["outcome"].copy(), "_outcome": done.copy()}
            self._reset_hulls(ended, obs)
            self._needs_reset[:] = False
        keys = [k for k in info if not k.startswith("_") and k != "final_info" and "_" + k not in info]
        for k, mask in zip(keys, np.ones((len(keys), n), dtype=bool)):  # one allocation, a row each
            info["_" + k] = mask
        return obs.astype(np.float32), reward, terminated, truncated, info

    def _step_chunks(self, a: np.ndarray) -> StepResult:
        """Step every model; the result's arrays are new, each chunk's rows copied into them by
        the thread that stepped it (the copies run in parallel too, not after the join). With the
        compiled kernels a thread steps its share of the models in one call (``CompiledModels``)."""
        n = self.num_envs
        if self._layout is None:  # the first step: learn each field's row shape, dtype and place
            parts = [ep.step_views(a[sl]) for sl, ep in zip(self.slices, self.chunks)]
            sizes = [-(-n * (f.nbytes // f.shape[0]) // 8) * 8 for f in parts[0]]  # bytes, 8-aligned
            self._layout = [(f.shape[1:], f.dtype, int(off), n * (f.nbytes // f.shape[0]))
                            for f, off in zip(parts[0], np.cumsum([0] + sizes))]
            self._nbytes = int(sum(sizes))
            if self._compiled is not None:
                buf = np.empty(self._nbytes, dtype=np.uint8)
                self._copies = self._compiled.copies(self._result_in(buf), base=buf.ctypes.data)
            return StepResult(*(np.concatenate(field) for field in zip(*parts)))
        # Every field a view of one new buffer: one allocation a step, and the kernel's copy list
        # is the same but for the buffer's address.
        buf = np.empty(self._nbytes, dtype=np.uint8)
        res = self._result_in(buf)
        if self._compiled is not None:
            acts, copies = np.ascontiguousarray(a, dtype=np.float64), self._copies.copy()
            copies[:, 1] += buf.ctypes.data
            if self.batched_physics:
                self._compiled.step_batched(acts, copies, self._run_shares)
                self._compiled.after_step()
                return res

            def share(i: int) -> None:
                self._compiled.step(acts, self._shares[i], copies)
        else:
            def share(i: int) -> None:
                for k in self._shares[i]:
                    sl = self.slices[k]
                    for dst, src in zip(res, self.chunks[k].step_views(a[sl])):
                        dst[sl] = src

        self._run_shares(share)
        if self._compiled is not None:
            self._compiled.after_step()
        return res

    def _run_shares(self, share) -> None:
        """``share(i)`` for every thread's share i of the models, on the env's threads."""
        if self.threads == 1:
            share(0)
            return
        # A forked child inherits the pool object but not its threads: it needs its own.
        if self._pool is None or self._pool_pid != os.getpid():
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="asv-docking")
            self._pool_pid = os.getpid()
        # The calling thread takes share 0 rather than wait: threads - 1 hand-offs a step.
        futures = [self._pool.submit(share, i) for i in range(1, self.threads)]
        share(0)
        for f in futures:
            f.result()

    def _result_in(self, buf: np.ndarray) -> StepResult:
        """A StepResult whose fields are views of ``buf`` (``_layout``: row shape, dtype, byte offset, bytes)."""
        n = self.num_envs
        return StepResult(*(buf[off:off + nbytes].view(dtype).reshape(n, *shape)
                            for shape, dtype, off, nbytes in self._layout))

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from .rendering import make_renderer
            self._renderer = make_renderer(self.sim.model, 480, 480)
        from .rendering import update_scene
        update_scene(self._renderer, self.sim.model, self.sim.data, "map")
        return self._renderer.render()

    def close_extras(self, **kwargs):
        if self._pool is not None and self._pool_pid == os.getpid():
            self._pool.shutdown()
        self._pool = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        for ep in getattr(self, "chunks", []):
            ep.sim.close()
