"""The decision: a pipeline's class probabilities -> each episode's :class:`Prediction`.

A head that labels every step (``decision: majority-vote``) gives per-step labels; the episode's
class is then their majority vote (thesis Algorithm 3). Otherwise the head's episode probabilities
decide directly (``decision: episode``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contract import Decision


@dataclass
class Prediction:
    episode: str
    true: int
    pred: int
    probs: np.ndarray
    step_true: np.ndarray | None = None
    step_pred: np.ndarray | None = None
    step_times: np.ndarray | None = None
    step_probs: np.ndarray | None = None  # steps x classes (one-hot for heads that give labels only)
    unknown: dict[str, float] | None = None  # the unknown-anomaly scores (framework/openset.py), when fitted
    labels: np.ndarray | None = None  # multi-label studies: the decided class set (a 0/1 row over the classes)


def majority_vote(step_labels: np.ndarray, n_classes: int, safe: int | None = None) -> tuple[int, np.ndarray]:
    """Algorithm 3: every step votes with equal weight; the class with most votes wins (ties: lowest index).

    With ``safe`` (the thesis' form) only the anomaly classes are voted for: the episode is the anomaly with
    most steps, and safe only when no step is an anomaly. Returns the class and the vote shares."""
    votes = np.bincount(np.asarray(step_labels, dtype=int), minlength=n_classes).astype(float)
    shares = votes / max(votes.sum(), 1.0)
    if safe is not None:
        anomalies = votes.copy()
        anomalies[safe] = 0
        return (int(np.argmax(anomalies)) if anomalies.sum() else safe), shares
    return int(np.argmax(votes)), shares


class MajorityVote(Decision):
    """``decision: majority-vote``: the steps vote (``vote: anomalies`` passes the safe class to vote over
    the anomaly classes only)."""

    def decide(self, step_pred: np.ndarray, n_classes: int, safe: int | None) -> tuple[int, np.ndarray]:
        return majority_vote(step_pred, n_classes, safe)


def predictions(
    ids: list[str],
    y: np.ndarray,
    y_steps: list[np.ndarray] | None,
    probs: list[np.ndarray],
    step_times: list[np.ndarray | None] | None,
    decision: Decision | None,
    safe: int | None,
) -> list[Prediction]:
    """One Prediction per episode. ``probs``: per-step (T x C) with a ``decision``, else episode (C) ones."""
    out = []
    for i, episode in enumerate(ids):
        p = np.asarray(probs[i])
        if decision is not None:
            step_pred = p.argmax(axis=-1)
            pred, votes = decision.decide(step_pred, p.shape[-1], safe)
            out.append(
                Prediction(
                    episode,
                    int(y[i]),
                    pred,
                    votes,
                    y_steps[i] if y_steps else None,
                    step_pred,
                    step_times[i] if step_times else None,
                    p,
                )
            )
        else:
            out.append(Prediction(episode, int(y[i]), int(p.argmax()), p))
    return out


def decision_for(name: str) -> Decision | None:
    """The study's ``decision`` by name; None for ``episode`` (the head's episode label stands)."""
    return MajorityVote() if name == "majority-vote" else None


def decide_set(scores: np.ndarray, threshold: float, safe: int | None) -> np.ndarray:
    """Simultaneous anomalies: every class whose score reaches ``threshold`` (per-class sigmoids, or one softmax
    model's probabilities), the best class when none does; the safe class only when no anomaly class is decided.
    A 0/1 row over the classes."""
    chosen = scores >= threshold
    if not chosen.any():
        chosen[int(np.argmax(scores))] = True
    if safe is not None and chosen[safe] and chosen.sum() > 1:
        chosen[safe] = False
    return chosen.astype(np.int8)


def onset_of(times: np.ndarray, step_pred: np.ndarray, cls: int, persistence: int = 1) -> float | None:
    """The time the anomaly ``cls`` started: the first step of the first run of ``persistence`` steps labelled so."""
    run = 0
    for i, label in enumerate(np.asarray(step_pred)):
        run = run + 1 if int(label) == cls else 0
        if run >= persistence:
            return float(times[i - run + 1])
    return None
