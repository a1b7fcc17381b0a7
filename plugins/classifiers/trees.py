"""Tree ensembles on one vector per episode (e.g. the ``pool`` statistics of a force/torque sequence), the heads a
practitioner tries first on small tabular sets, one label per episode:

- ``random-forest``: scikit-learn's ``RandomForestClassifier`` (bagged trees, a random subset of features at each
  split); its seed is the split's seed unless the config names one.
- ``extra-trees``: scikit-learn's ``ExtraTreesClassifier`` (the forest's parameters; thresholds drawn at random, no
  bootstrap).
- ``gradient-boosting``: scikit-learn's ``HistGradientBoostingClassifier`` (boosted trees on binned features); early
  stopping is off by default, because its validation part would be a handful of episodes on sets this small.

All three are fitted by scikit-learn and saved as plain arrays (npz) and JSON, every tree's nodes: split feature,
threshold, children and leaf values; nothing is pickled. They predict from those arrays, fitted or loaded alike.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import FwError
from fw.framework.openset import softmax


class Trees:
    """Every tree of an ensemble as flat node arrays (``left``/``right`` child positions, -1 at a leaf), stacked
    tree after tree; ``roots`` gives each tree's first node. Predicts by walking all trees at once."""

    def __init__(
        self,
        feature: np.ndarray,
        threshold: np.ndarray,
        left: np.ndarray,
        right: np.ndarray,
        value: np.ndarray,
        roots: np.ndarray,
        nan_left: np.ndarray | None = None,
    ):
        self.feature, self.threshold = feature.astype(np.int64), threshold.astype(np.float64)
        self.left, self.right = left.astype(np.int64), right.astype(np.int64)
        self.value, self.roots = value.astype(np.float64), roots.astype(np.int64)
        self.nan_left = np.zeros(len(feature), bool) if nan_left is None else nan_left.astype(bool)

    @staticmethod
    def stack(trees: list[dict[str, np.ndarray]]) -> "Trees":
        """One tree per dict of node arrays whose child positions count from the tree's own first node."""
        roots, offset, parts = [], 0, {k: [] for k in ("feature", "threshold", "left", "right", "value", "nan_left")}
        for tree in trees:
            roots.append(offset)
            for key in ("feature", "threshold", "value", "nan_left"):
                parts[key].append(tree[key])
            for key in ("left", "right"):
                parts[key].append(np.where(tree[key] >= 0, tree[key] + offset, -1))
            offset += len(tree["feature"])
        return Trees(
            *(np.concatenate(parts[k]) for k in ("feature", "threshold", "left", "right", "value")),
            np.array(roots),
            np.concatenate(parts["nan_left"]),
        )

    def leaves(self, X: np.ndarray) -> np.ndarray:
        """N x trees: the leaf each episode reaches in each tree."""
        node = np.broadcast_to(self.roots, (len(X), len(self.roots))).copy()
        rows = np.arange(len(X))[:, None]
        while True:
            inner = self.left[node] >= 0
            if not inner.any():
                return node
            x = X[rows, self.feature[node]]
            go_left = np.where(np.isnan(x), self.nan_left[node], x <= self.threshold[node])
            node = np.where(inner, np.where(go_left, self.left[node], self.right[node]), node)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "feature": self.feature,
            "threshold": self.threshold,
            "left": self.left,
            "right": self.right,
            "value": self.value,
            "roots": self.roots,
            "nan_left": self.nan_left,
        }


class _TreeHead:
    """What the ensembles share: the classes, the vectors, one label per episode, arrays on disk."""

    name = ""
    trees: Trees | None = None
    n_classes = 0

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.n_classes = len(classes)

    def use_seed(self, seed: int) -> None:
        self.split_seed = seed

    def _seed(self) -> int:
        own = self.config.seed
        return own if own is not None else getattr(self, "split_seed", 0)

    @staticmethod
    def _matrix(X: list[Features]) -> np.ndarray:
        kinds = {f.kind for f in X}
        if kinds != {"vector"}:
            raise FwError("a tree head takes one vector per episode: end the stream's encoders with pool")
        return np.stack([np.asarray(f.values, np.float64) for f in X])

    def _classes(self, y: np.ndarray) -> int:
        return self.n_classes or int(y.max()) + 1

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        raise FwError(f"{self.name} gives one label per episode: use decision: episode")

    def save(self, folder: Path) -> None:
        np.savez(folder / f"{self.name}.npz", **self.trees.arrays(), **self._extra())
        (folder / f"{self.name}.json").write_text(json.dumps({"n_classes": self.n_classes}))

    def load(self, folder: Path) -> None:
        self.n_classes = json.loads((folder / f"{self.name}.json").read_text())["n_classes"]
        with np.load(folder / f"{self.name}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        self.trees = Trees(
            *(arrays.pop(k) for k in ("feature", "threshold", "left", "right", "value", "roots", "nan_left"))
        )
        self._restore(arrays)

    def _extra(self) -> dict[str, np.ndarray]:
        return {}

    def parameter_count(self) -> int:
        """Every split's threshold and every leaf's class shares (one per class the fit saw)."""
        if self.trees is None:
            return 0
        inner = self.trees.left >= 0
        seen = int(np.any(self.trees.value != 0, axis=0).sum())
        return int(inner.sum() + (~inner).sum() * seen)

    def _restore(self, arrays: dict[str, np.ndarray]) -> None:
        """Nothing beyond the trees."""


MaxFeatures = Literal["sqrt", "log2", "all"] | float


class ForestConfig(Config):
    n_estimators: int = Field(500, ge=1, le=5000, description="trees")
    max_features: MaxFeatures = Field(
        "sqrt", description="features tried at each split: sqrt, log2, all, or a share in (0, 1]"
    )
    min_samples_leaf: int = Field(1, ge=1, description="fewest episodes in a leaf")
    max_depth: int | None = Field(None, ge=1, description="deepest a tree grows (none: until the leaves are pure)")
    class_weight: Literal["balanced", "balanced_subsample"] | None = Field(
        None,
        description="weigh classes by their inverse frequency (in the whole train split, or in each tree's "
        "bootstrap sample)",
    )
    seed: int | None = Field(None, description="none: the split's seed")

    @field_validator("max_features")
    @classmethod
    def _share(cls, value: MaxFeatures) -> MaxFeatures:
        if isinstance(value, float) and not 0 < value <= 1:
            raise ValueError(f"max_features {value:g}: give a share in (0, 1], or sqrt, log2, all")
        return value


class ExtraTreesConfig(ForestConfig):
    class_weight: Literal["balanced"] | None = Field(  # type: ignore[assignment]
        None,
        description="balanced: weigh classes by their inverse frequency in the train split (each tree is grown on "
        "the whole of it: there is no bootstrap sample to weigh on its own)",
    )


class RandomForest(_TreeHead):
    """A random forest (scikit-learn) on one vector per episode."""

    name = "random-forest"

    def __init__(self, config: ForestConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"n_estimators": 20}

    def _estimator(self) -> Any:
        from sklearn.ensemble import RandomForestClassifier

        return RandomForestClassifier

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        c = self.config
        model = self._estimator()(
            n_estimators=c.n_estimators,
            max_features=None if c.max_features == "all" else c.max_features,
            min_samples_leaf=c.min_samples_leaf,
            max_depth=c.max_depth,
            class_weight=c.class_weight,
            random_state=self._seed(),
            n_jobs=1,
        )
        model.fit(self._matrix(X), y)
        n = self._classes(y)
        trees = []
        for est in model.estimators_:
            t = est.tree_
            fractions = t.value[:, 0, :] / np.clip(t.value[:, 0, :].sum(axis=1, keepdims=True), 1e-12, None)
            value = np.zeros((t.node_count, n))
            value[:, model.classes_] = fractions
            trees.append(
                {
                    "feature": np.maximum(t.feature, 0),
                    "threshold": t.threshold,
                    "left": t.children_left,
                    "right": t.children_right,
                    "value": value,
                    "nan_left": np.zeros(t.node_count, bool),
                }
            )
        self.trees = Trees.stack(trees)

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        # scikit-learn's trees compare float32 features with float64 thresholds
        leaves = self.trees.leaves(self._matrix(X).astype(np.float32).astype(np.float64))
        return self.trees.value[leaves].mean(axis=1)


class ExtraTrees(RandomForest):
    """Extremely randomised trees (scikit-learn's ExtraTreesClassifier) on one vector per episode: each split's
    threshold drawn at random, each tree grown on the whole train split."""

    name = "extra-trees"

    def _estimator(self) -> Any:
        from sklearn.ensemble import ExtraTreesClassifier

        return ExtraTreesClassifier


class BoostingConfig(Config):
    learning_rate: float = Field(0.1, gt=0, le=1, description="shrinkage of each tree's contribution")
    max_iter: int = Field(200, ge=1, le=10000, description="boosting rounds (trees per class)")
    max_leaf_nodes: int | None = Field(15, ge=2, description="leaves of each tree (none: unbounded)")
    max_depth: int | None = Field(None, ge=1, description="depth of each tree (none: bounded by max_leaf_nodes)")
    min_samples_leaf: int = Field(
        5,
        ge=1,
        description="fewest episodes in a leaf (scikit-learn's default, 20, is a quarter of a small train split)",
    )
    l2_regularization: float = Field(0.0, ge=0, description="L2 penalty on the leaves' values")
    max_features: float = Field(1.0, gt=0, le=1, description="share of features tried at each split")
    class_weight: Literal["balanced"] | None = Field(
        None, description="balanced: weigh each class inversely to its share"
    )
    early_stopping: bool = Field(False, description="stop on a held-out part of the train split")
    validation_fraction: float = Field(0.1, gt=0, lt=1, description="that part's share (with early_stopping)")
    seed: int | None = Field(None, description="none: the split's seed")


class GradientBoosting(_TreeHead):
    """Gradient-boosted trees (scikit-learn's HistGradientBoostingClassifier) on one vector per episode."""

    name = "gradient-boosting"
    baseline: np.ndarray | None = None  # the raw score before any tree, per class (one for a binary fit)
    classes: np.ndarray | None = None  # the class indices the fit saw

    def __init__(self, config: BoostingConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"max_iter": 10, "min_samples_leaf": 1}

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.ensemble import HistGradientBoostingClassifier

        c = self.config
        model = HistGradientBoostingClassifier(
            learning_rate=c.learning_rate,
            max_iter=c.max_iter,
            max_leaf_nodes=c.max_leaf_nodes,
            max_depth=c.max_depth,
            min_samples_leaf=c.min_samples_leaf,
            l2_regularization=c.l2_regularization,
            max_features=c.max_features,
            class_weight=c.class_weight,
            early_stopping=c.early_stopping,
            validation_fraction=c.validation_fraction if c.early_stopping else None,
            random_state=self._seed(),
        )
        model.fit(self._matrix(X), y)
        per_round = len(model._predictors[0])  # 1 for two classes, else one tree per class
        trees = []
        for rnd in model._predictors:
            for k, predictor in enumerate(rnd):
                nodes = predictor.nodes
                if nodes["is_categorical"].any():
                    raise FwError("gradient-boosting: a categorical split cannot be saved as arrays")
                value = np.zeros((len(nodes), per_round))
                value[:, k] = np.where(nodes["is_leaf"], nodes["value"], 0.0)
                trees.append(
                    {
                        "feature": nodes["feature_idx"],
                        "threshold": nodes["num_threshold"],
                        "left": np.where(nodes["is_leaf"], -1, nodes["left"].astype(np.int64)),
                        "right": np.where(nodes["is_leaf"], -1, nodes["right"].astype(np.int64)),
                        "value": value,
                        "nan_left": nodes["missing_go_to_left"],
                    }
                )
        self.trees = Trees.stack(trees)
        self.baseline = np.asarray(model._baseline_prediction, np.float64).reshape(-1)
        self.classes = np.asarray(model.classes_, np.int64)
        self.n_classes = self._classes(y)

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        leaves = self.trees.leaves(self._matrix(X))
        raw = self.baseline + self.trees.value[leaves].sum(axis=1)
        if len(self.classes) == 2 and raw.shape[1] == 1:
            p = 1.0 / (1.0 + np.exp(-raw[:, 0]))
            seen = np.stack([1 - p, p], axis=1)
        else:
            seen = softmax(raw)
        out = np.zeros((len(X), self.n_classes))
        out[:, self.classes] = seen
        return out

    def _extra(self) -> dict[str, np.ndarray]:
        return {"baseline": self.baseline, "classes": self.classes}

    def parameter_count(self) -> int:
        """Every split's threshold, every leaf's value (one score: each tree is of one class) and the baseline score of
        every class."""
        if self.trees is None:
            return 0
        inner = self.trees.left >= 0
        return int(inner.sum() + (~inner).sum() + np.size(self.baseline))

    def _restore(self, arrays: dict[str, np.ndarray]) -> None:
        self.baseline, self.classes = arrays["baseline"], arrays["classes"]


@hookimpl
def fw_register(registry):
    registry.add(
        "head",
        "random-forest",
        RandomForest,
        config=ForestConfig,
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
    registry.add(
        "head",
        "extra-trees",
        ExtraTrees,
        config=ExtraTreesConfig,
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
    registry.add(
        "head",
        "gradient-boosting",
        GradientBoosting,
        config=BoostingConfig,
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
