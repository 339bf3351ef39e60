"""lmt: scikit-learn's estimator contract (parametrize_with_checks).

No check is expected to fail.  One is skipped by scikit-learn itself, not by
us: check_array_api_input needs the environment variable SCIPY_ARRAY_API=1
(array-API dispatch), which this suite does not set; LinearModelTree takes
NumPy input only.
"""

from sklearn.utils.estimator_checks import parametrize_with_checks

from lmt import LinearModelTree

ESTIMATORS = [
    LinearModelTree(),  # defaults: small check data stays one or a few leaves
    LinearModelTree(max_leaves=8, min_samples_leaf=2, n_thresholds=8),  # grows real trees
]


def expected_failed_checks(estimator):
    return {}


@parametrize_with_checks(ESTIMATORS, expected_failed_checks=expected_failed_checks)
def test_sklearn_contract(estimator, check):
    check(estimator)


def test_predict_without_input_checks_gives_the_same_rows_and_still_refuses_bad_arrays():
    """``check_input=False`` (scikit-learn's tree contract) skips validation, not the guards the
    compiled loops need: the same predictions for a valid array, a ValueError otherwise."""
    import numpy as np
    import pytest

    rng = np.random.default_rng(0)
    X = rng.normal(size=(600, 4))
    Y = np.stack([np.where(X[:, 0] > 0, 2 * X[:, 1], -X[:, 2]), X[:, 3] ** 2], axis=1)
    tree = LinearModelTree(max_leaves=8, min_samples_leaf=10).fit(X, Y)
    assert tree.get_n_leaves() > 1
    np.testing.assert_array_equal(tree.predict(X, check_input=False), tree.predict(X))
    for bad in (X.astype(np.float32), X[:, :3].copy(), np.asfortranarray(X), X.tolist(), X[0]):
        with pytest.raises(ValueError, match="check_input=False"):
            tree.predict(bad, check_input=False)
    with pytest.raises(Exception, match="not fitted"):
        LinearModelTree().predict(X, check_input=False)
