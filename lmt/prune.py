"""Pruning a fitted linear model tree: grow a big tree for its structure, then cut it back.

    from lmt import LinearModelTree, prune
    big = LinearModelTree(max_leaves=681, min_samples_leaf=50).fit(X, Y)
    small = prune(big, X, Y, max_leaves=32)     # a LinearModelTree with <= 32 leaves

Weakest-link pruning.  The error of a leaf on the pruning data (X, Y, w) is

    E(leaf) = Σ_i w_i Σ_c ((y_ic - ŷ_ic) / s_c)²

over the rows that reach it, in the tree's own loss units (s_c = ``y_scale_``).
Collapsing an internal node whose two children are leaves replaces them by
one leaf at the node, with a linear model refit on the node's rows; its cost
is  E(node) - E(left) - E(right).  While the tree has more than max_leaves
leaves, the collapsible node of least cost is collapsed (ties: the smaller
training ``split_gain_``, then the smaller node id).

Because the rows that reach a node do not depend on what is pruned below it,
a node's refit, and so its cost, is fixed once both its children are leaves:
the greedy sequence is one pass over a heap.  It is also nested: pruning to L
leaves and then to L' < L gives the tree that pruning straight to L' gives.

The refit is the estimator's own leaf fit (``lmt._grow.fit_leaf``, the rows
grown as a one-leaf tree): the tree's ridge, its global feature scales
(``x_scale_``) for the penalty and its output convention (``y_offset_``,
``y_scale_``), so pruning a tree to one leaf on its own training data gives
the bits of ``LinearModelTree(max_leaves=1)`` fitted there.  Surviving leaves
keep their models; a node that no row of positive weight reaches cannot be
refit, costs 0 to collapse, and takes the model of its child that weighed
more in training.

The result is an ordinary fitted LinearModelTree (predict, apply, explain,
save/load): the surviving nodes renumbered in their original order, params
as the tree's with ``max_leaves`` set to the budget.  Per-node training
statistics (``n_node_samples_``, ``weighted_n_node_samples_``, ``node_loss_``)
are the tree's; a collapsed node's ``split_gain_`` becomes 0.
"""

from __future__ import annotations

import heapq
import numbers

import numpy as np
from sklearn.utils.validation import check_is_fitted

from . import _grow
from . import explain as _ex
from .tree import LinearModelTree

__all__ = ["prune"]


def prune(tree: LinearModelTree, X, Y, max_leaves: int, sample_weight=None) -> LinearModelTree:
    """Prune a fitted tree to at most ``max_leaves`` leaves on (X, Y) (module docstring).

    X (n, n_features_in_), Y (n, n_outputs_) or (n,) for one output, sample_weight
    (n,) >= 0 with a positive sum (default: ones).  Returns a new tree; ``tree``
    is not changed.
    """
    if not isinstance(tree, LinearModelTree):
        raise ValueError(f"tree must be a fitted lmt.LinearModelTree, got {type(tree).__name__}")
    check_is_fitted(tree)
    if (not isinstance(max_leaves, numbers.Integral) or isinstance(max_leaves, bool)
            or max_leaves < 1):
        raise ValueError(f"max_leaves must be an integer >= 1, got {max_leaves!r}")
    X = tree._X(X)
    n, k = X.shape[0], tree.n_outputs_
    try:
        Y = np.asarray(Y, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"Y must be numeric: {e}") from None
    if Y.ndim == 1:
        Y = Y[:, None]
    if Y.shape != (n, k):
        raise ValueError(f"Y must have shape ({n}, {k}) (one row per row of X, one column per "
                         f"output), got {Y.shape}")
    if not np.all(np.isfinite(Y)):
        raise ValueError("Y contains NaN or infinity; targets must be finite")
    w = LinearModelTree._check_weight(sample_weight, n)
    max_leaves = int(max_leaves)
    cl, cr = tree.children_left_, tree.children_right_
    coef = {int(v): tree.coef_[tree.node_leaf_[v]] for v in tree.leaf_node_}
    icpt = {int(v): tree.intercept_[tree.node_leaf_[v]] for v in tree.leaf_node_}
    is_leaf = cl < 0
    if tree.n_leaves_ <= max_leaves:
        return _rebuild(tree, is_leaf, coef, icpt, max_leaves)

    m = tree.n_nodes_
    # Rows of each node as one slice: rows sorted by the depth-first rank of their
    # leaf, and every subtree a contiguous run of leaves in that order.
    first, last = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    rank = np.full(m, -1, dtype=np.int64)
    order, stack, r = [], [0], 0
    while stack:
        v = stack.pop()
        order.append(v)
        if cl[v] < 0:
            rank[v] = r
            r += 1
        else:
            stack.extend((int(cr[v]), int(cl[v])))
    for v in reversed(order):  # children before parents
        if cl[v] < 0:
            first[v] = last[v] = rank[v]
        else:
            first[v], last[v] = first[cl[v]], last[cr[v]]
    leaf_node = np.empty(n, dtype=np.int64)
    _ex.apply_nodes(X, tree._nodes, tree._thr, leaf_node)
    row_rank = rank[leaf_node]
    by_rank = np.argsort(row_rank, kind="stable")
    bounds = np.searchsorted(row_rank[by_rank], np.arange(r + 1))

    def rows_of(v):
        rows = np.sort(by_rank[bounds[first[v]]:bounds[last[v] + 1]])
        return rows[w[rows] > 0]

    s = tree.y_scale_
    P = np.empty((n, k))
    _ex.predict_rows(X, tree._nodes, tree._thr, tree.coef_, tree.intercept_, P)
    row_err = _row_errors(Y, P, w, s)
    err = np.zeros(m)
    err[tree.leaf_node_] = [float(np.add.reduce(row_err[rows_of(v)])) for v in tree.leaf_node_]
    Ys = (Y - tree.y_offset_) / s

    def refit(v):
        rows = rows_of(v)
        if rows.shape[0] == 0:
            c = int(cl[v] if tree.weighted_n_node_samples_[cl[v]]
                    >= tree.weighted_n_node_samples_[cr[v]] else cr[v])
            coef[v], icpt[v] = coef[c], icpt[c]
            return 0.0
        stats, frame, beta = _grow.fit_leaf(X[rows], Ys[rows], w[rows], tree.ridge, tree.x_scale_)
        coef[v], icpt[v] = _grow.leaf_model(stats, frame, beta, s, tree.y_offset_)
        P = _affine(X[rows], coef[v], icpt[v])
        return float(np.add.reduce(_row_errors(Y[rows], P, w[rows], s)))

    parent = np.full(m, -1, dtype=np.int64)
    inner = np.flatnonzero(~is_leaf)
    parent[cl[inner]] = inner
    parent[cr[inner]] = inner
    heap = []

    def push(v):
        err[v] = refit(v)
        heapq.heappush(heap, (err[v] - err[cl[v]] - err[cr[v]], float(tree.split_gain_[v]), v))

    for v in inner:
        if is_leaf[cl[v]] and is_leaf[cr[v]]:
            push(int(v))
    n_leaves = tree.n_leaves_
    while n_leaves > max_leaves:
        _, _, v = heapq.heappop(heap)
        is_leaf[v] = True
        n_leaves -= 1
        p = int(parent[v])
        if p >= 0 and is_leaf[cl[p]] and is_leaf[cr[p]]:
            push(p)
    return _rebuild(tree, is_leaf, coef, icpt, max_leaves)


def _row_errors(Y, P, w, s):
    """w_i Σ_c ((y_ic - p_ic) / s_c)² per row."""
    R = (Y - P) / s
    return w * np.add.reduce(R * R, axis=1)


def _affine(X, coef, icpt):
    """Eq. 7 of one leaf for rows X, in the prediction kernel's order of operations."""
    P = np.repeat(icpt[None, :], X.shape[0], axis=0)
    for f in range(X.shape[1]):
        P += coef[None, :, f] * X[:, f, None]
    return P


def _rebuild(tree, is_leaf, coef, icpt, max_leaves):
    """The tree with the nodes marked leaves collapsed, as a new fitted estimator."""
    cl, cr = tree.children_left_, tree.children_right_
    keep = np.zeros(cl.shape[0], dtype=bool)
    stack = [0]
    while stack:
        v = stack.pop()
        keep[v] = True
        if not is_leaf[v]:
            stack.extend((int(cl[v]), int(cr[v])))
    old = np.flatnonzero(keep)
    new_id = np.full(cl.shape[0], -1, dtype=np.int64)
    new_id[old] = np.arange(old.shape[0])
    leaf = is_leaf[old]

    out = LinearModelTree(**{**tree.get_params(), "max_leaves": max_leaves})
    for name in ("n_features_in_", "feature_names_in_", "n_outputs_", "_y_1d", "output_names_"):
        if hasattr(tree, name):
            v = getattr(tree, name)
            setattr(out, name, v.copy() if hasattr(v, "copy") else v)
    for name in ("x_mean_", "x_scale_", "y_offset_", "y_scale_"):
        setattr(out, name, getattr(tree, name).copy())
    out.children_left_ = np.where(leaf, -1, new_id[np.where(leaf, 0, cl[old])])
    out.children_right_ = np.where(leaf, -1, new_id[np.where(leaf, 0, cr[old])])
    out.feature_ = np.where(leaf, -2, tree.feature_[old]).astype(np.int64)
    out.threshold_ = np.where(leaf, -2.0, tree.threshold_[old]).astype(np.float64)
    out.depth_ = tree.depth_[old].copy()
    out.n_node_samples_ = tree.n_node_samples_[old].copy()
    out.weighted_n_node_samples_ = tree.weighted_n_node_samples_[old].copy()
    out.node_loss_ = tree.node_loss_[old].copy()
    out.split_gain_ = np.where(leaf, 0.0, tree.split_gain_[old])
    leaves = np.flatnonzero(leaf)
    out.leaf_node_ = leaves.astype(np.int64)
    out.node_leaf_ = np.full(old.shape[0], -1, dtype=np.int64)
    out.node_leaf_[leaves] = np.arange(leaves.shape[0])
    out.coef_ = np.array([coef[int(v)] for v in old[leaves]], dtype=np.float64)
    out.intercept_ = np.array([icpt[int(v)] for v in old[leaves]], dtype=np.float64)
    out._finish()
    return out
