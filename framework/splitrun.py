"""One split of a study: train a pipeline on the split's train episodes, test it on its test episodes and score it
(at each level, under pixel dropout, on held-out classes, multi-label, online), with the prediction rows of every
test episode and step. The runner calls it in fw's own process and a worker's task calls it on another.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .compose import Plan
from .episodes import EpisodeSet
from .metrics import SUMMARY_KEYS, evaluate
from .pipeline import Pipeline
from .protocol import Split
from .robustness import pixel_dropout
from .splitresult import SplitResult


def _widen(predictions: list[Any], known: list[str], classes: list[str]) -> list[Any]:
    """Predictions of a model trained on the ``known`` classes, with indices and probabilities over all classes."""
    if known == classes:
        return predictions
    to = np.array([classes.index(c) for c in known])
    for p in predictions:
        p.true = int(to[p.true]) if p.true >= 0 else p.true
        p.pred = int(to[p.pred])
        wide = np.zeros(len(classes))
        wide[to] = np.asarray(p.probs)
        p.probs = wide
        if p.step_pred is not None:
            p.step_pred = to[p.step_pred]
            p.step_true = to[p.step_true] if p.step_true is not None else None
            if p.step_probs is not None:
                steps = np.zeros((len(p.step_probs), len(classes)))
                steps[:, to] = p.step_probs
                p.step_probs = steps
    return predictions


def run_split(
    plan: Plan, data: EpisodeSet, split: Split, epoch_callbacks=(), lines=None
) -> tuple[Pipeline, SplitResult]:
    """Train on the split's train episodes, test on its test episodes. With classes held out (``split.unknown``) the
    model knows the other classes only: identification is scored on the known test episodes, and the
    unknown-anomaly scores on all of them (known versus unknown)."""
    train = [data.episodes[i] for i in split.train]
    everything = [data.episodes[i] for i in split.test]
    test = [e for e in everything if e.label not in split.unknown]
    unknown_test = [e for e in everything if e.label in split.unknown]
    known = [c for c in data.classes if c not in split.unknown]
    pipe = Pipeline(plan, known, data.safe_class, seed=split.seed, fingerprint=data.fingerprint)
    pipe.fit(train, epoch_callbacks, lines)
    predictions = _widen(pipe.predict(test), known, data.classes)
    scored = evaluate(predictions, data.classes)
    for level in scored.values():  # a held-out class is never identified: no score of it
        for c in split.unknown:
            level["per_class"].pop(c, None)
    result = SplitResult(scored["case"], scored.get("state"), split.draw)
    if pipe.detector is not None:
        unknown_predictions = _widen(pipe.predict(unknown_test), known, data.classes)
        for ep, p in zip(unknown_test, unknown_predictions):
            p.true = data.classes.index(ep.label)
        both = predictions + unknown_predictions
        scores = {name: np.array([p.unknown[name] for p in both]) for name in both[0].unknown} if both else {}
        is_unknown = np.array([False] * len(predictions) + [True] * len(unknown_predictions))
        if split.unknown:
            from .metrics import unknown_metrics

            result.unknown = {
                "held_out": "+".join(split.unknown),
                "chosen": pipe.detector.chosen,
                "scores": unknown_metrics(scores, is_unknown, pipe.detector.thresholds),
            }
        predictions = both
    result.timing = dict(pipe.timing)
    result.parameters = pipe.parameters()
    if pipe.detection is not None:  # the detector's threshold and how it was calibrated (saved with the model too)
        result.detection = {**pipe.detection.summary(), "maxima": pipe.detection.calibration.get("maxima")}
    result.components = pipe.component_scores(test) or None
    noise: dict[str, dict[str, float]] = {}
    for p in plan.study.robustness.pixel_dropout:
        if p == 0:
            under_noise = result.case
        else:
            noisy = [pixel_dropout(ep, p, split.seed) for ep in test]
            under_noise = evaluate(_widen(pipe.predict(noisy), known, data.classes), data.classes)["case"]
        noise[f"{p:g}"] = {k: under_noise[k] for k in SUMMARY_KEYS}
    result.noise = noise or None
    if plan.study.multi_label is not None:  # sets of classes: every test episode, and those with one / two labels
        from .metrics import multilabel_scores

        truth, decided = pipe.label_sets(test), np.stack([p.labels for p in predictions[: len(test)]])
        several = np.array([len(e.label_set) > 1 for e in test])
        result.multi_label = multilabel_scores(truth, decided, known)
        for part, keep in (("combined", several), ("single", ~several)):
            if keep.any():
                result.multi_label[part] = multilabel_scores(truth[keep], decided[keep], known)
    result.predictions, result.step_predictions = prediction_rows(predictions, data.classes, split)
    if plan.study.evaluate.online is not None:
        from .online_eval import evaluate_online

        result.online = evaluate_online(pipe, test, plan.study.evaluate.online)
    result.history = pipe.history
    return pipe, result


def prediction_rows(
    predictions: list[Any], classes: list[str], split: Split
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every test episode (split, seed, episode, true, predicted, each class' probability) and, where the head
    labels steps, every step (with its time) the same way."""

    def label(i: int) -> str:
        return classes[i] if 0 <= i < len(classes) else ""

    episodes, steps = [], []
    for p in predictions:
        row = {
            "split": split.name,
            "seed": split.seed,
            "episode": p.episode,
            "true": label(p.true),
            "predicted": label(p.pred),
        }
        if p.labels is not None:  # multi-label: the decided set of classes
            row["predicted_set"] = "+".join(c for c, on in zip(classes, p.labels) if on)
        if p.unknown is not None:  # the unknown-anomaly scores, and whether the fitted threshold calls it unknown
            row.update({f"unknown_{k}": v for k, v in p.unknown.items()})
        episodes.append({**row, **{f"p_{c}": float(v) for c, v in zip(classes, np.asarray(p.probs).ravel())}})
        if p.step_pred is None:
            continue
        probs = p.step_probs if p.step_probs is not None else np.eye(len(classes))[p.step_pred]
        for k, pred in enumerate(p.step_pred):
            steps.append(
                {
                    "split": split.name,
                    "seed": split.seed,
                    "episode": p.episode,
                    "step": k,
                    "time": float(p.step_times[k]) if p.step_times is not None else float(k),
                    "true": label(int(p.step_true[k])) if p.step_true is not None else "",
                    "predicted": label(int(pred)),
                    **{f"p_{c}": float(v) for c, v in zip(classes, probs[k])},
                }
            )
    return episodes, steps
