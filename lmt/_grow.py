"""Best-first growth of a linear model tree from sufficient statistics.

Paper (Gjærum et al., "Approximating a deep RL docking agent using linear
model trees"), §III: Algorithm 1 (best-first growth up to N leaves, M samples
per leaf), eqs. 3-4 (split by argmin of the children's loss), eq. 5 (jittered
threshold grid) and eq. 6 (jittered choice of the next node).

Why sufficient statistics: the least-squares error of a linear fit depends on
the data only through the weighted moments  W = Σw,  Σw a aᵀ,  Σw a yᵀ  and
Σw |y|²  with a = [1, z] (z = the node's features).  They add over samples,
so one pass bins every sample of a node on every feature's threshold grid,
and prefix/suffix sums over the bins give the exact moments of the left and
right child of every candidate threshold.  Each candidate then costs one
d×d Cholesky solve, whatever the number of samples: no refit per candidate.
The per-node grids of eq. 5 do not line up between a parent and its
children, so the parent-minus-sibling trick of fixed-bin trees cannot be
used for histograms; a child's moments (for its leaf model, if it is never
searched) and its loss come from the parent's prefix/suffix sums instead.
The right child's moments are suffix sums, not parent minus left, so a small
right child keeps its digits.

Numerics: features are mapped per node to z = (x - centre) / half_range, so
z ∈ [-1, 1], and outputs are centred at the node's weighted mean, before
float64 moments are formed.  The Cholesky factorisation drops (sets β_j = 0
for) a column whose pivot falls below PIVOT_RTOL of its diagonal, i.e. a
feature constant in the node or a linear combination of earlier ones; the
fitted values do not change, and ridge = 0 stays usable.

Layout of one stats vector (q = d + 1, ay = [1, z_1..z_d, y_1..y_k]): for
r = 0..q-1 a segment of the q + k - r products w·a_r·ay_c, c = r..q+k-1,
starting at off[r] (the upper triangle of Σw a aᵀ and the row Σw a_r yᵀ side
by side, so each segment is one contiguous run), then w Σ_c y_c² at PL - 1;
zero padding to P, a multiple of 8, for whole SIMD vectors.  So entry 0 is
the weight W, entries 1..d are Σ w z, entries q..q+k-1 are Σ w y.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: A split "improves the loss" (Algorithm 1) only if its gain exceeds this
#: fraction of the node's total sum of squares about its mean: a floor for
#: float64 rounding in the moment sums, so that an exactly linear node is not
#: split on noise.
GAIN_RTOL = 1e-10
#: Cholesky pivots below this fraction of their diagonal are treated as zero.
PIVOT_RTOL = 1e-11

# No fastmath at all: no reassociation, and no fused multiply-adds either, since a
# CPU without FMA would round a*b+c twice where one with FMA rounds it once. Every
# sum then has one order and one rounding per operation, and a fit gives the same
# bits on every x86-64 CPU (about 6 % slower than with FMAs).
_JIT = dict(cache=True, nogil=True)


def wsum(w, A):
    """Σ_i w_i A_i over the rows of A (n,) or (n, m), in row order.

    Not ``w @ A``: BLAS picks its kernel, and with it the order of the sum, by CPU
    (AVX2, AVX-512), so the same data would give a fit that differs in the last bits from
    one machine to another. An elementwise product reduced over axis 0 adds the rows one
    after another on every CPU."""
    w = np.asarray(w, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    return np.add.reduce(w * A if A.ndim == 1 else w[:, None] * A, axis=0)


def stats_layout(d: int, k: int):
    """(off, PL, P): segment offsets (q,), logical length, padded length."""
    q = d + 1
    off = np.zeros(q, dtype=np.int64)
    for r in range(1, q):
        off[r] = off[r - 1] + q + k - (r - 1)
    pl = int(off[-1] + k + 1 + 1)
    return off, pl, (pl + 7) // 8 * 8


# ----------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------


@njit(**_JIT)
def _rows_to_vectors(D, s, e, t0, d, k, off, pl, cx, gx, yc, thr, lo, inv_step, feats, V,
                     bins, ay):
    """Stats vectors of rows s..e-1 into V[t0..] and their bins into bins[:, t0..].

    A zero-weight row gives a zero vector (every entry carries the factor w).
    """
    q = d + 1
    nfeat = feats.shape[0]
    top = thr.shape[1] - 1  # index N of the last threshold
    for i in range(s, e):
        t = t0 + i - s
        w = D[i, d + k]
        ay[0] = 1.0
        for f in range(d):
            ay[f + 1] = (D[i, f] - cx[f]) * gx[f]
        ss = 0.0
        for c in range(k):
            y = D[i, d + c] - yc[c]
            ay[q + c] = y
            ss += y * y
        for r in range(q):
            war = w * ay[r]
            o = off[r] - r
            for c in range(r, q + k):
                V[t, o + c] = war * ay[c]
        V[t, pl - 1] = w * ss
        for j in range(nfeat):
            f = feats[j]
            x = D[i, f]
            u = (x - lo[f]) * inv_step[f] + 0.5
            if u < 0.0:
                u = 0.0
            if u > top:
                u = top
            b = int(u)
            # |jitter| < 0.5 keeps t_b in its own half-cell, so at most one step
            # is needed; the loops also make rounding at cell edges harmless.
            while b > 0 and x <= thr[f, b - 1]:
                b -= 1
            while b <= top and x > thr[f, b]:
                b += 1
            bins[j, t] = b


@njit(**_JIT)
def _scatter(hist, j, V, bins, m):
    """Add the first m stats vectors of V to feature j's bins, in row order."""
    P = V.shape[1]
    for t in range(m):
        b = bins[j, t]
        for p in range(P):
            hist[j, b, p] += V[t, p]


@njit(**_JIT)
def _prepare(hist, total, nfeat):
    for j in range(nfeat):
        for b in range(hist.shape[1]):
            for p in range(hist.shape[2]):
                hist[j, b, p] = 0.0
    for p in range(total.shape[0]):
        total[p] = 0.0


@njit(**_JIT)
def _finish(hist, total, nfeat):
    if nfeat > 0:
        for b in range(hist.shape[1]):
            for p in range(total.shape[0]):
                total[p] += hist[0, b, p]


_BLOCK = 1024  # rows per block: a block's stats vectors (~0.9 MB) stay in L2


@njit(**_JIT)
def accumulate(D, start, stop, d, k, off, pl, cx, gx, yc, thr, lo, inv_step, feats, hist,
               total, V, bins, ay):
    """Moments of rows [start, stop) of D, per (feature, bin) into hist and in total.

    D      (n, d + k + 1) rows [x | scaled y | w], float64.
    thr    (d, N + 1) thresholds t_0..t_N of eq. 5 per feature; bin b holds
           t_{b-1} < x <= t_b (t_{-1} = -inf, t_{N+1} = +inf), so threshold n
           puts bins 0..n on the left (eq. 4: x_f <= t_n).
    feats  features to histogram (hist row j is feature feats[j]); may be empty.
    hist   (>= len(feats), N + 2, P) and total (P,) are overwritten.
    V (_BLOCK, P), bins (d, _BLOCK), ay (d + 1 + k,): work arrays.

    Rows go in blocks: a block's stats vectors are formed first, then added
    feature by feature (one feature's bins stay in L1 cache), every bin
    summing its rows in row order.
    """
    nfeat = feats.shape[0]
    P = total.shape[0]
    _prepare(hist, total, nfeat)
    for s in range(start, stop, _BLOCK):
        e = min(s + _BLOCK, stop)
        m = e - s
        _rows_to_vectors(D, s, e, 0, d, k, off, pl, cx, gx, yc, thr, lo, inv_step, feats, V,
                         bins, ay)
        if nfeat == 0:
            for t in range(m):
                for p in range(P):
                    total[p] += V[t, p]
        for j in range(nfeat):
            _scatter(hist, j, V, bins, m)
    _finish(hist, total, nfeat)


@njit(**_JIT)
def ridge_solve(s, d, k, off, pl, ridge, A, L, u, beta):
    """Ridge least squares of one stats vector s (node-local coordinates).

    Minimises Σ w (y - b - zβ)² + W Σ_f ridge_f β_f², intercept b free, and
    returns (sse, sst): the residual sum of squares of that fit (penalty not
    included) and the total sum of squares about the mean.  beta (d, k) gets
    the slopes.  ridge_f already carries the conversion from the globally
    standardised units the penalty is defined in.
    """
    W = s[0]
    q = d + 1
    if W <= 0.0:
        for i in range(d):
            for c in range(k):
                beta[i, c] = 0.0
        return 0.0, 0.0
    invW = 1.0 / W
    cc = s[pl - 1]
    for c in range(k):
        cc -= s[q + c] * s[q + c] * invW
    sst = cc
    # centred Gram matrix (upper triangle) and cross moments
    for i in range(d):
        r = i + 1
        o = off[r] - r
        mi = s[r] * invW
        for j in range(i, d):
            A[i, j] = s[o + j + 1] - mi * s[j + 1]
        A[i, i] += ridge[i] * W
        for c in range(k):
            u[i, c] = s[o + q + c] - mi * s[q + c]
    # Cholesky A = L Lᵀ, column by column, dropping dependent columns
    for j in range(d):
        dg = A[j, j]
        for m in range(j):
            dg -= L[j, m] * L[j, m]
        if not dg > PIVOT_RTOL * A[j, j]:
            L[j, j] = 0.0
            for i in range(j + 1, d):
                L[i, j] = 0.0
            continue
        ljj = np.sqrt(dg)
        L[j, j] = ljj
        inv = 1.0 / ljj
        for i in range(j + 1, d):
            acc = A[j, i]
            for m in range(j):
                acc -= L[i, m] * L[j, m]
            L[i, j] = acc * inv
    # forward solve L v = b (in place in u); J = cc - Σ |v|²
    for c in range(k):
        for i in range(d):
            if L[i, i] == 0.0:
                u[i, c] = 0.0
                continue
            acc = u[i, c]
            for m in range(i):
                acc -= L[i, m] * u[m, c]
            acc /= L[i, i]
            u[i, c] = acc
            cc -= acc * acc
    # back solve Lᵀ β = v; the residual SSE excludes the ridge penalty
    for c in range(k):
        for i in range(d - 1, -1, -1):
            if L[i, i] == 0.0:
                beta[i, c] = 0.0
                continue
            acc = u[i, c]
            for m in range(i + 1, d):
                acc -= L[m, i] * beta[m, c]
            acc /= L[i, i]
            beta[i, c] = acc
            cc -= ridge[i] * W * acc * acc
    sse = cc if cc > 0.0 else 0.0
    if sst < 0.0:
        sst = 0.0
    return sse, sst


@njit(**_JIT)
def ridge_sse_batch(ST, m, d, k, off, pl, ridge, out):
    """ridge_solve's SSE for m stats vectors at once (columns of ST, (P, >= m)).

    Structure of arrays with the problem index innermost, so each step of the
    Cholesky factorisation and of both triangular solves runs as SIMD over
    problems; a dropped pivot gets a zero inverse instead of a branch.
    """
    q = d + 1
    A = np.empty((d, d, m))
    L = np.empty((d, d, m))
    inv = np.empty((d, m))
    U = np.empty((d, k, m))
    Bt = np.empty((d, k, m))
    W = np.empty(m)
    iW = np.empty(m)
    J = np.empty(m)
    acc = np.empty(m)
    for c in range(m):
        W[c] = ST[0, c]
        iW[c] = 1.0 / W[c] if W[c] > 0.0 else 0.0
        J[c] = ST[pl - 1, c]
    for kk in range(k):
        for c in range(m):
            J[c] -= ST[q + kk, c] * ST[q + kk, c] * iW[c]
    for i in range(d):
        r = i + 1
        o = off[r] - r
        for j in range(i, d):
            for c in range(m):
                A[i, j, c] = ST[o + j + 1, c] - ST[r, c] * ST[j + 1, c] * iW[c]
        for c in range(m):
            A[i, i, c] += ridge[i] * W[c]
        for kk in range(k):
            for c in range(m):
                U[i, kk, c] = ST[o + q + kk, c] - ST[r, c] * ST[q + kk, c] * iW[c]
    for j in range(d):
        for c in range(m):
            acc[c] = A[j, j, c]
        for mm in range(j):
            for c in range(m):
                acc[c] -= L[j, mm, c] * L[j, mm, c]
        for c in range(m):
            ok = acc[c] > PIVOT_RTOL * A[j, j, c]
            l = np.sqrt(acc[c]) if ok else 0.0
            L[j, j, c] = l
            inv[j, c] = 1.0 / l if ok else 0.0
        for i in range(j + 1, d):
            for c in range(m):
                acc[c] = A[j, i, c]
            for mm in range(j):
                for c in range(m):
                    acc[c] -= L[i, mm, c] * L[j, mm, c]
            for c in range(m):
                L[i, j, c] = acc[c] * inv[j, c]
    for kk in range(k):
        for i in range(d):
            for c in range(m):
                acc[c] = U[i, kk, c]
            for mm in range(i):
                for c in range(m):
                    acc[c] -= L[i, mm, c] * U[mm, kk, c]
            for c in range(m):
                t = acc[c] * inv[i, c]
                U[i, kk, c] = t
                J[c] -= t * t
    for kk in range(k):
        for i in range(d - 1, -1, -1):
            for c in range(m):
                acc[c] = U[i, kk, c]
            for mm in range(i + 1, d):
                for c in range(m):
                    acc[c] -= L[mm, i, c] * Bt[mm, kk, c]
            for c in range(m):
                t = acc[c] * inv[i, c]
                Bt[i, kk, c] = t
                J[c] -= ridge[i] * W[c] * t * t
    for c in range(m):
        out[c] = J[c] if J[c] > 0.0 else 0.0


@njit(**_JIT)
def search(hist, total, nfeat, d, k, off, pl, ridge, min_weight, loss_table, suffix, prefix):
    """Exact children's loss for every candidate (feature feats[j], threshold n).

    loss_table[j, n] = SSE(left) + SSE(right), +inf where a child would weigh
    less than min_weight (the paper's M).  Returns (j, n, loss, sse_left,
    sse_right) of the first minimum in (j, n) order; j = -1 when no candidate
    is valid.  Consecutive thresholds with an empty bin between them give the
    same partition and share the earlier threshold's loss (no second solve).
    suffix, prefix: (N + 2, P) work arrays.
    """
    nb = hist.shape[1]
    nthr = nb - 1
    P = total.shape[0]
    best = np.inf
    bj = -1
    bn = -1
    bl = 0.0
    br = 0.0
    ST = np.empty((P, 2 * nthr))
    sse = np.empty(2 * nthr)
    cand = np.empty(nthr, dtype=np.int64)
    for j in range(nfeat):
        for p in range(P):
            suffix[nb - 1, p] = hist[j, nb - 1, p]
            prefix[0, p] = hist[j, 0, p]
        for b in range(nb - 2, -1, -1):
            for p in range(P):
                suffix[b, p] = suffix[b + 1, p] + hist[j, b, p]
        for b in range(1, nb):
            for p in range(P):
                prefix[b, p] = prefix[b - 1, p] + hist[j, b, p]
        m = 0
        for n in range(nthr):
            loss_table[j, n] = np.inf
            if prefix[n, 0] < min_weight or suffix[n + 1, 0] < min_weight:
                continue
            if m > 0 and hist[j, n, 0] == 0.0:
                continue  # same partition as threshold n - 1
            cand[m] = n
            m += 1
        if m == 0:
            continue
        for p in range(pl):
            for c in range(m):
                ST[p, c] = prefix[cand[c], p]
                ST[p, m + c] = suffix[cand[c] + 1, p]
        ridge_sse_batch(ST, 2 * m, d, k, off, pl, ridge, sse)
        c = 0
        for n in range(cand[0], nthr):
            if c + 1 < m and cand[c + 1] == n:
                c += 1
            if prefix[n, 0] < min_weight or suffix[n + 1, 0] < min_weight:
                continue
            loss = sse[c] + sse[m + c]
            loss_table[j, n] = loss
            if cand[c] == n and loss < best:
                best = loss
                bj = j
                bn = n
                bl = sse[c]
                br = sse[m + c]
    return bj, bn, best, bl, br


@njit(**_JIT)
def partition(D, start, stop, f, t, d, k, lo_l, hi_l, lo_r, hi_r, ysum_l, ysum_r):
    """Reorder rows [start, stop) so rows with x_f <= t come first (eq. 4).

    Fills each child's per-feature min/max (for its eq. 5 grid) and Σ w y
    (for its output centre).  Returns (mid, W_left, W_right).
    """
    C = D.shape[1]
    i = start
    j = stop - 1
    while True:
        while i <= j and D[i, f] <= t:
            i += 1
        while i <= j and D[j, f] > t:
            j -= 1
        if i >= j:
            break
        for c in range(C):
            tmp = D[i, c]
            D[i, c] = D[j, c]
            D[j, c] = tmp
        i += 1
        j -= 1
    mid = i
    wl = _child_summary(D, start, mid, d, k, lo_l, hi_l, ysum_l)
    wr = _child_summary(D, mid, stop, d, k, lo_r, hi_r, ysum_r)
    return mid, wl, wr


@njit(**_JIT)
def _child_summary(D, start, stop, d, k, lo, hi, ysum):
    for f in range(d):
        lo[f] = np.inf
        hi[f] = -np.inf
    for c in range(k):
        ysum[c] = 0.0
    W = 0.0
    for i in range(start, stop):
        w = D[i, d + k]
        if w == 0.0:
            continue
        W += w
        for f in range(d):
            x = D[i, f]
            if x < lo[f]:
                lo[f] = x
            if x > hi[f]:
                hi[f] = x
        for c in range(k):
            ysum[c] += w * D[i, d + c]
    return W


# ----------------------------------------------------------------------------
# driver
# ----------------------------------------------------------------------------


class GrownTree:
    """Flat arrays of a grown tree, in node creation order (root = 0).

    Per node also its moments ``stats`` (P,) and the frame (cx, gx, yc) they
    are expressed in, from which the leaf models are solved.
    """

    def __init__(self, d, k):
        self.d = d
        self.k = k
        self.left: list[int] = []
        self.right: list[int] = []
        self.feature: list[int] = []
        self.threshold: list[float] = []
        self.depth: list[int] = []
        self.n_rows: list[int] = []
        self.weight: list[float] = []
        self.loss: list[float] = []
        self.gain: list[float] = []
        self.stats: list[np.ndarray] = []
        self.frames: list[tuple] = []
        self.n_searched = 0


class Grower:
    """Algorithm 1 on prepared data.

    Parameters are already validated.  D holds the rows [x | y_scaled | w]
    with positive weights only; x_scale is the global (weighted) std of each
    feature, used to state the ridge penalty in standardised units.
    Random draws, in order: when a node is created and may split, the eq. 5
    jitter of each splittable feature (N + 1 values, feature order); before
    each split, one eq. 6 jitter per candidate leaf (node order).
    """

    def __init__(self, D, d, k, *, max_leaves, min_weight, max_depth, n_thresholds,
                 threshold_jitter, node_jitter, ridge, x_scale, group_feats, group_ends,
                 group_of, rng):
        self.D = D
        self.d = d
        self.k = k
        self.max_leaves = max_leaves
        self.min_weight = float(min_weight)
        self.max_depth = max_depth
        self.N = n_thresholds
        self.tj = threshold_jitter
        self.nj = node_jitter
        self.ridge = float(ridge)
        self.x_scale = x_scale
        self.group_feats = group_feats  # features of each group (int arrays)
        self.group_ends = group_ends  # group g covers depths [ends[g-1], ends[g])
        self.group_of = group_of  # (d,) int, -1 = never split on
        self.rng = rng
        self.off, self.pl, self.P = stats_layout(d, k)
        nb = n_thresholds + 2
        self.hist = np.zeros((d, nb, self.P))
        self.V = np.zeros((_BLOCK, self.P))
        self.bins = np.zeros((d, _BLOCK), dtype=np.int64)
        self.ay = np.zeros(d + 1 + k)
        self.total = np.zeros(self.P)
        self.suffix = np.zeros((nb, self.P))
        self.prefix = np.zeros((nb, self.P))
        self.loss_table = np.full((d, n_thresholds + 1), np.inf)
        self.A = np.zeros((d, d))
        self.L = np.zeros((d, d))
        self.u = np.zeros((d, k))
        self.beta = np.zeros((d, k))
        self.thr = np.zeros((d, n_thresholds + 1))
        self.grid = np.arange(n_thresholds + 1, dtype=np.float64)

    # -- one node -------------------------------------------------------------
    def _ridge(self, gx):
        # penalty λ W Σ β_std² with β_std = β_local * x_scale * gx
        return np.minimum(self.ridge * (self.x_scale * gx) ** 2, 1e300)

    def frame(self, lo, hi, yc):
        """Node-local coordinates z = (x - cx) * gx, outputs centred at yc."""
        cx = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
        gx = np.ones(self.d)
        pos = half > 0.0
        gx[pos] = 1.0 / half[pos]
        return cx, gx, yc

    def thresholds(self, lo, hi, feats):
        """Eq. 5: t_n = min + (n + r_n)(max - min)/N, r_n ~ U(-r, r), per feature."""
        thr = self.thr
        if feats.shape[0] == 0:
            return thr
        step = (hi[feats] - lo[feats]) / self.N
        grid = np.broadcast_to(self.grid, (feats.shape[0], self.N + 1))
        if self.tj > 0.0:
            grid = grid + self.rng.uniform(-self.tj, self.tj, size=grid.shape)
        thr[feats] = lo[feats, None] + grid * step[:, None]
        return thr

    def evaluate(self, start, stop, lo, hi, yc, feats, thr):
        """Moments, own fit and best split of rows [start, stop) of D.

        Returns (sse, sst, j, n, children_loss, sse_left, sse_right, frame);
        j = -1 when no candidate is valid.  Leaves the node's moments in
        self.total and its per-bin moments in self.hist.
        """
        frame = self.frame(lo, hi, yc)
        cx, gx, _ = frame
        ridge = self._ridge(gx)
        span = hi - lo
        inv_step = np.zeros(self.d)
        inv_step[span > 0] = self.N / span[span > 0]
        accumulate(self.D, start, stop, self.d, self.k, self.off, self.pl, cx, gx, yc, thr, lo,
                   inv_step, feats, self.hist, self.total, self.V, self.bins, self.ay)
        j = n = -1
        child = sl = sr = np.inf
        if feats.shape[0] > 0:
            j, n, child, sl, sr = search(self.hist, self.total, feats.shape[0], self.d,
                                         self.k, self.off, self.pl, ridge, self.min_weight,
                                         self.loss_table, self.suffix, self.prefix)
        sse, sst = ridge_solve(self.total, self.d, self.k, self.off, self.pl, ridge, self.A,
                               self.L, self.u, self.beta)
        return sse, sst, j, n, child, sl, sr, frame

    def solve_leaf(self, stats, frame):
        """Slopes (d, k) of a node's fit, in its frame's units."""
        ridge = self._ridge(frame[1])
        ridge_solve(stats, self.d, self.k, self.off, self.pl, ridge, self.A, self.L, self.u,
                    self.beta)
        return self.beta.copy()

    # -- Algorithm 1 ----------------------------------------------------------
    def grow(self) -> GrownTree:
        d, k = self.d, self.k
        D = self.D
        t = GrownTree(d, k)
        n = D.shape[0]
        w = D[:, d + k]
        W = float(w.sum())
        rows, group_of_node, bounds = [], [], []
        split = []  # None or (f, threshold, gain, sse_l, sse_r, stats_l, stats_r, frame)

        def add_node(start, stop, depth, group, lo_, hi_, yc_, wsum, search_it, loss, stats,
                     frame):
            """Append a node; search its best split now (Algorithm 1) if it may split.

            group: the earliest feature group the node may use (its parent's).
            """
            nid = len(t.left)
            t.left.append(-1)
            t.right.append(-1)
            t.feature.append(-2)
            t.threshold.append(-2.0)
            t.depth.append(depth)
            t.n_rows.append(stop - start)
            t.weight.append(wsum)
            t.gain.append(0.0)
            t.loss.append(loss)
            t.stats.append(stats)
            t.frames.append(frame)
            rows.append((start, stop))
            split.append(None)
            may_split = (search_it and wsum >= 2.0 * self.min_weight
                         and (self.max_depth is None or depth < self.max_depth))
            g = group
            while g < len(self.group_ends) and depth >= self.group_ends[g]:
                g += 1
            searched = False
            while may_split and g < len(self.group_feats):
                allowed = self.group_feats[g]
                feats = allowed[hi_[allowed] > lo_[allowed]]
                g += 1
                if feats.shape[0] == 0:
                    continue
                thr = self.thresholds(lo_, hi_, feats)
                sse, sst, j, tn, child, sl, sr, fr = self.evaluate(start, stop, lo_, hi_, yc_,
                                                                   feats, thr)
                if not searched:
                    t.loss[nid] = sse
                    t.stats[nid] = self.total.copy()
                    t.frames[nid] = fr
                    t.n_searched += 1
                    searched = True
                if j >= 0 and sse - child > GAIN_RTOL * sst:
                    f = int(feats[j])
                    left = self.hist[j, :tn + 1].sum(axis=0)
                    right = self.hist[j, tn + 1:].sum(axis=0)
                    split[nid] = (f, float(thr[f, tn]), float(sse - child), sl, sr, left,
                                  right, fr)
                    break
            if stats is None and not searched:
                # the root when it cannot split: one pass for its moments; other
                # nodes got theirs from the parent's prefix/suffix sums
                sse, _, _, _, _, _, _, fr = self.evaluate(start, stop, lo_, hi_, yc_,
                                                          np.zeros(0, dtype=np.int64), self.thr)
                t.loss[nid] = sse
                t.stats[nid] = self.total.copy()
                t.frames[nid] = fr
            return nid

        lo = D[:, :d].min(axis=0)
        hi = D[:, :d].max(axis=0)
        yc = wsum(w, D[:, d:d + k]) / W
        add_node(0, n, 0, 0, lo, hi, yc, W, self.max_leaves > 1, np.inf, None, None)
        candidates = [0] if split[0] is not None else []
        n_leaves = 1
        while n_leaves < self.max_leaves and candidates:
            gains = np.array([split[c][2] for c in candidates])
            if self.nj > 0.0:
                # eq. 6, with the gain (see the LinearModelTree docstring)
                gains = gains * (1.0 + self.rng.uniform(-self.nj, self.nj, size=gains.shape[0]))
            pick = candidates.pop(int(np.argmax(gains)))
            f, thr_, gain, sl, sr, st_l, st_r, frame = split[pick]
            lo_l, hi_l, lo_r, hi_r = (np.empty(d) for _ in range(4))
            ys_l, ys_r = np.empty(k), np.empty(k)
            start, stop = rows[pick]
            mid, wl, wr = partition(D, start, stop, f, thr_, d, k, lo_l, hi_l, lo_r, hi_r,
                                    ys_l, ys_r)
            n_leaves += 1
            more = n_leaves < self.max_leaves
            group = int(self.group_of[f])
            depth = t.depth[pick] + 1
            left = add_node(start, mid, depth, group, lo_l, hi_l, ys_l / wl, wl, more, sl,
                            st_l, frame)
            right = add_node(mid, stop, depth, group, lo_r, hi_r, ys_r / wr, wr, more, sr,
                             st_r, frame)
            t.left[pick] = left
            t.right[pick] = right
            t.feature[pick] = f
            t.threshold[pick] = thr_
            t.gain[pick] = gain
            split[pick] = None
            for c in (left, right):
                if split[c] is not None:
                    candidates.append(c)
        return t


def leaf_model(stats, frame, beta, y_scale, y_off):
    """Eq. 7 of one node in original units: (coef (k, d), intercept (k,)).

    stats: the node's moments in its frame (cx, gx, yc); beta (d, k): the slopes
    ridge_solve gives for them (node-local z, scaled outputs); y_scale, y_off: the
    tree's s_c and output means.
    """
    cx, gx, yc = frame
    d, k = beta.shape
    q = d + 1
    W = stats[0]
    mz = stats[1:d + 1] / W
    my = stats[q:q + k] / W
    b_local = my - wsum(mz, beta)  # not BLAS: the same bits on every CPU
    slope = beta * gx[:, None]  # per unit of x, scaled y
    coef = (slope * y_scale[None, :]).T
    icpt = (b_local + yc - wsum(cx, slope)) * y_scale + y_off
    return coef, icpt


def fit_leaf(X, Ys, w, ridge, x_scale):
    """A node's own leaf fit, exactly as growth makes it: its rows grown as a one-leaf tree.

    X (n, d) features, Ys (n, k) outputs already scaled, (y - y_offset) / y_scale,
    w (n,) weights (rows with w <= 0 are left out; their sum must be positive);
    ridge and x_scale (the global feature std) as LinearModelTree's.  Returns
    (stats, frame, beta) for ``leaf_model``.
    """
    keep = w > 0
    d, k = X.shape[1], Ys.shape[1]
    D = np.empty((int(keep.sum()), d + k + 1))
    D[:, :d] = X[keep]
    D[:, d:d + k] = Ys[keep]
    D[:, d + k] = w[keep]
    g = Grower(D, d, k, max_leaves=1, min_weight=1.0, max_depth=None, n_thresholds=1,
               threshold_jitter=0.0, node_jitter=0.0, ridge=float(ridge),
               x_scale=np.asarray(x_scale, dtype=np.float64), group_feats=[np.arange(d)],
               group_ends=[np.inf], group_of=np.zeros(d, dtype=np.int64), rng=None)
    t = g.grow()
    return t.stats[0], t.frames[0], g.solve_leaf(t.stats[0], t.frames[0])


def split_table(D, d, k, lo, hi, thr, ridge, x_scale, min_weight):
    """Loss of every candidate split of one node (for tests and diagnostics).

    Returns (loss_table (d, N + 1), node_sse) in scaled output units for the
    rows of D taken as one node with the given per-feature bounds and
    thresholds (+inf where a child would weigh less than min_weight).
    """
    N = thr.shape[1] - 1
    g = Grower(D, d, k, max_leaves=2, min_weight=min_weight, max_depth=None,
               n_thresholds=N, threshold_jitter=0.0, node_jitter=0.0, ridge=ridge,
               x_scale=x_scale, group_feats=[np.arange(d)], group_ends=[np.inf],
               group_of=np.zeros(d, dtype=np.int64), rng=None)
    w = D[:, d + k]
    yc = wsum(w, D[:, d:d + k]) / w.sum()
    feats = np.arange(d, dtype=np.int64)[hi > lo]
    full = np.ascontiguousarray(thr, dtype=np.float64)
    sse = g.evaluate(0, D.shape[0], lo, hi, yc, feats, full)[0]
    table = np.full((d, N + 1), np.inf)
    table[feats] = g.loss_table[: feats.shape[0]]
    return table, sse
