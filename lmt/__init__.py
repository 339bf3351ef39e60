"""Linear model trees: a transparent, real-time surrogate (paper §III).

    from lmt import LinearModelTree
    tree = LinearModelTree(max_leaves=681, min_samples_leaf=50).fit(X, Y)
    action = tree.predict(X); attributions = tree.explain(X)   # eq. 8

lmt depends on numpy, numba, scipy and scikit-learn only; it knows nothing
of the environment, the agent or torch.
"""

from .io import TreeFileError, load, save
from .tree import LinearModelTree, Rule

__all__ = ["LinearModelTree", "Rule", "TreeFileError", "load", "save"]
