"""What the LMT benchmark (bench.bench_lmt) computes from and records: its settings, the target
MLP and its data, the provenance of a run, and the row cache that lets a killed run resume."""

from __future__ import annotations

import hashlib
import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.io import atomic_path, write_atomic
from common.paths import checkout, package_path
from common.provenance import git_changes, git_revision, parse_cpuinfo

#: The peers' runner scripts, package data of ``bench``.
PEERS_DIR = package_path("bench", "peers")
#: linear-tree's own virtual environment (bench/peers/README.md): in the checkout, else here.
LINEARTREE_PY_DEFAULT = (checkout() or Path.cwd()) / ".venv-lineartree" / "bin" / "python"
SCHEMA = "dockbench.bench_lmt/1"
N_FEATURES = 9
N_OUTPUTS = 5
HIDDEN = 400
OUTPUT_NAMES = ["y0", "y1", "y2", "y3", "y4"]
#: The code whose changes make a row's numbers differ (``git_state``'s ``dirty_benchmark_code``).
BENCHMARK_CODE = ("lmt", "bench/bench_lmt.py", "bench/_lmt_data.py", "bench/_lmt_fits.py",
                  "bench/_lmt_naive.py", "bench/_lmt_latency.py", "bench/_lmt_run.py", "bench/_lmt_report.py",
                  "bench/timing.py", "bench/attributions.py", "bench/peers")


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
    """The commit (``rev``), whether the code differs from it (``dirty``: by the rule of
    ``common.provenance.git_revision``, every tracked file but ``results/``, so that results
    written by the same regeneration do not count) and whether the benchmark's own code does
    (untracked files too); ``revision`` is ``git_revision()``, which names uncommitted code
    by a hash of its diff."""
    revision = git_revision()
    here = git_changes(*BENCHMARK_CODE)
    return {"rev": revision.partition("+")[0], "revision": revision, "dirty": "+dirty" in revision,
            "dirty_benchmark_code": bool(here), "dirty_files_benchmark_code": here[:50]}


def machine_info() -> dict:
    try:
        model = parse_cpuinfo(Path("/proc/cpuinfo").read_text())[0]
    except OSError:
        model = ""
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


def key_hash(obj) -> str:
    """The name a cached row or data set is stored under: 16 hex digits of its key's SHA-256."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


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


def _save_npy(path: Path, arr: np.ndarray) -> None:
    # an open file: np.save appends ".npy" to a name (the temporary's) without it
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, arr)


def load_data(s: Settings, cache: Path, mlp) -> Data:
    key = data_key(s)
    h = key_hash(key)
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
        return self.root / f"{name}__{key_hash(key)}.json"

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
