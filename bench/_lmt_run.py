"""The run of the LMT benchmark (bench.bench_lmt): every row it computes (fits, the naive
reference, latency), each from the row cache where it was computed before with the same
settings and data, else computed now and cached with the revision, date and load it ran at."""

from __future__ import annotations

import datetime as _dt
import os
import sys
import time
from pathlib import Path

from bench._lmt_data import Data, RowCache, Settings, git_state, package_versions
from bench._lmt_fits import (fit_cart, fit_lightgbm, fit_lineartree, fit_lmt, lineartree_available,
                             lineartree_extrapolate, lmt_model, lmt_params, lmt_splits, lmt_train_loss,
                             lmt_tree_stats, lmt_warmup, mae_stats)
from bench._lmt_latency import (lat_c_export, lat_ig, lat_kernel_shap, lat_lime, lat_lmt_batch, lat_lmt_single,
                                lat_torch)
from bench._lmt_naive import naive_config, naive_lmt_fit

#: The row groups (``--only``, ``--fresh``); the first five hold fit rows.
GROUPS = ("lmt", "cart", "lightgbm", "lineartree", "naive", "latency")


class Runner:
    """Computes or reloads the rows; ``rows`` holds them by name, ``skipped`` the peers not run and why."""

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
                    "computed": {"rev": self.rev["rev"], "revision": self.rev["revision"], "dirty": self.rev["dirty"],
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
                model_box["m"] = lmt_model(s, L).fit(d.X_train[:n_lat_train], d.Y_train[:n_lat_train])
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
        self.row("lat_lmt_c", "latency", {"L": L, "n": n_lat_train, "states": s.lat_batch_states,
                                          "params": lmt_params(s, L)},
                 lambda: {**(lat_c_export(model(), Xs, s.lat_batch_states) or {"skipped": "no C compiler"}),
                          "method": "LMT as generated C: predict", "model": tree})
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
