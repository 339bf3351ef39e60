"""bench.surrogates: each family's defining behaviour on a piecewise-linear toy, weights,
files and refusals."""

import json

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from bench import surrogates as S

NAMES = ["f1", "f2", "f3", "alpha1", "alpha2"]


def toy(n=3000, seed=0):
    """9 features, 5 outputs; piecewise linear with breaks at x0 = 0 and x1 = 0.3."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 9))
    right = X[:, 0] > 0
    Y = np.column_stack([np.where(right, 0.5 + 0.3 * X[:, 1], -0.2 - 0.4 * X[:, 1]),
                         np.where(X[:, 1] > 0.3, 0.8 * X[:, 0], -0.5 * X[:, 0]),
                         np.where(right, X[:, 1], 0.1),
                         0.3 * X[:, 0] - 0.2 * (X[:, 1] > 0.3),
                         np.where(right & (X[:, 1] > 0.3), 0.6, -0.3 * X[:, 1])])
    return X, Y


def make(family, max_leaves=8, **kw):
    est = S.make(family, max_leaves=max_leaves, max_depth=kw.pop("max_depth", None),
                 min_samples_leaf=kw.pop("min_samples_leaf", 20), random_state=kw.pop("random_state", 0),
                 output_names=kw.pop("output_names", NAMES), lmt_kwargs=kw.pop("lmt_kwargs", None))
    if family == "mlp":  # a short training run: enough for the toy
        est.set_params(max_iter=kw.pop("max_iter", 20), batch_size=64)
    assert not kw
    return est


def mae(est, X, Y):
    return float(np.abs(est.predict(X) - Y).mean())


@pytest.fixture(scope="module")
def data():
    return toy()


@pytest.fixture(scope="module")
def fitted(data):
    X, Y = data
    return {fam: make(fam).fit(X, Y) for fam in S.FAMILIES}


def test_every_family_fits_and_predicts_float64(fitted, data):
    X, Y = data
    const = float(np.abs(Y - Y.mean(axis=0)).mean())
    for fam, est in fitted.items():
        P = est.predict(X)
        assert P.shape == (len(X), 5) and P.dtype == np.float64, fam
        assert est.n_features_in_ == 9 and est.n_outputs_ == 5 and est.output_names_ == NAMES, fam
        assert mae(est, X, Y) < 0.5 * const, fam


def test_cart_has_constant_leaves(fitted, data):
    X, Y = data
    est = fitted["cart"]
    rows = np.unique(est.predict(X), axis=0)
    assert len(rows) == S.n_leaves(est) <= 8
    # each leaf predicts the mean of its rows' targets
    leaf = est.tree_.apply(X)
    for v in np.unique(leaf):
        np.testing.assert_allclose(est.predict(X[leaf == v][:1])[0], Y[leaf == v].mean(axis=0), atol=1e-12)
    assert S.n_params(est) == (S.n_leaves(est) - 1) + 5 * S.n_leaves(est)


def _route(node, x):
    while "leaf_index" not in node:
        assert node["decision_type"] == "<="
        node = node["left_child"] if x[node["split_feature"]] <= node["threshold"] else node["right_child"]
    return node


def test_lgbm_is_one_linear_tree_per_output_fitted_to_the_targets(fitted, data):
    X, Y = data
    est = fitted["lgbm"]
    assert len(est.boosters_) == 5 and all(b.num_trees() == 1 for b in est.boosters_)
    assert all(1 < n <= 8 for n in est.n_leaves_per_output_)
    assert S.n_leaves(est) == sum(est.n_leaves_per_output_)
    P = est.predict(X)
    n_linear = 0
    for c, dump in enumerate(est.tree_dumps()):
        leaves = [_route(dump["tree_structure"], x) for x in X]
        ids = np.array([lf["leaf_index"] for lf in leaves])
        # brute force: the dumped tree evaluated by hand, leaf_const + Σ coeff · x
        ref = np.array([lf["leaf_const"] + sum(a * x[f] for a, f in zip(lf.get("leaf_coeff", []),
                                                                        lf.get("leaf_features", [])))
                        for lf, x in zip(leaves, X)])
        np.testing.assert_allclose(P[:, c], ref, rtol=1e-12, atol=1e-12)
        for v in np.unique(ids):
            rows = ids == v
            lf = leaves[int(np.flatnonzero(rows)[0])]
            feats = lf.get("leaf_features", [])
            A = np.column_stack([X[rows][:, feats], np.ones(rows.sum())])
            # affine within the leaf ...
            coef = np.linalg.lstsq(A, P[rows, c], rcond=None)[0]
            np.testing.assert_allclose(A @ coef, P[rows, c], atol=1e-9)
            # ... and the least-squares fit of the targets themselves (float32 inside LightGBM)
            ls = np.linalg.lstsq(A, Y[rows, c], rcond=None)[0]
            np.testing.assert_allclose(coef, ls, atol=2e-4)
            n_linear += bool(feats)
    assert n_linear >= 5
    # a genuine fit: far better than the mean, and than LightGBM's first (constant) tree alone
    const = np.abs(Y - Y.mean(axis=0)).mean()
    assert mae(est, X, Y) < 0.3 * const
    assert mae(est, X, Y) < mae(fitted["cart"], X, Y)
    n_par = sum((len(ls_) - 1) + sum(1 + len(lf.get("leaf_coeff", [])) for lf in ls_)
                for ls_ in ([lf for lf in _all_leaves(d["tree_structure"])] for d in est.tree_dumps()))
    assert S.n_params(est) == n_par


def _all_leaves(node):
    if "left_child" not in node:
        return [node]
    return _all_leaves(node["left_child"]) + _all_leaves(node["right_child"])


def test_lgbm_without_a_possible_split_is_the_weighted_mean():
    X, Y = toy(n=30)
    w = np.linspace(0.5, 2.0, 30)
    est = make("lgbm", min_samples_leaf=20).fit(X, Y, sample_weight=w)
    assert est.n_leaves_per_output_ == [1] * 5 and S.n_leaves(est) == 5 and S.n_params(est) == 5
    np.testing.assert_allclose(est.predict(X[:3]), np.repeat([w @ Y / w.sum()], 3, axis=0), atol=1e-7)  # float32 labels


def test_lmt_is_the_linear_model_tree(fitted, data):
    from lmt import LinearModelTree

    X, Y = data
    est = fitted["lmt"]
    ref = LinearModelTree(max_leaves=8, min_samples_leaf=20, random_state=0, output_names=NAMES).fit(X, Y)
    np.testing.assert_array_equal(est.predict(X), ref.predict(X))
    assert S.n_leaves(est) == 8
    assert S.n_params(est) == 7 + 8 * 5 * 10
    assert S.n_params(est) == S.lmt_n_params(8, 9, 5)
    withk = make("lmt", lmt_kwargs={"ridge": 10.0, "output_scale": None}).fit(X, Y)
    assert withk.ridge == 10.0 and not np.array_equal(withk.predict(X), est.predict(X))


@pytest.mark.parametrize("L", [1, 2, 8, 32, 681])
def test_mlp_size_matches_the_lmt_within_10_percent(L):
    X, Y = toy(n=200)
    est = make("mlp", max_leaves=L, max_iter=1).fit(X, Y)
    assert S.n_leaves(est) is None
    lmt_params = S.lmt_n_params(L, 9, 5)
    assert abs(S.n_params(est) - lmt_params) <= 0.1 * lmt_params
    a, b = est.hidden_
    assert b <= a <= b + 1 and est.mlp_.activation == "tanh"
    assert S.n_params(est) == 10 * a + (a + 1) * b + (b + 1) * 5


def test_mlp_size_matches_a_fitted_lmt(fitted):
    assert abs(S.n_params(fitted["mlp"]) - S.n_params(fitted["lmt"])) <= 0.1 * S.n_params(fitted["lmt"])


def test_mlp_is_deterministic_and_standardises_inputs(data):
    X, Y = data
    a = make("mlp", max_iter=5).fit(X, Y)
    b = make("mlp", max_iter=5).fit(X, Y)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))
    c = make("mlp", max_iter=5, random_state=1).fit(X, Y)
    assert not np.array_equal(a.predict(X), c.predict(X))
    # a feature in other units (×1000, shifted) gives the same fit: standardised inside
    X2 = X.copy()
    X2[:, 3] = 1000 * X2[:, 3] + 5e4
    d = make("mlp", max_iter=5).fit(X2, Y)
    np.testing.assert_allclose(d.predict(X2), a.predict(X), atol=1e-6)


@pytest.mark.parametrize("family", S.FAMILIES)
def test_a_zero_weighted_region_is_ignored(family, data):
    X, Y = data
    bad = X[:, 2] > 0.4
    Yg = Y.copy()
    Yg[bad] = 5.0 * (-1.0) ** np.floor(10 * X[bad, :1])  # garbage where the weight is zero
    w = np.where(bad, 0.0, 1.0)
    weighted = make(family).fit(X, Yg, sample_weight=w)
    subset = make(family).fit(X[~bad], Y[~bad])
    np.testing.assert_array_equal(weighted.predict(X), subset.predict(X))
    unweighted = make(family).fit(X, Yg)
    good = ~bad
    assert mae(weighted, X[good], Y[good]) < 0.5 * mae(unweighted, X[good], Y[good])


@pytest.mark.parametrize("family", ["cart", "lgbm", "mlp"])
def test_weights_pull_the_fit(family):
    """Two clusters of identical inputs with different targets: the fit moves to the heavier one."""
    rng = np.random.default_rng(1)
    X = np.repeat(rng.uniform(-1, 1, (200, 9)), 2, axis=0)
    Y = np.zeros((400, 5))
    Y[1::2] = 1.0
    w = np.where(np.arange(400) % 2 == 1, 9.0, 1.0)
    P = make(family).fit(X, Y, sample_weight=w).predict(X)
    assert abs(P.mean() - 0.9) < 0.05


@pytest.mark.parametrize("family", S.FAMILIES)
def test_save_load_round_trip(family, fitted, data, tmp_path):
    X, _ = data
    est = fitted[family]
    path = tmp_path / f"model.{family}"
    path.write_text("old")  # replaced atomically
    S.save(est, path)
    back = S.load(path)
    assert type(back) is type(est)
    np.testing.assert_array_equal(back.predict(X), est.predict(X))
    assert S.n_params(back) == S.n_params(est) and S.n_leaves(back) == S.n_leaves(est)
    assert back.output_names_ == NAMES and back.n_features_in_ == 9
    assert back.get_params() == est.get_params()
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_controller_drives_every_family(fitted, data):
    from bench.rollouts import TreeController

    X, _ = data
    for fam, est in fitted.items():
        a = TreeController(est)(X[:64].astype(np.float32))
        assert a.shape == (64, 5) and np.all(np.abs(a) <= 1), fam


def _rewrite(path, fn):
    data = path.read_bytes()
    cut = data.index(b"\n")
    header = json.loads(data[:cut])
    header, payload = fn(header, data[cut + 1:])
    path.write_bytes(json.dumps(header).encode() + b"\n" + payload)


@pytest.mark.parametrize("family", ["cart", "lgbm", "mlp"])
def test_bad_files_are_refused(family, fitted, tmp_path):
    path = tmp_path / "m"
    S.save(fitted[family], path)
    good = path.read_bytes()

    cases = {
        "unknown family": lambda h, p: ({**h, "family": "xgb"}, p),
        "unsupported format_version": lambda h, p: ({**h, "format_version": 2}, p),
        "unknown format": lambda h, p: ({**h, "format": "other"}, p),
        "does not match its header": lambda h, p: (h, p[:-10]),
        "needs library": lambda h, p: ({**h, "library": "other"}, p),
    }
    if family != "lgbm":
        cases["does not support pickles across versions"] = lambda h, p: ({**h, "library_version": "0.1"}, p)
    for msg, fn in cases.items():
        path.write_bytes(good)
        _rewrite(path, fn)
        with pytest.raises(S.SurrogateFileError, match=msg):
            S.load(path)
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(S.SurrogateFileError):
        S.load(path)
    path.write_bytes(b"\x00\xffgarbage")
    with pytest.raises(S.SurrogateFileError, match="not a surrogate file"):
        S.load(path)
    with pytest.raises(S.SurrogateFileError, match="cannot read"):
        S.load(tmp_path / "missing")


def test_bad_lmt_file_is_refused(fitted, tmp_path):
    path = tmp_path / "t.json"
    S.save(fitted["lmt"], path)
    obj = json.loads(path.read_text())
    obj["leaves"]["coef"] = obj["leaves"]["coef"][:-1]
    path.write_text(json.dumps(obj))
    with pytest.raises(S.SurrogateFileError, match="bad linear model tree file"):
        S.load(path)


def test_bad_arguments_are_refused(data):
    X, Y = data
    ok = dict(max_leaves=8, max_depth=None, min_samples_leaf=20, random_state=0, output_names=NAMES)
    with pytest.raises(ValueError, match="family must be one of"):
        S.make("xgb", **ok)
    bad = [("max_leaves", 0, "max_leaves must be an integer >= 1"),
           ("max_leaves", 2.5, "max_leaves must be"), ("max_leaves", True, "max_leaves must be"),
           ("max_depth", -1, "max_depth must be None or an integer >= 0"),
           ("max_depth", "3", "max_depth must be"),
           ("min_samples_leaf", 0, "min_samples_leaf must be an integer >= 1"),
           ("random_state", -1, "random_state must be an integer in"),
           ("random_state", None, "random_state must be an integer in"),
           ("output_names", "f1", "output_names must be"), ("output_names", [], "output_names must be"),
           ("output_names", ["a", "a"], "output_names must be"), ("output_names", [1, 2], "output_names must be")]
    for name, value, msg in bad:
        with pytest.raises(ValueError, match=msg):
            S.make("lmt", **{**ok, name: value})
    for fam in ("cart", "lgbm"):
        with pytest.raises(ValueError, match=f"max_leaves must be an integer >= 2 for family '{fam}'"):
            S.make(fam, **{**ok, "max_leaves": 1})
        with pytest.raises(ValueError, match="max_depth must be None or an integer >= 1"):
            S.make(fam, **{**ok, "max_depth": 0})
    with pytest.raises(ValueError, match="lmt_kwargs must be None or a dict"):
        S.make("lmt", **ok, lmt_kwargs=[("ridge", 1)])
    with pytest.raises(ValueError, match=r"unknown or reserved arguments \['max_leaves'\]"):
        S.make("cart", **ok, lmt_kwargs={"max_leaves": 4})
    with pytest.raises(ValueError, match=r"unknown or reserved arguments \['ridgee'\]"):
        S.make("lmt", **ok, lmt_kwargs={"ridgee": 4})
    with pytest.raises(ValueError, match="ridge must be a finite float >= 0"):
        S.make("lmt", **ok, lmt_kwargs={"ridge": -1.0}).fit(X, X[:, :5])
    for fam in ("cart", "lgbm", "mlp"):
        est = S.make(fam, **ok)
        with pytest.raises(NotFittedError):
            est.predict(X)
        with pytest.raises(NotFittedError):
            S.n_params(est)
        with pytest.raises(ValueError, match=r"Y must have shape \(3000, 5\)"):
            est.fit(X, Y[:, :4])
        with pytest.raises(ValueError, match="sample_weight must be finite and >= 0"):
            est.fit(X, Y, sample_weight=-np.ones(len(X)))
        with pytest.raises(ValueError, match="sample_weight must not be all zero"):
            est.fit(X, Y, sample_weight=np.zeros(len(X)))
        Yn = Y.copy()
        Yn[0, 0] = np.nan
        with pytest.raises(ValueError, match="Y contains NaN"):
            est.fit(X, Yn)
    with pytest.raises(ValueError, match="est must be an estimator of one of the families"):
        S.n_leaves(object())
    with pytest.raises(ValueError, match="est must be an estimator of one of the families"):
        S.save(object(), "x")
