"""Linear model trees: a transparent, real-time surrogate (paper §III).

    from lmt import LinearModelTree, prune
    tree = LinearModelTree(max_leaves=681, min_samples_leaf=50, random_state=0)
    tree.fit(X, Y)                      # X (n, d), Y (n,) or (n, k); sample_weight=
    Y_hat = tree.predict(X)             # eq. 7 in each row's leaf
    I = tree.explain(X)                 # eq. 8, (n, k, d); 1-D x → (k, d)
    leaf = tree.predict_explain_one(x, out_action, out_attr)   # control loop, ~2 µs
    tree.decision_rules(x)              # [Rule(node, feature, name, op, threshold, value)]
    print(tree.export_text())           # whole tree with leaf equations
    small = prune(tree, X, Y, 32)       # weakest-link pruning to <= 32 leaves
    tree.save("tree.json"); tree = LinearModelTree.load("tree.json")

Modules: tree (the estimator), _grow (Algorithm 1 and the moment kernels),
explain (compiled prediction/attribution kernels), prune (weakest-link pruning
of a fitted tree), io (versioned JSON), export
(the tree as one C function, ``export.to_c``, or an ONNX graph, ``export.to_onnx``).
lmt depends on numpy, numba, scipy and scikit-learn only; it knows nothing of
the environment, the agent or torch.  The numba kernels compile on first use
(about 9 s, once per machine: cached next to the sources).
"""

from .io import TreeFileError
from .prune import prune
from .tree import LinearModelTree, Rule


def load(path) -> LinearModelTree:
    """Read a tree file (``LinearModelTree.load``); raises TreeFileError on bad files."""
    return LinearModelTree.load(path)


def save(model: LinearModelTree, path) -> None:
    """Write a fitted tree to a file, atomically (``LinearModelTree.save``)."""
    model.save(path)



__all__ = ["LinearModelTree", "Rule", "TreeFileError", "load", "prune", "save"]
