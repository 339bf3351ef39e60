"""Environment speed: raw mj_step, single env, batched env, and HalfCheetah-v5 as a yardstick.

``python -m bench.bench_env [--quick] [--out results/env]`` prints a Markdown table
and writes ``results/env/benchmark.md`` and ``.json`` (command, seed, git revision).
Everything runs on one core (torch not involved; MuJoCo is single-threaded here)
and in one process, so the ratios are comparable within the run. Rates are per
CPU-second of this process (``time.process_time``), which other load on the
shared cores disturbs far less than wall time.
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import time
from collections.abc import Callable

import mujoco
import numpy as np

from common.io import markdown_table, write_atomic, write_json
from common.provenance import cpu_info, provenance
from common.threads import pin_env

GOAL_SINGLE = 15_000  # env steps/s
GOAL_BATCHED = 30_000  # vessel-steps/s
GOAL_VARIANT = 0.8  # single-env steps/s of a hard variant, as a share of calm water's
REPEATS = 5  # interleaved repeats of the ratio measurements (plugin speed-up, hard variants)


def _rate(fn, min_seconds: float, clock=time.process_time) -> float:
    """Units per second of ``fn`` (which returns how many units it did), best of 3 repeats.

    By default per CPU-second of this process, not wall time: the 2 cores here are shared, and
    another busy process stretches wall time but not (much) our CPU time. Rows that compute on
    several threads pass ``clock=time.perf_counter`` (CPU time would add the threads up).
    """
    best = 0.0
    for _ in range(3):
        done, t0 = 0, clock()
        while (elapsed := clock() - t0) < min_seconds:
            done += fn()
        best = max(best, done / elapsed)
    return best


def bench_mj_step(seconds: float) -> dict:
    """Physics steps of the single-vessel harbour model, with and without the hydrodynamics."""
    from envs.simulation import HarbourSimulation

    sim = HarbourSimulation(1)
    m, d = sim.model, sim.data
    sim.set_state([0], np.array([[sim.berth_xy[0] - 200, sim.berth_xy[1], 0, 2, 0, 0]]))
    d.ctrl[sim.thrust_act[0]] = [50, 50, 0]
    hydro = sim.hydro.callback

    def with_hydro():
        for _ in range(200):
            mujoco.mj_step1(m, d)
            hydro(m, d)
            mujoco.mj_step2(m, d)
        return 200

    def plain():
        for _ in range(200):
            mujoco.mj_step(m, d)
        return 200

    out = {"physics steps/s (hull + harbour, with hydrodynamics)": _rate(with_hydro, seconds),
           "mj_step/s (hull + harbour, no hydrodynamics)": _rate(plain, seconds)}
    sim.close()
    return out


def bench_physics_compiled(seconds: float) -> float | None:
    """Physics substeps/s of the env's compiled control step (``HarbourSimulation.step``: numba calling
    MuJoCo's C mj_step1/mj_step2 with the hydrodynamics between), refresh included, far from obstacles
    (so, as in the env, no collision detection in the substeps)."""
    from envs import _kernels
    from envs.simulation import HarbourSimulation

    if not _kernels.STEP_AVAILABLE:
        return None
    sim = HarbourSimulation(1)
    start = sim.sample_start(np.random.default_rng(0), 0, max_distance=300.0, min_distance=100.0, clearance=60.0,
                             max_surge=2.0, max_sway=0.0, max_yaw_rate=0.0)

    def run():  # 40 control steps (10 s, < 40 m) from a start 60 m clear of obstacles
        sim.set_state([0], start[None])
        sim.refresh()
        sim.observe()
        sim.data.ctrl[sim.thrust_act[0]] = [50, 50, 0]
        for _ in range(40):
            sim.step()
        return 40 * sim.frame_skip

    rate = _rate(run, seconds)
    sim.close()
    return rate


def _env_rate(env, seconds: float, seed: int) -> float:
    """Env steps per CPU-second of a gymnasium env under uniform random actions (reset when done)."""
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, (1000,) + env.action_space.shape).astype(np.float32)
    state = {"k": 0}

    def run():
        for _ in range(100):
            k = state["k"] = (state["k"] + 1) % 1000
            _, _, term, trunc, _ = env.step(actions[k])
            if term or trunc:
                env.reset()
        return 100

    rate = _rate(run, seconds)
    env.close()
    return rate


def bench_single(seconds: float, seed: int, compiled: bool = True) -> float:
    """``compiled=False``: the Python reference path (``DockingEpisodes.step_python``), same env."""
    from envs import _kernels
    from envs.docking import AsvDockingEnv

    available = _kernels.STEP_AVAILABLE
    _kernels.STEP_AVAILABLE = available and compiled
    try:
        return _env_rate(AsvDockingEnv(), seconds, seed)
    finally:
        _kernels.STEP_AVAILABLE = available


def bench_batched(n: int, seconds: float, seed: int, hulls_per_model: int = 32, compiled: bool = True,
                  physics: str = "kernel", threads: int = 1) -> float:
    """``compiled=False``: the Python reference path (``DockingEpisodes.step_python``), same env.
    ``physics``: the water forces from the compiled kernel or the engine plugin; ``threads``: the
    models stepped in parallel (wall-clock rate when > 1)."""
    from envs import _kernels

    available = _kernels.STEP_AVAILABLE
    _kernels.STEP_AVAILABLE = available and compiled
    try:
        return _batched_rate(n, seconds, seed, hulls_per_model, physics, threads)
    finally:
        _kernels.STEP_AVAILABLE = available


def _vec_rate(vec, seconds: float, seed: int, clock) -> float:
    """Vessel-steps per second of ``clock`` of a batched env under uniform random actions; closes it."""
    n = vec.num_envs
    vec.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, (50, n, 5)).astype(np.float32)
    state = {"k": 0}

    def run():
        for _ in range(10):
            k = state["k"] = (state["k"] + 1) % 50
            vec.step(actions[k])
        return 10 * n

    rate = _rate(run, seconds, clock)
    vec.close()
    return rate


def _batched_rate(n: int, seconds: float, seed: int, hulls_per_model: int, physics: str = "kernel",
                  threads: int = 1) -> float:
    from envs.batched import AsvDockingVectorEnv

    vec = AsvDockingVectorEnv(n, hulls_per_model=hulls_per_model, physics=physics, threads=threads)
    return _vec_rate(vec, seconds, seed, time.process_time if threads == 1 else time.perf_counter)


def bench_mixed(n: int, seconds: float, seed: int, threads: int, mixed: bool = True,
                hulls_per_model: int = 16) -> float:
    """Vessel-steps/s (wall clock) of the generalist's training env: ``n`` vessels in models of
    ``hulls_per_model``, each model one of the training variants (``LEVELS`` without the held-out ids), or with
    ``mixed=False`` all in calm water (``AsvDocking-v0``)."""
    import envs

    ids = [i for lv in ("easy", "medium", "hard") for i in envs.LEVELS[lv] if i not in envs.HELD_OUT]
    vec = envs.make_mixed_vec(n, ids if mixed else ["AsvDocking-v0"], threads=threads, hulls_per_model=hulls_per_model)
    return _vec_rate(vec, seconds, seed, time.perf_counter)


def bench_plugin_physics(seconds: float, nsim: int = 64) -> dict:
    """Physics steps/s of models/xml/scene.xml under plain MuJoCo with the engine plugin: mj_step on one
    MjData, and ``mujoco.batch`` over ``nsim`` copies on 1 and 2 threads (wall clock). None where the
    plugin is not built."""
    import mujoco.batch

    from envs import plugin
    from envs.compose import XML_DIR

    if not plugin.AVAILABLE:
        return {}
    m = mujoco.MjModel.from_xml_path(str(XML_DIR / "scene.xml"))
    d = mujoco.MjData(m)
    berth = m.site("berth").pos
    d.qpos[:3] = berth[0] - 200.0, berth[1], 0.0  # open water, heading east at 2 m/s, 50 kN each
    d.qvel[0] = 2.0
    d.ctrl[:2] = 50.0
    state = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))

    def single():
        for _ in range(200):
            mujoco.mj_step(m, d)
        return 200

    out = {"mj_step/s with the plugin (scene.xml, plain MuJoCo)": _rate(single, seconds)}
    mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    for threads in (1, 2):
        b = mujoco.batch.Batch(m, nsim, nthread=threads)
        qpos, qvel, ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        qpos[:], qvel[:], ctrl[:] = d.qpos, d.qvel, d.ctrl

        def batch(b=b):
            b.step(nstep=20)
            return 20 * nsim

        out[f"mujoco.batch with the plugin, {nsim} simulations, {threads} thread(s): physics steps/s"] = _rate(
            batch, seconds, time.perf_counter)
    return out


def bench_loop(n: int, seconds: float, seed: int) -> float:
    """The other route: n single-hull models (one MjData each) stepped in a Python loop."""
    from envs.docking import AsvDockingEnv

    envs_ = [AsvDockingEnv() for _ in range(n)]
    for i, e in enumerate(envs_):
        e.reset(seed=seed + i)
    actions = np.random.default_rng(seed).uniform(-1, 1, (50, n, 5)).astype(np.float32)
    state = {"k": 0}

    def run():
        for _ in range(10):
            k = state["k"] = (state["k"] + 1) % 50
            for i, e in enumerate(envs_):
                _, _, term, trunc, _ = e.step(actions[k, i])
                if term or trunc:
                    e.reset()
        return 10 * n

    rate = _rate(run, seconds)
    for e in envs_:
        e.close()
    return rate


def bench_half_cheetah(seconds: float, seed: int) -> float | None:
    import gymnasium as gym

    try:
        env = gym.make("HalfCheetah-v5")
    except Exception as err:  # a missing optional dependency must not kill the table
        print(f"HalfCheetah-v5 unavailable: {err}", file=sys.stderr)
        return None
    return _env_rate(env, seconds, seed)


def bench_variant(env_id: str, seconds: float, seed: int) -> float:
    """Single-env steps/s of a registered variant (its weather, sensors and faults included)."""
    import envs
    from envs.docking import AsvDockingEnv

    return _env_rate(AsvDockingEnv(**envs.VARIANTS[env_id]), seconds, seed)


def _interleaved(measures: dict, repeats: int) -> tuple[dict, Callable[[str], str], dict]:
    """Each of ``measures`` (name → rate function) ``repeats`` times, interleaved: the median rate of
    each, a note of its spread, and the runs (name → rates, round by round). Single 2 s runs on a shared 2-vCPU machine vary by more than
    the ratio goals' margins (up to 1.6x on 2 threads)."""
    runs = {k: [] for k in measures}
    for _ in range(repeats):
        for k, fn in measures.items():
            runs[k].append(fn())
    med = {k: float(np.median(v)) for k, v in runs.items()}
    return med, lambda k: f"median of {len(runs[k])}: {min(runs[k]):,.0f}-{max(runs[k]):,.0f}", runs


def paired_ratio(runs: dict, num: str, den: str, goal: float) -> str:
    """``num / den`` paired by round of ``_interleaved`` (the two ran seconds apart): the median
    of the rounds' ratios with their range, and the goal: PASS when every round meets it, within
    noise when only the median does."""
    ratios = sorted(a / b for a, b in zip(runs[num], runs[den]))
    med = float(np.median(ratios))
    verdict = "PASS" if ratios[0] >= goal else "within noise" if med >= goal else "FAIL"
    return f"{med:.2f}× (rounds {ratios[0]:.2f}-{ratios[-1]:.2f}×; goal ≥ {goal:g}×: {verdict})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short timings and small batches (for tests)")
    parser.add_argument("--out", default="results/env")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    seconds = 0.2 if args.quick else 2.0
    sizes = (4,) if args.quick else (16, 64, 256)
    pin_env(1)  # for what loads from here on; numpy and MuJoCo are loaded (and MuJoCo steps on one thread)

    rows = []
    for name, rate in bench_mj_step(seconds).items():
        rows.append([name, f"{rate:,.0f}", ""])
    rows[0][2] = ("Python loop (bindings + callback, the reference path), 7 m off a quay (collisions "
                  "checked every substep); "
                  f"{float(rows[0][1].replace(',', '')) / 5:,.0f} control steps/s at 5 substeps")
    compiled = bench_physics_compiled(seconds)
    if compiled is not None:
        rows.insert(1, ["physics steps/s, compiled (the env's path: numba calls MuJoCo's C mj_step1/mj_step2)",
                        f"{compiled:,.0f}", f"far from obstacles (no collision checks in substeps, as the env), refresh included; "
                        f"ceiling for the single env at 5 substeps: "
                        f"{compiled / 5:,.0f} steps/s"])
    # The hard variants against calm water, medians of interleaved runs.
    # Vågen in calm water is the same harbour as VagenWeather without its gusts, noise and delay:
    # the ratio to it is what those cost, apart from the other harbour's geometry.
    variant_ids = ("AsvDockingStorm-v0", "AsvDockingVagenWeather-v0")
    med, spread, _ = _interleaved({"AsvDocking-v0": lambda: bench_single(seconds, args.seed),
                                   **{i: (lambda i=i: bench_variant(i, seconds, args.seed))
                                      for i in (*variant_ids, "AsvDockingVagen-v0")}},
                                  1 if args.quick else REPEATS)
    single = med["AsvDocking-v0"]
    rows.append(["AsvDocking-v0 single env, env steps/s", f"{single:,.0f}",
                 f"goal ≥ {GOAL_SINGLE:,}: {'PASS' if single >= GOAL_SINGLE else 'FAIL'}; {spread('AsvDocking-v0')}"])
    # Weather draws, gusts, navigation noise and delay must cost little against calm water.
    for env_id in variant_ids:
        rate = med[env_id]
        same_harbour = (f"; {rate / med['AsvDockingVagen-v0']:.2f}× AsvDockingVagen-v0 (calm, the same harbour)"
                        if "Vagen" in env_id else "")
        rows.append([f"{env_id} single env (hard: gusts{', noise and delay' if 'Vagen' in env_id else ''}), "
                     f"env steps/s", f"{rate:,.0f}",
                     f"{rate / single:.2f}× calm (goal ≥ {GOAL_VARIANT}×: "
                     f"{'PASS' if rate >= GOAL_VARIANT * single else 'FAIL'}){same_harbour}; {spread(env_id)}"])
    rows.append(["AsvDockingVagen-v0 single env (the held-out harbour, calm), env steps/s",
                 f"{med['AsvDockingVagen-v0']:,.0f}",
                 f"{med['AsvDockingVagen-v0'] / single:.2f}× AsvDocking-v0: the harbour's own cost; "
                 f"{spread('AsvDockingVagen-v0')}"])
    if compiled is not None:
        reference = bench_single(seconds, args.seed, compiled=False)
        rows.append(["AsvDocking-v0 single env, Python reference path, env steps/s", f"{reference:,.0f}",
                     f"the same trajectory (tests/envs/test_kernels.py); compiled = {single / reference:.2f}×"])
    batched = {}
    for n in sizes:
        batched[n] = bench_batched(n, seconds, args.seed)
        rows.append([f"batched env, {n} vessels, compiled kernel, 1 thread, vessel-steps/s", f"{batched[n]:,.0f}",
                     f"goal ≥ {GOAL_BATCHED:,}: {'PASS' if batched[n] >= GOAL_BATCHED else 'FAIL'}; "
                     f"{batched[n] / single:.2f}× single"])
    if compiled is not None:
        n_ref = sizes[len(sizes) // 2]
        reference = bench_batched(n_ref, seconds, args.seed, compiled=False)
        rows.append([f"batched env, {n_ref} vessels, Python reference path, vessel-steps/s", f"{reference:,.0f}",
                     f"the same trajectories; compiled = {batched[n_ref] / reference:.2f}×"])
    n_big = sizes[-1]
    for k in ((2,) if args.quick else (16, 64, 256)):
        rate = bench_batched(n_big, seconds, args.seed, hulls_per_model=k)
        rows.append([f"batched env, {n_big} vessels in models of {k} hulls, vessel-steps/s", f"{rate:,.0f}",
                     f"route: fewer or more models (32 per model: {batched[n_big]:,.0f})"])
    loop = bench_loop(4 if args.quick else 16, seconds, args.seed)
    rows.append([f"loop over {4 if args.quick else 16} single-hull models (one MjData each), vessel-steps/s",
                 f"{loop:,.0f}", "route: no batching"])
    plain = bench_plugin_physics(seconds, 8 if args.quick else 64)
    for name, rate in plain.items():
        rows.append([name, f"{rate:,.0f}", "wall clock" if "thread" in name else "per CPU-second"])
    if plain:
        from envs.batched import AsvDockingVectorEnv

        n_env = sizes[-1]
        hpm = inspect.signature(AsvDockingVectorEnv).parameters["hulls_per_model"].default
        # The speed-ups below are ratios to the compiled-kernel path (32 hulls per model, 1 thread)
        # measured beside them, medians of interleaved runs.
        configs = {"kernel": dict(hulls_per_model=32, physics="kernel", threads=1),
                   "plugin 32": dict(hulls_per_model=32, physics="plugin", threads=1),
                   "kernel default": dict(hulls_per_model=hpm, physics="kernel", threads=1),
                   "plugin 1": dict(hulls_per_model=hpm, physics="plugin", threads=1),
                   "plugin 2": dict(hulls_per_model=hpm, physics="plugin", threads=2),
                   "batch 1": dict(hulls_per_model=hpm, physics="batch", threads=1),
                   "batch 2": dict(hulls_per_model=hpm, physics="batch", threads=2)}
        med, spread, runs = _interleaved({k: (lambda kw=kw: bench_batched(n_env, seconds, args.seed, **kw))
                                          for k, kw in configs.items()}, 1 if args.quick else REPEATS)
        kernel = med["kernel"]
        rows.append([f"batched env, {n_env} vessels, compiled kernel, 32 hulls per model, 1 thread (the baseline "
                     f"of the next rows), vessel-steps/s", f"{kernel:,.0f}", spread("kernel")])
        one = med["plugin 32"]
        rows.append([f"batched env, {n_env} vessels, engine plugin, 1 thread, vessel-steps/s", f"{one:,.0f}",
                     f"32 hulls per model: {paired_ratio(runs, 'plugin 32', 'kernel', 1.0)} the "
                     f"compiled-kernel path; {spread('plugin 32')}"])
        rows.append([f"batched env, {n_env} vessels, compiled kernel, the env's default {hpm} hulls per model, "
                     f"1 thread, vessel-steps/s", f"{med['kernel default']:,.0f}", spread("kernel default")])
        rows.append([f"batched env, {n_env} vessels, engine plugin, 1 thread, the env's default {hpm} hulls per "
                     f"model, vessel-steps/s", f"{med['plugin 1']:,.0f}",
                     f"{paired_ratio(runs, 'plugin 1', 'kernel default', 1.0)} the compiled-kernel path at "
                     f"{hpm} per model (the same calls, in the plugin instead of the kernel); "
                     f"{med['plugin 1'] / kernel:.2f}× the baseline (32 per model); {spread('plugin 1')}"])
        rate = med["plugin 2"]
        rows.append([f"batched env, {n_env} vessels, engine plugin, 2 threads, the env's default {hpm} hulls per "
                     f"model, vessel-steps/s", f"{rate:,.0f}",
                     f"wall clock; {paired_ratio(runs, 'plugin 2', 'kernel', 1.7)} the compiled-kernel path "
                     f"(32 per model, 1 thread); the same trajectories (tests/envs/test_plugin.py); "
                     f"{spread('plugin 2')}"])
        rows.append([f"batched env, {n_env} vessels, mujoco.batch with the plugin, 1 thread, the env's default "
                     f"{hpm} hulls per model, vessel-steps/s", f"{med['batch 1']:,.0f}",
                     f"{paired_ratio(runs, 'batch 1', 'kernel default', 1.0)} the compiled-kernel path at "
                     f"{hpm} per model; {med['batch 1'] / med['plugin 1']:.2f}× the plugin on the env's own "
                     f"MjData; {med['batch 1'] / kernel:.2f}× the baseline (32 per model); {spread('batch 1')}"])
        rows.append([f"batched env, {n_env} vessels, mujoco.batch with the plugin, 2 threads, the env's default "
                     f"{hpm} hulls per model, vessel-steps/s", f"{med['batch 2']:,.0f}",
                     f"wall clock; {paired_ratio(runs, 'batch 2', 'kernel', 1.7)} the compiled-kernel path "
                     f"(32 per model, 1 thread); {med['batch 2'] / med['plugin 2']:.2f}× the plugin on the "
                     f"env's own threads; the same trajectories (tests/envs/test_batch_physics.py); "
                     f"{spread('batch 2')}"])
    # The generalist's training env (its gusts, noise, delay and faults run inside each model's
    # compiled step) against the same vessels in calm water, both on 2 threads.
    hpm_mix = 2 if args.quick else 16
    n_mix = 10 * hpm_mix
    med, spread, _ = _interleaved({k: (lambda k=k: bench_mixed(n_mix, seconds, args.seed, threads=2, mixed=k == "mix",
                                                              hulls_per_model=hpm_mix))
                                   for k in ("calm", "mix")}, 1 if args.quick else REPEATS)
    rows.append([f"batched env, {n_mix} vessels, all in calm water, 2 threads, vessel-steps/s",
                 f"{med['calm']:,.0f}", f"wall clock; {spread('calm')}"])
    rows.append([f"batched env, {n_mix} vessels, the ten training variants (the generalist's env), 2 threads, "
                 "vessel-steps/s", f"{med['mix']:,.0f}",
                 f"wall clock; {med['mix'] / med['calm']:.2f}× calm water; {spread('mix')}"])
    cheetah = bench_half_cheetah(seconds, args.seed)
    if cheetah is not None:
        rows.append(["HalfCheetah-v5 (gymnasium), env steps/s", f"{cheetah:,.0f}",
                     f"single AsvDocking = {single / cheetah:.2f}× HalfCheetah"])

    from envs.simulation import HarbourSimulation

    sim = HarbourSimulation(1)
    setting = (f"physics step {sim.model.opt.timestep} s × {sim.frame_skip} substeps = "
               f"{sim.control_dt} s control step; one process; rates per CPU-second on one thread, "
               f"wall-clock where a row says threads; CPU {cpu_info()['model']} ({', '.join(cpu_info()['isa'])}); "
               f"load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sim.close()
    table = markdown_table(["measure", "rate", "note"], rows)
    prov = provenance(["python", "-m", "bench.bench_env", *(argv if argv is not None else sys.argv[1:])],
                      seed=args.seed, setting=setting, quick=args.quick)
    md = (f"# Environment speed\n\n{setting}.\n\n{table}\n\n"
          f"Regenerate: `{prov['command']}` (git {prov['git_revision']}, {prov['date_utc']}).\n")
    print(md)
    write_atomic(os.path.join(args.out, "benchmark.md"), md)
    write_json(os.path.join(args.out, "benchmark.json"),
               {"provenance": prov, "rows": [dict(zip(["measure", "rate", "note"], r)) for r in rows]})
    return 0


if __name__ == "__main__":
    sys.exit(main())
