"""The benchmark matrix: methods × surrogate families × tree settings × data rounds × seeds
(× env ids), scored as in Table I.

Axes: ``methods`` × ``families`` × ``max_leaves`` × ``max_depth`` × ``min_samples_leaf`` ×
``rounds`` × ``seeds`` × ``envs``. A method is how the data are collected and the surrogate
fitted (``bench.distill.METHODS``: ``failed``, the paper's rule, default; ``dagger``,
``crash``, ``prune``, ``groups``), a family the surrogate (``bench.surrogates.FAMILIES``:
``lmt`` default, ``cart``, ``lgbm``, ``mlp``); ``prune`` and ``groups`` need ``lmt`` (other
pairs are refused). Work is shared where the result does not depend on the axis:

* one distillation data collection (``bench.distill.Distiller``, resumable per round,
  ``rounds = max(rounds axis)``, collection tree from the base config, default a 681-leaf
  LMT) per (env, seed, method) under ``data/<env>_s<seed>_<method>/``; each cell refits
  on the data of rounds 0 … r with ``bench.distill.fit_on``, its family and its own tree
  settings. With ``collection="own"`` (``--collection own``) each (method, family, tree
  setting) collects its own data instead (``data/<env>_s<seed>_<method>_L<leaves>_D<depth>
  _m<msl>[_<family>]/``, no family part for ``lmt``): the paper's rule refits a tree on
  the states where *that* tree failed, which a collection by another (bigger) tree does not
  show it. Round 0 (random states and policy rollouts), the held-out run and the check
  batch's policy rates do not depend on the tree: collections that agree on them
  (``DistillConfig.round0_key``: all methods but ``crash``, whose round-0 weights depend on
  its parameters) copy them from the first (``Distiller``'s ``reuse``);
* one policy run from the fixed starts per env (``policy_<env>.npz``): Table I on the
  policy's trajectories is the cell's surrogate relabelled beside it (``rollouts.relabel``,
  no simulation);
* one surrogate-driven run per cell, the policy beside it: the outcome rates, the crash gap
  to the policy, fidelity on the surrogate's own trajectories.

A cell's id is ``<env>|s<seed>|<method>|r<rounds>|L<leaves>|D<depth>|m<msl>``, with
``|<family>`` appended for a family other than ``lmt``; ``cells.csv`` rows without
``method`` / ``family`` columns (their ``rule`` column naming the method) read as that
method and ``lmt``, and a ``spec.json`` with ``rules`` as its ``methods``.

Each cell records fidelity (per-output MAE in kN / deg and % of range, steps < cut),
outcome rates and gaps, fit time, leaf count and depth range, parameter count, latency
(median ``predict_explain_one`` per state, and ``predict_explain`` on 4096 states ÷ 4096),
git revision, seed, and 95 % intervals (``common.stats``): ``*_lo`` / ``*_hi`` columns for the
Wilson interval of each crash and docking rate, Newcombe's paired interval of the crash
and docking gaps (with the exact McNemar p, ``*_gap_p``), and the episode-bootstrap
interval of each MAE % and of the max over outputs. Depth range and latency (they need
eq. 8's attributions) are "n/a" for families other than ``lmt``, and so is the leaf count
of the MLP. ``cells.csv`` holds one row per
finished cell and is rewritten atomically after every cell (a cell is in the file
complete or not at all); only the main process writes it, and it writes the cell's
per-start outcome codes (``outcomes/<cell>.npz``: tree and policy outcome of each start)
just before the row, so cells can be compared start by start without simulating again.
Rows of an older ``cells.csv`` without the interval columns load as they are (blanks).
A rerun of the same matrix skips the cells already in it (and the collections and policy
runs only they need), so a killed matrix resumes where it stopped; cells in flight at the kill are recomputed, none is recorded twice.
The fixed part of the spec (teacher, starts, distillation config) must match on resume;
axes may grow.

``summary.md``: one row per cell (seed), then one row per setting aggregated over its
seeds: the mean and a 95 % t-interval across seeds of the max MAE % and the crash gap,
and which settings are statistically tied with the best one (lowest mean crash gap):
tied when Newcombe's paired interval of the crash-rate difference to the best, over the
(seed, start) pairs both ran, contains 0; last, a methods × sizes table of the crash and docking
gaps of the trees that fit a small-tree size class, each cell judged on its own paired intervals
against its class's goal (``SMALL_TREE_GOALS``). ``dockbench matrix --name N --compare A B``
prints that paired test for two cells from the stored outcomes, running nothing.
Plots: MAE, crash gap, fit time and depth against ``max_leaves``, and ``pareto.png``:
leaves (log) against the crash gap, every cell a point with its 95 % interval, one line
per (method, family) through the means over seeds; an MLP (no leaves) sits at the leaf
budget of the LMT it was sized against.

Backends: local spawn processes (``--workers``, default 2 = this machine's cores;
1 runs in this process) or ``--backend ray`` (the ``ray`` extra, ``pip install -e '.[ray]'``):
without ``--address`` a private local Ray instance of ``--workers`` CPUs, started and
shut down by the run; with ``--address ADDR`` (``auto``, ``HOST:PORT``) an existing
cluster. Either way the cells are the same ``compute_cell`` calls, recorded by this
process only, so results and resume behave as with the local backend. Ray workers run
one torch / numba / BLAS thread each and must import this project and read ``out`` and
the teacher file at the same paths as this process (one machine, or a shared filesystem
with the project installed on every node).

CLI (``dockbench matrix``): ``--name N --policy P|scripted|SPEC --leaves 32,64 --depth
none,8 --min-samples-leaf 20,50 --rounds 0,2 --seeds 0,1 [--envs ID,...] [--methods
failed,dagger,crash,prune,groups,viper] [--families lmt,cart,lgbm,mlp] [--n 1000] [--cut 800]
[--set key=value ...]`` (``--set`` keys are ``DistillConfig`` fields other than method and
family, e.g. the methods' parameters ``beta0=0.5``, ``tree.<arg>`` for the collection tree;
``env_kwargs`` also apply to the evaluation env). Seeds default to 0, 1, 2: three
distillations per setting, so the summary can say how much a setting's result moves with
the seed. Output: ``results/matrix/<name>/{cells.csv, summary.md, spec.json, outcomes/,
*.png}``. ``--policy`` also takes a controller of your own (``sb3:MODEL.zip``, ``MODULE:ATTR``,
``FILE.py:ATTR``; ``bench.controllers``), loaded again in each worker process from the
same spec; one that cannot be scored is refused before the matrix folder is written.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench import rollouts
from bench import scores as scores_lib
from bench.timing import per_pass, predict_explain_one_times
from common.paths import output, package_path
from common.threads import set_threads, thread_env

AXES = ("envs", "seeds", "methods", "families", "rounds", "max_leaves", "max_depth", "min_samples_leaf")
LEGACY_AXES = ("rules",)  # a spec.json's ``rules``: its methods
COLLECTIONS = ("shared", "own")
LATENCY_BATCH = 4096
NA = "n/a"


@dataclasses.dataclass
class MatrixSpec:
    """What defines a matrix (saved as ``spec.json``)."""

    name: str
    policy: str = "scripted"
    envs: list = dataclasses.field(default_factory=lambda: ["AsvDocking-v0"])
    seeds: list = dataclasses.field(default_factory=lambda: [0, 1, 2])  # ≥ 3: a spread across seeds
    methods: list = dataclasses.field(default_factory=lambda: ["failed"])  # bench.distill.METHODS
    families: list = dataclasses.field(default_factory=lambda: ["lmt"])  # bench.surrogates.FAMILIES
    rounds: list = dataclasses.field(default_factory=lambda: [0])
    max_leaves: list = dataclasses.field(default_factory=lambda: [681])
    max_depth: list = dataclasses.field(default_factory=lambda: [None])
    min_samples_leaf: list = dataclasses.field(default_factory=lambda: [50])
    n: int = 1000  # fixed starts used (the first n of the published set)
    cut: int = 800
    batch: int = 256
    distill: list = dataclasses.field(default_factory=list)  # DistillConfig overrides, key=value
    # "shared": one collection per (env, seed, method), by the collection tree, refitted by every
    # cell; "own": each (method, family, tree setting) collects with its own surrogate, so a small
    # tree is refitted on the states of its own failures (the paper's rule), not on those of a bigger tree
    collection: str = "shared"

    @classmethod
    def from_dict(cls, d: dict) -> "MatrixSpec":
        """From a dict of fields; ``rules`` (a spec.json's) is read as ``methods``."""
        d = dict(d)
        if "rules" in d:
            rules = d.pop("rules")
            if "methods" in d and d["methods"] != rules:
                raise ValueError(f"rules {rules!r} and methods {d['methods']!r} disagree; give methods only")
            if not isinstance(rules, list) or "all" in rules:
                raise ValueError(f"rules must be a list of methods {list(_methods())}, got {rules!r} (rule 'all' "
                                 "is method 'dagger' with --set beta0=0)")
            d["methods"] = rules
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown matrix spec fields {unknown}; allowed: {sorted(names)}")
        return cls(**d)

    def __post_init__(self) -> None:
        import envs
        from bench import surrogates
        from bench.distill import LMT_ONLY

        if not self.name or "/" in self.name or self.name.startswith("."):
            raise ValueError(f"name must be a plain directory name, got {self.name!r}")
        for axis in AXES:
            v = getattr(self, axis)
            if not isinstance(v, list) or not v:
                raise ValueError(f"{axis} must be a non-empty list, got {v!r}")
            if len(set(map(json.dumps, v))) != len(v):
                raise ValueError(f"{axis} has duplicate values: {v!r}")
        bad = [e for e in self.envs if e not in envs.VARIANTS]
        if bad:
            raise ValueError(f"unknown env ids {bad}; known: {sorted(envs.VARIANTS)}")
        for axis, allowed in (("methods", _methods()), ("families", surrogates.FAMILIES)):
            bad = [m for m in getattr(self, axis) if m not in allowed]
            if bad:
                raise ValueError(f"{axis} must be among {list(allowed)}, got {bad}")
        bad = [f"{m} × {f}" for m in self.methods for f in self.families if m in LMT_ONLY and f != "lmt"]
        if bad:
            raise ValueError(f"methods {list(LMT_ONLY)} shape how a linear model tree grows and need family 'lmt'; "
                             f"refused pairs: {bad} (run them as a matrix with families ['lmt'])")
        ints = {"seeds": (0, 4000), "rounds": (0, 100), "max_leaves": (1, 1_000_000),
                "min_samples_leaf": (1, 10_000_000)}
        for axis, (lo, hi) in ints.items():
            for v in getattr(self, axis):
                if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                    raise ValueError(f"{axis} values must be integers in [{lo}, {hi}], got {v!r}")
        for v in self.max_depth:
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 1000):
                raise ValueError(f"max_depth values must be None or integers in [0, 1000], got {v!r}")
        for name, lo, hi in (("n", 1, 100_000), ("cut", 1, 100_000), ("batch", 1, 4096)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if self.collection not in COLLECTIONS:
            raise ValueError(f"collection must be one of {list(COLLECTIONS)}, got {self.collection!r}")
        from agents.config import parse_assignment

        for item in self.distill:
            if parse_assignment(item)[0] in ("method", "family", "rule"):
                raise ValueError(f"distill override {item!r}: method and family are the matrix's axes "
                                 "(methods, families; --methods, --families), not --set values")
        # Every cell's settings, validated early (a prune cell needs max_leaves <= prune_from_leaves).
        for env_id in self.envs:
            for method, family, leaves, depth, msl in itertools.product(self.methods, self.families, self.max_leaves,
                                                                        self.max_depth, self.min_samples_leaf):
                tree = {"max_leaves": leaves, "max_depth": depth, "min_samples_leaf": msl}
                self.distill_config(env_id, self.seeds[0], method, tree, family)
            for method in self.methods:  # the shared collection's own tree
                self.distill_config(env_id, self.seeds[0], method)

    def distill_config(self, env_id: str, seed: int, method: str, tree: dict | None = None, family: str = "lmt"):
        """The collection's DistillConfig; ``tree`` and ``family``: the cell's, for an own collection."""
        from bench.distill import DistillConfig

        base = DistillConfig().override(list(self.distill))
        cfg = dataclasses.replace(base, env_id=env_id, seed=int(seed), method=method, family=family,
                                  rounds=max(self.rounds))
        if tree is not None:
            cfg = dataclasses.replace(cfg, tree={**cfg.tree, **tree})
        return cfg

    def collections(self, cells: list[dict] | None = None) -> list[tuple[str, int, str, dict | None, str]]:
        """(env, seed, method, tree settings or None, family) of every data collection ``cells`` (default:
        all the matrix's) use."""
        keys = []
        own = self.collection == "own"
        for c in self.cells() if cells is None else cells:
            key = (c["env_id"], c["seed"], c["method"], cell_tree(c) if own else None, c["family"] if own else "lmt")
            if key not in keys:
                keys.append(key)
        return keys

    def fixed(self) -> dict:
        """The part that must not change on resume."""
        d = dataclasses.asdict(self)
        return {k: v for k, v in d.items() if k not in AXES}

    def cells(self) -> list[dict]:
        out = []
        for env_id, seed, method, family, r, leaves, depth, msl in itertools.product(*(getattr(self, a)
                                                                                        for a in AXES)):
            c = {"env_id": env_id, "seed": seed, "method": method, "family": family, "rounds": r,
                 "max_leaves": leaves, "max_depth": depth, "min_samples_leaf": msl}
            c["cell"] = cell_id(c)
            out.append(c)
        return out

    def out_dir(self, root: Path | None = None) -> Path:
        return Path(root or default_dir()) / self.name


def _methods() -> tuple:
    from bench.distill import METHODS

    return METHODS


def default_dir() -> Path:
    """The matrices' parent folder: ``results/matrix`` under the current directory (``common.paths``)."""
    return output("results", "matrix")


def method_of(r: dict) -> str:
    """A cell's (or CSV row's) method; a row with a ``rule`` column instead names it there."""
    return r.get("method") or r.get("rule") or "failed"


def family_of(r: dict) -> str:
    """A cell's (or CSV row's) surrogate family; rows without the column are ``lmt``."""
    return r.get("family") or "lmt"


def cell_id(c: dict) -> str:
    depth = "none" if c["max_depth"] in (None, "none", "") else int(c["max_depth"])
    family = family_of(c)
    return (f"{c['env_id']}|s{int(c['seed'])}|{method_of(c)}|r{int(c['rounds'])}|L{int(c['max_leaves'])}|D{depth}"
            f"|m{int(c['min_samples_leaf'])}" + ("" if family == "lmt" else f"|{family}"))


def cell_tree(c: dict) -> dict:
    """The tree settings a cell varies (the surrogate's size)."""
    return {"max_leaves": int(c["max_leaves"]), "max_depth": None if c["max_depth"] in (None, "none", "") else
            int(c["max_depth"]), "min_samples_leaf": int(c["min_samples_leaf"])}


def data_dir(out: Path, env_id: str, seed: int, method: str, tree: dict | None = None, family: str = "lmt") -> Path:
    """A collection's folder: shared by the cells of (env, seed, method), or one (family, tree setting)'s own."""
    name = f"{env_id}_s{int(seed)}_{method}"
    if tree is not None:
        depth = "none" if tree["max_depth"] is None else tree["max_depth"]
        name += f"_L{tree['max_leaves']}_D{depth}_m{tree['min_samples_leaf']}" + ("" if family == "lmt" else
                                                                                  f"_{family}")
    return out / "data" / name


def outcomes_path(out: Path, cell: str) -> Path:
    """Where a cell's per-start outcome codes are stored (``|`` is not a portable file-name character)."""
    return Path(out) / "outcomes" / (cell.replace("|", "__") + ".npz")


def write_outcomes(out: Path, cell: str, data: dict) -> None:
    """Atomically write a cell's outcomes: ``tree`` and ``policy`` (n,) int8 codes, ``starts_sha256``."""
    from common.io import write_atomic

    buf = io.BytesIO()
    np.savez(buf, cell=np.array(cell), tree=np.asarray(data["tree"], dtype=np.int8),
             policy=np.asarray(data["policy"], dtype=np.int8), starts_sha256=np.array(data["starts_sha256"]))
    write_atomic(outcomes_path(out, cell), buf.getvalue())


def read_outcomes(out: Path, cell: str) -> dict | None:
    """A cell's stored outcomes, or None when it has none (a cell recorded before they were stored)."""
    p = outcomes_path(out, cell)
    if not p.exists():
        return None
    with np.load(p) as z:
        return {"cell": str(z["cell"]), "tree": z["tree"], "policy": z["policy"],
                "starts_sha256": str(z["starts_sha256"])}


# ----------------------------------------------------------------------------- shared work
def eval_setting(spec: MatrixSpec, env_id: str):
    """(starts (n, 6), env kwargs, start-set info): the published starts, the spec's env overrides on top."""
    from bench import starts as starts_lib

    sset = starts_lib.load(env_id)
    if spec.n > len(sset):
        raise ValueError(f"n must be at most the {len(sset)} starts of {sset.path}, got {spec.n}")
    cfg = spec.distill_config(env_id, spec.seeds[0], spec.methods[0])
    kw = {**sset.env_kwargs, **cfg.env_kwargs}
    return sset.starts[: spec.n], kw, {"starts_path": sset.path, "starts_seed": sset.seed,
                                        "starts_sha256": sset.sha256}


_TEACHERS: dict = {}


def teacher(spec_policy: str, env_id: str):
    """The teacher, loaded once per process."""
    key = (spec_policy, env_id)
    if key not in _TEACHERS:
        _TEACHERS[key] = rollouts.load_teacher(spec_policy, env_id)
    return _TEACHERS[key]


def prepare(spec: MatrixSpec, out: Path, log=print, workers: int = 1, cells: list[dict] | None = None) -> None:
    """Data collections and policy runs the cells share (each resumable / cached), for ``cells``
    (default: every cell; cells already recorded need none).

    ``workers`` processes split each rollout (``bench.rollouts.run``; results do not depend on it).
    """
    from bench.distill import Distiller

    cells = spec.cells() if cells is None else cells
    for env_id in dict.fromkeys(c["env_id"] for c in cells):
        pol, info = teacher(spec.policy, env_id)
        p = out / f"policy_{env_id}.npz"
        if not p.exists():
            starts, kw, sinfo = eval_setting(spec, env_id)
            t0 = time.perf_counter()
            ro = rollouts.run(env_id, starts, pol, batch=spec.batch, env_kwargs=kw, drive_name="policy", meta=sinfo,
                              workers=workers)
            ro.save(p)
            log(f"policy run {env_id}: {len(starts)} starts in {time.perf_counter() - t0:.1f} s")
        donors: dict = {}  # round0_key → the first collection with it: the others copy its round 0
        for env_c, seed, method, tree, family in spec.collections(cells):
            if env_c != env_id:
                continue
            where = data_dir(out, env_id, seed, method, tree, family)
            cfg = _grow_rounds(spec.distill_config(env_id, seed, method, tree, family), where)
            key = json.dumps(cfg.round0_key(), sort_keys=True)
            d = Distiller(cfg, pol, where, resume=True, teacher_info=info, log=None, workers=workers,
                          reuse=donors.get(key))
            if len(d.metrics) < cfg.rounds + 1:
                t0 = time.perf_counter()
                d.run()
                log(f"data {where.name}: rounds 0-{cfg.rounds} in {time.perf_counter() - t0:.1f} s")
            donors.setdefault(key, where)


def _grow_rounds(cfg, run_dir: Path):
    """A collection that already exists may hold more rounds than asked (keep them) or fewer (extend it).

    Round r's data depend only on rounds < r, so raising ``rounds`` in its saved config
    is a resume, not a change (the matrix's rounds axis may grow between runs).
    """
    from common.io import write_json

    p = run_dir / "config.json"
    if not p.exists():
        return cfg
    from bench.distill import DistillConfig

    saved = json.loads(p.read_text())
    have = saved.get("config", {}).get("rounds")
    try:
        same = DistillConfig.as_saved({**saved["config"], "rounds": cfg.rounds}) == json.loads(json.dumps(
            cfg.to_dict()))
    except (KeyError, TypeError, ValueError):
        same = False
    if not isinstance(have, int) or not same:
        return cfg  # a real difference: Distiller names it
    if have >= cfg.rounds:
        return dataclasses.replace(cfg, rounds=have)
    write_json(p, {**saved, "config": cfg.to_dict()})
    return cfg


# ----------------------------------------------------------------------------- one cell
def latency(tree, X: np.ndarray, repeats: int = 201) -> dict:
    """Median µs per state of predict + explain: one state at a time, and batched."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    k, d = tree.n_outputs_, tree.n_features_in_
    one, _, _ = predict_explain_one_times(tree, X[np.arange(repeats) % len(X)], warmup=10)
    B = X[np.arange(LATENCY_BATCH) % len(X)]
    ya, yatt = np.empty((len(B), k)), np.empty((len(B), k, d))
    tree.predict_explain(B, ya, yatt)
    batch = per_pass(lambda: tree.predict_explain(B, ya, yatt), len(B), 5)
    return {"latency_one_us": float(np.median(one)) * 1e6, "latency_batch_us": float(np.median(batch)) * 1e6}


def compute_cell(spec_d: dict, out: str, cell: dict) -> dict:
    """Fit, score and time one cell; returns its CSV row (runs in a worker)."""
    from common.provenance import git_revision
    from bench import surrogates
    from bench.distill import fit_on

    t0 = time.perf_counter()
    spec = MatrixSpec(**spec_d)
    out = Path(out)
    env_id, method, family = cell["env_id"], cell["method"], cell["family"]
    pol, _ = teacher(spec.policy, env_id)
    settings = cell_tree(cell)
    own = spec.collection == "own"
    where = data_dir(out, env_id, cell["seed"], method, settings if own else None, family if own else "lmt")
    tree, fit = fit_on(where, cell["rounds"], settings, seed=cell["seed"], family=family)
    ctl = rollouts.TreeController(tree, spec.distill_config(env_id, cell["seed"], method).target)
    ro_p = rollouts.relabel(rollouts.Rollouts.load(out / f"policy_{env_id}.npz"), ctl, "tree")
    starts, kw, sinfo = eval_setting(spec, env_id)
    ro_t = rollouts.run(env_id, starts, ctl, pol, batch=spec.batch, env_kwargs=kw, drive_name="tree",
                        beside_name="policy")
    sc = scores_lib.score(ro_p, ro_t, cut=spec.cut)
    lmt = family == "lmt"
    lo, hi = tree.get_depth_range() if lmt else (NA, NA)
    leaves = surrogates.n_leaves(tree)
    row = {**{k: cell[k] for k in ("cell", "env_id", "seed", "method", "family", "rounds", "max_leaves",
                                   "min_samples_leaf")},
           "max_depth": "none" if cell["max_depth"] is None else cell["max_depth"],
           "n_leaves": NA if leaves is None else int(leaves), "depth_min": lo, "depth_max": hi,
           "n_params": int(surrogates.n_params(tree)),
           "n_fit": fit["n_fit"], "fit_wall_s": round(fit["fit_wall_s"], 4), "fit_cpu_s": round(fit["fit_cpu_s"], 4)}
    for where in ("policy_trajectories", "tree_trajectories"):
        tag = "pol" if where == "policy_trajectories" else "tree"
        f = sc[where]
        for name in scores_lib.OUTPUTS:
            row[f"{tag}_mae_{name}"] = _r(f[name]["mae"])
            row[f"{tag}_mae_pct_{name}"] = _r(f[name]["mae_pct"])
        row[f"{tag}_max_mae_pct"] = _r(f["max_mae_pct"])
        row[f"{tag}_n"] = f["n"]
    for who in ("policy", "tree"):
        for o in scores_lib.OUTCOMES:
            row[f"{who}_{o}_rate"] = sc[who][f"{o}_rate"]
    row["crash_gap_points"] = round(sc["crash_gap_points"], 3)
    row["dock_gap_points"] = round(sc["dock_gap_points"], 3)
    # 95 % intervals, as lo / hi columns after the point columns (older files lack them: read as blank)
    for who in ("policy", "tree"):
        for o in ("crashed", "docked"):
            row[f"{who}_{o}_rate_lo"], row[f"{who}_{o}_rate_hi"] = map(_r, sc[who][f"{o}_ci"])
    for gap in ("crash", "dock"):
        row[f"{gap}_gap_lo"], row[f"{gap}_gap_hi"] = (round(v, 3) for v in sc[f"{gap}_gap_ci_points"])
        row[f"{gap}_gap_p"] = _r(sc[f"{gap}_gap_mcnemar_p"])
    for where, tag in (("policy_trajectories", "pol"), ("tree_trajectories", "tree")):
        f = sc[where]
        ci = f.get("max_mae_pct_ci") or [None, None]
        row[f"{tag}_max_mae_pct_lo"], row[f"{tag}_max_mae_pct_hi"] = _r(ci[0]), _r(ci[1])
    for name in scores_lib.OUTPUTS:  # Table I's outputs, on the policy's trajectories
        ci = sc["policy_trajectories"][name].get("mae_pct_ci") or [None, None]
        row[f"pol_mae_pct_{name}_lo"], row[f"pol_mae_pct_{name}_hi"] = _r(ci[0]), _r(ci[1])
    if lmt:  # the latency of eq. 8's attributions: only a linear model tree has them
        row.update({k: round(v, 4) for k, v in latency(tree, ro_p.obs).items()})
    else:
        row.update(latency_one_us=NA, latency_batch_us=NA)
    row["git_revision"] = git_revision()
    row["policy"] = spec.policy
    row["cell_s"] = round(time.perf_counter() - t0, 2)
    # Not a CSV column: the recording process writes it to outcomes/<cell>.npz (only it writes files).
    row["_outcomes"] = {"tree": ro_t.outcome.astype(np.int8).tolist(),
                        "policy": ro_p.outcome.astype(np.int8).tolist(), "starts_sha256": sinfo["starts_sha256"]}
    return row


def _r(v):
    return None if v is None else round(float(v), 4)


# ----------------------------------------------------------------------------- files
def read_cells(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def write_cells(path: Path, rows: list[dict]) -> None:
    from common.io import write_atomic

    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r.get(k) for k in cols})
    write_atomic(path, buf.getvalue())


def _num(v, default=float("nan")):
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


def _ci(r: dict, key: str, fmt: str = ".2f", scale: float = 1.0) -> str:
    """"[lo, hi]" from a row's ``key_lo`` / ``key_hi`` columns; blank where they are missing (older rows)."""
    lo, hi = _num(r.get(f"{key}_lo")), _num(r.get(f"{key}_hi"))
    if math.isnan(lo) or math.isnan(hi):
        return ""
    return f"[{scale * lo:{fmt}}, {scale * hi:{fmt}}]"


def setting_id(r: dict) -> str:
    """A cell's id without its seed: the setting its seeds repeat."""
    return "|".join(part for part in r["cell"].split("|") if not (part.startswith("s") and part[1:].isdigit()))


def compare_cells(out: Path, cell_a: str, cell_b: str, level: float = 0.95) -> dict:
    """Paired test of two recorded cells, tree A − tree B, from their stored per-start outcomes.

    ValueError naming the known cells where one is not in ``cells.csv``, and saying why
    where a cell has no stored outcomes or the two were not run from the same starts.
    """
    from common import stats
    from envs.task import OUTCOME_NAMES

    out = Path(out)
    known = [r["cell"] for r in read_cells(out / "cells.csv")]
    for c in (cell_a, cell_b):
        if c not in known:
            raise ValueError(f"unknown cell {c!r} in {out / 'cells.csv'}; known cells: "
                             + (", ".join(known) if known else "none (no cell recorded yet)"))
    oa, ob = read_outcomes(out, cell_a), read_outcomes(out, cell_b)
    for c, o in ((cell_a, oa), (cell_b, ob)):
        if o is None:
            raise ValueError(f"cell {c!r} has no stored per-start outcomes ({outcomes_path(out, c)}): it was "
                             "recorded before they were stored; remove its row from cells.csv and rerun the matrix")
    if oa["starts_sha256"] != ob["starts_sha256"] or len(oa["tree"]) != len(ob["tree"]):
        raise ValueError(f"cells {cell_a!r} and {cell_b!r} were not run from the same starts: no paired comparison")
    names = np.array(OUTCOME_NAMES)
    return {"a": cell_a, "b": cell_b, **stats.compare_outcomes(names[oa["tree"]], names[ob["tree"]], level)}


def compare_md(res: dict) -> str:
    """The paired comparison of two cells as text (points = percentage points)."""
    lines = [f"A = {res['a']}", f"B = {res['b']}", f"{res['n']} starts, the same for both; differences A − B, "
             "95 % Newcombe paired interval, exact McNemar test on the starts where they differ:"]
    for o, label in (("crashed", "crash rate"), ("docked", "docking rate")):
        d = res[o]
        lines.append(f"  {label}: A {100 * d['rate_x']:.1f} %, B {100 * d['rate_y']:.1f} %, A − B "
                     f"{100 * d['diff']:+.1f} points [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}], McNemar "
                     f"p = {d['p_mcnemar']:.3g} ({d['discordant'][0]} starts only A, {d['discordant'][1]} only B)"
                     + ("; tied (the interval contains 0)" if d["ci"][0] <= 0 <= d["ci"][1] else ""))
    return "\n".join(lines)


def _pooled_crash_tie(out: Path, a: list[dict], b: list[dict]) -> str:
    """"tied" / "worse" / "n/a": A's crash rate against B's over the seeds both ran, start by start.

    Each seed's trees ran from the same starts, so (seed, start) pairs are the paired units.
    Two single cells are paired start by start whatever their seeds.
    """
    from common import stats
    from envs.task import OUTCOME_NAMES

    crashed = OUTCOME_NAMES.index("crashed")
    by_seed = {str(r["seed"]): r["cell"] for r in b}
    single = len(a) == len(b) == 1
    xa, xb = [], []
    for r in a:
        other = b[0]["cell"] if single else by_seed.get(str(r["seed"]))
        if other is None:
            continue
        oa, ob = read_outcomes(out, r["cell"]), read_outcomes(out, other)
        if oa is None or ob is None or oa["starts_sha256"] != ob["starts_sha256"]:
            return "n/a"
        xa.append(oa["tree"] == crashed)
        xb.append(ob["tree"] == crashed)
    if not xa:
        return "n/a"
    lo, hi = stats.paired_rate_difference(np.concatenate(xa), np.concatenate(xb))["ci"]
    return "tied" if lo <= 0 <= hi else "worse"


def _ties(out: Path | None, groups: dict) -> dict:
    """{key: "best" / "tied" / "worse" / "n/a"} per env: each group against the group of lowest mean crash gap."""
    marks = {}
    by_env: dict = {}
    for key, g in groups.items():
        by_env.setdefault(g[0]["env_id"], []).append(key)
    for keys in by_env.values():
        best = min(keys, key=lambda k: (np.mean([_num(r["crash_gap_points"]) for r in groups[k]]),
                                        np.mean([_num(r["pol_max_mae_pct"]) for r in groups[k]])))
        for k in keys:
            marks[k] = "best" if k == best else ("n/a" if out is None else _pooled_crash_tie(out, groups[k],
                                                                                             groups[best]))
    return marks


def _mean_ci(values: list[float], fmt: str) -> str:
    from common import stats

    vals = [v for v in values if not math.isnan(v)]
    if not vals:
        return ""
    m, lo, hi = stats.t_interval(vals)
    return f"{m:{fmt}} [n/a: 1 seed]" if lo is None else f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def _fmt(v, fmt: str) -> str:
    """A number as ``fmt``; "n/a" for what is not one (a quantity the family does not have)."""
    x = _num(v)
    return NA if math.isnan(x) else f"{x:{fmt}}"


def _depth(r: dict) -> str:
    return NA if math.isnan(_num(r["depth_min"])) else f"{r['depth_min']}-{r['depth_max']}"


def leaf_count(r: dict) -> float:
    """A cell's leaves; for a surrogate without leaves (MLP) the leaf budget it was sized to."""
    x = _num(r["n_leaves"])
    return _num(r["max_leaves"]) if math.isnan(x) else x


# Goals for small trees, tree − policy on the same starts (points), by size class: (max leaves,
# max depth or None, crash gap at most, upper end of its interval at most or None, docking gap at
# least). A cell is judged against the goal of the smallest class it fits, on its own paired 95 %
# intervals: PASS when the whole interval meets a bound (where a class names the interval's end,
# that end is the bound), "within noise" when only the point does, FAIL otherwise.
SMALL_TREE_GOALS = ((8, None, 2.0, None, -3.0), (16, None, 1.0, 2.0, -1.0), (32, 6, 0.5, None, -0.5))


def small_tree_class(r: dict) -> tuple | None:
    """The ``SMALL_TREE_GOALS`` entry of a cell's size (its leaves and deepest leaf); None if none fits."""
    leaves, depth = _num(r["n_leaves"]), _num(r.get("depth_max"))
    for goal in SMALL_TREE_GOALS:
        if leaves <= goal[0] and (goal[1] is None or depth <= goal[1]):
            return goal
    return None


def small_tree_verdict(r: dict) -> str:
    """"PASS", "within noise" or "FAIL" of a cell against its size class's goal; "" without one."""
    goal = small_tree_class(r)
    if goal is None:
        return ""
    _, _, crash_max, crash_hi_max, dock_min = goal
    crash, crash_hi = _num(r["crash_gap_points"]), _num(r.get("crash_gap_hi"))
    dock, dock_lo = _num(r.get("dock_gap_points")), _num(r.get("dock_gap_lo"))
    if any(math.isnan(x) for x in (crash, crash_hi, dock, dock_lo)):
        return NA
    if crash_hi_max is not None:  # the class names the bound its interval's upper end must keep
        crash_v = "PASS" if crash <= crash_max and crash_hi <= crash_hi_max else "FAIL"
    else:
        crash_v = "PASS" if crash_hi <= crash_max else "within noise" if crash <= crash_max else "FAIL"
    dock_v = "PASS" if dock_lo >= dock_min else "within noise" if dock >= dock_min else "FAIL"
    if "FAIL" in (crash_v, dock_v):
        return "FAIL"
    return "PASS" if crash_v == dock_v == "PASS" else "within noise"


def _goals_md(rows: list[dict]) -> list[str]:
    """The methods × sizes table against SMALL_TREE_GOALS: per setting, the crash and docking gaps
    (mean over its seeds) and how many of its seeds meet their class's goal."""
    from common.io import markdown_table

    judged = [r for r in rows if small_tree_class(r) is not None]
    if not judged:
        return []
    sizes = sorted({int(_num(r["max_leaves"])) for r in judged})
    table: dict = {}
    for r in judged:
        # The setting's id without its leaves: rows read back from cells.csv hold text where rows
        # computed in this run hold numbers, and the two must fall in one group.
        key = tuple(p for p in setting_id(r).split("|") if not (p.startswith("L") and p[1:].isdigit()))
        table.setdefault(key, {}).setdefault(int(_num(r["max_leaves"])), []).append(r)
    body = []
    for by_size in table.values():
        r0 = next(iter(by_size.values()))[0]
        line = [r0["env_id"], method_of(r0), family_of(r0)]
        for size in sizes:
            g = by_size.get(size)
            if not g:
                line.append("")
                continue
            verdicts = [small_tree_verdict(r) for r in g]
            crash = np.mean([_num(r["crash_gap_points"]) for r in g])
            dock = np.mean([_num(r.get("dock_gap_points")) for r in g])
            if len(g) == 1:
                text = (f"{crash:+.1f} {_ci(g[0], 'crash_gap', '+.1f')} / {dock:+.1f} "
                        f"{_ci(g[0], 'dock_gap', '+.1f')}: {verdicts[0]}")
            else:
                text = (f"{crash:+.2f} / {dock:+.2f} (mean of {len(g)} seeds): PASS on "
                        f"{verdicts.count('PASS')}, within noise on {verdicts.count('within noise')}")
            line.append(text)
        body.append(line)
    classes = "; ".join(f"≤ {c[0]} leaves{f', depth ≤ {c[1]}' if c[1] is not None else ''}: crash gap ≤ "
                        f"{c[2]:+g}{f' (upper end ≤ {c[3]:+g})' if c[3] is not None else ''}, docking gap ≥ {c[4]:+g}"
                        for c in SMALL_TREE_GOALS)
    return ["## Against the small-tree goals", "",
            f"Goals, tree − policy in points, by size class ({classes}). Each entry: crash gap / docking gap "
            "(with one seed, each with its paired 95 % interval), and the verdict against the goal of the "
            "smallest class the tree fits (its leaves and deepest leaf): PASS when the whole interval meets it, "
            "within noise when only the point does. Cells that fit no class (too many leaves, or deeper than "
            "6 at 17-32 leaves) are left out.", "",
            markdown_table(["env", "method", "family", *(f"max {s} leaves" for s in sizes)], body), ""]


def summary_md(spec: MatrixSpec, rows: list[dict], prov: dict, out: Path | None = None) -> str:
    """The matrix as markdown: per-cell rows, then per-setting rows over seeds, with intervals and ties.

    ``out``: the matrix folder, for the stored per-start outcomes the tie marks need
    (without it, or for cells recorded before outcomes were stored, ties read "n/a").
    """
    from common.io import markdown_table

    # max_depth is "none" (unlimited: sorts last) or an int, from memory or as CSV text
    rows = sorted(rows, key=lambda r: (r["env_id"], _num(r["max_leaves"]), _num(r["max_depth"], math.inf),
                                       _num(r["min_samples_leaf"]),
                                       _num(r["rounds"]), _num(r["seed"]), method_of(r), family_of(r)))
    order = [scores_lib.OUTPUTS[j] for j in scores_lib.PAPER_ORDER]
    cell_ties = _ties(out, {r["cell"]: [r] for r in rows})  # every cell against the best cell, any seed
    header = ["env", "seed", "method", "family", "rounds", "max leaves", "max depth", "min leaf", "leaves", "depth",
              "fit s",
              *(f"{scores_lib.LABELS[o].split()[0]} %" for o in order), "max %", "max % 95 % CI", "tree-traj max %",
              "policy crash %", "tree crash %", "tree crash 95 % CI", "gap pts", "gap 95 % CI", "McNemar p",
              "crash vs best", "µs one", "µs batch"]
    body = []
    for r in rows:
        p_val = _num(r.get("crash_gap_p"))
        body.append([r["env_id"], r["seed"], method_of(r), family_of(r), r["rounds"], r["max_leaves"], r["max_depth"],
                     r["min_samples_leaf"], r["n_leaves"], _depth(r),
                     f"{_num(r['fit_wall_s']):.2f}", *(f"{_num(r[f'pol_mae_pct_{o}']):.2f}" for o in order),
                     f"{_num(r['pol_max_mae_pct']):.2f}", _ci(r, "pol_max_mae_pct"),
                     f"{_num(r['tree_max_mae_pct']):.2f}",
                     f"{100 * _num(r['policy_crashed_rate']):.1f}", f"{100 * _num(r['tree_crashed_rate']):.1f}",
                     _ci(r, "tree_crashed_rate", ".1f", 100.0), f"{_num(r['crash_gap_points']):+.1f}",
                     _ci(r, "crash_gap", "+.1f"), "" if math.isnan(p_val) else f"{p_val:.3g}",
                     cell_ties[r["cell"]], _fmt(r["latency_one_us"], ".2f"), _fmt(r["latency_batch_us"], ".3f")])
    parts = [f"# Matrix {spec.name}", "",
             f"{len(rows)} cells; teacher {spec.policy}; {spec.n} fixed starts per env; fidelity on steps < "
             f"{spec.cut}: MAE in % of range on the policy's trajectories (Table I), max over outputs; "
             "gap = tree crash rate − policy crash rate (points). Intervals are 95 %: max MAE, bootstrap over "
             "episodes; crash rate, Wilson; gap, Newcombe's paired interval on the same starts (with the exact "
             "McNemar p). \"crash vs best\": the cell with the lowest crash gap of its env is \"best\"; a cell is "
             "\"tied\" when the paired interval of its tree's crash rate minus the best's, start by start, contains "
             "0 (blank: worse than the best beyond noise; n/a: no stored per-start outcomes).", ""]
    small = [r for r in rows if leaf_count(r) <= 681]
    if small:
        best = min(small, key=lambda r: _num(r["pol_max_mae_pct"], float("inf")))
        parts += [f"Best cell with ≤ 681 leaves (lowest max MAE %): `{best['cell']}`: max MAE "
                  f"{_num(best['pol_max_mae_pct']):.2f} % {_ci(best, 'pol_max_mae_pct')} (goal ≤ 4 %, paper "
                  f"7.6-9.3 %), crash gap {_num(best['crash_gap_points']):+.1f} points "
                  f"{_ci(best, 'crash_gap', '+.1f')} (goal ≤ +1, paper ≈ +3).", ""]
        safe = min(small, key=lambda r: (_num(r["crash_gap_points"], float("inf")),
                                         _num(r["pol_max_mae_pct"], float("inf"))))
        parts += [f"Best cell with ≤ 681 leaves (lowest crash gap): `{safe['cell']}`: crash gap "
                  f"{_num(safe['crash_gap_points']):+.1f} points {_ci(safe, 'crash_gap', '+.1f')}, max MAE "
                  f"{_num(safe['pol_max_mae_pct']):.2f} %.", ""]
    parts += ["## Cells", "", markdown_table(header, body), ""]
    groups: dict = {}
    for r in rows:
        groups.setdefault(setting_id(r), []).append(r)
    set_ties = _ties(out, groups)
    agg = []
    for key, g in groups.items():  # the setting as columns: its id's "|" would split a markdown cell
        r0 = g[0]
        agg.append([r0["env_id"], method_of(r0), family_of(r0), r0["rounds"], r0["max_leaves"], r0["max_depth"],
                    r0["min_samples_leaf"], len(g), _fmt(np.mean([_num(r['n_leaves']) for r in g]), ".0f"),
                    _mean_ci([_num(r["pol_max_mae_pct"]) for r in g], ".2f"),
                    _mean_ci([_num(r["crash_gap_points"]) for r in g], "+.2f"),
                    f"{100 * np.mean([_num(r['tree_crashed_rate']) for r in g]):.1f}", set_ties[key]])
    parts += ["## Settings over seeds", "",
              "Mean over a setting's seeds with a 95 % t-interval across seeds (n/a with one seed). \"crash vs "
              "best\": against the setting of lowest mean crash gap in its env, Newcombe's paired interval of the "
              "tree crash-rate difference over the (seed, start) pairs both ran; \"tied\" when it contains 0.", "",
              markdown_table(["env", "method", "family", "rounds", "max leaves", "max depth", "min leaf", "seeds",
                              "leaves (mean)",
                              "max MAE % (95 % CI over seeds)", "crash gap pts (95 % CI over seeds)",
                              "tree crash % (mean)", "crash vs best"], agg), "",
              *_goals_md(rows),
              f"Regenerate: `{prov['command']}` (git {prov['git_revision']}, {prov['date_utc']}).", ""]
    return "\n".join(parts)


def _save_fig(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from common.io import write_atomic

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buf.getvalue())
    return path


def _setting_label(method: str, family: str) -> str:
    return (f", {method}" if method != "failed" else "") + (f", {family}" if family != "lmt" else "")


def plots(out: Path, rows: list[dict]) -> list[Path]:
    """MAE, crash gap, fit time, depth vs leaves, one line per (env, depth, min leaf, rounds, method, family),
    mean over seeds; and the Pareto plot (``pareto``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict = {}
    for r in rows:
        key = (r["env_id"], r["max_depth"], r["min_samples_leaf"], r["rounds"], method_of(r), family_of(r))
        groups.setdefault(key, {}).setdefault(int(r["max_leaves"]), []).append(r)
    panels = [("mae", "max MAE over outputs (% of range)", lambda r: _num(r["pol_max_mae_pct"])),
              ("crash_gap", "crash rate, tree − policy (points)", lambda r: _num(r["crash_gap_points"])),
              ("fit_time", "fit time (s, wall)", lambda r: _num(r["fit_wall_s"])),
              ("depth", "leaf depth (max; bar: min-max)", None)]
    written = []
    for stem, ylabel, get in panels:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for (env_id, depth, msl, rnd, method, family), by_leaves in sorted(groups.items(), key=str):
            if get is None and family != "lmt":  # no depth range to show
                continue
            xs = sorted(by_leaves)
            label = f"depth {depth}, min leaf {msl}, rounds {rnd}" + _setting_label(method, family) \
                + (f", {env_id}" if len({k[0] for k in groups}) > 1 else "")
            if get is None:
                hi = [np.mean([_num(r["depth_max"]) for r in by_leaves[x]]) for x in xs]
                lo = [np.mean([_num(r["depth_min"]) for r in by_leaves[x]]) for x in xs]
                line = ax.plot(xs, hi, marker="o", label=label)[0]
                ax.vlines(xs, lo, hi, color=line.get_color(), alpha=0.4)
            else:
                ax.plot(xs, [np.mean([get(r) for r in by_leaves[x]]) for x in xs], marker="o", label=label)
        if stem == "mae":
            ax.axhline(4.0, color="k", ls="--", lw=0.8, label="goal 4 %")
        if stem == "crash_gap":
            ax.axhline(1.0, color="k", ls="--", lw=0.8, label="goal +1 point")
        if any(int(r["max_leaves"]) >= 256 for r in rows):
            ax.axvline(681, color="grey", ls=":", lw=0.8, label="681 leaves (paper)")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("max_leaves")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        written.append(_save_fig(fig, out / f"{stem}_vs_leaves.png"))
    written.append(pareto(out, rows))
    return written


def pareto_lines(rows: list[dict]) -> dict:
    """{line label: (cells, means)} of the Pareto plot: cells = [(leaves, gap, lo, hi)] (lo / hi NaN where the
    row has no interval), means = [(mean leaves, mean gap)] per leaf budget over the seeds, by budget.

    One line per (method, family), with the other setting axes in the label where they vary.
    """
    keys = ("env_id", "max_depth", "min_samples_leaf", "rounds")
    varying = [k for k in keys if len({str(r[k]) for r in rows}) > 1]
    lines: dict = {}
    for r in rows:
        label = f"{method_of(r)}, {family_of(r)}" + "".join(f", {k} {r[k]}" for k in varying)
        lines.setdefault(label, []).append(r)
    out = {}
    for label, rs in sorted(lines.items()):
        cells = [(leaf_count(r), _num(r["crash_gap_points"]), _num(r.get("crash_gap_lo")), _num(r.get("crash_gap_hi")))
                 for r in rs]
        by_budget: dict = {}
        for r, c in zip(rs, cells):
            by_budget.setdefault(int(r["max_leaves"]), []).append(c)
        means = [(float(np.mean([c[0] for c in cs])), float(np.mean([c[1] for c in cs])))
                 for _, cs in sorted(by_budget.items())]
        out[label] = (cells, means)
    return out


def pareto(out: Path, rows: list[dict]) -> Path:
    """``pareto.png``: leaves (log) against the crash gap, tree − policy (points); every cell a point with its
    95 % interval, a line per (method, family) through the means over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.4))
    lines = pareto_lines(rows)
    for i, (label, (cells, means)) in enumerate(lines.items()):
        shift = 1.04 ** (i - (len(lines) - 1) / 2)  # side by side, so that lines on the same budgets stay legible
        mx_, my = zip(*means)
        line = ax.plot(np.array(mx_) * shift, my, marker="", label=label)[0]
        x, y, lo, hi = (np.array(v, dtype=float) for v in zip(*cells))
        err = np.vstack([y - lo, hi - y])
        err[~np.isfinite(err)] = 0.0  # a cell without an interval is a bare point
        ax.errorbar(x * shift, y, yerr=err, fmt="o", ms=3.5, color=line.get_color(), alpha=0.7, capsize=2, lw=0.8)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.axhline(1.0, color="k", ls="--", lw=0.8, label="goal +1 point")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("leaves (MLP: the leaf budget it was sized to)")
    ax.set_ylabel("crash gap, tree − policy (points, 95 % CI)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save_fig(fig, out / "pareto.png")


# ----------------------------------------------------------------------------- the run
def _check_backend(backend: str) -> None:
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ValueError("--backend ray needs the 'ray' package, which is not installed "
                             "(pip install -e '.[ray]'); use --backend local")


# Set in every Ray worker process before it imports torch / numba: one thread each, and no
# spinning OpenMP threads (on 2-core machines a busy neighbour collapses torch's throughput otherwise).
RAY_WORKER_ENV = thread_env(1)


def _ray_cell(spec_d: dict, out: str, cell: dict) -> dict:
    """``compute_cell`` in a Ray worker: one thread, and a clear error where ``out`` is not visible."""
    rollouts.worker_init()
    set_threads(1, numba=True)  # a numba loaded already; one loaded later reads NUMBA_NUM_THREADS
    if not (Path(out) / f"policy_{cell['env_id']}.npz").exists():
        import socket

        raise FileNotFoundError(f"Ray worker on {socket.gethostname()} (pid {os.getpid()}) cannot read "
                                f"{out}/policy_{cell['env_id']}.npz: cells read the shared data and policy run "
                                "from the matrix folder, so every node must see it at the same path")
    return compute_cell(spec_d, out, cell)


def _ray_env(local: bool) -> dict:
    env = dict(RAY_WORKER_ENV)
    if os.environ.get("MUJOCO_GL"):
        env["MUJOCO_GL"] = os.environ["MUJOCO_GL"]
    if local:  # these packages first, as in this process (it also works where they are not pip-installed)
        here = str(package_path("bench").parent)
        env["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])])
    return env


RAY_OBJECT_STORE = 100 * 2**20  # bytes, for a private instance: only specs and CSV rows go through it
CANCEL_GRACE_S = 1.0  # s that a stopped run's pending tasks get to end by themselves before they are cancelled


def _ray_cells(todo: list[dict], spec_d: dict, out: Path, record, *, workers: int, address: str | None,
               log) -> None:
    """Run ``todo`` as Ray tasks (one CPU each) and ``record`` each row here as it arrives.

    Ray is started here unless this process is already connected (then that instance is
    used and left running). On any exception (a task's, or ``record``'s: a kill) the tasks
    still pending after ``CANCEL_GRACE_S`` are cancelled (queued ones dropped, running ones
    interrupted; their worker processes are kept for the next run), so nothing runs on after
    the matrix stopped; their cells are simply not in ``cells.csv`` and a rerun computes them.
    """
    import ray

    started = not ray.is_initialized()
    if started:
        if address is None:  # "local": a new private instance even where RAY_ADDRESS is set
            ray.init(address="local", num_cpus=workers, include_dashboard=False,
                     object_store_memory=RAY_OBJECT_STORE)
        else:
            ray.init(address=address)
        log(f"ray: {'local instance' if address is None else address}, "
            f"{ray.cluster_resources().get('CPU', 0):g} CPUs")
    elif address is not None:
        log(f"ray: already connected ({ray.get_runtime_context().gcs_address}); --address {address} not used")
    remote = ray.remote(num_cpus=1, runtime_env={"env_vars": _ray_env(started and address is None)})(_ray_cell)
    pending = []
    try:
        out_s = str(Path(out).resolve())
        pending = [remote.remote(spec_d, out_s, c) for c in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            record(ray.get(ready[0]))
    finally:
        if pending:
            # A cancel that meets the task's own completion can abort this process (a race in
            # Ray's task manager, ray-project/ray#54785): tasks that fail at once, as every cell
            # does on a node without the shared folder, end within the moment waited here and
            # are not cancelled; only those still running or queued after it are.
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=CANCEL_GRACE_S)
        for ref in pending:
            ray.cancel(ref)
        if started:
            ray.shutdown()


def _executor(backend: str, workers: int):
    if backend == "ray":
        return "ray"
    if workers == 1:
        return None
    import concurrent.futures as cf
    import multiprocessing as mp

    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                  initializer=rollouts.worker_init)


def run_matrix(spec: MatrixSpec, *, root: Path | None = None, workers: int = 2, backend: str = "local",
               address: str | None = None, command: list[str] | None = None, on_cell=None, log=print) -> list[dict]:
    """Compute every cell not yet in ``cells.csv`` and rewrite the outputs; returns all rows.

    ``on_cell(row)`` is called in this process after a cell is recorded (tests raise in it
    to simulate a kill).
    """
    from common.io import write_atomic, write_json
    from common.provenance import provenance

    _check_backend(backend)  # fail early on a missing package
    if address is not None and backend != "ray":
        raise ValueError(f"address is for backend 'ray', got backend {backend!r} with address {address!r}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    log = log or (lambda *a, **k: None)
    for env_id in spec.envs:  # the teacher first: one that cannot be scored leaves no matrix folder
        t, _ = teacher(spec.policy, env_id)
        if "viper" in spec.methods:  # the critic that viper weighs by, checked before anything is written
            from bench.distill import viper_critic

            viper_critic(spec.distill_config(env_id, spec.seeds[0], "viper"), t)
    out = spec.out_dir(root)
    spec_path = out / "spec.json"
    if spec_path.exists():
        saved = json.loads(spec_path.read_text())["spec"]
        # a matrix saved before the collection field existed shared its collections
        fixed = {"collection": "shared", **{k: v for k, v in saved.items() if k not in AXES + LEGACY_AXES}}
        if fixed != spec.fixed():
            diff = sorted(k for k in spec.fixed() if fixed.get(k) != spec.fixed()[k])
            raise ValueError(f"{out} holds a matrix whose fixed settings differ in {diff}; use another --name")
    prov = provenance(command)
    write_json(spec_path, {"spec": dataclasses.asdict(spec), "provenance": prov})
    csv_path = out / "cells.csv"
    rows = read_cells(csv_path)
    done = {r["cell"] for r in rows}
    todo = [c for c in spec.cells() if c["cell"] not in done]
    log(f"matrix {spec.name}: {len(spec.cells())} cells, {len(done)} done, {len(todo)} to compute")
    try:
        # Rollouts split over processes only when big enough to pay for spawning them (seconds).
        prepare(spec, out, log, workers=workers if backend == "local" and spec.n >= 64 else 1, cells=todo)
    finally:
        rollouts.shutdown_pool()
    executor = _executor(backend, workers)
    spec_d = dataclasses.asdict(spec)

    def record(row: dict) -> None:
        outcomes = row.pop("_outcomes", None)
        if row["cell"] in {r["cell"] for r in rows}:
            return
        if outcomes is not None:  # before the row: a cell in cells.csv has its outcomes on disk
            write_outcomes(out, row["cell"], outcomes)
        rows.append(row)
        write_cells(csv_path, rows)
        log(f"cell {row['cell']}: {row['n_leaves']} leaves, max MAE {_num(row['pol_max_mae_pct']):.2f} %, "
            f"crash gap {_num(row['crash_gap_points']):+.1f} ({row['cell_s']} s)")
        if on_cell is not None:
            on_cell(row)

    if executor is None:
        for c in todo:
            record(compute_cell(spec_d, str(out), c))
    elif executor == "ray":
        if todo:
            _ray_cells(todo, spec_d, out, record, workers=workers, address=address, log=log)
    else:
        import concurrent.futures as cf

        try:
            futures = [executor.submit(compute_cell, spec_d, str(out), c) for c in todo]
            for f in cf.as_completed(futures):
                record(f.result())
        finally:
            executor.shutdown(cancel_futures=True)
    rank = {c["cell"]: i for i, c in enumerate(spec.cells())}
    rows.sort(key=lambda r: rank.get(r["cell"], len(rank)))
    write_cells(csv_path, rows)
    write_atomic(out / "summary.md", summary_md(spec, rows, prov, out))
    plots(out, rows)
    return rows


def _list(kind):
    def parse(text: str):
        vals = []
        for item in text.split(","):
            item = item.strip()
            if kind is str:
                vals.append(item)
            elif item.lower() == "none":
                vals.append(None)
            else:
                try:
                    vals.append(int(item))
                except ValueError:
                    raise argparse.ArgumentTypeError(f"{item!r} is not an integer (or 'none' for depth)") from None
        return vals
    return parse


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dockbench matrix", description="Tree settings × rounds × seeds, scored on "
                                "the fixed starts (Table I, crash gap, fit time, latency).")
    p.add_argument("--name", required=True, help="results/matrix/<name>/ (rerun the same to resume)")
    p.add_argument("--spec", default=None, help="JSON file with MatrixSpec fields (flags override it)")
    p.add_argument("--policy", default=None, help="teacher: policy file, 'scripted', sb3:MODEL.zip, MODULE:ATTR or "
                   "FILE.py:ATTR (bench/controllers.py; default: scripted)")
    p.add_argument("--envs", type=_list(str), default=None)
    p.add_argument("--leaves", type=_list(int), default=None, help="max_leaves values, e.g. 32,64,681")
    p.add_argument("--depth", type=_list(int), default=None, help="max_depth values, 'none' = unlimited")
    p.add_argument("--min-samples-leaf", type=_list(int), default=None)
    p.add_argument("--rounds", type=_list(int), default=None, help="distillation rounds of the data used")
    p.add_argument("--seeds", type=_list(int), default=None)
    p.add_argument("--methods", type=_list(str), default=None,
                   help="data collection and fit: failed (paper, default), dagger, crash, prune, groups, viper "
                        "(bench/distill.py; their parameters via --set, e.g. beta0=0.5)")
    p.add_argument("--families", type=_list(str), default=None, help="surrogates: lmt (default), cart, lgbm, mlp "
                   "(bench/surrogates.py; prune and groups need lmt)")
    p.add_argument("--collection", choices=COLLECTIONS, default=None,
                   help="shared: one collection per (env, seed, method), by the collection tree (default); "
                        "own: every (method, family, tree setting) collects with its own surrogate")
    p.add_argument("--n", type=int, default=None, help="fixed starts per env (default 1000)")
    p.add_argument("--cut", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--set", dest="distill", action="append", default=None, metavar="KEY=VALUE",
                   help="DistillConfig override for the data collection (repeatable), e.g. n_random=20000")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2; 1 = in this process); "
                   "with --backend ray and no --address, the CPUs of the local Ray instance")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (with --backend ray; 'auto' = the "
                   "cluster started by `ray start` here; default: a private local instance)")
    p.add_argument("--root", default=None, help=f"parent directory (default {default_dir()})")
    p.add_argument("--compare", nargs=2, metavar=("CELL_A", "CELL_B"), default=None,
                   help="print the paired test of two recorded cells (crash and docking rate, A − B, 95 %% interval, "
                        "McNemar p) from their stored per-start outcomes; runs nothing")
    args = p.parse_args(argv)
    if args.compare is not None:
        out = Path(args.root or default_dir()) / args.name
        try:
            if not (out / "cells.csv").exists():
                raise ValueError(f"no matrix at {out} (no cells.csv): check --name and --root")
            print(compare_md(compare_cells(out, *args.compare)))
        except ValueError as exc:
            print(f"dockbench matrix: {exc}", file=sys.stderr)
            return 2
        return 0
    d = json.loads(Path(args.spec).read_text()) if args.spec else {}
    d["name"] = args.name
    for field, val in (("policy", args.policy), ("envs", args.envs), ("max_leaves", args.leaves),
                       ("max_depth", args.depth), ("min_samples_leaf", args.min_samples_leaf),
                       ("rounds", args.rounds), ("seeds", args.seeds), ("methods", args.methods),
                       ("families", args.families), ("n", args.n), ("cut", args.cut), ("batch", args.batch), ("distill", args.distill),
                       ("collection", args.collection)):
        if val is not None:
            d[field] = val
    spec = MatrixSpec.from_dict(d)
    cmd = ["dockbench", "matrix", *(argv if argv is not None else sys.argv[1:])]
    from bench.controllers import ControllerError

    try:
        rows = run_matrix(spec, root=Path(args.root) if args.root else None, workers=args.workers,
                          backend=args.backend, address=args.address, command=cmd)
    except ControllerError as exc:
        print(f"dockbench matrix: {exc}", file=sys.stderr)
        return 2
    print(f"{len(rows)} cells in {spec.out_dir(Path(args.root) if args.root else None)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
