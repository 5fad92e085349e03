"""Random-forest baseline (Rodolà et al. 2014, "Dense non-rigid shape correspondence using
random forests"): every vertex of every training shape is a sample, its descriptor the
features and its reference vertex the class; a test vertex goes to the class with the most
votes over the trees' leaves.

The trees are scikit-learn's extremely randomised trees, grown until a leaf holds fewer than
``2 · min_samples_leaf`` samples or samples of one class. scikit-learn's classifier keeps a
distribution over all classes in every node, which for FAUST's 6890 classes and deep trees
(~10⁵–10⁶ nodes) is 5–50 GB per tree. So each tree is grown as a regression tree on the
reference position of the sample's class (a split must separate vertices that lie far apart
on the reference, as in Taylor et al.'s 2012 regression forests), and the class histogram
of each leaf is counted afterwards from the training samples and kept sparse. The forest
then votes for classes as a classification forest does; only the split criterion differs
(variance of reference positions instead of class entropy). With ``max_samples`` the
histograms still count every training sample that reaches a leaf, not only the tree's
bootstrap sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class ForestConfig:
    """n_trees; max_features per split ("sqrt" or a fraction); min_samples_leaf;
    max_samples: fraction of the samples each tree sees (bootstrap without it: all)."""

    n_trees: int = 16
    max_features: str | float = "sqrt"
    min_samples_leaf: int = 5
    max_samples: float | None = None
    seed: int = 0


class DescriptorForest:
    """A forest from per-vertex descriptors (V, D) to reference vertices (classes)."""

    def __init__(self, config: ForestConfig = ForestConfig(), n_jobs: int | None = None):
        self.config = config
        self.n_jobs = n_jobs
        self._trees = None
        self._leaf_classes: list[sp.csr_array] = []
        self.n_classes = 0

    def fit(
        self, features: np.ndarray, labels: np.ndarray, class_positions: np.ndarray
    ) -> DescriptorForest:
        """features (N, D) float32, labels (N,) int in [0, n_classes) (-1: unknown, dropped),
        class_positions (n_classes, 3): where each class lies on the reference."""
        try:
            from sklearn.ensemble import ExtraTreesRegressor
        except ImportError:
            raise ImportError(
                "the random-forest baseline needs scikit-learn: pip install 'shapecorr[baselines]'"
            ) from None
        x = np.ascontiguousarray(features, dtype=np.float32)
        y = np.asarray(labels, dtype=np.int64)
        if x.ndim != 2 or y.shape != (x.shape[0],):
            raise ValueError(f"features {x.shape} and labels {y.shape} do not match")
        keep = y >= 0
        x, y = x[keep], y[keep]
        if not len(y):
            raise ValueError("no labelled samples to train on")
        if not np.isfinite(x).all():
            raise ValueError("features contain NaN or infinite values")
        class_positions = np.asarray(class_positions, dtype=np.float64)
        if class_positions.ndim != 2 or not np.isfinite(class_positions).all():
            raise ValueError(
                f"class_positions must be finite (n_classes, d), got {class_positions.shape}"
            )
        self.n_classes = class_positions.shape[0]
        if y.max() >= self.n_classes:
            raise ValueError(f"label {y.max()} ≥ the {self.n_classes} classes")
        c = self.config
        self._trees = ExtraTreesRegressor(
            n_estimators=c.n_trees,
            max_features=c.max_features,
            min_samples_leaf=c.min_samples_leaf,
            bootstrap=c.max_samples is not None,
            max_samples=c.max_samples,
            random_state=c.seed,
            n_jobs=self.n_jobs,
        ).fit(x, class_positions[y])
        leaves = self._trees.apply(x)  # (N, n_trees) node index of each sample's leaf
        self._leaf_classes = []
        for t, tree in enumerate(self._trees.estimators_):
            counts = sp.csr_array(
                (np.ones(len(y)), (leaves[:, t], y)),
                shape=(tree.tree_.node_count, self.n_classes),
            )
            counts.sum_duplicates()
            total = np.asarray(counts.sum(axis=1)).ravel()
            self._leaf_classes.append(
                (sp.diags_array(1.0 / np.maximum(total, 1.0)) @ counts).tocsr()
            )
        return self

    def votes(self, features: np.ndarray) -> sp.csr_array:
        """(V, n_classes) sparse: the mean over trees of each vertex's leaf class frequencies."""
        if self._trees is None:
            raise RuntimeError("fit the forest first")
        x = np.ascontiguousarray(features, dtype=np.float32)
        if not np.isfinite(x).all():
            raise ValueError("features contain NaN or infinite values")
        leaves = self._trees.apply(x)
        total = None
        for t, table in enumerate(self._leaf_classes):
            part = table[leaves[:, t]]
            total = part if total is None else total + part
        return (total / len(self._leaf_classes)).tocsr()

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(V,) int64: the class with the most votes for each vertex."""
        v = self.votes(features)
        return np.asarray(v.argmax(axis=1)).ravel().astype(np.int64)
