"""The linear model tree estimator (paper §III, Algorithm 1 and eqs. 3-8)."""

from __future__ import annotations

import numbers
from collections import namedtuple

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.exceptions import NotFittedError
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted, validate_data

from . import _grow
from . import explain as _ex
from . import io

__all__ = ["LinearModelTree", "Rule"]

_MAX_THRESHOLDS = 4096  # per-node histograms hold d × (N + 2) stats vectors
_MAX_ABS = 1e150  # squares of inputs enter the float64 moment sums


class Rule(namedtuple("Rule", "node feature name op threshold value")):
    """One test on the path of a state: ``value op threshold`` held at ``node``.

    op is "<=" (the state went to the left child) or ">" (right child).
    """

    __slots__ = ()

    def __str__(self):
        return f"{self.name} = {self.value:.6g} {self.op} {self.threshold:.6g}"


def _is_int(v):
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v):
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


class LinearModelTree(RegressorMixin, BaseEstimator):
    """Linear model tree: univariate splits, one ridge-regularised linear model
    per leaf shared by all outputs (paper §III).

    Growth (Algorithm 1).  Start with one leaf holding all data.  Each new
    node gets its best potential split: over the features it may split on
    and the eq. 5 grid  t_n = min + (n + r_n)(max - min)/N,  n = 0..N,
    r_n ~ U(-threshold_jitter, threshold_jitter) drawn independently per
    node, feature and n (min/max over the node's samples with positive
    weight), the (f, t_n) minimising loss(D_L) + loss(D_R) (eqs. 3-4, left is
    x_f <= t_n).  A node qualifies if both children weigh at least M =
    min_samples_leaf and the gain  loss(D) - loss(D_L) - loss(D_R)  exceeds
    a rounding floor (1e-10 of the node's total sum of squares).  While there
    are fewer than max_leaves leaves and some leaf qualifies, the leaf with
    the largest  (1 + r) · gain,  r ~ U(-node_jitter, node_jitter) drawn
    afresh for every candidate at every step (eq. 6), is split.  Nodes at
    depth max_depth do not qualify.

    Eq. 6 is printed with the children's loss, loss(D_L) + loss(D_R), but it
    must mean the gain: the text above it says "it is this loss improvement
    value that is used when choosing the next node", and an argmax of the
    children's loss would pick the node whose best split leaves the most
    error behind, favouring large nodes whether or not splitting helps them
    (a node whose split removes nothing would outrank one whose split halves
    its error).  Best-first growth (as in the paper's base, CART with a leaf
    budget) orders by improvement.

    Loss.  For a set of samples, loss = Σ_i w_i Σ_c (ỹ_ic - ŷ_ic)², the
    residual sum of squares of the ridge fit, summed over outputs, where
    ỹ_c = (y_c - mean_c) / s_c are the outputs in scaled units (s_c from
    ``output_scale``, so outputs of different ranges share one loss) and
    ŷ is the weighted least-squares fit with an unpenalised intercept and
    penalty  ridge · W · Σ_f β_f²  on the slopes of the globally standardised
    features (x_f - μ_f)/σ_f  (μ, σ: weighted mean and std of the training
    data; W = Σ w of the set).  Scaling the penalty by W makes ``ridge`` mean
    the same at the root and in a small leaf.  The penalty itself is not part
    of the loss.  Every candidate's loss is exact: computed from running sums
    of XᵀX, XᵀY, YᵀY over the threshold bins, no refit per candidate.

    Parameters
    ----------
    max_leaves : int >= 1, default 64
        The paper's N, the leaf budget.  The paper's docking tree used 681.
    min_samples_leaf : int >= 1, default 20
        The paper's M.  Counted as Σ sample_weight (the number of samples
        for unit weights), so integer weights act as repeated rows.  A value
        above half the data is allowed: the tree stays one leaf.
    max_depth : int >= 0 or None, default None
        Nodes at this depth are not split (0: one leaf).
    n_thresholds : int in [1, 4096], default 32
        N of eq. 5: the grid has N + 1 thresholds t_0..t_N per feature.
    threshold_jitter : float in [0, 0.5), default 0.02
        r of eq. 5 (a fraction of one grid step).  Below 0.5 the thresholds
        stay ordered.
    node_jitter : float in [0, 0.5), default 0.02
        r of eq. 6.
    ridge : float >= 0, default 1e-6
        Leaf L2 penalty (see Loss).  0 is allowed: dependent features then
        get zero slopes.
    output_scale : "std", "range", None or array of n_outputs positive floats
        s_c of the loss: weighted standard deviation, max - min, 1, or given
        (e.g. the physical range of each actuator).  A zero spread counts as
        1.  Predictions are always in the original units.
    feature_groups : None or sequence of (features, until_depth) pairs
        Ordered feature splitting by depth (Gjærum et al., JMSE 2021: position
        first, then obstacle, then velocity), e.g.
        ``[(["x", "y", "psi"], 4), (["d_o", "psi_o"], 8), (["u", "v", "r"], None)]``.
        features: indices or names; until_depth: strictly increasing ints,
        None (no limit) allowed for the last group only.  Group g covers node
        depths [until_{g-1}, until_g) (the first from 0).  A node splits on
        features of the group covering its depth; if that group has no
        qualifying split there, the node tries the next groups in order, so
        it is not stuck.  A node never uses an earlier group than the one its
        parent split on, so along every root-to-leaf path the groups appear in
        order.  Features in no group are never split on (they still enter
        every leaf's linear model); a node deeper than the last finite limit
        is not split.  None: one group of all features, no depth limit.
        (Depth ranges rather than "group 1 until it stops improving": with
        noise-free targets group 1 always improves a little, so later groups
        would never be reached; nor a free choice of any later group, which
        lets one early split on a velocity lock positions out of a subtree.)
    output_names : None or sequence of n_outputs str
        Names for text output; default: the columns of a DataFrame Y, else
        y0, y1, ...
    random_state : None, int or RandomState
        Drives the jitter of eqs. 5 and 6.  With both jitters 0 the tree does
        not depend on it.

    Attributes
    ----------
    n_features_in_, feature_names_in_ (named input only), n_outputs_,
    n_leaves_, n_nodes_, output_names_,
    children_left_, children_right_ : (n_nodes,) int64, -1 for leaves.
    feature_ : (n_nodes,) int64, -2 for leaves.
    threshold_ : (n_nodes,) float64, -2.0 for leaves; go left iff x <= t.
    depth_ : (n_nodes,) int64.
    n_node_samples_ : (n_nodes,) int64, rows with positive weight.
    weighted_n_node_samples_ : (n_nodes,) float64.
    node_loss_ : (n_nodes,) float64, loss of the node's own fit (scaled units).
    split_gain_ : (n_nodes,) float64, gain of the node's split (0 at leaves).
    node_leaf_ : (n_nodes,) int64, leaf index of a leaf node, -1 otherwise.
    leaf_node_ : (n_leaves,) int64, node id of each leaf.
    coef_ : (n_leaves, n_outputs, n_features) float64, a_cf of eq. 7 (original units).
    intercept_ : (n_leaves, n_outputs) float64, C_c of eq. 7.
    x_mean_, x_scale_ : (n_features,) the μ, σ of the ridge penalty.
    y_offset_, y_scale_ : (n_outputs,) the mean and s_c of the loss.
    """

    def __init__(self, max_leaves=64, *, min_samples_leaf=20, max_depth=None,
                 n_thresholds=32, threshold_jitter=0.02, node_jitter=0.02,
                 ridge=1e-6, output_scale="std", feature_groups=None,
                 output_names=None, random_state=None):
        self.max_leaves = max_leaves
        self.min_samples_leaf = min_samples_leaf
        self.max_depth = max_depth
        self.n_thresholds = n_thresholds
        self.threshold_jitter = threshold_jitter
        self.node_jitter = node_jitter
        self.ridge = ridge
        self.output_scale = output_scale
        self.feature_groups = feature_groups
        self.output_names = output_names
        self.random_state = random_state

    # ------------------------------------------------------------------ tags
    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        tags.input_tags.allow_nan = False
        return tags

    # ------------------------------------------------------------ validation
    def _check_params(self):
        """Validate the scalar settings; raise ValueError naming the allowed range."""
        def fail(name, allowed):
            raise ValueError(f"{name} must be {allowed}, got {getattr(self, name)!r}")

        if not _is_int(self.max_leaves) or self.max_leaves < 1:
            fail("max_leaves", "an integer >= 1")
        if not _is_int(self.min_samples_leaf) or self.min_samples_leaf < 1:
            fail("min_samples_leaf", "an integer >= 1")
        if self.max_depth is not None and (not _is_int(self.max_depth) or self.max_depth < 0):
            fail("max_depth", "None or an integer >= 0")
        if (not _is_int(self.n_thresholds) or self.n_thresholds < 1
                or self.n_thresholds > _MAX_THRESHOLDS):
            fail("n_thresholds", f"an integer in [1, {_MAX_THRESHOLDS}]")
        for name in ("threshold_jitter", "node_jitter"):
            v = getattr(self, name)
            if not _is_real(v) or not (0.0 <= v < 0.5):
                fail(name, "a float in [0, 0.5)")
        if not _is_real(self.ridge) or not np.isfinite(self.ridge) or self.ridge < 0:
            fail("ridge", "a finite float >= 0")
        os_ = self.output_scale
        if not (os_ is None or (isinstance(os_, str) and os_ in ("std", "range"))):
            if isinstance(os_, str):
                fail("output_scale", '"std", "range", None or an array of positive floats')
            try:
                arr = np.asarray(os_, dtype=np.float64)
            except (TypeError, ValueError):
                fail("output_scale", '"std", "range", None or an array of positive floats')
            if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                fail("output_scale", '"std", "range", None or a 1-D array of positive finite floats')

    def _resolve_groups(self, d, names):
        """(features of each group, depth end of each group, group of each feature)."""
        if self.feature_groups is None:
            return [np.arange(d, dtype=np.int64)], [np.inf], np.zeros(d, dtype=np.int64)
        allowed = ("feature_groups must be None or a non-empty sequence of (features, "
                   "until_depth) pairs: features a non-empty sequence of feature indices in "
                   f"[0, {d}) or names, until_depth strictly increasing integers >= 1, None "
                   "only for the last group")
        groups = self.feature_groups
        if isinstance(groups, (str, bytes, dict)) or not hasattr(groups, "__iter__"):
            raise ValueError(f"{allowed}; got {groups!r}")
        groups = list(groups)
        if not groups:
            raise ValueError(f"{allowed}; got an empty sequence")
        lookup = {str(n): i for i, n in enumerate(names)} if names is not None else {}
        group_of = np.full(d, -1, dtype=np.int64)
        feats, ends = [], []
        for g, pair in enumerate(groups):
            if (isinstance(pair, (str, bytes, dict)) or not hasattr(pair, "__len__")
                    or len(pair) != 2):
                raise ValueError(f"{allowed}; group {g} is {pair!r}, not a pair")
            grp, end = pair
            if isinstance(grp, (str, bytes)) or not hasattr(grp, "__iter__"):
                raise ValueError(f"{allowed}; features of group {g} are {grp!r}")
            grp = list(grp)
            if not grp:
                raise ValueError(f"{allowed}; group {g} is empty")
            if end is None:
                if g != len(groups) - 1:
                    raise ValueError(f"{allowed}; group {g} has until_depth None but is not last")
                end = np.inf
            elif not (_is_int(end) or isinstance(end, np.integer)) or end < 1 or (
                    ends and end <= ends[-1]):
                raise ValueError(f"{allowed}; group {g} has until_depth {end!r}")
            idx = []
            for item in grp:
                if isinstance(item, str):
                    if item not in lookup:
                        raise ValueError(f"{allowed}; unknown feature name {item!r} in group {g}")
                    f = lookup[item]
                elif _is_int(item) or isinstance(item, np.integer):
                    f = int(item)
                    if not 0 <= f < d:
                        raise ValueError(f"{allowed}; index {f} in group {g} is out of range")
                else:
                    raise ValueError(f"{allowed}; item {item!r} in group {g}")
                if group_of[f] >= 0:
                    raise ValueError(f"{allowed}; feature {f} is in groups {group_of[f]} and {g}")
                group_of[f] = g
                idx.append(f)
            feats.append(np.array(sorted(idx), dtype=np.int64))
            ends.append(float(end) if np.isfinite(end) else np.inf)
        return feats, ends, group_of

    # ------------------------------------------------------------------- fit
    def fit(self, X, y, sample_weight=None):
        """Grow the tree on X (n, d) and y (n,) or (n, k) (all outputs share one tree).

        sample_weight (n,) >= 0 enters every moment sum; zero-weight rows are
        dropped before growth, so they change nothing.
        """
        self._check_params()
        y_cols = getattr(y, "columns", None)
        if y_cols is None and getattr(y, "name", None) is not None and np.ndim(y) == 1:
            y_cols = [y.name]
        X, Y = validate_data(self, X, y, multi_output=True, y_numeric=True,
                             dtype=np.float64, order="C")
        Y = np.asarray(Y, dtype=np.float64)
        self._y_1d = Y.ndim == 1
        if Y.ndim == 1:
            Y = Y[:, None]
        n, d = X.shape
        k = Y.shape[1]
        if k < 1:
            raise ValueError("Y must have at least one output column, got shape %r" % (Y.shape,))
        w = self._check_weight(sample_weight, n)
        for name, arr in (("X", X), ("y", Y)):
            if arr.size and np.abs(arr).max() > _MAX_ABS:
                raise ValueError(f"{name} values must be at most {_MAX_ABS:g} in magnitude "
                                 "(their squares enter float64 moment sums)")
        names = getattr(self, "feature_names_in_", None)
        group_feats, group_ends, group_of = self._resolve_groups(d, names)
        self.n_outputs_ = k
        self.output_names_ = self._resolve_output_names(k, y_cols)

        keep = w > 0
        Xp, Yp, wp = (X, Y, w) if keep.all() else (X[keep], Y[keep], w[keep])
        W = wp.sum()
        x_mean = _grow.wsum(wp, Xp) / W
        x_var = _grow.wsum(wp, (Xp - x_mean) ** 2) / W
        x_scale = np.sqrt(x_var)
        x_scale[~np.isfinite(x_scale) | (x_scale <= 0)] = 1.0
        y_off = _grow.wsum(wp, Yp) / W
        y_scale = self._output_scales(Yp, wp, y_off, W, k)
        self.x_mean_, self.x_scale_ = x_mean, x_scale
        self.y_offset_, self.y_scale_ = y_off, y_scale

        D = np.empty((Xp.shape[0], d + k + 1))
        D[:, :d] = Xp
        D[:, d:d + k] = (Yp - y_off) / y_scale
        D[:, d + k] = wp
        grower = _grow.Grower(
            D, d, k, max_leaves=self.max_leaves, min_weight=self.min_samples_leaf,
            max_depth=self.max_depth, n_thresholds=self.n_thresholds,
            threshold_jitter=float(self.threshold_jitter), node_jitter=float(self.node_jitter),
            ridge=float(self.ridge), x_scale=x_scale, group_feats=group_feats,
            group_ends=group_ends, group_of=group_of, rng=check_random_state(self.random_state))
        self._store(grower.grow(), grower, y_scale, y_off)
        return self

    @staticmethod
    def _check_weight(sample_weight, n):
        if sample_weight is None:
            return np.ones(n)
        try:
            w = np.asarray(sample_weight, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"sample_weight must be numeric: {e}") from None
        if w.ndim == 0:
            w = np.full(n, float(w))
        if w.shape != (n,):
            raise ValueError(f"sample_weight must have shape ({n},), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("sample_weight must be finite (no NaN or infinity)")
        if np.any(w < 0):
            raise ValueError("sample_weight must be >= 0")
        if not w.sum() > 0:
            raise ValueError("sample_weight must not be all zero (its sum must be positive)")
        return w

    def _output_scales(self, Y, w, off, W, k):
        os_ = self.output_scale
        if os_ == "std" and isinstance(os_, str):
            s = np.sqrt(_grow.wsum(w, (Y - off) ** 2) / W)
        elif os_ == "range" and isinstance(os_, str):
            s = Y.max(axis=0) - Y.min(axis=0)
        elif os_ is None:
            s = np.ones(k)
        else:
            s = np.asarray(os_, dtype=np.float64)
            if s.shape != (k,):
                raise ValueError(f"output_scale must have one positive value per output ({k}), "
                                 f"got shape {s.shape}")
            return s.copy()
        s = np.asarray(s, dtype=np.float64)
        s[~np.isfinite(s) | (s <= 0)] = 1.0
        return s

    def _resolve_output_names(self, k, y_cols):
        if self.output_names is not None:
            names = self.output_names
            if isinstance(names, str) or not hasattr(names, "__iter__"):
                raise ValueError(f"output_names must be None or a sequence of {k} strings, "
                                 f"got {names!r}")
            names = [str(s) for s in names]
            if len(names) != k:
                raise ValueError(f"output_names must have {k} entries (one per output), "
                                 f"got {len(names)}")
            return names
        if y_cols is not None and len(y_cols) == k:
            return [str(c) for c in y_cols]
        return [f"y{c}" for c in range(k)]

    def _store(self, t, grower, y_scale, y_off):
        """Flat node arrays and leaf models in original units from a GrownTree."""
        d, k = t.d, t.k
        self.children_left_ = np.asarray(t.left, dtype=np.int64)
        self.children_right_ = np.asarray(t.right, dtype=np.int64)
        self.feature_ = np.asarray(t.feature, dtype=np.int64)
        self.threshold_ = np.asarray(t.threshold, dtype=np.float64)
        self.depth_ = np.asarray(t.depth, dtype=np.int64)
        self.n_node_samples_ = np.asarray(t.n_rows, dtype=np.int64)
        self.weighted_n_node_samples_ = np.asarray(t.weight, dtype=np.float64)
        self.node_loss_ = np.asarray(t.loss, dtype=np.float64)
        self.split_gain_ = np.asarray(t.gain, dtype=np.float64)
        leaves = np.flatnonzero(self.children_left_ < 0)
        self.leaf_node_ = leaves.astype(np.int64)
        self.node_leaf_ = np.full(self.children_left_.shape[0], -1, dtype=np.int64)
        self.node_leaf_[leaves] = np.arange(leaves.shape[0])
        coef = np.empty((leaves.shape[0], k, d))
        icpt = np.empty((leaves.shape[0], k))
        for li, node in enumerate(leaves):
            s, frame = t.stats[node], t.frames[node]
            beta = grower.solve_leaf(s, frame)  # (d, k), node-local z, scaled y
            coef[li], icpt[li] = _grow.leaf_model(s, frame, beta, y_scale, y_off)
        self.coef_ = coef
        self.intercept_ = icpt
        self._finish()

    def _finish(self):
        """Derived arrays for the compiled kernels (also after load)."""
        self.n_nodes_ = int(self.children_left_.shape[0])
        self.n_leaves_ = int(self.leaf_node_.shape[0])
        nodes = np.empty((self.n_nodes_, 4), dtype=np.int64)
        nodes[:, 0] = self.children_left_
        nodes[:, 1] = self.children_right_
        nodes[:, 2] = self.feature_
        nodes[:, 3] = self.node_leaf_
        self._nodes = nodes
        self._thr = np.ascontiguousarray(self.threshold_, dtype=np.float64)
        self.coef_ = np.ascontiguousarray(self.coef_, dtype=np.float64)
        self.intercept_ = np.ascontiguousarray(self.intercept_, dtype=np.float64)

    # ------------------------------------------------------------ inference
    def _X(self, X, check_input: bool = True):
        if not check_input:
            # The caller vouches for X; only what the compiled loops need to stay in bounds
            # is checked (scikit-learn's check_input contract: validation costs ~0.4 ms a call,
            # more than predicting a few hundred rows).
            check_is_fitted(self)
            if not (isinstance(X, np.ndarray) and X.dtype == np.float64 and X.ndim == 2
                    and X.shape[1] == self.n_features_in_ and X.flags.c_contiguous):
                raise ValueError(f"with check_input=False, X must be a C-contiguous float64 array of shape "
                                 f"(n, {self.n_features_in_}), got {type(X).__name__} "
                                 f"{getattr(X, 'dtype', '')} {getattr(X, 'shape', '')}")
            return X
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64, order="C")
        return X

    def predict(self, X, check_input: bool = True):
        """Eq. 7 in the leaf of each row: (n,) if fitted on 1-D Y, else (n, k).

        ``check_input=False`` skips scikit-learn's validation (as its trees allow) for a caller
        that passes a C-contiguous float64 (n, n_features_in_) array; NaN or inf rows are then
        the caller's to exclude."""
        X = self._X(X, check_input)
        out = np.empty((X.shape[0], self.n_outputs_))
        _ex.predict_rows(X, self._nodes, self._thr, self.coef_, self.intercept_, out)
        return out[:, 0] if self._y_1d else out

    def apply(self, X):
        """Leaf index (0..n_leaves_-1, the row of coef_) of each row; node id: leaf_node_[...]."""
        X = self._X(X)
        out = np.empty(X.shape[0], dtype=np.int64)
        _ex.apply_rows(X, self._nodes, self._thr, out)
        return out

    def decision_path(self, X):
        """Indicator (n, n_nodes) CSR matrix of the nodes each row passes, as scikit-learn."""
        from scipy.sparse import csr_matrix

        X = self._X(X)
        lens = np.empty(X.shape[0], dtype=np.int64)
        _ex.path_lengths(X, self._nodes, self._thr, lens)
        indptr = np.zeros(X.shape[0] + 1, dtype=np.int64)
        np.cumsum(lens, out=indptr[1:])
        idx = np.empty(indptr[-1], dtype=np.int64)
        _ex.path_nodes(X, self._nodes, self._thr, indptr, idx)
        return csr_matrix((np.ones(idx.shape[0], dtype=np.int64), idx, indptr),
                          shape=(X.shape[0], self.n_nodes_))

    def _one_or_batch(self, X):
        arr = np.asarray(X) if not hasattr(X, "iloc") else X
        if getattr(arr, "ndim", 2) == 1:
            return self._X(np.asarray(arr, dtype=np.float64).reshape(1, -1)), True
        return self._X(X), False

    def explain(self, X):
        """Eq. 8 attributions I_cf = a_cf x_f / Σ_j |a_cj x_j| in the leaf of each state.

        1-D x → (n_outputs, n_features); 2-D X → (n, n_outputs, n_features).
        Outputs whose denominator is 0 get all-zero attributions.
        """
        if getattr(X, "ndim", None) == 1 and isinstance(X, np.ndarray):
            out = np.empty((self.n_outputs_ if hasattr(self, "n_outputs_") else 0,
                            getattr(self, "n_features_in_", 0)))
            self.predict_explain_one(X, np.empty(out.shape[0]), out)  # skips sklearn's checks
            return out
        X, one = self._one_or_batch(X)
        _, attr, _ = self._explain_rows(X)
        return attr[0] if one else attr

    def predict_explain(self, X, out_action=None, out_attr=None):
        """Batch predict + explain: (actions (n, k), attributions (n, k, d), leaves (n,)).

        Pass preallocated C-contiguous float64 buffers to avoid allocation.
        Actions are always (n, k) here, also for a 1-D fit.
        """
        X = self._X(X)
        return self._explain_rows(X, out_action, out_attr)

    def _explain_rows(self, X, out_y=None, out_attr=None):
        n, k, d = X.shape[0], self.n_outputs_, self.n_features_in_
        if out_y is None:
            out_y = np.empty((n, k))
        if out_attr is None:
            out_attr = np.empty((n, k, d))
        _check_buffer(out_y, (n, k), "out_action")
        _check_buffer(out_attr, (n, k, d), "out_attr")
        leaves = np.empty(n, dtype=np.int64)
        _ex.explain_rows(X, self._nodes, self._thr, self.coef_, self.intercept_,
                         out_y, out_attr, leaves)
        return out_y, out_attr, leaves

    def predict_explain_one(self, x, out_action=None, out_attr=None):
        """Control-loop path: one state → leaf index; fills out_action (k,) and out_attr (k, d).

        x should be a float64 array of shape (n_features,); buffers C-contiguous
        float64.  With given buffers nothing is allocated.  Feature names are
        not checked here (plain arrays only).  Raises ValueError for a wrong
        shape or a non-finite state.
        """
        try:
            nodes = self._nodes
        except AttributeError:
            raise NotFittedError("This LinearModelTree instance is not fitted yet; "
                                 "call fit first.") from None
        d = self.n_features_in_
        if (type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim != 1
                or x.shape[0] != d):
            x = np.asarray(x, dtype=np.float64)
            if x.shape != (d,):
                raise ValueError(f"x must have shape ({d},) (one state of n_features_in_ "
                                 f"features), got {x.shape}")
        k = self.n_outputs_
        if out_action is None:
            out_action = np.empty(k)
        if out_attr is None:
            out_attr = np.empty((k, d))
        if (out_action.shape != (k,) or out_attr.shape != (k, d)
                or out_action.dtype != np.float64 or out_attr.dtype != np.float64):
            raise ValueError(f"out_action must be float64 ({k},) and out_attr float64 ({k}, {d})")
        leaf = _ex.explain_one(x, nodes, self._thr, self.coef_, self.intercept_,
                               out_action, out_attr)
        if leaf < 0:
            raise ValueError("x contains NaN or infinity; a state must be finite")
        return leaf

    # -------------------------------------------------------------- helpers
    def get_depth(self):
        """Maximum depth of a leaf (root = 0)."""
        check_is_fitted(self)
        return int(self.depth_.max())

    def get_n_leaves(self):
        check_is_fitted(self)
        return self.n_leaves_

    def get_depth_range(self):
        """(min, max) leaf depth: how lopsided best-first growth made the tree."""
        check_is_fitted(self)
        dl = self.depth_[self.leaf_node_]
        return int(dl.min()), int(dl.max())

    def get_min_leaf_depth(self):
        return self.get_depth_range()[0]

    def _feature_names(self):
        names = getattr(self, "feature_names_in_", None)
        if names is None:
            return [f"x{f}" for f in range(self.n_features_in_)]
        return [str(s) for s in names]

    def decision_rules(self, x):
        """Rules from root to leaf for one state (1-D x): list of Rule."""
        check_is_fitted(self)
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_features_in_,):
            raise ValueError(f"x must have shape ({self.n_features_in_},), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x contains NaN or infinity; a state must be finite")
        names = self._feature_names()
        rules = []
        node = 0
        while self.children_left_[node] >= 0:
            f = int(self.feature_[node])
            t = float(self.threshold_[node])
            go_left = x[f] <= t
            rules.append(Rule(node, f, names[f], "<=" if go_left else ">", t, float(x[f])))
            node = int(self.children_left_[node] if go_left else self.children_right_[node])
        return rules

    def leaf_equation(self, leaf, precision=4):
        """Eq. 7 of one leaf as text, one line per output, with feature/output names."""
        check_is_fitted(self)
        if not _is_int(leaf) and not isinstance(leaf, np.integer) or not 0 <= leaf < self.n_leaves_:
            raise ValueError(f"leaf must be an integer in [0, {self.n_leaves_}), got {leaf!r}")
        names = self._feature_names()
        lines = []
        for c, out in enumerate(self.output_names_):
            terms = [f"{self.intercept_[leaf, c]:.{precision}g}"]
            for f, nm in enumerate(names):
                a = self.coef_[leaf, c, f]
                if a == 0.0:
                    continue
                sign = "-" if a < 0 else "+"
                terms.append(f"{sign} {abs(a):.{precision}g}*{nm}")
            lines.append(f"{out} = " + " ".join(terms))
        return "\n".join(lines)

    def format_path(self, x, precision=4):
        """Readable explanation of one state: rules, leaf, equations, eq. 8 attributions."""
        rules = self.decision_rules(x)
        x = np.asarray(x, dtype=np.float64)
        leaf = int(self.apply(x.reshape(1, -1))[0])
        lines = [f"{i + 1}. {r}" for i, r in enumerate(rules)]
        lines.append(f"-> leaf {leaf} (node {int(self.leaf_node_[leaf])})")
        lines.append(self.leaf_equation(leaf, precision))
        attr = self.explain(x)
        names = self._feature_names()
        for c, out in enumerate(self.output_names_):
            order = np.argsort(-np.abs(attr[c]))
            parts = [f"{names[f]} {attr[c, f]:+.{min(precision, 3)}f}" for f in order if attr[c, f] != 0]
            lines.append(f"I[{out}]: " + (", ".join(parts) if parts else "(all zero)"))
        return "\n".join(lines)

    def export_text(self, precision=4, equations=True):
        """The whole tree as indented rules; leaves show samples and (optionally) equations."""
        check_is_fitted(self)
        names = self._feature_names()
        out = []

        def walk(node, indent):
            pad = "|   " * indent
            if self.children_left_[node] < 0:
                leaf = int(self.node_leaf_[node])
                out.append(f"{pad}|--- leaf {leaf} (n={int(self.n_node_samples_[node])})")
                if equations:
                    for line in self.leaf_equation(leaf, precision).split("\n"):
                        out.append(f"{pad}|       {line}")
                return
            nm = names[int(self.feature_[node])]
            t = self.threshold_[node]
            out.append(f"{pad}|--- {nm} <= {t:.{precision}g}")
            walk(int(self.children_left_[node]), indent + 1)
            out.append(f"{pad}|--- {nm} >  {t:.{precision}g}")
            walk(int(self.children_right_[node]), indent + 1)

        walk(0, 0)
        return "\n".join(out) + "\n"

    # ------------------------------------------------------------------- io
    def to_dict(self) -> dict:
        """The fitted tree as the JSON object of a tree file (``lmt.io`` describes the schema)."""
        check_is_fitted(self)
        params = self.get_params()
        if not (params["random_state"] is None or isinstance(params["random_state"], numbers.Integral)):
            params["random_state"] = None
        names = getattr(self, "feature_names_in_", None)
        return {
            "format": io.FORMAT,
            "schema_version": io.SCHEMA_VERSION,
            "params": {k: io.plain(v) for k, v in params.items()},
            "n_features_in": int(self.n_features_in_),
            "n_outputs": int(self.n_outputs_),
            "y_1d": bool(self._y_1d),
            "feature_names_in": None if names is None else [str(s) for s in names],
            "output_names": list(self.output_names_),
            "x_mean": self.x_mean_.tolist(),
            "x_scale": self.x_scale_.tolist(),
            "y_offset": self.y_offset_.tolist(),
            "y_scale": self.y_scale_.tolist(),
            "nodes": {
                "children_left": self.children_left_.tolist(),
                "children_right": self.children_right_.tolist(),
                "feature": self.feature_.tolist(),
                "threshold": self.threshold_.tolist(),
                "depth": self.depth_.tolist(),
                "n_node_samples": self.n_node_samples_.tolist(),
                "weighted_n_node_samples": self.weighted_n_node_samples_.tolist(),
                "node_loss": self.node_loss_.tolist(),
                "split_gain": self.split_gain_.tolist(),
            },
            "leaves": {
                "node": self.leaf_node_.tolist(),
                "coef": self.coef_.tolist(),
                "intercept": self.intercept_.tolist(),
            },
        }

    @classmethod
    def from_dict(cls, obj):
        """Rebuild a fitted tree from a tree file's object, trusting nothing (``lmt.io``'s checks);
        raises ``lmt.TreeFileError``."""
        model = cls(**io.parse_params(obj, set(cls().get_params())))
        try:
            model._check_params()
        except ValueError as e:
            raise io.TreeFileError(f"invalid params: {e}") from None
        f = io.parse_fitted(obj, model.max_leaves, model.max_depth)
        model.n_features_in_ = f["n_features_in"]
        if f["feature_names_in"] is not None:
            model.feature_names_in_ = np.asarray(f["feature_names_in"], dtype=object)
        try:
            model._resolve_groups(f["n_features_in"], f["feature_names_in"])
        except ValueError as e:
            raise io.TreeFileError(f"invalid params: {e}") from None
        model.n_outputs_ = f["n_outputs"]
        model._y_1d = f["y_1d"]
        model.output_names_ = f["output_names"]
        model.x_mean_, model.x_scale_ = f["x_mean"], f["x_scale"]
        model.y_offset_, model.y_scale_ = f["y_offset"], f["y_scale"]
        a = f["nodes"]
        model.children_left_, model.children_right_ = a["children_left"], a["children_right"]
        model.feature_, model.threshold_, model.depth_ = a["feature"], a["threshold"], a["depth"]
        model.n_node_samples_ = a["n_node_samples"]
        model.weighted_n_node_samples_ = a["weighted_n_node_samples"]
        model.node_loss_, model.split_gain_ = a["node_loss"], a["split_gain"]
        model.leaf_node_ = f["leaf_node"]
        model.node_leaf_ = np.full(model.children_left_.shape[0], -1, dtype=np.int64)
        model.node_leaf_[model.leaf_node_] = np.arange(model.leaf_node_.shape[0])
        model.coef_, model.intercept_ = f["coef"], f["intercept"]
        model._finish()
        return model

    def save(self, path):
        """Write the fitted tree as JSON (schema versioned, atomic); see lmt.io."""
        io.write(self.to_dict(), path)

    @classmethod
    def load(cls, path):
        """Read a tree written by save; raises lmt.TreeFileError on bad files."""
        return cls.from_dict(io.read(path))


def _check_buffer(buf, shape, name):
    if (not isinstance(buf, np.ndarray) or buf.dtype != np.float64 or buf.shape != shape
            or not buf.flags.c_contiguous or not buf.flags.writeable):
        raise ValueError(f"{name} must be a writeable C-contiguous float64 array of shape "
                         f"{shape}")
