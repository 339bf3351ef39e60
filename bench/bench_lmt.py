"""Benchmark: our LinearModelTree against its peers on a random-MLP target.

Goals, each PASS / FAIL from this run's rows (at the goal leaf count, 681 by default,
on the largest training size): fit time ≤ scikit-learn CART's and ≥ 100× faster than
linear-tree's, lower MAE than LightGBM's ``linear_tree`` and than linear-tree at equal
leaves, and predict + explain ≤ 10 µs for one state, ≤ 0.5 µs per state batched.

Target: a fixed random MLP of the paper's policy shape, 9 → 400 → 400 → 5
(ReLU, ReLU, tanh out), torch's default initialisation after
``torch.manual_seed(seed)`` (weights in float32); inputs uniform in
[-1, 1]^9 from ``numpy.random.default_rng([seed, 1])`` (train) and
``[seed, 2]`` (100k held-out test). The 100k training set is the first 100k
rows of the 1M one.

Side by side at each leaf count (64, 681, 2048 by default) and each training
size (100k, 1M): this LMT; scikit-learn's ``DecisionTreeRegressor``
(constant leaves, the speed yardstick); LightGBM ``linear_tree=True`` (one
model per output, two rounds, see below); cerlymarco's ``linear-tree``
(its own venv, depth-limited only); a naive refit-per-candidate LMT on a
small sample. Then explanation latency per state. Every peer runs on one
thread (OMP/BLAS/numba/torch/LightGBM), stated in the tables.

Fairness (what each peer is given and why):

* Same ``min_samples_leaf`` (M) for every tree (LightGBM: ``min_data_in_leaf``).
* CART and linear-tree fit the outputs standardised per output (and are
  mapped back), so the five outputs weigh the same in their multi-output
  losses, as in our LMT's output scaling. LightGBM fits one model per
  output, where scaling does not matter.
* LightGBM: the first boosting round's tree is always constant (checked
  in the run: its dump has empty ``leaf_coeff``). We train 2 rounds with
  learning rates [1e-12, 1.0]: the first tree contributes ~1e-12, the
  second is a genuine linear tree grown on the residuals of the mean. Its
  leaf regressions use only the features split on along the path (a
  property of LightGBM, not changed). ``num_leaves`` = the leaf count.
* linear-tree 0.3.5: needs scikit-learn < 1.6 (own venv, subprocess, .npy
  exchange); it has only ``max_depth``, so depth 6 ≈ 64 leaves and depth
  9 / 10 = 512 / 1024 leaves bracket 681; Y is standardised and multiplied
  by 1000 because it rounds split losses to 5 decimals; default
  ``min_samples_leaf=0.1`` would cap the tree near 10 leaves, so it gets M;
  default ``max_bins=25`` (23 quantile thresholds per feature, fewer
  candidates than ours: in its favour on time). It is very slow on 1M
  samples, so by default it runs at depth 6 on every size and at depths
  9, 10 on the smallest size only; its depth-9/10 time on 1M is then
  extrapolated with a cost model fitted to its own measured runs (see
  ``_lineartree_extrapolate``), and the result is marked as extrapolated.
* Our LMT's numba kernels are compiled by a warm-up fit before any timing;
  the compile time is reported separately.

Run:  python -m bench.bench_lmt [--quick] [--samples 100000,1000000]
      [--leaves 64,681,2048] [--out results/lmt]
Rows are cached under ``--cache`` (default results/_scratch/lmt_cache,
git-ignored) by a hash of their settings and data inputs, so a killed run
resumes; ``--fresh lmt,cart`` drops those groups' cached rows first (rerun
without it to resume). The report says at which git revision each row was
computed.
"""
from __future__ import annotations

import os

from common.threads import pin_env, set_threads, thread_env

# One thread everywhere, set before numpy/torch/numba load (torch at 2 threads
# collapses when another process is busy). threadpoolctl below
# covers the case where numpy was imported first (bench.cli).
pin_env(1)

import argparse  # noqa: E402
import datetime as _dt  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from common.io import atomic_path, write_atomic  # noqa: E402
from common.provenance import git_changes, git_revision  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PEERS_DIR = Path(__file__).resolve().parent / "_lmt_peers"
LINEARTREE_PY_DEFAULT = REPO / ".venv-lineartree" / "bin" / "python"
SCHEMA = "dockbench.bench_lmt/1"
N_FEATURES = 9
N_OUTPUTS = 5
HIDDEN = 400
OUTPUT_NAMES = ["y0", "y1", "y2", "y3", "y4"]


# --------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------
@dataclass
class Settings:
    """Everything that decides the numbers (recorded in the report)."""

    quick: bool = False
    seed: int = 0
    samples: list[int] = field(default_factory=lambda: [100_000, 1_000_000])
    leaves: list[int] = field(default_factory=lambda: [64, 681, 2048])
    goal_leaves: int = 681
    n_test: int = 100_000
    min_samples_leaf: int = 20
    # linear-tree plan: (depth, n_train) pairs to measure
    lineartree_plan: list[tuple[int, int]] = field(default_factory=list)
    lineartree_max_bins: int = 25
    lineartree_y_gain: float = 1000.0
    naive_n: int = 20_000
    naive_leaves: list[int] = field(default_factory=lambda: [64])
    lat_single_states: int = 10_000
    lat_batch_states: int = 100_000
    lat_torch_states: int = 2_000
    lat_ig_states: int = 200
    ig_steps: int = 50
    lat_shap_states: int = 30
    shap_nsamples: int | str = "auto"  # shap: 2 * 9 + 2048 = 2066
    shap_kmeans: int = 10
    lat_lime_states: int = 20
    lime_num_samples: int = 5000
    explainer_background: int = 10_000

    @classmethod
    def make(cls, quick: bool, samples=None, leaves=None, **kw) -> "Settings":
        s = cls(quick=quick, **kw)
        if quick:
            s.samples = [2_000, 8_000]
            s.leaves = [4, 6, 16]
            s.goal_leaves = 6
            s.lineartree_max_bins = 10  # its minimum: 3x fewer refits per node
            s.n_test = 2_000
            s.min_samples_leaf = 20
            s.naive_n = 1_000
            s.naive_leaves = [6]
            s.lat_single_states = 300
            s.lat_batch_states = 2_000
            s.lat_torch_states = 100
            s.lat_ig_states = 5
            s.ig_steps = 50
            s.lat_shap_states = 2
            s.shap_nsamples = 200
            s.shap_kmeans = 5
            s.lat_lime_states = 2
            s.lime_num_samples = 500
            s.explainer_background = 1_000
        if samples:
            s.samples = sorted(samples)
        if leaves:
            s.leaves = sorted(leaves)
            if s.goal_leaves not in s.leaves:
                s.goal_leaves = s.leaves[len(s.leaves) // 2]
        if not s.lineartree_plan:
            s.lineartree_plan = default_lineartree_plan(s.samples, s.leaves, s.goal_leaves)
        return s


def default_lineartree_plan(samples, leaves, goal_leaves):
    """Depth ≈ log2(smallest leaf count) on every size; the two depths that
    bracket the goal leaf count on the smallest size only (linear-tree takes
    ~400 s for 64 leaves on 1M samples on a 2-core machine)."""
    lo = int(round(np.log2(min(leaves))))
    plan = [(lo, n) for n in samples]
    g_lo = int(np.floor(np.log2(goal_leaves)))
    g_hi = int(np.ceil(np.log2(goal_leaves)))
    for d in sorted({g_lo, g_hi}):
        if d != lo:
            plan.append((d, min(samples)))
    return plan


# --------------------------------------------------------------------------
# provenance
# --------------------------------------------------------------------------
def git_state() -> dict:
    """The commit (``rev``, what cached rows are matched on), whether the tree differs
    from it (``dirty``: untracked files count) and whether the benchmark's own code does;
    ``revision`` is ``common.provenance.git_revision()``, which names uncommitted code too."""
    revision = git_revision()
    here = git_changes("lmt", "bench/bench_lmt.py", "bench/_lmt_peers")
    return {"rev": revision.partition("+")[0], "revision": revision, "dirty": bool(git_changes()),
            "dirty_benchmark_code": bool(here), "dirty_files_benchmark_code": here[:50]}


def machine_info() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch
    return {"cpu_count": os.cpu_count(), "cpu_model": model,
            "platform": platform.platform(), "python": platform.python_version(),
            "torch_threads": torch.get_num_threads(),
            "thread_env": {v: os.environ.get(v) for v in (
                "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS", "OMP_WAIT_POLICY")},
            "loadavg_start": list(os.getloadavg())}


def package_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version
    out = {}
    for pkg in ("numpy", "scipy", "numba", "torch", "scikit-learn", "lightgbm",
                "shap", "lime", "captum", "threadpoolctl"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _save_npy(path: Path, arr: np.ndarray) -> None:
    # an open file: np.save appends ".npy" to a name (the temporary's) without it
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, arr)


# --------------------------------------------------------------------------
# target and data
# --------------------------------------------------------------------------
def build_mlp(seed: int):
    """The paper's actor shape with torch's default init after manual_seed."""
    import torch
    from torch import nn
    torch.manual_seed(seed)
    mlp = nn.Sequential(nn.Linear(N_FEATURES, HIDDEN), nn.ReLU(),
                        nn.Linear(HIDDEN, HIDDEN), nn.ReLU(),
                        nn.Linear(HIDDEN, N_OUTPUTS), nn.Tanh())
    mlp.eval()
    for p in mlp.parameters():
        p.requires_grad_(False)
    return mlp


def mlp_numpy(mlp, X: np.ndarray, batch: int = 65_536) -> np.ndarray:
    import torch
    out = np.empty((len(X), N_OUTPUTS), dtype=np.float64)
    with torch.inference_mode():
        for i in range(0, len(X), batch):
            xb = torch.from_numpy(np.ascontiguousarray(X[i:i + batch], dtype=np.float32))
            out[i:i + batch] = mlp(xb).numpy()
    return out


def data_key(s: Settings) -> dict:
    from importlib.metadata import version
    return {"seed": s.seed, "n_train_max": max(s.samples), "n_test": s.n_test,
            "target": f"mlp {N_FEATURES}-{HIDDEN}-{HIDDEN}-{N_OUTPUTS} relu,relu,tanh; "
                      "torch default init after manual_seed(seed); float32",
            "inputs": "U[-1,1]^9, default_rng([seed,1]) train, [seed,2] test",
            "torch": version("torch")}


@dataclass
class Data:
    X_train: np.ndarray
    Y_train: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    dir: Path
    key: str
    mlp_checksum: float


def load_data(s: Settings, cache: Path, mlp) -> Data:
    key = data_key(s)
    h = _hash(key)
    d = cache / f"data_{h}"
    files = {n: d / f"{n}.npy" for n in ("X_train", "Y_train", "X_test", "Y_test")}
    checksum = float(sum(float(p.double().abs().sum()) for p in mlp.parameters()))
    if all(f.exists() for f in files.values()):
        arrs = {n: np.load(f) for n, f in files.items()}
    else:
        n_max = max(s.samples)
        X_tr = np.random.default_rng([s.seed, 1]).uniform(-1.0, 1.0, (n_max, N_FEATURES))
        X_te = np.random.default_rng([s.seed, 2]).uniform(-1.0, 1.0, (s.n_test, N_FEATURES))
        arrs = {"X_train": X_tr, "Y_train": mlp_numpy(mlp, X_tr),
                "X_test": X_te, "Y_test": mlp_numpy(mlp, X_te)}
        for n, a in arrs.items():
            _save_npy(files[n], a)
        write_atomic(d / "meta.json", json.dumps({**key, "mlp_abs_sum": checksum}, indent=1))
    return Data(arrs["X_train"], arrs["Y_train"], arrs["X_test"], arrs["Y_test"], d, h, checksum)


# --------------------------------------------------------------------------
# row cache
# --------------------------------------------------------------------------
class RowCache:
    """One JSON per finished row, keyed by its settings and data inputs (not by
    git revision: a resumed run after an unrelated commit reuses the row; the
    row records the revision it was computed at, and the report shows it)."""

    def __init__(self, root: Path, fresh: bool):
        self.root = root / "rows"
        self.fresh = fresh
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, name: str, key: dict) -> Path:
        return self.root / f"{name}__{_hash(key)}.json"

    def get(self, name: str, key: dict):
        p = self.path(name, key)
        if self.fresh or not p.exists():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def put(self, name: str, key: dict, row: dict) -> None:
        write_atomic(self.path(name, key), json.dumps(row, indent=1, default=float))

    def drop_groups(self, groups: set[str]) -> int:
        """Delete every cached row of these groups (any settings); returns the count.
        Done once at the start of a run, so a killed run resumes when it is
        rerun without --fresh."""
        n = 0
        for p in self.root.glob("*.json"):
            try:
                g = json.loads(p.read_text()).get("group")
            except (OSError, json.JSONDecodeError):
                g = None
            if "all" in groups or g in groups or g is None:
                p.unlink(missing_ok=True)
                n += 1
        return n


def mae_stats(pred: np.ndarray, Y: np.ndarray) -> dict:
    err = np.abs(np.asarray(pred, dtype=np.float64).reshape(Y.shape) - Y).mean(axis=0)
    return {"mae_mean": float(err.mean()), "mae_per_output": [float(e) for e in err]}


def _standardiser(Y: np.ndarray):
    mu = Y.mean(axis=0)
    sd = Y.std(axis=0)
    sd[sd == 0] = 1.0
    return mu, sd


# --------------------------------------------------------------------------
# peers
# --------------------------------------------------------------------------
def fit_cart(X, Y, X_test, leaves, s: Settings) -> dict:
    from sklearn.tree import DecisionTreeRegressor
    mu, sd = _standardiser(Y)
    Ys = (Y - mu) / sd
    model = DecisionTreeRegressor(max_leaf_nodes=leaves, min_samples_leaf=s.min_samples_leaf,
                                  random_state=s.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    model.fit(X, Ys)
    fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    pred = model.predict(X_test) * sd + mu
    predict_s = time.perf_counter() - t0
    tr = model.tree_
    depth = np.zeros(tr.node_count, dtype=int)
    for i in range(tr.node_count):  # children have larger ids than parents
        for c in (tr.children_left[i], tr.children_right[i]):
            if c >= 0:
                depth[c] = depth[i] + 1
    leaf_d = depth[tr.children_left < 0]
    return {"pred": pred, "fit_s": fit_s, "cpu_s": cpu_s, "predict_s": predict_s,
            "n_leaves": int(model.get_n_leaves()), "depth_min": int(leaf_d.min()),
            "depth_max": int(leaf_d.max()), "threads": 1,
            "settings": {"max_leaf_nodes": leaves, "min_samples_leaf": s.min_samples_leaf,
                         "criterion": "squared_error", "splitter": "best (exact)",
                         "outputs": "standardised, one multi-output tree"}}


def _lgb_leaf_depths(node, d=0):
    if "leaf_index" in node:
        return [(d, node)]
    return _lgb_leaf_depths(node["left_child"], d + 1) + _lgb_leaf_depths(node["right_child"], d + 1)


def fit_lightgbm(X, Y, X_test, leaves, s: Settings) -> dict:
    import lightgbm as lgb
    params = {"objective": "regression", "linear_tree": True, "num_leaves": leaves,
              "min_data_in_leaf": s.min_samples_leaf, "max_depth": -1,
              "num_threads": 1, "deterministic": True, "seed": s.seed,
              "verbose": -1, "learning_rate": 1.0}
    lrs = [1e-12, 1.0]
    preds, n_leaves, dmin, dmax = [], [], [], []
    first_round_constant = True
    fit_s = cpu_s = predict_s = 0.0
    for k in range(Y.shape[1]):
        t0, c0 = time.perf_counter(), time.process_time()
        ds = lgb.Dataset(X, Y[:, k], params={"verbose": -1, "num_threads": 1})
        booster = lgb.train(params, ds, num_boost_round=2,
                            callbacks=[lgb.reset_parameter(learning_rate=lrs)])
        fit_s += time.perf_counter() - t0
        cpu_s += time.process_time() - c0
        t0 = time.perf_counter()
        preds.append(booster.predict(X_test, num_threads=1))
        predict_s += time.perf_counter() - t0
        dump = booster.dump_model()
        t0_leaves = _lgb_leaf_depths(dump["tree_info"][0]["tree_structure"])
        first_round_constant &= all(not nd.get("leaf_coeff") for _, nd in t0_leaves)
        lv = _lgb_leaf_depths(dump["tree_info"][1]["tree_structure"])
        n_leaves.append(len(lv))
        dmin.append(min(d for d, _ in lv))
        dmax.append(max(d for d, _ in lv))
    return {"pred": np.stack(preds, axis=1), "fit_s": fit_s, "cpu_s": cpu_s, "predict_s": predict_s,
            "n_leaves": int(round(np.mean(n_leaves))), "n_leaves_per_output": n_leaves,
            "depth_min": int(min(dmin)), "depth_max": int(max(dmax)), "threads": 1,
            "first_round_tree_constant": bool(first_round_constant),
            "settings": {**{k: v for k, v in params.items() if k != "learning_rate"},
                         "num_boost_round": 2, "learning_rates": lrs,
                         "linear_lambda": 0.0, "max_bin": 255,
                         "models": "one per output (5); fit time is the sum"}}


def lineartree_available(py: Path) -> tuple[bool, str]:
    if not Path(py).exists():
        return False, f"linear-tree venv absent ({py}); see bench/peers/README.md"
    try:
        r = subprocess.run([str(py), "-c", "import lineartree, sklearn; print(sklearn.__version__)"],
                           capture_output=True, text=True, timeout=120)
    except Exception as exc:  # pragma: no cover
        return False, f"linear-tree venv broken: {exc}"
    if r.returncode != 0:
        return False, f"linear-tree venv cannot import lineartree: {r.stderr.strip()[-300:]}"
    return True, r.stdout.strip()


def fit_lineartree(data: Data, n: int, depth: int, s: Settings, py: Path, workdir: Path) -> dict:
    workdir.mkdir(parents=True, exist_ok=True)
    tag = f"lt_d{depth}_n{n}_{os.getpid()}"
    cfg = {"x_train": str(data.dir / "X_train.npy"), "y_train": str(data.dir / "Y_train.npy"),
           "x_test": str(data.dir / "X_test.npy"), "n_train": n, "max_depth": depth,
           "min_samples_leaf": s.min_samples_leaf, "max_bins": s.lineartree_max_bins,
           "y_gain": s.lineartree_y_gain,
           "pred_out": str(workdir / f"{tag}_pred.npy"), "json_out": str(workdir / f"{tag}.json")}
    env = dict(os.environ, **thread_env(1))
    r = subprocess.run([str(py), str(PEERS_DIR / "run_lineartree.py"), json.dumps(cfg)],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise RuntimeError(f"linear-tree subprocess failed (rc={r.returncode}): {r.stderr[-2000:]}")
    out = json.loads(Path(cfg["json_out"]).read_text())
    out["pred"] = np.load(cfg["pred_out"])
    for p in (cfg["json_out"], cfg["pred_out"]):
        os.remove(p)
    out["threads"] = 1
    return out


def lineartree_extrapolate(lt_rows: list[dict], n_target: int, depth: int) -> dict | None:
    """Estimate linear-tree's fit time at (n_target, depth) from its measured runs.

    Cost model (from its source: every node runs one split search that refits
    2 x LinearRegression per candidate on that node's samples, then selects
    the next node's samples with a mask over all n rows):
        t = a * S + b * K + c * n * K
    S = sum of samples over searched nodes, K = nodes searched, n = training
    size; (a, b, c) >= 0 by non-negative least squares on every measured run.
    The target tree's K is taken from the measured run at the same depth on
    the smallest size, and S scaled by n_target / n_measured.
    Two cross-checks are returned with it: the ratio estimate
    t(n_target, d_lo) * t(n_small, depth) / t(n_small, d_lo), and a strict
    lower bound, the measured t(n_target, d_lo) for the deepest measured
    d_lo < depth at n_target (depth-first growth of the deeper tree repeats
    every split search of the shallower one on the same data).
    """
    from scipy.optimize import nnls
    meas = [r for r in lt_rows if not r.get("extrapolated")]
    base = [r for r in meas if r["depth"] == depth]
    at_target = [r for r in meas if r["n_train"] == n_target and r["depth"] < depth]
    if len(meas) < 3 or not base or not at_target:
        return None
    base = min(base, key=lambda r: r["n_train"])
    A = np.array([[r["sum_node_samples"], r["n_nodes_searched"], r["n_train"] * r["n_nodes_searched"]]
                  for r in meas], dtype=float)
    scale = A.max(axis=0)
    scale[scale == 0] = 1.0
    K = base["n_nodes_searched"]
    S = base["sum_node_samples"] * n_target / base["n_train"]
    lo = max(at_target, key=lambda r: r["depth"])
    same_small = [r for r in meas if r["n_train"] == base["n_train"] and r["depth"] == lo["depth"]]
    out = {"extrap_method": "cost model t = a*S + b*K + c*n*K (NNLS on measured runs)",
           "assumed_K": int(K), "assumed_S": float(S), "leaves_assumed": base["n_leaves"],
           "lower_bound_from": f"measured depth {lo['depth']} at n={n_target}"}
    for field, tag in (("cpu_s", "cpu"), ("fit_s", "wall")):
        t = np.array([r.get(field, r["fit_s"]) for r in meas])
        coef, _ = nnls(A / scale, t)
        coef = coef / scale
        est = float(coef @ np.array([S, K, n_target * K]))
        def g(r):
            return r.get(field, r["fit_s"])
        ratio = (g(lo) * g(base) / g(same_small[0])) if same_small else None
        out[field] = est
        out[f"{tag}_detail"] = {
            "coef": {"a_s_per_sample_node": float(coef[0]), "b_s_per_node": float(coef[1]),
                     "c_s_per_row_node": float(coef[2])},
            "residuals_s": {f"d{r['depth']}_n{r['n_train']}": float(coef @ A[i] - t[i])
                            for i, r in enumerate(meas)},
            "ratio_estimate_s": ratio, "lower_bound_s": float(g(lo))}
    out["lower_bound_s"] = out["cpu_detail"]["lower_bound_s"]
    out["ratio_estimate_s"] = out["cpu_detail"]["ratio_estimate_s"]
    return out


# --------------------------------------------------------------------------
# our LMT (adapter: the only place that knows lmt's attribute names)
# --------------------------------------------------------------------------
def _lmt_cls():
    from lmt import LinearModelTree
    return LinearModelTree


def lmt_params(s: Settings, leaves: int, **over) -> dict:
    p = {"max_leaves": leaves, "min_samples_leaf": s.min_samples_leaf, "random_state": s.seed}
    p.update(over)
    return p


def lmt_tree_stats(model) -> dict:
    """Leaves grown and leaf depth range of a fitted tree."""
    dmin, dmax = model.get_depth_range()
    return {"n_leaves": int(model.n_leaves_), "depth_min": int(dmin), "depth_max": int(dmax)}


def lmt_splits(model) -> list[list]:
    """(feature, threshold) of each split in the order made: nodes are stored
    in creation order, so a split's rank is its left child's id."""
    internal = np.flatnonzero(np.asarray(model.children_left_) >= 0)
    internal = internal[np.argsort(np.asarray(model.children_left_)[internal])]
    return [[int(model.feature_[i]), float(model.threshold_[i])] for i in internal]


def lmt_train_loss(model, X, Y) -> float:
    """The LMT's loss on its training data: Σ ((y - ŷ) / s_c)² (scaled units)."""
    R = (Y - model.predict(X).reshape(Y.shape)) / model.y_scale_
    return float(np.einsum("ij,ij->", R, R))


def naive_config(lmt_row: dict) -> dict:
    st = lmt_row["settings"]
    if st.get("ridge", 0.0) != 0.0 or st.get("threshold_jitter") or st.get("node_jitter"):
        raise ValueError("the naive comparison needs ridge = 0 and both jitters 0")
    return {"n_thresholds": int(st["n_thresholds"]), "ridge": 0.0,
            "y_scale": np.asarray(lmt_row["y_scale"], dtype=np.float64),
            "grid": "eq. 5, r = 0: t_n = min + n (max - min) / N, n = 0..N, node-local min/max",
            "gain_rule": "split only if gain > 1e-10 x node SST (as the LMT)"}


_LMT_WARM = {}


def lmt_warmup(s: Settings) -> float:
    """Compile the estimator's kernels (numba) on a tiny fit; returns seconds."""
    if "t" not in _LMT_WARM:
        rng = np.random.default_rng(123)
        X = rng.uniform(-1, 1, (2_000, N_FEATURES))
        Y = np.tanh(X[:, :N_OUTPUTS] * X[:, 1:N_OUTPUTS + 1])
        t0 = time.perf_counter()
        m = _lmt_cls()(**lmt_params(s, 8)).fit(X, Y)
        m.predict(X)
        m.predict_explain(X)
        m.predict_explain_one(X[0], np.empty(N_OUTPUTS), np.empty((N_OUTPUTS, N_FEATURES)))
        _LMT_WARM["t"] = time.perf_counter() - t0
    return _LMT_WARM["t"]


def fit_lmt(X, Y, X_test, leaves, s: Settings, **over) -> dict:
    warm = lmt_warmup(s)
    params = lmt_params(s, leaves, **over)
    model = _lmt_cls()(**params)
    t0, c0 = time.perf_counter(), time.process_time()
    model.fit(X, Y)
    fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    pred = model.predict(X_test)
    predict_s = time.perf_counter() - t0
    all_params = {k: v for k, v in model.get_params().items()}
    return {"pred": pred, "fit_s": fit_s, "cpu_s": cpu_s, "predict_s": predict_s, "threads": 1,
            "warmup_compile_s": warm, **lmt_tree_stats(model),
            "settings": all_params, "_model": model}


# --------------------------------------------------------------------------
# naive LMT: same grid and growth, least squares refit for every candidate
# --------------------------------------------------------------------------
def _naive_sse(Xn: np.ndarray, Yn: np.ndarray, ridge: float) -> float:
    """Σ over outputs of the squared residuals of a ridge fit on [x, 1]
    (intercept not penalised), by np.linalg.lstsq on augmented rows."""
    n, p = Xn.shape
    A = np.empty((n + p, p + 1))
    A[:n, :p] = Xn
    A[:n, p] = 1.0
    A[n:, :] = 0.0
    A[n:, :p] = np.sqrt(ridge) * np.eye(p)
    B = np.zeros((n + p, Yn.shape[1]))
    B[:n] = Yn
    W = np.linalg.lstsq(A, B, rcond=None)[0]
    R = Yn - A[:n] @ W
    return float(np.einsum("ij,ij->", R, R))


def naive_grid(lo: float, hi: float, n_thresholds: int) -> np.ndarray:
    """Eq. 5 with r = 0: t_n = min + n (max - min) / N, n = 0..N (the same
    floating-point expression as lmt._grow, so the candidates are identical)."""
    return lo + np.arange(n_thresholds + 1, dtype=np.float64) * ((hi - lo) / n_thresholds)


def naive_lmt_fit(X, Y, max_leaves, min_samples_leaf, n_thresholds, ridge, y_scale):
    """Algorithm 1 without jitter, refitting least squares for every candidate.

    Returns the splits in the order made and the final combined loss. Used
    only to show, at equal loss, what the sufficient statistics save.
    """
    import heapq
    Ys = Y / y_scale
    p = X.shape[1]

    def best_split(idx):
        parent = _naive_sse(X[idx], Ys[idx], ridge)
        sst = float(((Ys[idx] - Ys[idx].mean(axis=0)) ** 2).sum())
        best = (np.inf, -1, 0.0)
        if len(idx) < 2 * min_samples_leaf:
            return parent, best, sst
        for f in range(p):
            xf = X[idx, f]
            lo, hi = xf.min(), xf.max()
            if not hi > lo:
                continue
            for t in naive_grid(lo, hi, n_thresholds):
                m = xf <= t
                nl = int(m.sum())
                if nl < min_samples_leaf or len(idx) - nl < min_samples_leaf:
                    continue
                loss = _naive_sse(X[idx[m]], Ys[idx[m]], ridge) + _naive_sse(X[idx[~m]], Ys[idx[~m]], ridge)
                if loss < best[0]:
                    best = (loss, f, float(t))
        return parent, best, sst

    root = np.arange(len(X))
    heap, leaves, splits, counter = [], {}, [], 0
    par, (loss, f, t), sst = best_split(root)
    leaves[0] = (root, par)
    if f >= 0 and par - loss > 1e-10 * sst:
        heapq.heappush(heap, (-(par - loss), 0, f, t))
    next_id = 1
    while len(leaves) < max_leaves and heap:
        neg_gain, nid, f, t = heapq.heappop(heap)
        idx, _ = leaves.pop(nid)
        m = X[idx, f] <= t
        splits.append((f, t, len(idx)))
        for child in (idx[m], idx[~m]):
            cid = next_id
            next_id += 1
            par, (loss, cf, ct), sst = best_split(child)
            leaves[cid] = (child, par)
            if cf >= 0 and par - loss > 1e-10 * sst:
                heapq.heappush(heap, (-(par - loss), cid, cf, ct))
        counter += 1
    total = float(sum(v[1] for v in leaves.values()))
    return {"splits": splits, "loss": total, "n_leaves": len(leaves)}


# --------------------------------------------------------------------------
# explanation latency
# --------------------------------------------------------------------------
def _lat_summary(times_s: np.ndarray, n_states: int, **extra) -> dict:
    t_us = np.asarray(times_s, dtype=float) * 1e6
    return {"median_us": float(np.median(t_us)), "p10_us": float(np.percentile(t_us, 10)),
            "p90_us": float(np.percentile(t_us, 90)), "n_states": int(n_states), **extra}


def _timer_overhead_us(n=10_000) -> float:
    pc = time.perf_counter_ns
    t = np.empty(n)
    for i in range(n):
        a = pc()
        b = pc()
        t[i] = b - a
    return float(np.median(t) / 1e3)


def lat_lmt_single(model, X: np.ndarray, n: int) -> dict:
    """The control-loop path: ``predict_explain_one`` with caller-owned buffers
    (as a controller would hold them), one float64 state per call."""
    k, d = model.n_outputs_, model.n_features_in_
    out_a, out_i = np.empty(k), np.empty((k, d))
    fn = model.predict_explain_one
    rows = [np.ascontiguousarray(X[i], dtype=np.float64) for i in range(n)]
    for x in rows[:200]:  # warm-up (compiled kernels, caches)
        fn(x, out_a, out_i)
    pc = time.perf_counter_ns
    t = np.empty(n)
    for i in range(n):
        x = rows[i]
        a = pc()
        fn(x, out_a, out_i)
        b = pc()
        t[i] = b - a
    # the fast path must give what the batched API gives
    ref_y, ref_i, _ = model.predict_explain(X[:20])
    ok = True
    for i in range(20):
        fn(rows[i], out_a, out_i)
        ok &= bool(np.allclose(out_a, ref_y[i]) and np.allclose(out_i, ref_i[i]))
    ok &= bool(np.allclose(ref_y, model.predict(X[:20]).reshape(ref_y.shape)))
    return _lat_summary(t * 1e-9, n, call="model.predict_explain_one(x, out_action, out_attr)",
                        timer_overhead_us=_timer_overhead_us(), agrees_with_batched=ok)


def lat_lmt_batch(model, X: np.ndarray, repeats: int = 5) -> dict:
    """One call for a whole batch, output arrays allocated by the call."""
    model.predict_explain(X[:100])
    t = []
    for _ in range(repeats):
        a = time.perf_counter()
        model.predict_explain(X)
        t.append((time.perf_counter() - a) / len(X))
    return _lat_summary(np.array(t), len(X), call="model.predict_explain(X) (actions, attributions, "
                                                  "leaves; arrays allocated per call)",
                        batch=len(X), repeats=repeats)


def lat_torch(mlp, X: np.ndarray, n: int) -> dict:
    import torch
    xs = torch.from_numpy(np.ascontiguousarray(X[:n], dtype=np.float32))
    t = np.empty(n)
    with torch.inference_mode():
        for i in range(min(50, n)):
            mlp(xs[i:i + 1])
        for i in range(n):
            xi = xs[i:i + 1]
            a = time.perf_counter()
            mlp(xi)
            t[i] = time.perf_counter() - a
    return _lat_summary(t, n, call="mlp(x) under torch.inference_mode, batch 1, 1 thread")


def lat_ig(mlp, X: np.ndarray, n: int, steps: int) -> dict:
    import torch
    from captum.attr import IntegratedGradients
    ig = IntegratedGradients(mlp)
    xs = torch.from_numpy(np.ascontiguousarray(X[:n], dtype=np.float32))
    base = torch.zeros(N_OUTPUTS, N_FEATURES)
    targets = list(range(N_OUTPUTS))

    def one(xi):
        # all 5 outputs in one call: the state repeated once per output, each
        # row with its own target (same attributions as 5 calls, ~2x faster)
        return ig.attribute(xi.expand(N_OUTPUTS, N_FEATURES), baselines=base, target=targets,
                            n_steps=steps)

    one(xs[:1])
    t = np.empty(n)
    for i in range(n):
        xi = xs[i:i + 1]
        a = time.perf_counter()
        one(xi)
        t[i] = time.perf_counter() - a
    return _lat_summary(t, n, call=f"captum IntegratedGradients(mlp).attribute(x repeated 5x, "
                                   f"target=[0..4], n_steps={steps}, baseline 0): all 5 outputs in one call")


def _mlp_fn(mlp):
    def f(Z):
        return mlp_numpy(mlp, np.asarray(Z, dtype=np.float64))
    return f


def lat_kernel_shap(mlp, X_bg: np.ndarray, X: np.ndarray, n: int, nsamples, k: int, seed: int) -> dict:
    import shap
    np.random.seed(seed)  # KernelExplainer draws from numpy's global RNG
    bg = shap.kmeans(X_bg, k)
    expl = shap.KernelExplainer(_mlp_fn(mlp), bg)
    expl.shap_values(X[:1], nsamples=nsamples, silent=True)
    t = np.empty(n)
    for i in range(n):
        xi = X[i:i + 1]
        a = time.perf_counter()
        expl.shap_values(xi, nsamples=nsamples, silent=True)
        t[i] = time.perf_counter() - a
    ns = nsamples if nsamples != "auto" else 2 * N_FEATURES + 2048
    return _lat_summary(t, n, call=f"shap.KernelExplainer(mlp, shap.kmeans(train[:{len(X_bg)}], {k}))"
                                   f".shap_values(x, nsamples={nsamples!r} = {ns}), all 5 outputs")


def lat_lime(mlp, X_bg: np.ndarray, X: np.ndarray, n: int, num_samples: int, seed: int) -> dict:
    from lime.lime_tabular import LimeTabularExplainer
    expl = LimeTabularExplainer(X_bg, mode="regression", random_state=seed)
    f = _mlp_fn(mlp)
    fns = [(lambda Z, k=k: f(Z)[:, k]) for k in range(N_OUTPUTS)]

    def one(x):
        for k in range(N_OUTPUTS):
            expl.explain_instance(x, fns[k], num_features=N_FEATURES, num_samples=num_samples)

    one(X[0])
    t = np.empty(n)
    for i in range(n):
        a = time.perf_counter()
        one(X[i])
        t[i] = time.perf_counter() - a
    return _lat_summary(t, n, call=f"LimeTabularExplainer(train[:{len(X_bg)}], mode='regression')"
                                   f".explain_instance(x, f_k, num_features=9, num_samples={num_samples}) "
                                   f"for each of 5 outputs (regression mode explains one output per call)",
                        per_output_median_us=float(np.median(t) * 1e6 / N_OUTPUTS))


# --------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------
METHOD_LABEL = {
    "lmt": "LMT (ours)",
    "cart": "sklearn CART (constant leaves)",
    "lightgbm": "LightGBM linear_tree (5 models, 2 rounds)",
    "linear-tree": "linear-tree 0.3.5",
    "naive-lmt": "naive LMT (lstsq per candidate)",
    "lmt-nojitter": "LMT (ours), jitter 0",
}
GROUPS = ("lmt", "cart", "lightgbm", "lineartree", "naive", "latency")


class Runner:
    def __init__(self, s: Settings, args, cache: RowCache, data: Data, mlp, lt_py: Path):
        self.s, self.args, self.cache, self.data, self.mlp, self.lt_py = s, args, cache, data, mlp, lt_py
        self.rev = git_state()
        self.rows: dict[str, dict] = {}
        self.skipped: dict[str, str] = {}

    def want(self, group: str) -> bool:
        return self.args.only is None or group in self.args.only

    def row(self, name: str, group: str, key: dict, compute, require=()) -> dict | None:
        key = {"row": name, "data": self.data.key, **key}
        cached = self.cache.get(name, key)
        if cached is not None and any(f not in cached for f in require):
            cached = None  # made by an older version of this script: recompute
        if cached is not None:
            cached["from_cache"] = True
            self.rows[name] = cached
            return cached
        if not self.want(group):
            return None
        t0 = time.perf_counter()
        la0 = os.getloadavg()[0]
        print(f"[bench_lmt] {name} ...", file=sys.stderr, flush=True)
        out = compute()
        out.pop("_model", None)
        out.update({"name": name, "group": group,
                    "computed": {"rev": self.rev["rev"], "dirty": self.rev["dirty"],
                                 "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                                 "wall_s": time.perf_counter() - t0,
                                 "loadavg_1min_before_after": [la0, os.getloadavg()[0]]}})
        print(f"[bench_lmt] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        self.cache.put(name, key, out)
        out["from_cache"] = False
        self.rows[name] = out
        return out

    # -- fit rows ----------------------------------------------------------
    def _fit_row(self, method, n, leaves, fn, key_extra) -> dict | None:
        d = self.data

        def compute():
            r = fn(d.X_train[:n], d.Y_train[:n], d.X_test, leaves, self.s)
            pred = r.pop("pred")
            r.update(mae_stats(pred, d.Y_test))
            r["predict_us_per_state"] = r.pop("predict_s") / len(d.X_test) * 1e6
            r.update({"method": method, "n_train": n, "leaves_target": leaves})
            return r

        group = {"lmt": "lmt", "cart": "cart", "lightgbm": "lightgbm"}[method]
        key = {"method": method, "n": n, "leaves": leaves, "msl": self.s.min_samples_leaf,
               "seed": self.s.seed, **key_extra}
        return self.row(f"fit_{method}_n{n}_L{leaves}", group, key, compute, require=("cpu_s",))

    def fit_lmt_row(self, n, leaves):
        return self._fit_row("lmt", n, leaves, fit_lmt, {"params": lmt_params(self.s, leaves)})

    def run_fits(self):
        for n in self.s.samples:
            for L in self.s.leaves:
                self.fit_lmt_row(n, L)
                self._fit_row("cart", n, L, fit_cart, {"sklearn": package_versions()["scikit-learn"]})
                self._fit_row("lightgbm", n, L, fit_lightgbm, {"lightgbm": package_versions()["lightgbm"],
                                                                "lrs": [1e-12, 1.0]})

    def run_lineartree(self):
        ok, info = lineartree_available(self.lt_py)
        if not ok:
            self.skipped["linear-tree"] = info
            print(f"[bench_lmt] skipping linear-tree: {info}", file=sys.stderr)
            return
        d, s = self.data, self.s
        for depth, n in s.lineartree_plan:
            def compute(depth=depth, n=n):
                r = fit_lineartree(d, n, depth, s, self.lt_py, self.cache.root.parent / "lt_exchange")
                pred = r.pop("pred")
                r.update(mae_stats(pred, d.Y_test))
                r["predict_us_per_state"] = r.pop("predict_s") / len(d.X_test) * 1e6
                r.update({"method": "linear-tree", "n_train": n, "leaves_target": 2 ** depth,
                          "depth": depth})
                return r
            key = {"method": "linear-tree", "n": n, "depth": depth, "msl": s.min_samples_leaf,
                   "max_bins": s.lineartree_max_bins, "y_gain": s.lineartree_y_gain, "sklearn": info}
            r = self.row(f"fit_lineartree_n{n}_d{depth}", "lineartree", key, compute, require=("cpu_s",))
            # our LMT at exactly the leaf count linear-tree grew (equal-leaves MAE goal)
            if r is not None:
                self.fit_lmt_row(n, int(r["n_leaves"]))

    def lineartree_rows(self) -> list[dict]:
        return sorted([r for r in self.rows.values() if r.get("method") == "linear-tree"],
                      key=lambda r: (r["n_train"], r["depth"]))

    def lineartree_extrapolations(self) -> list[dict]:
        lt = self.lineartree_rows()
        out = []
        measured = {(r["depth"], r["n_train"]) for r in lt}
        for depth in sorted({r["depth"] for r in lt}):
            for n in self.s.samples:
                if (depth, n) in measured:
                    continue
                e = lineartree_extrapolate(lt, n, depth)
                if e is not None:
                    e.update({"method": "linear-tree", "depth": depth, "n_train": n,
                              "leaves_target": 2 ** depth, "extrapolated": True})
                    out.append(e)
        return out

    def run_naive(self):
        s, d = self.s, self.data
        n = s.naive_n
        X, Y = d.X_train[:n], d.Y_train[:n]
        for L in s.naive_leaves:
            def lmt_compute(L=L):
                r = fit_lmt(X, Y, d.X_test, L, s, threshold_jitter=0.0, node_jitter=0.0, ridge=0.0)
                model = r.pop("_model")
                r["train_loss"] = lmt_train_loss(model, X, Y)
                r["splits"] = lmt_splits(model)
                r["y_scale"] = [float(v) for v in model.y_scale_]
                pred = r.pop("pred")
                r.update(mae_stats(pred, d.Y_test))
                r["predict_us_per_state"] = r.pop("predict_s") / len(d.X_test) * 1e6
                r.update({"method": "lmt-nojitter", "n_train": n, "leaves_target": L})
                return r
            lr = self.row(f"naive_lmt_n{n}_L{L}", "naive",
                          {"params": lmt_params(s, L, threshold_jitter=0.0, node_jitter=0.0, ridge=0.0)},
                          lmt_compute)

            def naive_compute(L=L, lr=lr):
                cfg = naive_config(lr)
                t0, c0 = time.perf_counter(), time.process_time()
                res = naive_lmt_fit(X, Y, L, s.min_samples_leaf, cfg["n_thresholds"], cfg["ridge"],
                                    cfg["y_scale"])
                fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
                ours = lr.get("splits") or []
                same = (len(ours) == len(res["splits"]) and all(
                    a[0] == b[0] and abs(a[1] - b[1]) <= 1e-9 * max(1.0, abs(a[1]))
                    for a, b in zip(ours, res["splits"])))
                return {"method": "naive-lmt", "n_train": n, "leaves_target": L,
                        "n_leaves": res["n_leaves"], "fit_s": fit_s, "cpu_s": cpu_s, "threads": 1,
                        "train_loss": res["loss"], "same_splits_as_lmt": bool(same),
                        "n_splits_compared": min(len(ours), len(res["splits"])),
                        "splits": [list(x) for x in res["splits"]],
                        "settings": {**cfg, "y_scale": cfg["y_scale"].tolist()},
                        "depth_min": None, "depth_max": None}
            if lr is not None:
                self.row(f"naive_ref_n{n}_L{L}", "naive",
                         {"L": L, "msl": s.min_samples_leaf, "lmt_settings": lr["settings"]},
                         naive_compute)

    def run_latency(self):
        s, d = self.s, self.data
        Xs = d.X_test
        n_lat_train = max(s.samples)
        L = s.goal_leaves
        model_box = {}

        def model():
            if "m" not in model_box:
                lmt_warmup(s)
                model_box["m"] = _lmt_cls()(**lmt_params(s, L)).fit(d.X_train[:n_lat_train],
                                                                      d.Y_train[:n_lat_train])
            return model_box["m"]

        tree = f"LMT {L} leaves fit on {n_lat_train} samples"
        self.row("lat_lmt_single", "latency", {"L": L, "n": n_lat_train, "states": s.lat_single_states,
                                               "params": lmt_params(s, L)},
                 lambda: {**lat_lmt_single(model(), Xs, min(s.lat_single_states, len(Xs))),
                          "method": "LMT single state (fast path): predict + explain", "model": tree,
                          **lmt_tree_stats(model())})
        self.row("lat_lmt_batch", "latency", {"L": L, "n": n_lat_train, "states": s.lat_batch_states,
                                              "params": lmt_params(s, L)},
                 lambda: {**lat_lmt_batch(model(), Xs[:s.lat_batch_states]),
                          "method": "LMT batched: predict + explain, per state", "model": tree})
        self.row("lat_torch", "latency", {"states": s.lat_torch_states},
                 lambda: {**lat_torch(self.mlp, Xs, min(s.lat_torch_states, len(Xs))),
                          "method": "torch MLP forward (no explanation)"})
        self.row("lat_ig", "latency", {"states": s.lat_ig_states, "steps": s.ig_steps},
                 lambda: {**lat_ig(self.mlp, Xs, s.lat_ig_states, s.ig_steps),
                          "method": "Integrated Gradients (captum), 5 outputs"})
        bg = d.X_train[:s.explainer_background]
        self.row("lat_kernel_shap", "latency", {"states": s.lat_shap_states, "nsamples": s.shap_nsamples,
                                                "k": s.shap_kmeans, "bg": len(bg), "seed": s.seed},
                 lambda: {**lat_kernel_shap(self.mlp, bg, Xs, s.lat_shap_states, s.shap_nsamples,
                                            s.shap_kmeans, s.seed),
                          "method": "Kernel SHAP (shap), 5 outputs"})
        self.row("lat_lime", "latency", {"states": s.lat_lime_states, "ns": s.lime_num_samples,
                                         "bg": len(bg), "seed": s.seed},
                 lambda: {**lat_lime(self.mlp, bg, Xs, s.lat_lime_states, s.lime_num_samples, s.seed),
                          "method": "LIME (lime_tabular), 5 outputs"})


# --------------------------------------------------------------------------
# goals
# --------------------------------------------------------------------------
def _find(rows, method, n, leaves=None, depth=None):
    for r in rows.values():
        if r.get("method") != method or r.get("n_train") != n:
            continue
        if leaves is not None and r.get("leaves_target") != leaves:
            continue
        if depth is not None and r.get("depth") != depth:
            continue
        return r
    return None


def _t(r: dict) -> float:
    """Fit time used by the goals: process CPU time of the (single-threaded)
    fit, which time-slicing on a shared machine does not inflate; wall time
    where CPU time was not recorded."""
    v = r.get("cpu_s")
    return float(r["fit_s"] if v is None else v)


def _tie(r: float) -> str:
    return (" (within 0.5 %: the same least-squares objective, in effect a tie)"
            if abs(r - 1.0) < 0.005 else "")


def evaluate_goals(runner: Runner, extrap: list[dict]) -> list[dict]:
    """The benchmark's goals, each from rows of this run (PASS / FAIL / MISSING).
    Times are CPU seconds of one-thread fits (wall seconds in the detail)."""
    s, rows = runner.s, runner.rows
    n, L = max(s.samples), s.goal_leaves
    goals = []

    def add(name, ok, ratio, detail):
        goals.append({"goal": name, "status": "MISSING" if ok is None else ("PASS" if ok else "FAIL"),
                      "ratio": ratio, "detail": detail})

    lmt = _find(rows, "lmt", n, L)
    cart = _find(rows, "cart", n, L)
    lgbm = _find(rows, "lightgbm", n, L)
    if lmt and cart:
        r = _t(lmt) / _t(cart)
        add(f"fit time LMT ≤ CART ({L} leaves, n={n})", r <= 1.0, r,
            f"CPU: LMT {_t(lmt):.2f} s / CART {_t(cart):.2f} s = {r:.3f} (wall: {lmt['fit_s']:.2f} s / "
            f"{cart['fit_s']:.2f} s = {lmt['fit_s'] / cart['fit_s']:.3f})")
    else:
        add(f"fit time LMT ≤ CART ({L} leaves, n={n})", None, None, "row missing")

    lo_depth = int(np.floor(np.log2(L)))
    lt = _find(rows, "linear-tree", n, depth=lo_depth)
    lt_is_est = False
    if lt is None:
        lt = next((e for e in extrap if e["n_train"] == n and e["depth"] == lo_depth), None)
        lt_is_est = lt is not None
    if lmt and lt:
        r = _t(lt) / _t(lmt)
        how = (f"linear-tree depth {lo_depth} ({2 ** lo_depth} leaves, fewer than {L}: in its favour) "
               + ("EXTRAPOLATED to n=%d by %s" % (n, lt["extrap_method"]) if lt_is_est else "measured"))
        add(f"LMT ≥ 100× faster than linear-tree ({L} leaves, n={n})", r >= 100.0, r,
            f"{how}: CPU {_t(lt):.0f} s / LMT {_t(lmt):.2f} s = {r:.0f}× (wall: {lt['fit_s']:.0f} s / "
            f"{lmt['fit_s']:.2f} s = {lt['fit_s'] / lmt['fit_s']:.0f}×)")
        if lt_is_est and lt.get("lower_bound_s"):
            rb = lt["lower_bound_s"] / _t(lmt)
            add(f"  (strict) LMT ≥ 100× faster than linear-tree's measured lower bound", rb >= 100.0, rb,
                f"{lt['lower_bound_from']} (CPU {lt['lower_bound_s']:.0f} s) ≤ its depth-{lo_depth} time: "
                f"{rb:.0f}×")
    else:
        why = runner.skipped.get("linear-tree", "row missing")
        add(f"LMT ≥ 100× faster than linear-tree ({L} leaves, n={n})", None, None, why)

    if lmt and lgbm:
        r = lmt["mae_mean"] / lgbm["mae_mean"]
        add(f"MAE LMT < LightGBM linear_tree ({L} leaves, n={n})", r < 1.0, r,
            f"LMT {lmt['mae_mean']:.6f} / LightGBM {lgbm['mae_mean']:.6f} = {r:.4f}{_tie(r)}")
    else:
        add(f"MAE LMT < LightGBM linear_tree ({L} leaves, n={n})", None, None, "row missing")

    lts = runner.lineartree_rows()
    if lts:
        for r_lt in lts:
            ours = _find(rows, "lmt", r_lt["n_train"], int(r_lt["n_leaves"]))
            name = (f"MAE LMT < linear-tree at equal leaves ({r_lt['n_leaves']} leaves = its depth "
                    f"{r_lt['depth']}, n={r_lt['n_train']})")
            if ours is None:
                add(name, None, None, "LMT row missing")
                continue
            r = ours["mae_mean"] / r_lt["mae_mean"]
            add(name, r < 1.0, r, f"LMT {ours['mae_mean']:.6f} / linear-tree {r_lt['mae_mean']:.6f} = "
                                  f"{r:.4f}{_tie(r)}")
    else:
        add("MAE LMT < linear-tree at equal leaves", None, None,
            runner.skipped.get("linear-tree", "row missing"))

    single, batch = rows.get("lat_lmt_single"), rows.get("lat_lmt_batch")
    add("single-state predict + explain ≤ 10 µs (median)",
        None if single is None else single["median_us"] <= 10.0,
        None if single is None else single["median_us"] / 10.0,
        "missing" if single is None else f"{single['median_us']:.2f} µs (timer overhead "
                                         f"{single.get('timer_overhead_us', float('nan')):.2f} µs included)")
    add("batched predict + explain ≤ 0.5 µs per state",
        None if batch is None else batch["median_us"] <= 0.5,
        None if batch is None else batch["median_us"] / 0.5,
        "missing" if batch is None else f"{batch['median_us']:.3f} µs/state, batch {batch.get('batch')}")
    return goals


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------
def _f(x, fmt="{:.3g}"):
    if x is None:
        return "—"
    if isinstance(x, float) and not np.isfinite(x):
        return "—"
    return fmt.format(x)


def fit_table(runner: Runner, extrap: list[dict]) -> str:
    order = {"lmt": 0, "cart": 1, "lightgbm": 2, "linear-tree": 3, "lmt-nojitter": 4, "naive-lmt": 5}
    rows = [r for r in runner.rows.values() if r.get("group") in GROUPS[:5] and "method" in r]
    rows += extrap
    rows.sort(key=lambda r: (r["n_train"], r["leaves_target"], order.get(r["method"], 9),
                             r.get("depth", 0)))
    head = ("| n train | leaves (target) | method | leaves grown | depth min–max | fit s (wall) "
            "| fit s (CPU) | threads | MAE mean | MAE per output (" + ", ".join(OUTPUT_NAMES) + ") | note |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        label = METHOD_LABEL.get(r["method"], r["method"])
        note = []
        if r["method"] == "linear-tree":
            label += f" depth {r['depth']}"
            if r.get("extrapolated"):
                note.append(f"EXTRAPOLATED fit time, not fitted (see 'linear-tree extrapolation'; "
                            f"CPU lower bound {r['lower_bound_s']:.0f} s, ratio method "
                            f"{_f(r.get('ratio_estimate_s'), '{:.0f}')} s)")
        if r.get("method") == "lightgbm" and "first_round_tree_constant" in r:
            note.append(f"round-1 tree constant: {r['first_round_tree_constant']}")
        if r.get("method") == "naive-lmt":
            note.append(f"same splits as LMT jitter 0: {r['same_splits_as_lmt']} "
                        f"({r['n_splits_compared']} compared); train loss {r['train_loss']:.6g}")
        if r.get("method") == "lmt-nojitter" and "train_loss" in r:
            note.append(f"train loss {r['train_loss']:.6g}")
        if r.get("warmup_compile_s") is not None and r["method"] == "lmt":
            pass
        if r.get("computed", {}).get("rev") not in (None, runner.rev["rev"]):
            note.append(f"computed at {r['computed']['rev'][:8]}")
        depth = ("—" if r.get("depth_min") is None else f"{r['depth_min']}–{r['depth_max']}")
        per = r.get("mae_per_output")
        lines.append("| " + " | ".join([
            str(r["n_train"]), str(r["leaves_target"]), label,
            "—" if r.get("n_leaves") is None else str(r["n_leaves"]),
            depth, _f(r.get("fit_s"), "{:.3g}"), _f(r.get("cpu_s"), "{:.3g}"), str(r.get("threads", 1)),
            _f(r.get("mae_mean"), "{:.5f}"),
            "—" if not per else ", ".join(f"{e:.5f}" for e in per),
            "; ".join(note)]) + " |")
    return "\n".join(lines)


def latency_table(runner: Runner) -> str:
    names = ["lat_lmt_single", "lat_lmt_batch", "lat_torch", "lat_ig", "lat_kernel_shap", "lat_lime"]
    lines = ["| method | median µs/state | p10–p90 µs | states timed | threads | how |",
             "|---|---|---|---|---|---|"]
    for nm in names:
        r = runner.rows.get(nm)
        if r is None:
            continue
        lines.append(f"| {r['method']} | {_f(r['median_us'], '{:.4g}')} | "
                     f"{_f(r['p10_us'], '{:.4g}')}–{_f(r['p90_us'], '{:.4g}')} | {r['n_states']} | 1 | "
                     f"{r.get('call', '')}{'; ' + r['model'] if r.get('model') else ''} |")
    return "\n".join(lines)


def goals_lines(goals: list[dict]) -> list[str]:
    return [f"{g['status']}: {g['goal']} — {g['detail']}" for g in goals]


def write_report(runner: Runner, extrap, goals, out: Path, command: str, machine: dict, versions: dict,
                 started: str) -> tuple[str, dict]:
    s = runner.s
    machine = {**machine, "loadavg_end": list(os.getloadavg())}
    lt_versions = next((r.get("versions") for r in runner.lineartree_rows()), None)
    naive = [r for r in runner.rows.values() if r.get("method") == "naive-lmt"]
    nojit = {r["leaves_target"]: r for r in runner.rows.values() if r.get("method") == "lmt-nojitter"}
    md = [f"# LMT benchmark{' (quick mode: tiny sizes, not the real numbers)' if s.quick else ''}",
          "",
          f"- command: `{command}`",
          f"- date: {started} (UTC start), git {runner.rev['rev']}"
          f"{' (dirty)' if runner.rev['dirty'] else ''}"
          f"{'; lmt/ or bench_lmt code differs from it' if runner.rev['dirty_benchmark_code'] else ' (lmt/ and bench_lmt code clean)' if runner.rev['dirty'] else ''}",
          f"- seed {s.seed}; target MLP 9→400→400→5 (ReLU, ReLU, tanh), torch default init after "
          f"manual_seed({s.seed}) (Σ|w| = {runner.data.mlp_checksum:.4f}); inputs U[-1,1]^9; "
          f"train sizes {s.samples} (nested), test {s.n_test} held out",
          f"- machine: {machine['cpu_count']} CPUs ({machine['cpu_model']}), torch threads "
          f"{machine['torch_threads']}, every peer on 1 thread; load average start "
          f"{machine['loadavg_start'][0]:.2f}, end {machine['loadavg_end'][0]:.2f} (machine shared)",
          f"- versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()) +
          (f"; linear-tree venv: " + ", ".join(f"{k} {v}" for k, v in lt_versions.items()) if lt_versions else ""),
          f"- rows computed by this invocation: {sum(not r.get('from_cache') for r in runner.rows.values())}"
          f" of {len(runner.rows)}; the others come from the row cache (each row's git revision, date "
          f"and load average are in benchmark.json; the table notes rows made at another revision)",
          f"- min_samples_leaf = {s.min_samples_leaf} for every tree; Y test std per output "
          + ", ".join(f"{v:.4f}" for v in runner.data.Y_test.std(axis=0)),
          "", "## Fit time and test MAE", "", fit_table(runner, extrap), "",
          "## Explanation latency per state", "", latency_table(runner), "",
          "## Goals (ratios from this run)", "",
          "Times in the goals are process CPU seconds of one-thread fits (wall seconds in parentheses): "
          "the machine is shared by other jobs, and time-slicing inflates wall time, not CPU time.", "", *[f"- {ln}" for ln in goals_lines(goals)], ""]
    if naive:
        md += ["## Sufficient statistics vs refit per candidate", ""]
        for r in naive:
            o = nojit.get(r["leaves_target"])
            if o:
                rel = abs(o["train_loss"] - r["train_loss"]) / max(abs(r["train_loss"]), 1e-300)
                md.append(f"- {r['leaves_target']} leaves on {r['n_train']} samples, jitter off, ridge 0: "
                          f"naive {_t(r):.2f} s vs LMT {_t(o):.4f} s (CPU) = {_t(r) / _t(o):.0f}× "
                          f"faster; same splits: {r['same_splits_as_lmt']}; train-loss relative "
                          f"difference {rel:.2e}")
        md.append("")
    if runner.skipped:
        md += ["## Skipped", "", *[f"- {k}: {v}" for k, v in runner.skipped.items()], ""]
    if extrap:
        md += ["## linear-tree extrapolation", "",
               "linear-tree runs at depth 9/10 on the largest size are not fitted (too slow here); "
               "their fit time is estimated as follows and never used silently:", ""]
        for e in extrap:
            c = e["cpu_detail"]
            md.append(f"- depth {e['depth']}, n={e['n_train']}: CPU {e['cpu_s']:.0f} s (wall {e['fit_s']:.0f} s) "
                      f"by {e['extrap_method']}, CPU coef "
                      f"{json.dumps({k: float(f'{v:.3g}') for k, v in c['coef'].items()})}, residuals on "
                      f"measured runs (CPU s) {json.dumps({k: round(v, 1) for k, v in c['residuals_s'].items()})}; "
                      f"ratio method {_f(c.get('ratio_estimate_s'), '{:.0f}')} s; strict lower bound "
                      f"{c['lower_bound_s']:.0f} s ({e['lower_bound_from']}); tree assumed: "
                      f"{e['assumed_K']} nodes searched, {e['leaves_assumed']} leaves (as measured on the "
                      f"smallest size)")
        md.append("")
    md += ["## How each peer is run", "",
           "- LMT: `lmt.LinearModelTree(max_leaves=L, min_samples_leaf=M, random_state=seed)`, other "
           "settings at their defaults (recorded per row in benchmark.json); a warm-up fit compiles its "
           f"kernels before timing ({_warm_text(runner)}, not counted).",
           "- CART: `DecisionTreeRegressor(max_leaf_nodes=L, min_samples_leaf=M)`, exact splits, one "
           "multi-output tree on standardised outputs.",
           "- LightGBM: one booster per output, `linear_tree=True, num_leaves=L, min_data_in_leaf=M, "
           "num_threads=1, deterministic=True`, 2 rounds with learning rates [1e-12, 1] (the first "
           "round's tree is always constant; the table's note checks it); fit time = sum over the 5 "
           "outputs, Dataset binning included.",
           "- linear-tree 0.3.5 in its own venv (`.venv-lineartree`, scikit-learn 1.5.2, see "
           f"bench/peers/README.md), run as a subprocess with .npy exchange: `LinearTreeRegressor("
           f"LinearRegression(), max_depth=d, min_samples_leaf=M, min_samples_split=max(6, 2M), "
           f"max_bins={s.lineartree_max_bins})` on Y standardised × {s.lineartree_y_gain:g} (it rounds "
           "split losses to 5 decimals); depth d gives at most 2^d leaves (it has no leaf limit).",
           "- naive LMT: this script's `naive_lmt_fit`, the same grid and growth as the LMT with both "
           "jitters 0, refitting `np.linalg.lstsq` for each candidate on each side.",
           f"- explainers explain the MLP itself; Kernel SHAP on {s.lat_shap_states} states, LIME on "
           f"{s.lat_lime_states} states, IG on {s.lat_ig_states}, torch on {s.lat_torch_states}, LMT "
           f"single on {s.lat_single_states} and batched on {s.lat_batch_states} (test states).", ""]
    text = "\n".join(md)
    blob = {"schema": SCHEMA, "command": command, "started_utc": started, "git": runner.rev,
            "machine": machine, "versions": versions, "lineartree_versions": lt_versions,
            "settings": asdict(s), "data": {"key": runner.data.key, "mlp_abs_sum": runner.data.mlp_checksum},
            "rows": runner.rows, "extrapolated": extrap, "goals": goals, "skipped": runner.skipped,
            "lmt_warmup_compile_s": _LMT_WARM.get("t")}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "benchmark.md", text)
    write_atomic(out / "benchmark.json", json.dumps(blob, indent=1, default=_json_default))
    return text, blob


def _warm_text(runner: Runner) -> str:
    if "t" in _LMT_WARM:
        return f"{_LMT_WARM['t']:.2f} s this run"
    w = [r["warmup_compile_s"] for r in runner.rows.values() if r.get("warmup_compile_s") is not None]
    return f"{max(w):.2f} s when the rows were computed" if w else "not run"


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------
def _int_list(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    if not vals or any(v < 2 for v in vals):
        raise argparse.ArgumentTypeError(f"every value must be an integer ≥ 2, got {text!r}")
    return vals


def _plan(text: str) -> list[tuple[int, int]]:
    out = []
    for item in text.split(","):
        try:
            d, n = item.split("@")
            out.append((int(d), int(n)))
        except ValueError:
            raise argparse.ArgumentTypeError(f"plan items are DEPTH@N_TRAIN, got {item!r}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.bench_lmt", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (< 60 s), for tests")
    p.add_argument("--samples", type=_int_list, help="training sizes, e.g. 100000,1000000")
    p.add_argument("--leaves", type=_int_list, help="leaf counts, e.g. 64,681,2048")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-samples-leaf", type=int, default=None, help="M for every tree (default 20)")
    p.add_argument("--out", type=Path, default=None,
                   help="report folder (default results/lmt; quick: results/_scratch/lmt_quick)")
    p.add_argument("--cache", type=Path, default=None,
                   help="row cache (default results/_scratch/lmt_cache)")
    p.add_argument("--fresh", default="",
                   help="drop the cached rows of these groups first ('all' or e.g. lmt,naive); "
                        "to resume a killed --fresh run, rerun without --fresh")
    p.add_argument("--only", type=lambda t: t.split(","), default=None,
                   help="compute only these groups (cached rows of others are still reported): "
                        + ",".join(GROUPS))
    p.add_argument("--lineartree-python", type=Path, default=LINEARTREE_PY_DEFAULT)
    p.add_argument("--lineartree-plan", type=_plan, default=None,
                   help="DEPTH@N_TRAIN,... (default: log2(min leaves) on every size, the depths "
                        "bracketing the goal leaf count on the smallest size)")
    p.add_argument("--no-lineartree", action="store_true")
    return p


def main(argv: list[str] | None = None, prog: str = "python -m bench.bench_lmt") -> int:
    """Entry point; ``prog`` is how the report names the command (bench.cli
    passes its own, e.g. "dockbench bench-lmt")."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    parser.prog = prog
    args = parser.parse_args(argv)
    if args.only:
        bad = [g for g in args.only if g not in GROUPS]
        if bad:
            raise SystemExit(f"--only: unknown group(s) {bad}; allowed {list(GROUPS)}")
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    kw = {"seed": args.seed}
    if args.min_samples_leaf is not None:
        if args.min_samples_leaf < 3:
            raise SystemExit("--min-samples-leaf must be ≥ 3 (linear-tree's lower limit)")
        kw["min_samples_leaf"] = args.min_samples_leaf
    s = Settings.make(args.quick, args.samples, args.leaves, **kw)
    if args.min_samples_leaf is not None:
        s.min_samples_leaf = args.min_samples_leaf
    if args.lineartree_plan:
        s.lineartree_plan = args.lineartree_plan
    out = args.out or (REPO / ("results/_scratch/lmt_quick" if args.quick else "results/lmt"))
    cache = RowCache(args.cache or (REPO / "results/_scratch/lmt_cache"), fresh=False)
    if args.fresh:
        groups = set(args.fresh.split(","))
        bad = groups - set(GROUPS) - {"all"}
        if bad:
            raise SystemExit(f"--fresh: unknown group(s) {sorted(bad)}; allowed all or {list(GROUPS)}")
        print(f"[bench_lmt] --fresh: dropped {cache.drop_groups(groups)} cached rows", file=sys.stderr)

    import numba  # noqa: F401  (both loaded now: set_threads pins only what is loaded)
    import torch  # noqa: F401
    from threadpoolctl import threadpool_limits

    set_threads(1, numba=True)
    command = prog + (" " + shlex.join(argv) if argv else "")
    with threadpool_limits(limits=1):
        machine = machine_info()
        versions = package_versions()
        mlp = build_mlp(s.seed)
        data = load_data(s, cache.root.parent, mlp)
        runner = Runner(s, args, cache, data, mlp, args.lineartree_python)
        runner.run_fits()
        runner.run_naive()
        runner.run_latency()
        if args.no_lineartree:
            runner.skipped["linear-tree"] = "--no-lineartree"
        else:
            runner.run_lineartree()
        extrap = runner.lineartree_extrapolations()
        goals = evaluate_goals(runner, extrap)
        text, _ = write_report(runner, extrap, goals, out, command, machine, versions, started)
    print(text)
    print("\n".join(goals_lines(goals)))
    print(f"[bench_lmt] wrote {out / 'benchmark.md'} and {out / 'benchmark.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
