"""Surrogate families for the distillation matrix: the linear model tree and three peers.

    est = make("lgbm", max_leaves=32, max_depth=None, min_samples_leaf=50, random_state=0,
               output_names=["f1", "f2", "f3", "alpha1", "alpha2"])
    est.fit(X, Y, sample_weight=w)          # X (n, 9) observations, Y (n, 5) targets
    est.predict(X)                          # (n, 5) float64
    n_leaves(est), n_params(est)
    save(est, "model_000.lgbm"); est = load("model_000.lgbm")

Families (``FAMILIES``):

* ``"lmt"``: ``lmt.LinearModelTree`` itself (one ridge linear model of all features per
  leaf, shared by all outputs), ``lmt_kwargs`` its other arguments.
* ``"cart"``: scikit-learn's ``DecisionTreeRegressor``, one multi-output tree with
  constant leaves (``max_leaf_nodes`` = max_leaves, best-first), squared error summed
  over the outputs in their own units.
* ``"lgbm"``: LightGBM ``linear_tree``, one tree per output (LightGBM is single-output),
  each leaf a linear model of the features split on along its path (LightGBM's design:
  a leaf never uses a feature its path did not split on), least squares (linear_lambda 0,
  LightGBM's default).  LightGBM gives the first tree of a model constant leaves whatever
  ``linear_tree`` says, so ``n_estimators=1, learning_rate=1`` alone is a constant tree.
  A genuine single linear tree is made by two rounds from a zero init score without
  ``boost_from_average``: round 0 with ``min_data_in_leaf`` = n cannot split and is the
  constant 0, round 1 (``min_data_in_leaf`` = min_samples_leaf, learning rate 1) is a
  linear tree fitted to the targets themselves; only round 1's tree is kept
  (``model_to_string`` from iteration 1), so each output's booster holds exactly one
  tree, and predicts what the two did.  One thread, ``deterministic``,
  ``force_row_wise``.  Where no split is possible the output's model is one constant
  leaf, the weighted mean.  LightGBM fits the leaves in float32 (features and gradients).
* ``"mlp"``: scikit-learn's ``MLPRegressor``, two tanh hidden layers of widths (a, b),
  b <= a <= b + 1, the pair whose weight count is closest to that of a linear model tree
  with max_leaves leaves, (max_leaves - 1) thresholds + max_leaves · n_out · (n_in + 1)
  coefficients (within 10 % for every max_leaves >= 1 at 9 inputs and 5 outputs); adam,
  no early stopping, fixed ``random_state``, inputs and outputs standardised inside the
  estimator (weighted mean and std), sample weights passed to the loss (MLPRegressor
  takes them).  Batches of 512, and by default as many epochs as make about 50 000
  adam steps (5 to 200; ``MLPSurrogate.max_iter`` sets them).  max_depth and
  min_samples_leaf do not apply to it.

All fit ``fit(X, Y, sample_weight=None)`` and predict float64 (n, n_out); rows of zero
weight are left out before fitting (for every family they then carry no influence);
``min_samples_leaf`` counts Σ weight for "lmt" and rows for "cart" and "lgbm" (their
libraries' definitions).  Predictions of "lmt", "lgbm" and "mlp" may leave the action
range [-1, 1]; ``bench.rollouts.TreeController`` clips them as the env would ("cart"
predicts means of the targets, so stays inside).  Every fitted estimator has
``n_features_in_``, ``n_outputs_`` and ``output_names_``, as the controller reads them.

``n_leaves``: the leaves of the tree; for "lgbm" the sum over its per-output trees (each
at most max_leaves), ``None`` for "mlp".  ``n_params``: the learned numbers, thresholds
(one per split) + leaf values or coefficients, or the MLP's weights and biases (the
standardisation constants are not counted).

Files.  "lmt": the tree's own JSON (``lmt.io``).  Other families: one line of JSON, the
header ``{"format": "dockbench.surrogate", "format_version": 1, "family", "library",
"library_version", "payload", "payload_bytes", "payload_sha256", "state"}``, then the
payload: a pickle of the fitted scikit-learn estimator (cart, mlp; as scikit-learn
documents, a pickle runs code when loaded: load only files you trust) or JSON
``{"models": [LightGBM model string per output]}`` (lgbm).  ``state`` holds the wrapper's
parameters, names and (mlp) the standardisation, as plain JSON numbers (repr precision:
exact).  ``save`` writes atomically; ``load`` reads any family and raises
``SurrogateFileError`` (a ValueError) for a file of unknown format, family or version,
a payload that does not match its checksum, or a pickle of another scikit-learn version.
"""

from __future__ import annotations

import hashlib
import io
import json
import numbers
import pickle

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted, validate_data

FAMILIES = ("lmt", "cart", "lgbm", "mlp")
FORMAT = "dockbench.surrogate"
FORMAT_VERSION = 1
_MAX_SEED = 2**31 - 1  # LightGBM's seed is a C int


class SurrogateFileError(ValueError):
    """A surrogate file is unreadable, corrupt, or of an unknown format, family or version."""


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


# ----------------------------------------------------------------------------- make
def make(family: str, *, max_leaves: int, max_depth: int | None, min_samples_leaf: int,
         random_state: int, output_names: list[str], lmt_kwargs: dict | None = None):
    """An unfitted estimator with fit(X, Y, sample_weight=None) -> self and predict(X) -> (n, n_out).

    ``lmt_kwargs``: further LinearModelTree arguments, used by the "lmt" family only
    (checked for every family).
    """
    if not isinstance(family, str) or family not in FAMILIES:
        raise ValueError(f"family must be one of {list(FAMILIES)}, got {family!r}")
    min_leaves = 1 if family in ("lmt", "mlp") else 2  # scikit-learn and LightGBM need 2
    if not _is_int(max_leaves) or max_leaves < min_leaves:
        raise ValueError(f"max_leaves must be an integer >= {min_leaves} for family {family!r}, "
                         f"got {max_leaves!r}")
    min_depth = 1 if family in ("cart", "lgbm") else 0  # LightGBM reads <= 0 as no limit
    if max_depth is not None and (not _is_int(max_depth) or max_depth < min_depth):
        raise ValueError(f"max_depth must be None or an integer >= {min_depth} for family "
                         f"{family!r}, got {max_depth!r}")
    if not _is_int(min_samples_leaf) or min_samples_leaf < 1:
        raise ValueError(f"min_samples_leaf must be an integer >= 1, got {min_samples_leaf!r}")
    if not _is_int(random_state) or not 0 <= random_state <= _MAX_SEED:
        raise ValueError(f"random_state must be an integer in [0, {_MAX_SEED}], got {random_state!r}")
    if (isinstance(output_names, (str, bytes)) or not isinstance(output_names, (list, tuple))
            or not output_names or not all(isinstance(s, str) for s in output_names)
            or len(set(output_names)) != len(output_names)):
        raise ValueError(f"output_names must be a non-empty list of distinct strings, got {output_names!r}")
    from lmt import LinearModelTree

    own = {"max_leaves", "max_depth", "min_samples_leaf", "random_state", "output_names"}
    if lmt_kwargs is not None:
        if not isinstance(lmt_kwargs, dict):
            raise ValueError(f"lmt_kwargs must be None or a dict of LinearModelTree arguments, got {lmt_kwargs!r}")
        allowed = set(LinearModelTree().get_params()) - own
        bad = sorted(set(lmt_kwargs) - allowed)
        if bad:
            raise ValueError(f"lmt_kwargs: unknown or reserved arguments {bad}; allowed: {sorted(allowed)}")
    names = list(output_names)
    if family == "lmt":
        # a bad lmt_kwargs value fails when fit starts, before any work (the estimator contract)
        return LinearModelTree(max_leaves=max_leaves, max_depth=max_depth, min_samples_leaf=min_samples_leaf,
                               random_state=random_state, output_names=names, **(lmt_kwargs or {}))
    cls = {"cart": CartSurrogate, "lgbm": LGBMLinearTree, "mlp": MLPSurrogate}[family]
    return cls(max_leaves=max_leaves, max_depth=max_depth, min_samples_leaf=min_samples_leaf,
               random_state=random_state, output_names=names)


# ----------------------------------------------------------------------------- shared checks
def _check_weight(sample_weight, n):
    if sample_weight is None:
        return np.ones(n)
    try:
        w = np.asarray(sample_weight, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"sample_weight must be numeric: {e}") from None
    if w.shape != (n,):
        raise ValueError(f"sample_weight must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("sample_weight must be finite and >= 0")
    if not w.sum() > 0:
        raise ValueError("sample_weight must not be all zero (its sum must be positive)")
    return w


class _Base(RegressorMixin, BaseEstimator):
    """Validation shared by the wrapped families; subclasses implement _fit and _predict."""

    def __init__(self, max_leaves=32, *, max_depth=None, min_samples_leaf=20, random_state=0,
                 output_names=None):
        self.max_leaves = max_leaves
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.random_state = random_state
        self.output_names = output_names

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags

    def fit(self, X, Y, sample_weight=None):
        X = validate_data(self, X, reset=True, dtype=np.float64, order="C")
        n = X.shape[0]
        try:
            Y = np.asarray(Y, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"Y must be numeric: {e}") from None
        if Y.ndim == 1:
            Y = Y[:, None]
        k = len(self.output_names) if self.output_names is not None else Y.shape[1]
        if Y.shape != (n, k):
            raise ValueError(f"Y must have shape ({n}, {k}) (one column per output name), got {Y.shape}")
        if not np.all(np.isfinite(Y)):
            raise ValueError("Y contains NaN or infinity; targets must be finite")
        w = _check_weight(sample_weight, n)
        keep = w > 0
        if not keep.all():
            X, Y, w = X[keep], Y[keep], w[keep]
        self.n_outputs_ = k
        self.output_names_ = list(self.output_names) if self.output_names is not None else \
            [f"y{c}" for c in range(k)]
        self._fit(X, Y, w)
        return self

    def predict(self, X):
        """(n, n_outputs_) float64."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64, order="C")
        return np.asarray(self._predict(X), dtype=np.float64).reshape(X.shape[0], self.n_outputs_)


# ----------------------------------------------------------------------------- cart
class CartSurrogate(_Base):
    """One multi-output scikit-learn CART tree with constant leaves (module docstring)."""

    def _fit(self, X, Y, w):
        from sklearn.tree import DecisionTreeRegressor

        self.tree_ = DecisionTreeRegressor(max_leaf_nodes=self.max_leaves, max_depth=self.max_depth,
                                           min_samples_leaf=self.min_samples_leaf,
                                           random_state=self.random_state)
        self.tree_.fit(X, Y, sample_weight=w)

    def _predict(self, X):
        return self.tree_.predict(X)

    def get_n_leaves(self) -> int:
        check_is_fitted(self)
        return int(self.tree_.get_n_leaves())

    def get_n_params(self) -> int:
        n = self.get_n_leaves()
        return (n - 1) + n * self.n_outputs_


# ----------------------------------------------------------------------------- lgbm
def _lgb_params(est, min_data_in_leaf: int) -> dict:
    return {"objective": "regression", "linear_tree": True, "num_leaves": est.max_leaves,
            "max_depth": -1 if est.max_depth is None else est.max_depth,
            "min_data_in_leaf": int(min_data_in_leaf), "learning_rate": 1.0, "boost_from_average": False,
            "deterministic": True, "force_row_wise": True, "num_threads": 1, "seed": est.random_state,
            "feature_pre_filter": False, "verbose": -1}


def _lgb_leaves(node):
    if "left_child" not in node:  # a leaf (a one-leaf tree's root has no leaf_index)
        return [node]
    return _lgb_leaves(node["left_child"]) + _lgb_leaves(node["right_child"])


class LGBMLinearTree(_Base):
    """One LightGBM linear tree per output, wrapped as one estimator (module docstring)."""

    def _fit(self, X, Y, w):
        import lightgbm as lgb

        n = X.shape[0]
        self.boosters_ = []
        for c in range(Y.shape[1]):
            # round 0 cannot split (min_data_in_leaf = n) and, given an init score, its constant
            # is that score, 0 (without one LightGBM would make it the mean, and round 1 would
            # fit the residuals); the init score belongs to the data, not to the saved model
            ds = lgb.Dataset(X, Y[:, c], weight=w, init_score=np.zeros(n),
                             params={"verbose": -1, "feature_pre_filter": False})
            b = lgb.train(_lgb_params(self, n), ds, num_boost_round=2,
                          callbacks=[lgb.reset_parameter(min_data_in_leaf=[n, self.min_samples_leaf])])
            if b.num_trees() == 2:
                b = lgb.Booster(model_str=b.model_to_string(start_iteration=1, num_iteration=1))
            else:  # round 1 could not split either: one constant leaf, the weighted mean
                params = {**_lgb_params(self, n), "boost_from_average": True}
                b = lgb.train(params, lgb.Dataset(X, Y[:, c], weight=w, params={"verbose": -1}),
                              num_boost_round=1)
            if b.num_trees() != 1:
                raise RuntimeError(f"LightGBM gave {b.num_trees()} trees for output {c}; expected one")
            self.boosters_.append(b)

    def _predict(self, X):
        return np.column_stack([b.predict(X, num_threads=1) for b in self.boosters_])

    def tree_dumps(self) -> list[dict]:
        """Each output's tree as LightGBM's JSON dump (``tree_structure``)."""
        check_is_fitted(self)
        return [b.dump_model()["tree_info"][0] for b in self.boosters_]

    @property
    def n_leaves_per_output_(self) -> list[int]:
        return [int(t["num_leaves"]) for t in self.tree_dumps()]

    def get_n_leaves(self) -> int:
        return int(sum(self.n_leaves_per_output_))

    def get_n_params(self) -> int:
        total = 0
        for t in self.tree_dumps():
            leaves = _lgb_leaves(t["tree_structure"])
            total += (len(leaves) - 1) + sum(1 + len(lf.get("leaf_coeff") or []) for lf in leaves)
        return total


# ----------------------------------------------------------------------------- mlp
def lmt_n_params(max_leaves: int, n_in: int, n_out: int) -> int:
    """Learned numbers of a linear model tree with max_leaves leaves: thresholds + leaf coefficients."""
    return (max_leaves - 1) + max_leaves * n_out * (n_in + 1)


def mlp_n_params(widths, n_in: int, n_out: int) -> int:
    sizes = [n_in, *widths, n_out]
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


def mlp_widths(max_leaves: int, n_in: int, n_out: int) -> tuple[int, int]:
    """Two hidden widths (a, b), b <= a <= b + 1, with the weight count closest to the LMT's."""
    target = lmt_n_params(max_leaves, n_in, n_out)
    best, b = None, 1
    while True:
        for a in (b, b + 1):
            gap = abs(mlp_n_params((a, b), n_in, n_out) - target)
            if best is None or gap < best[0]:
                best = (gap, (a, b))
        if mlp_n_params((b, b), n_in, n_out) > target:
            return best[1]
        b += 1


class MLPSurrogate(_Base):
    """A small tanh MLP sized like a linear model tree of max_leaves leaves (module docstring).

    Training settings beyond make()'s, as MLPRegressor's: ``max_iter`` (epochs; None: enough
    for about AUTO_STEPS adam steps, 5 to 200 epochs, so that a million rows do not take
    200 full passes), ``batch_size``, ``learning_rate_init``, ``alpha`` (L2), ``tol`` and
    ``n_iter_no_change`` (stop once the training loss has not improved by tol for that
    many epochs).
    """

    AUTO_STEPS = 50_000

    def __init__(self, max_leaves=32, *, max_depth=None, min_samples_leaf=20, random_state=0,
                 output_names=None, max_iter=None, batch_size=512, learning_rate_init=1e-3, alpha=0.0,
                 tol=1e-6, n_iter_no_change=10):
        super().__init__(max_leaves, max_depth=max_depth, min_samples_leaf=min_samples_leaf,
                         random_state=random_state, output_names=output_names)
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.learning_rate_init = learning_rate_init
        self.alpha = alpha
        self.tol = tol
        self.n_iter_no_change = n_iter_no_change

    def _fit(self, X, Y, w):
        import warnings

        from sklearn.exceptions import ConvergenceWarning
        from sklearn.neural_network import MLPRegressor

        W = w.sum()
        self.x_mean_ = np.add.reduce(w[:, None] * X, axis=0) / W
        self.x_scale_ = _spread(X, self.x_mean_, w, W)
        self.y_mean_ = np.add.reduce(w[:, None] * Y, axis=0) / W
        self.y_scale_ = _spread(Y, self.y_mean_, w, W)
        self.hidden_ = mlp_widths(self.max_leaves, X.shape[1], Y.shape[1])
        batch = min(self.batch_size, X.shape[0])
        epochs = self.max_iter
        if epochs is None:
            epochs = int(np.clip(np.ceil(self.AUTO_STEPS / np.ceil(X.shape[0] / batch)), 5, 200))
        self.mlp_ = MLPRegressor(hidden_layer_sizes=self.hidden_, activation="tanh", solver="adam",
                                 alpha=self.alpha, batch_size=batch,
                                 learning_rate_init=self.learning_rate_init, max_iter=epochs,
                                 tol=self.tol, n_iter_no_change=self.n_iter_no_change, early_stopping=False,
                                 shuffle=True, random_state=self.random_state)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter is the budget, by design
            self.mlp_.fit((X - self.x_mean_) / self.x_scale_, (Y - self.y_mean_) / self.y_scale_,
                          sample_weight=w)

    def _predict(self, X):
        Z = self.mlp_.predict((X - self.x_mean_) / self.x_scale_).reshape(X.shape[0], self.n_outputs_)
        return Z * self.y_scale_ + self.y_mean_

    def get_n_params(self) -> int:
        check_is_fitted(self)
        return int(sum(a.size for a in self.mlp_.coefs_) + sum(b.size for b in self.mlp_.intercepts_))


def _spread(A, mean, w, W):
    s = np.sqrt(np.add.reduce(w[:, None] * (A - mean) ** 2, axis=0) / W)
    s[~np.isfinite(s) | (s <= 0)] = 1.0
    return s


# ----------------------------------------------------------------------------- sizes
def _family(est) -> str:
    from lmt import LinearModelTree

    for fam, cls in (("lmt", LinearModelTree), ("cart", CartSurrogate), ("lgbm", LGBMLinearTree),
                     ("mlp", MLPSurrogate)):
        if isinstance(est, cls):
            return fam
    raise ValueError(f"est must be an estimator of one of the families {list(FAMILIES)} (bench.surrogates.make), "
                     f"got {type(est).__name__}")


def n_leaves(est) -> int | None:
    """Leaves of a fitted surrogate (the sum over outputs for "lgbm"); None for "mlp"."""
    fam = _family(est)
    check_is_fitted(est)
    if fam == "mlp":
        return None
    return int(est.get_n_leaves())


def n_params(est) -> int:
    """Learned numbers of a fitted surrogate: thresholds + leaf values/coefficients, or MLP weights."""
    fam = _family(est)
    check_is_fitted(est)
    if fam == "lmt":
        return int((est.n_leaves_ - 1) + est.coef_.size + est.intercept_.size)
    return int(est.get_n_params())


# ----------------------------------------------------------------------------- files
def _library(fam: str) -> tuple[str, str]:
    if fam == "lgbm":
        import lightgbm

        return "lightgbm", lightgbm.__version__
    import sklearn

    return "scikit-learn", sklearn.__version__


def _state(est) -> dict:
    fam = _family(est)
    params = {k: (list(v) if isinstance(v, tuple) else v) for k, v in est.get_params().items()}
    s = {"params": params, "n_features_in": int(est.n_features_in_), "output_names": list(est.output_names_),
         "feature_names_in": None if not hasattr(est, "feature_names_in_") else
         [str(v) for v in est.feature_names_in_]}
    if fam == "mlp":
        s.update({k: getattr(est, k + "_").tolist() for k in ("x_mean", "x_scale", "y_mean", "y_scale")})
        s["hidden"] = list(est.hidden_)
    return s


def save(est, path) -> None:
    """Write a fitted surrogate to ``path`` atomically (module docstring: Files)."""
    from common.io import write_atomic

    fam = _family(est)
    check_is_fitted(est)
    if fam == "lmt":
        est.save(path)
        return
    if fam == "lgbm":
        payload = json.dumps({"models": [b.model_to_string() for b in est.boosters_]}).encode()
        kind = "json"
    else:
        payload = pickle.dumps(est.tree_ if fam == "cart" else est.mlp_, protocol=pickle.HIGHEST_PROTOCOL)
        kind = "pickle"
    lib, ver = _library(fam)
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "family": fam, "library": lib,
              "library_version": ver, "payload": kind, "payload_bytes": len(payload),
              "payload_sha256": hashlib.sha256(payload).hexdigest(), "state": _state(est)}
    write_atomic(path, json.dumps(header, allow_nan=False).encode() + b"\n" + payload)


def load(path):
    """Read a surrogate written by ``save`` (any family); raises SurrogateFileError on a bad file."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise SurrogateFileError(f"{path}: cannot read ({e})") from None
    cut = data.find(b"\n")
    head, payload = (data, b"") if cut < 0 else (data[:cut], data[cut + 1:])
    try:
        header = json.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        try:  # a tree file written with line breaks (lmt.io writes one line)
            header = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            raise SurrogateFileError(f"{path}: not a surrogate file (no JSON header line)") from None
        if not (isinstance(header, dict) and header.get("format") == "dockbench.lmt"):
            raise SurrogateFileError(f"{path}: not a surrogate file (no JSON header line)")
    if not isinstance(header, dict):
        raise SurrogateFileError(f"{path}: not a surrogate file (header is not a JSON object)")
    from lmt import LinearModelTree, TreeFileError

    if header.get("format") == "dockbench.lmt":
        try:
            return LinearModelTree.from_dict(header)
        except TreeFileError as e:
            raise SurrogateFileError(f"{path}: bad linear model tree file: {e}") from None
    if header.get("format") != FORMAT:
        raise SurrogateFileError(f"{path}: unknown format {header.get('format')!r}; expected {FORMAT!r} "
                                 "or 'dockbench.lmt'")
    ver = header.get("format_version")
    if ver != FORMAT_VERSION or isinstance(ver, bool):
        raise SurrogateFileError(f"{path}: unsupported format_version {ver!r}; this code reads {FORMAT_VERSION}")
    fam = header.get("family")
    if fam not in ("cart", "lgbm", "mlp"):
        raise SurrogateFileError(f"{path}: unknown family {fam!r}; expected one of ['cart', 'lgbm', 'mlp']")
    if (header.get("payload_bytes") != len(payload)
            or header.get("payload_sha256") != hashlib.sha256(payload).hexdigest()):
        raise SurrogateFileError(f"{path}: payload does not match its header (truncated or corrupt)")
    lib, ver = _library(fam)
    if header.get("library") != lib:
        raise SurrogateFileError(f"{path}: family {fam!r} needs library {lib!r}, header says "
                                 f"{header.get('library')!r}")
    if fam != "lgbm" and header.get("library_version") != ver:
        raise SurrogateFileError(f"{path}: pickled with scikit-learn {header.get('library_version')!r}, this is "
                                 f"{ver}; scikit-learn does not support pickles across versions: refit")
    try:
        return _restore(fam, header["state"], payload)
    except SurrogateFileError:
        raise
    except Exception as e:  # a header that passed the checks above but does not describe a model
        raise SurrogateFileError(f"{path}: corrupt {fam} surrogate ({type(e).__name__}: {e})") from None


def _restore(fam, s, payload):
    cls = {"cart": CartSurrogate, "lgbm": LGBMLinearTree, "mlp": MLPSurrogate}[fam]
    est = cls(**s["params"])
    est.n_features_in_ = int(s["n_features_in"])
    if s["feature_names_in"] is not None:
        est.feature_names_in_ = np.asarray(s["feature_names_in"], dtype=object)
    est.output_names_ = list(s["output_names"])
    est.n_outputs_ = len(est.output_names_)
    if fam == "lgbm":
        import lightgbm as lgb

        models = json.loads(payload.decode("utf-8"))["models"]
        est.boosters_ = [lgb.Booster(model_str=m) for m in models]
        if len(est.boosters_) != est.n_outputs_ or any(b.num_trees() != 1 for b in est.boosters_):
            raise SurrogateFileError(f"an lgbm surrogate holds one single-tree booster per output "
                                     f"({est.n_outputs_})")
        return est
    obj = pickle.load(io.BytesIO(payload))
    if fam == "cart":
        from sklearn.tree import DecisionTreeRegressor

        if not isinstance(obj, DecisionTreeRegressor):
            raise SurrogateFileError(f"cart payload is a {type(obj).__name__}, not a DecisionTreeRegressor")
        est.tree_ = obj
        return est
    from sklearn.neural_network import MLPRegressor

    if not isinstance(obj, MLPRegressor):
        raise SurrogateFileError(f"mlp payload is a {type(obj).__name__}, not an MLPRegressor")
    est.mlp_ = obj
    for k in ("x_mean", "x_scale", "y_mean", "y_scale"):
        setattr(est, k + "_", np.asarray(s[k], dtype=np.float64))
    est.hidden_ = tuple(s["hidden"])
    return est
