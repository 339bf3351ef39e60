"""lmt.prune: weakest-link pruning against brute force.

The references never use the estimator's kernels: rows are routed by walking the
node arrays in Python, and a collapsed node's model is refit by weighted ridge
least squares (numpy lstsq) with the estimator's documented convention, penalty
ridge · W · |β|² on the globally standardised slopes, outputs in (y - y_offset_)
/ y_scale_ units.
"""

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

import lmt
from lmt import LinearModelTree, prune
from lmt.explain import attributions


def route(arrays, x):
    cl, cr, feat, thr, is_leaf = arrays
    v = 0
    while not is_leaf[v]:
        v = cl[v] if x[feat[v]] <= thr[v] else cr[v]
    return v


def arrays_of(tree, collapsed=()):
    is_leaf = tree.children_left_ < 0
    is_leaf[list(collapsed)] = True
    return tree.children_left_, tree.children_right_, tree.feature_, tree.threshold_, is_leaf


def ridge_refit(tree, X, Y, w):
    """(coef (k, d), intercept (k,)) of the weighted ridge fit of these rows, original units."""
    Z = (X - tree.x_mean_) / tree.x_scale_
    Ys = (Y - tree.y_offset_) / tree.y_scale_
    W = w.sum()
    A = np.hstack([np.ones((len(X), 1)), Z])
    G = A.T @ (A * w[:, None])
    G[1:, 1:] += tree.ridge * W * np.eye(X.shape[1])
    sol = np.linalg.lstsq(G, A.T @ (Ys * w[:, None]), rcond=None)[0]  # (d + 1, k)
    b, beta = sol[0], sol[1:]
    coef = (beta / tree.x_scale_[:, None] * tree.y_scale_[None, :]).T
    icpt = (b - (tree.x_mean_ / tree.x_scale_) @ beta) * tree.y_scale_ + tree.y_offset_
    return coef, icpt


def leaf_value(tree, models, v, x):
    """Eq. 7 at node v: a collapsed node's refit (models: node -> (coef, icpt)) or the tree's leaf."""
    coef, icpt = models[v] if v in models else (tree.coef_[tree.node_leaf_[v]],
                                                tree.intercept_[tree.node_leaf_[v]])
    return coef @ x + icpt


def total_error(tree, X, Y, w, collapsed, models):
    """Σ w Σ_c ((y - ŷ)/s_c)² with the given nodes collapsed."""
    arr = arrays_of(tree, collapsed)
    return sum(wi * np.sum(((y - leaf_value(tree, models, route(arr, x), x)) / tree.y_scale_) ** 2)
               for x, y, wi in zip(X, Y, w))


def reaches(tree, X, v):
    """Rows whose root-to-leaf path in the full tree passes node v."""
    return np.asarray(tree.decision_path(X)[:, v].todense()).ravel() > 0


def brute_greedy(tree, X, Y, w):
    """Collapse order by evaluating the whole tree's error for every collapsible node."""
    collapsed, models, steps = set(), {}, []
    while True:
        eff = arrays_of(tree, collapsed)[4]
        alive = np.zeros(tree.n_nodes_, dtype=bool)
        stack = [0]
        while stack:
            v = stack.pop()
            alive[v] = True
            if not eff[v]:
                stack += [tree.children_left_[v], tree.children_right_[v]]
        cands = [v for v in range(tree.n_nodes_) if alive[v] and not eff[v]
                 and eff[tree.children_left_[v]] and eff[tree.children_right_[v]]]
        if not cands:
            return steps
        scores = {}
        for v in cands:
            rows = reaches(tree, X, v) & (w > 0)
            m = {**models, v: ridge_refit(tree, X[rows], Y[rows], w[rows])}
            scores[v] = (total_error(tree, X, Y, w, collapsed | {v}, m), m)
        order = sorted(cands, key=lambda v: scores[v][0])
        if len(order) > 1:  # the choice must be clear of rounding for the comparison to mean much
            gap = scores[order[1]][0] - scores[order[0]][0]
            assert gap > 1e-6 * scores[order[0]][0], "test data gives a near tie"
        best = order[0]
        collapsed.add(best)
        models = scores[best][1]
        steps.append((set(collapsed), dict(models), scores[best][0]))


def kept_internal(tree, collapsed):
    """(feature, threshold) of the internal nodes that survive, in node order."""
    eff = arrays_of(tree, collapsed)[4]
    alive = np.zeros(tree.n_nodes_, dtype=bool)
    stack = [0]
    while stack:
        v = stack.pop()
        alive[v] = True
        if not eff[v]:
            stack += [tree.children_left_[v], tree.children_right_[v]]
    return [(int(tree.feature_[v]), float(tree.threshold_[v]))
            for v in range(tree.n_nodes_) if alive[v] and not eff[v]]


def internal_of(tree):
    return [(int(f), float(t)) for f, t, c in zip(tree.feature_, tree.threshold_,
                                                   tree.children_left_) if c >= 0]


def toy(seed, n=600):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    Y = np.column_stack([np.abs(X[:, 0]) + 2 * (X[:, 1] > 0.3) * X[:, 2],
                         30 * np.sin(2 * X[:, 1]) + X[:, 0] * (X[:, 2] > 0)])
    return X, Y + 0.05 * rng.normal(size=Y.shape), rng


@pytest.fixture(scope="module")
def small():
    X, Y, rng = toy(0)
    w = rng.uniform(0.2, 3.0, len(X))
    tree = LinearModelTree(max_leaves=6, min_samples_leaf=30, ridge=0.05, output_scale="range",
                           random_state=0).fit(X, Y, sample_weight=w)
    assert tree.n_leaves_ == 6
    return tree, X, Y, w


# -------------------------------------------------------------------- (1)
def test_own_leaf_count_or_more_changes_nothing(small):
    tree, X, Y, w = small
    before = tree.predict(X)
    for L in (tree.n_leaves_, tree.n_leaves_ + 5):
        p = prune(tree, X, Y, L, sample_weight=w)
        np.testing.assert_array_equal(p.predict(X), tree.predict(X))
        np.testing.assert_array_equal(p.children_left_, tree.children_left_)
        np.testing.assert_array_equal(p.coef_, tree.coef_)
        assert p.get_params()["max_leaves"] == L
    assert prune(tree, X, Y, 2, sample_weight=w).n_leaves_ == 2
    assert tree.n_leaves_ == 6  # the input tree is not changed
    np.testing.assert_array_equal(tree.predict(X), before)


# -------------------------------------------------------------------- (2)
def _known():
    """y has a jump of 2 across x0 = 0, a jump of 1 across x1 = 0 for x0 <= 0 and of 0.25
    for x0 > 0; the grid (N = 4 on [-1, 1], no jitter) holds the breaks exactly."""
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (4000, 2))
    X[:4] = [[-1, -1], [-1, 1], [1, -1], [1, 1]]  # the grids' ends at the root and both children
    left = X[:, 0] <= 0
    jump = np.where(left, 1.0, 0.25)
    y = 2.0 * ~left + jump * (X[:, 1] > 0) + X[:, 0] - 0.5 * X[:, 1]
    tree = LinearModelTree(max_leaves=4, min_samples_leaf=50, n_thresholds=4, ridge=0.0,
                           threshold_jitter=0.0, node_jitter=0.0).fit(X, y)
    return tree, X, y, left


def test_the_cheap_split_is_collapsed():
    tree, X, y, left = _known()
    assert internal_of(tree) == [(0, 0.0), (1, 0.0), (1, 0.0)]
    right = int(tree.children_right_[0])
    assert tree.children_left_[right] >= 0
    p = prune(tree, X, y, 3)
    # the x0 > 0 side (jump 0.25) became one leaf; the x0 <= 0 side keeps its split
    kept = [(f, t) for f, t, c in zip(p.feature_, p.threshold_, p.children_left_) if c >= 0]
    assert kept == [(0, 0.0), (1, 0.0)]
    assert p.children_left_[p.children_right_[0]] == -1
    np.testing.assert_array_equal(p.predict(X[left]), tree.predict(X[left]))
    # on data where the x0 > 0 jump is gone that split costs nothing: collapsing it does no
    # harm, and its refit leaf is exact there
    y0 = np.where(left, y, 2.0 + X[:, 0] - 0.5 * X[:, 1])
    q = prune(tree, X, y0, 3)
    assert q.children_left_[q.children_right_[0]] == -1
    np.testing.assert_allclose(q.predict(X[~left]), y0[~left], atol=1e-9)
    assert np.abs(q.predict(X) - y0).mean() < np.abs(tree.predict(X) - y0).mean()


# -------------------------------------------------------------------- (3)
@pytest.mark.parametrize("fresh", [False, True])
def test_greedy_choice_equals_brute_force(small, fresh):
    tree, X, Y, w = small
    if fresh:  # pruning data other than the training data, with weights of its own
        X, Y, rng = toy(1, n=400)
        w = rng.uniform(0.0, 2.0, len(X))
        w[:40] = 0.0
    steps = brute_greedy(tree, X, Y, w)
    assert len(steps) == tree.n_leaves_ - 1
    for i, (collapsed, models, err) in enumerate(steps):
        L = tree.n_leaves_ - 1 - i
        p = prune(tree, X, Y, L, sample_weight=w)
        assert p.n_leaves_ == L
        assert internal_of(p) == kept_internal(tree, collapsed)
        arr = arrays_of(tree, collapsed)
        ref = np.array([leaf_value(tree, models, route(arr, x), x) for x in X])
        np.testing.assert_allclose(p.predict(X), ref, rtol=1e-9, atol=1e-9)
        got = np.sum(w * np.sum(((Y - p.predict(X)) / tree.y_scale_) ** 2, axis=1))
        assert got == pytest.approx(err, rel=1e-9)


def test_pruning_is_nested(small):
    tree, X, Y, w = small
    direct = prune(tree, X, Y, 2, sample_weight=w)
    twice = prune(prune(tree, X, Y, 4, sample_weight=w), X, Y, 2, sample_weight=w)
    np.testing.assert_array_equal(twice.predict(X), direct.predict(X))
    assert internal_of(twice) == internal_of(direct)


def test_one_leaf_is_the_estimators_own_one_leaf_fit(small):
    tree, X, Y, w = small
    one = prune(tree, X, Y, 1, sample_weight=w)
    ref = LinearModelTree(max_leaves=1, ridge=0.05, output_scale="range").fit(X, Y, sample_weight=w)
    np.testing.assert_array_equal(one.coef_, ref.coef_)
    np.testing.assert_array_equal(one.intercept_, ref.intercept_)


def test_zero_weight_rows_are_ignored(small):
    tree, X, Y, w = small
    w0 = w.copy()
    w0[::3] = 0.0
    Yg = Y.copy()
    Yg[::3] = 1e6  # garbage where the weight is zero
    a = prune(tree, X, Yg, 3, sample_weight=w0)
    b = prune(tree, X[w0 > 0], Y[w0 > 0], 3, sample_weight=w0[w0 > 0])
    np.testing.assert_array_equal(a.predict(X), b.predict(X))


def subtree_leaves(tree, v):
    stack, out = [v], []
    while stack:
        u = stack.pop()
        if tree.children_left_[u] < 0:
            out.append(u)
        else:
            stack += [tree.children_left_[u], tree.children_right_[u]]
    return out


def test_unreached_nodes_go_first_and_keep_a_childs_model(small):
    tree, X, Y, w = small
    go_left = X[:, tree.feature_[0]] <= tree.threshold_[0]
    # rows on the root's smaller side only: the bigger side gets no weight
    a, b = int(tree.children_left_[0]), int(tree.children_right_[0])
    empty, rows = (a, ~go_left) if len(subtree_leaves(tree, a)) > len(subtree_leaves(tree, b)) \
        else (b, go_left)
    gone = subtree_leaves(tree, empty)
    assert len(gone) >= 3
    L = tree.n_leaves_ - len(gone) + 1

    def heavier_leaf(u):  # the model an unreached node inherits
        while tree.children_left_[u] >= 0:
            cl, cr = tree.children_left_[u], tree.children_right_[u]
            u = cl if tree.weighted_n_node_samples_[cl] >= tree.weighted_n_node_samples_[cr] else cr
        return u

    p = prune(tree, X[rows], Y[rows], L, sample_weight=w[rows])
    q = prune(tree, X, Y, L, sample_weight=np.where(rows, w, 0.0))  # the same, as zero weights
    for r in (p, q):
        # only the unreached side was collapsed, the reached side predicts as before
        np.testing.assert_array_equal(r.predict(X[rows]), tree.predict(X[rows]))
        v = r.children_left_[0] if empty == a else r.children_right_[0]
        assert r.children_left_[v] == -1
        np.testing.assert_array_equal(r.coef_[r.node_leaf_[v]],
                                      tree.coef_[tree.node_leaf_[heavier_leaf(empty)]])


# -------------------------------------------------------------------- (4)
def test_pruned_tree_is_a_normal_tree_routed_by_hand(tmp_path):
    X, Y, rng = toy(2, n=3000)
    tree = LinearModelTree(max_leaves=40, min_samples_leaf=20, random_state=3).fit(X, Y)
    assert tree.n_leaves_ == 40
    p = prune(tree, X, Y, 12)
    assert p.get_n_leaves() == 12 and p.n_nodes_ == 23
    arr = (p.children_left_, p.children_right_, p.feature_, p.threshold_, p.children_left_ < 0)
    nodes = np.array([route(arr, x) for x in X])
    ref = np.array([p.coef_[p.node_leaf_[v]] @ x + p.intercept_[p.node_leaf_[v]]
                    for v, x in zip(nodes, X)])
    np.testing.assert_allclose(p.predict(X), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(p.apply(X), p.node_leaf_[nodes])
    for i in range(0, len(X), 500):
        np.testing.assert_allclose(p.explain(X[i]),
                                   attributions(p.coef_[p.node_leaf_[nodes[i]]], X[i]), atol=1e-12)
    # every leaf model: an original leaf's, or the ridge refit of the rows reaching that node
    orig = {tuple(map(tuple, c)) for c in tree.coef_}
    n_refit = 0
    for li, v in enumerate(p.leaf_node_):
        if tuple(map(tuple, p.coef_[li])) in orig:
            continue
        rows = nodes == v
        coef, icpt = ridge_refit(p, X[rows], Y[rows], np.ones(rows.sum()))
        np.testing.assert_allclose(p.coef_[li], coef, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(p.intercept_[li], icpt, rtol=1e-7, atol=1e-9)
        n_refit += 1
    assert n_refit >= 1
    path = tmp_path / "p.json"
    p.save(path)
    back = lmt.load(path)  # the file checks: one binary tree, counts add up, leaves in order
    np.testing.assert_array_equal(back.predict(X), p.predict(X))
    assert back.export_text() == p.export_text()
    assert len(p.decision_rules(X[0])) == p.depth_[nodes[0]]


def test_committed_681_leaf_tree_prunes_to_32(repo):
    tree = lmt.load(repo / "results/benchmark/tree_policy_5b1d48813f.json")
    assert tree.n_leaves_ == 681
    rng = np.random.default_rng(0)
    X = tree.x_mean_ + tree.x_scale_ * rng.normal(size=(20_000, tree.n_features_in_))
    Y = tree.predict(X) + 0.05 * rng.normal(size=(len(X), tree.n_outputs_))
    p = prune(tree, X, Y, 32)
    assert p.get_n_leaves() == 32 and p.output_names_ == tree.output_names_
    assert p.get_depth() <= tree.get_depth()
    # a row whose leaf survived is predicted by that leaf's unchanged model
    same = np.array([np.array_equal(p.coef_[a], tree.coef_[b])
                     for a, b in zip(p.apply(X), tree.apply(X))])
    assert same.any()
    np.testing.assert_array_equal(p.predict(X[same]), tree.predict(X[same]))
    assert np.isfinite(p.predict(X)).all()


# -------------------------------------------------------------------- (5)
def test_bad_input_is_refused(small):
    tree, X, Y, w = small
    with pytest.raises(ValueError, match="tree must be a fitted lmt.LinearModelTree"):
        prune("tree", X, Y, 2)
    with pytest.raises(NotFittedError):
        prune(LinearModelTree(), X, Y, 2)
    for bad in (0, -1, 1.5, True, "3", None):
        with pytest.raises(ValueError, match="max_leaves must be an integer >= 1"):
            prune(tree, X, Y, bad)
    with pytest.raises(ValueError, match="features"):
        prune(tree, X[:, :2], Y, 2)
    with pytest.raises(ValueError, match=r"Y must have shape \(600, 2\)"):
        prune(tree, X, Y[:, :1], 2)
    with pytest.raises(ValueError, match=r"Y must have shape"):
        prune(tree, X, Y[:-1], 2)
    Yn = Y.copy()
    Yn[3, 1] = np.nan
    with pytest.raises(ValueError, match="Y contains NaN"):
        prune(tree, X, Yn, 2)
    Xn = X.copy()
    Xn[0, 0] = np.inf
    with pytest.raises(ValueError):
        prune(tree, Xn, Y, 2)
    with pytest.raises(ValueError, match="sample_weight must be >= 0"):
        prune(tree, X, Y, 2, sample_weight=-w)
    with pytest.raises(ValueError, match="sample_weight must not be all zero"):
        prune(tree, X, Y, 2, sample_weight=np.zeros(len(X)))
    with pytest.raises(ValueError, match=r"sample_weight must have shape \(600,\)"):
        prune(tree, X, Y, 2, sample_weight=w[:5])


def test_one_output_tree_takes_1d_targets():
    X, Y, _ = toy(5, n=500)
    tree = LinearModelTree(max_leaves=5, random_state=0).fit(X, Y[:, 1])
    p = prune(tree, X, Y[:, 1], 2)
    assert p.predict(X).shape == (500,) and p.n_leaves_ == 2
    np.testing.assert_array_equal(prune(tree, X, Y[:, 1:], 2).predict(X), p.predict(X))
