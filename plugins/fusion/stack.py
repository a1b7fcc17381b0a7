"""Decision-level late fusion (stacking): a classifier per stream, their class probabilities side by side.

Each stream's vector gets its own multinomial logistic regression (standardised, class weights balanced, its ``C``
the one of ``C`` with the least class-weighted out-of-fold log-loss on the train split). The fused vector of an
episode is every stream's class log-probabilities (floored at 1e-4), stream after stream: S x C numbers that the
head — a logistic regression, say — learns to weigh. On the train split they are out of fold (each episode's from
the classifiers fitted and standardised without its fold; ``folds`` folds, stratified where a class can be spread
over them, a group — a recording, or an episode with its prefix cuts — kept in one fold), so that the head learns how
far each stream can be trusted on episodes it has not seen, not how well it remembers the ones it has (Wolpert 1992,
"Stacked generalization"; the late fusion by classifier scores of multimodal event detection).

Where late-concat puts 20 000 vision numbers beside 80 audio and 14 gripper ones before one classifier, which then
leans on the widest stream, this gives each stream the same say: its own seven probabilities.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import DataError, FwError
from fw.framework.openset import softmax
from fw.plugins.classifiers.classical import UNSEEN, linear_arrays, linear_count

FLOOR = 1e-4


class LateStackConfig(Config):
    C: list[float] = Field(
        [0.01, 0.1, 1.0],
        min_length=1,
        max_length=20,
        description="inverse regularisation strengths tried for each stream's logistic regression; "
        "each stream keeps the one with the least out-of-fold log-loss on the train split",
    )
    folds: int = Field(
        5,
        ge=2,
        le=20,
        description="folds of the train split for the out-of-fold probabilities "
        "(stratified, groups kept whole; fewer when it has fewer groups)",
    )
    class_weight: bool = Field(True, description="balanced class weights in each stream's classifier")
    max_iter: int = Field(
        3000, ge=10, le=100_000, description="iterations of each stream's logistic regression (lbfgs)"
    )

    @field_validator("C")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        bad = [c for c in v if not (math.isfinite(c) and c > 0)]
        if bad:
            raise ValueError(f"every C must be a finite number > 0 ({bad[0]} is not)")
        return v


class LateStack:
    """One logistic regression per stream; the fused vector is their class log-probabilities (out of fold on the
    train split)."""

    def __init__(self, config: LateStackConfig):
        self.config = config
        self.n_classes = 0
        self.order: list[str] = []
        self.models: dict[str, dict[str, np.ndarray]] = {}  # per stream: mean, std, coef, intercept
        self.chosen: dict[str, float] = {}  # per stream: the C it kept

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.n_classes = len(classes)

    # ---- one stream's classifier
    def _fit_one(self, Z: np.ndarray, y: np.ndarray, C: float) -> tuple[np.ndarray, np.ndarray]:
        from sklearn.linear_model import LogisticRegression

        present = np.unique(y)
        if len(present) == 1:  # nothing to fit: that class always (scikit-learn refuses one class)
            intercept = np.full(self.n_classes, UNSEEN)
            intercept[present[0]] = 0.0
            return np.zeros((self.n_classes, Z.shape[1])), intercept
        model = LogisticRegression(
            C=C, max_iter=self.config.max_iter, class_weight="balanced" if self.config.class_weight else None
        )
        # More numbers than episodes (a camera's 1280 channels x statistics beside a few dozen episodes): the L2
        # penalty's optimum lies in the span of the episodes' rows (a part of w orthogonal to every row changes no
        # score and only adds to the penalty; the intercept is not penalised), so fit on the rows' coordinates in
        # that span (n numbers instead of D) and map the weights back: the same model, 20-100 x faster.
        span = None
        if Z.shape[1] > Z.shape[0]:
            _, s, vt = np.linalg.svd(Z, full_matrices=False)
            span = vt[s > s[0] * 1e-10] if s.size and s[0] > 0 else None  # (all zero: nothing to reduce)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # lbfgs' ConvergenceWarning: max_iter is the user's to raise
            model.fit(Z if span is None else Z @ span.T, y)
        coef, intercept = linear_arrays(model, self.n_classes, Z.shape[1] if span is None else span.shape[0])
        return (coef, intercept) if span is None else (coef @ span, intercept)

    @staticmethod
    def _log_proba(Z: np.ndarray, coef: np.ndarray, intercept: np.ndarray) -> np.ndarray:
        return np.log(np.maximum(softmax(Z @ coef.T + intercept), FLOOR))

    @staticmethod
    def _matrix(name: str, feats: list[Features]) -> np.ndarray:
        if any(f.kind != "vector" for f in feats):
            raise FwError(
                f"late-stack: stream '{name}' gives sequences; end its chain with an encoder that gives one "
                f"vector per episode from fixed features (pool)"
            )
        dims = {f.dim for f in feats}
        if len(dims) != 1:
            raise DataError(f"late-stack: stream '{name}' gave vectors of different widths {sorted(dims)}")
        V = np.stack([np.asarray(f.values, np.float64) for f in feats])
        if not np.all(np.isfinite(V)):
            raise DataError(
                f"late-stack: stream '{name}' holds NaN or inf in {int((~np.isfinite(V)).any(1).sum())} episode(s)"
            )
        return V

    def _folds(self, y: np.ndarray, groups: list[str] | None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Stratified folds that keep a group (a recording, or an episode with its prefix cuts) in one fold."""
        from sklearn.model_selection import GroupKFold, StratifiedGroupKFold

        n = len(y)
        g = np.asarray(groups if groups is not None else [str(i) for i in range(n)])
        n_groups = len(np.unique(g))
        if n_groups < 2:
            raise DataError(
                f"late-stack: out-of-fold probabilities need at least 2 train episodes in 2 groups (got "
                f"{n} episode(s) in {n_groups} group(s))"
            )
        k = int(min(self.config.folds, n_groups))
        stratified = np.bincount(y).max() >= k  # else no class can be spread over the folds
        splitter = StratifiedGroupKFold(k, shuffle=True, random_state=0) if stratified else GroupKFold(k)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a class with fewer episodes than folds: sklearn says so
            return list(splitter.split(np.zeros(n), y, g))

    def _loss(self, oof: np.ndarray, y: np.ndarray) -> float:
        """The out-of-fold log-loss, each class weighted as the classifiers weigh it (balanced, or by its count)."""
        per = -oof[np.arange(len(y)), y]
        if not self.config.class_weight:
            return float(per.mean())
        return float(np.mean([per[y == c].mean() for c in np.unique(y)]))

    @staticmethod
    def _scale(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return V.mean(0), V.std(0) + 1e-9

    def fit(
        self, features: dict[str, list[Features]], y: np.ndarray, groups: list[str] | None = None
    ) -> list[Features]:
        """Fit every stream's classifier on the train split; return its episodes' out-of-fold log-probabilities
        (each fold's classifier standardised and fitted without the fold; ``groups`` kept whole in a fold)."""
        y = np.asarray(y, int)
        n = len(y)
        self.n_classes = self.n_classes or int(y.max()) + 1
        self.order = list(features)
        folds = self._folds(y, groups)
        out = []
        for name in self.order:
            V = self._matrix(name, features[name])
            best: tuple[float, float, np.ndarray] | None = None
            for C in self.config.C:
                oof = np.zeros((n, self.n_classes))
                for train, held in folds:
                    mean, std = self._scale(V[train])
                    oof[held] = self._log_proba(
                        (V[held] - mean) / std, *self._fit_one((V[train] - mean) / std, y[train], C)
                    )
                loss = self._loss(oof, y)
                if best is None or loss < best[0] - 1e-12:
                    best = (loss, C, oof)
            _, C, oof = best
            mean, std = self._scale(V)
            coef, intercept = self._fit_one((V - mean) / std, y, C)
            self.models[name] = {"mean": mean, "std": std, "coef": coef, "intercept": intercept}
            self.chosen[name] = C
            out.append(oof)
        fused = np.concatenate(out, axis=1)
        return [Features.vector(row) for row in fused]

    def combine(self, features: dict[str, Features]) -> Features:
        if not self.models:
            raise FwError("late-stack: combine before fit (it learns a classifier per stream on the train split)")
        if list(features) != self.order:
            raise DataError(
                f"late-stack: fitted on the streams {', '.join(self.order)} in that order, given "
                f"{', '.join(features) or 'none'} (a saved model of another study, or a damaged one?)"
            )
        parts = []
        for name in self.order:
            m = self.models[name]
            v = self._matrix(name, [features[name]])
            if v.shape[1] != len(m["mean"]):
                raise DataError(
                    f"late-stack: stream '{name}' gives {v.shape[1]} numbers; it was fitted on {len(m['mean'])}"
                )
            parts.append(self._log_proba((v - m["mean"]) / m["std"], m["coef"], m["intercept"])[0])
        return Features.vector(np.concatenate(parts))

    def parameter_count(self) -> int:
        """Every stream's logistic regression: its weights and intercepts."""
        return sum(linear_count(m["coef"], m["intercept"]) for m in self.models.values())

    def state(self) -> dict[str, Any]:
        out: dict[str, Any] = {"order": self.order, "n_classes": self.n_classes, "chosen": self.chosen}
        for name, m in self.models.items():
            out.update({f"{name}.{k}": v for k, v in m.items()})
        return out

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what ``state`` gave; a state whose arrays do not fit together is refused (a damaged file)."""

        def damaged(why: str) -> DataError:
            return DataError(f"late-stack: the saved state is damaged ({why}); train the model again with fw run")

        try:
            order, n_classes = [str(n) for n in state["order"]], int(state["n_classes"])
            models = {
                n: {k: np.asarray(state[f"{n}.{k}"], np.float64) for k in ("mean", "std", "coef", "intercept")}
                for n in order
            }
        except (KeyError, TypeError, ValueError) as exc:
            raise damaged(f"{type(exc).__name__}: {exc}") from None
        if not order or n_classes < 1:
            raise damaged("no streams or no classes")
        for n, m in models.items():
            d = m["mean"].shape
            if (
                len(d) != 1
                or m["std"].shape != d
                or m["coef"].shape != (n_classes, d[0])
                or m["intercept"].shape != (n_classes,)
            ):
                raise damaged(f"stream '{n}': arrays of shapes {[m[k].shape for k in m]} do not fit together")
            if not all(np.all(np.isfinite(v)) for v in m.values()) or np.any(m["std"] <= 0):
                raise damaged(f"stream '{n}': NaN, inf or a scale <= 0")
        self.order, self.n_classes, self.models = order, n_classes, models
        self.chosen = dict(state.get("chosen", {}))


@hookimpl
def fw_register(registry):
    registry.add(
        "fusion",
        "late-stack",
        LateStack,
        config=LateStackConfig,
        tags={"input": "vector", "output": "vector", "trainer": "fit", "learns": True},
    )
