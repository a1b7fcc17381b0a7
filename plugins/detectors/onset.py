"""``onset-classifier``: has the anomaly begun by this tick? A classifier of the prefix's running summaries, trained
on the labelled training episodes (their ticks before the onset and the safe episodes' ticks against the ticks after
an anomaly's onset).

The execution monitors of Park et al. learn normal executions only; fw's training splits also hold anomalous
executions with their onsets, and the identifier shows how much the per-stream summaries of an episode say. This
detector carries them over to every tick, as early classification of time series does (Xing, Pei and Keogh, "Early
classification on time series", KAIS 2012): each tick's features are the newest row, the running mean, maximum and
minimum of the rows so far and the change of the newest row since the first second, updated in constant time per
tick; a logistic regression (scikit-learn, class-balanced) separates the ticks at and after an onset from the
others, and its log-odds is the score. The threshold is calibrated like every other detector's, on held-out safe
episodes for the study's false-alarm budget.

Reads the detector's streams (by default each of the study's streams up to its first vector or trained encoder);
fitted on every training episode (``fit_on: all``) — the anomalous ones need their onset."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl

from .scaling import Scaler


class OnsetConfig(Config):
    C: float = Field(0.05, gt=0, description="inverse L2 strength of the logistic regression")
    baseline: int = Field(
        10,
        ge=1,
        le=1000,
        description="ticks whose mean is the episode's start (the change is "
        "measured from it; 10: the first second at 0.1 s)",
    )
    every: int = Field(2, ge=1, le=100, description="train on every N-th tick of each episode")
    min_std: float = Field(0.05, gt=0, description="smallest scale of a feature")
    max_iter: int = Field(300, ge=10, le=10000, description="iterations of the logistic regression's solver")
    smooth: int = Field(
        1,
        ge=1,
        le=100,
        description="the score is the mean log-odds of the last N ticks (1: the tick's own), and no score before "
        "the N-th tick (a warm-up of N - 1 ticks): a lone noisy tick of a safe execution counts for 1/N of "
        "itself, an anomaly that lasts keeps its score (N = 3 adds about a tick of delay at 0.1 s)",
    )


class _Running:
    """The prefix's running summaries: constant work per tick."""

    def __init__(self, baseline: int):
        self.n, self.baseline = 0, baseline
        self.sum = self.max = self.min = self.start = None

    def push(self, row: np.ndarray) -> np.ndarray:
        row = np.asarray(row, dtype=np.float64)
        if self.n == 0:
            self.sum, self.max, self.min, self.start = row.copy(), row.copy(), row.copy(), row.copy()
        else:
            self.sum += row
            np.maximum(self.max, row, out=self.max)
            np.minimum(self.min, row, out=self.min)
            if self.n < self.baseline:
                self.start += (row - self.start) / (self.n + 1)
        self.n += 1
        return np.concatenate([row, self.sum / self.n, self.max, self.min, row - self.start])


class _Stepper:
    def __init__(self, owner: "OnsetClassifier"):
        self.owner, self.running = owner, _Running(owner.config.baseline)
        self.last: deque[float] = deque(maxlen=owner.config.smooth)

    def push(self, row: np.ndarray) -> float:
        self.last.append(self.owner.score(self.running.push(self.owner.scaler(row))))
        if len(self.last) < (self.last.maxlen or 1):  # warming up: a partial window would count its ticks fully
            return float("nan")
        return float(np.mean(self.last))


class OnsetClassifier:
    """Whether the anomaly has begun by this tick: a classifier of the prefix's running summaries, fitted on labels."""

    def __init__(self, config: OnsetConfig):
        self.config = config
        self.scaler = Scaler(config.min_std)
        self.safe: int | None = None
        self.coef: np.ndarray | None = None
        self.intercept = 0.0
        self.mean: np.ndarray | None = None
        self.scale: np.ndarray | None = None

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.safe = classes.index(safe_class) if safe_class in classes else None

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        from sklearn.linear_model import LogisticRegression

        self.scaler.fit([np.asarray(x) for x in X])
        feats, labels = [], []
        for rows, label, onset in zip(X, y, onsets):
            running = _Running(self.config.baseline)
            f = np.stack([running.push(r) for r in self.scaler(rows)])
            begun = np.zeros(len(f), dtype=int)
            if self.safe is not None and int(label) != self.safe:
                if onset is None:  # an anomaly without a known onset: no tick of it is taken as normal or not
                    continue
                begun[onset:] = 1
            feats.append(f[:: self.config.every])
            labels.append(begun[:: self.config.every])
        F, L = np.concatenate(feats), np.concatenate(labels)
        if len(set(L.tolist())) < 2:
            raise ValueError(
                "the training episodes hold no tick after an anomaly's onset (or none before): the "
                "onset classifier needs both; give it anomalous episodes with onsets"
            )
        self.mean, self.scale = F.mean(axis=0), np.maximum(F.std(axis=0), 1e-6)
        model = LogisticRegression(C=self.config.C, class_weight="balanced", max_iter=self.config.max_iter)
        model.fit((F - self.mean) / self.scale, L)
        self.coef, self.intercept = model.coef_[0].astype(np.float64), float(model.intercept_[0])

    def score(self, features: np.ndarray) -> float:
        if self.coef is None or self.mean is None or self.scale is None:
            raise RuntimeError("onset-classifier is not fitted")
        return float(((features - self.mean) / self.scale) @ self.coef + self.intercept)

    def online(self) -> _Stepper:
        return _Stepper(self)

    def state(self) -> dict[str, Any]:
        return {
            **self.scaler.state(),
            "coef": self.coef,
            "mean": self.mean,
            "scale": self.scale,
            "intercept": self.intercept,
            "safe": self.safe,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.scaler.load_state(state)
        self.coef, self.mean, self.scale = (np.asarray(state[k], dtype=np.float64) for k in ("coef", "mean", "scale"))
        self.intercept, self.safe = float(state["intercept"]), state.get("safe")


@hookimpl
def fw_register(registry):
    registry.add(
        "detector", "onset-classifier", OnsetClassifier, config=OnsetConfig, tags={"input": "streams", "fit_on": "all"}
    )
