"""Prediction and eq. 8 attributions of a fitted linear model tree.

A leaf's model is eq. 7, y_c = Σ_f a_cf x_f + C_c, and the paper's eq. 8
attribution of feature f to output c is

    I_cf = a_cf x_f / Σ_j |a_cj x_j|,

so Σ_f |I_cf| = 1 and the sign of I_cf is the sign of a_cf x_f (the
direction feature f pulls output c, measured from x_f = 0 — which is why the
docking state is expressed as errors to the berth).  Where the denominator is
zero (every a_cj x_j = 0, e.g. x = 0 or a constant leaf) all I_cf are defined
as 0: no feature pulls that output away from the leaf's constant.

The kernels below walk the flat node arrays; they allocate nothing, so the
single-state path can run inside a control loop with caller-owned buffers.

Node array layout (int64, (n_nodes, 4)): [left child, right child, feature,
leaf index]; a leaf has left == -1 and leaf index >= 0.  Rule: go left iff
x[feature] <= threshold (eq. 4).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True)


@njit(**_JIT)
def _leaf_node(x, nodes, thr):
    node = 0
    while nodes[node, 0] >= 0:
        if x[nodes[node, 2]] <= thr[node]:
            node = nodes[node, 0]
        else:
            node = nodes[node, 1]
    return node


@njit(**_JIT)
def _attribute(x, leaf, coef, intercept, out_y, out_attr):
    """One state's eq. 7 prediction and eq. 8 attributions (leaf given)."""
    k = coef.shape[1]
    d = coef.shape[2]
    for c in range(k):
        y = intercept[leaf, c]
        den = 0.0
        for f in range(d):
            t = coef[leaf, c, f] * x[f]
            out_attr[c, f] = t
            y += t
            den += abs(t)
        out_y[c] = y
        if den > 0.0:
            inv = 1.0 / den
            for f in range(d):
                out_attr[c, f] *= inv
        else:
            for f in range(d):
                out_attr[c, f] = 0.0


@njit(**_JIT)
def apply_rows(X, nodes, thr, out_leaf):
    for i in range(X.shape[0]):
        out_leaf[i] = nodes[_leaf_node(X[i], nodes, thr), 3]


@njit(**_JIT)
def apply_nodes(X, nodes, thr, out_node):
    for i in range(X.shape[0]):
        out_node[i] = _leaf_node(X[i], nodes, thr)


@njit(**_JIT)
def predict_rows(X, nodes, thr, coef, intercept, out):
    k = coef.shape[1]
    d = coef.shape[2]
    for i in range(X.shape[0]):
        leaf = nodes[_leaf_node(X[i], nodes, thr), 3]
        for c in range(k):
            y = intercept[leaf, c]
            for f in range(d):
                y += coef[leaf, c, f] * X[i, f]
            out[i, c] = y


@njit(**_JIT)
def explain_rows(X, nodes, thr, coef, intercept, out_y, out_attr, out_leaf):
    """Batch: predictions (n, k), attributions (n, k, d), leaf ids (n,)."""
    for i in range(X.shape[0]):
        leaf = nodes[_leaf_node(X[i], nodes, thr), 3]
        out_leaf[i] = leaf
        _attribute(X[i], leaf, coef, intercept, out_y[i], out_attr[i])


@njit(**_JIT)
def explain_one(x, nodes, thr, coef, intercept, out_y, out_attr):
    """Single state; returns the leaf index, or -1 if x is not finite."""
    for f in range(x.shape[0]):
        if not np.isfinite(x[f]):
            return -1
    leaf = nodes[_leaf_node(x, nodes, thr), 3]
    _attribute(x, leaf, coef, intercept, out_y, out_attr)
    return leaf


@njit(**_JIT)
def path_lengths(X, nodes, thr, out_len):
    for i in range(X.shape[0]):
        node = 0
        n = 1
        while nodes[node, 0] >= 0:
            if X[i, nodes[node, 2]] <= thr[node]:
                node = nodes[node, 0]
            else:
                node = nodes[node, 1]
            n += 1
        out_len[i] = n


@njit(**_JIT)
def path_nodes(X, nodes, thr, indptr, out_nodes):
    for i in range(X.shape[0]):
        node = 0
        p = indptr[i]
        out_nodes[p] = 0
        while nodes[node, 0] >= 0:
            if X[i, nodes[node, 2]] <= thr[node]:
                node = nodes[node, 0]
            else:
                node = nodes[node, 1]
            p += 1
            out_nodes[p] = node


def attributions(coef_leaf: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Reference (numpy) eq. 8 for one state and one leaf's coef (k, d)."""
    t = coef_leaf * x[None, :]
    den = np.abs(t).sum(axis=1, keepdims=True)
    out = np.zeros_like(t)
    np.divide(t, den, out=out, where=den > 0)
    return out
