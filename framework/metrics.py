"""Scores as in the thesis: weighted and per-class precision, recall and F-score, the normalised
confusion matrix, mean +- std over seeds, at state (every step) and case (episode) level."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

from .splitresult import SplitResult


def scores(y_true: np.ndarray, y_pred: np.ndarray, classes: list[str]) -> dict[str, Any]:
    """Weighted and per-class precision/recall/F1, accuracy and the row-normalised confusion matrix."""
    labels = list(range(len(classes)))
    p, r, f, support = precision_recall_fscore_support(y_true, y_pred, labels=labels, zero_division=0)
    pw, rw, fw, _ = precision_recall_fscore_support(y_true, y_pred, labels=labels, average="weighted", zero_division=0)
    cm = confusion_matrix(y_true, y_pred, labels=labels).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        cm_norm = np.nan_to_num(cm / cm.sum(axis=1, keepdims=True))
    return {
        "precision_weighted": float(pw),
        "recall_weighted": float(rw),
        "f1_weighted": float(fw),
        "accuracy": float(np.mean(np.asarray(y_true) == np.asarray(y_pred))) if len(y_true) else 0.0,
        "per_class": {
            c: {"precision": float(p[i]), "recall": float(r[i]), "f1": float(f[i]), "support": int(support[i])}
            for i, c in enumerate(classes)
        },
        "confusion": cm.astype(int).tolist(),
        "confusion_normalized": cm_norm.tolist(),
    }


def evaluate(predictions: list[Any], classes: list[str]) -> dict[str, dict[str, Any]]:
    """Case-level scores, and state-level ones when the head labels steps."""
    out = {"case": scores(np.array([p.true for p in predictions]), np.array([p.pred for p in predictions]), classes)}
    if predictions and predictions[0].step_pred is not None:
        out["state"] = scores(
            np.concatenate([p.step_true for p in predictions]),
            np.concatenate([p.step_pred for p in predictions]),
            classes,
        )
        for i, c in enumerate(classes):  # Table 5.1's last row: the mean length of the sequences of each class
            lengths = [len(p.step_pred) for p in predictions if p.true == i]
            out["state"]["per_class"][c]["mean_steps"] = float(np.mean(lengths)) if lengths else float("nan")
    return out


SUMMARY_KEYS = ("precision_weighted", "recall_weighted", "f1_weighted", "accuracy")
LEVELS = ("case", "state")


def mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def _per_key(dicts: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and std over splits of every number the first split has."""
    return {k: mean_std([d[k] for d in dicts if k in d]) for k in dicts[0]}


def aggregate_extras(per_split: list[SplitResult]) -> dict[str, Any]:
    """Mean and std over splits of the timings (seconds), model sizes, components' scores, online and unknown-anomaly
    evaluations, multi-label scores and the scores under test-time noise; the spread between draws."""
    out: dict[str, Any] = {}
    if per_split:
        out["timing"] = _per_key([r.timing for r in per_split])
        out["parameters"] = _per_key([r.parameters for r in per_split])
    components = [r.components for r in per_split if r.components]
    if components:
        out["components"] = _per_key(components)
    online = [r.online for r in per_split if r.online]
    if online:
        flat = [online_metrics(o) for o in online]
        keys = list(dict.fromkeys(k for f in flat for k in f))
        out["online"] = {k: mean_std([f[k] for f in flat if k in f]) for k in keys}
        out["online_table"] = online_table(online)
    unknown = aggregate_unknown(per_split)
    if unknown:
        out["unknown"] = unknown
    multi = [r.multi_label for r in per_split if r.multi_label]
    if multi:
        out["multi_label"] = aggregate_multilabel(multi, list(multi[0]["per_class"]))
    noisy = [r.noise for r in per_split if r.noise]
    if noisy:
        out["noise"] = {p: {k: mean_std([n[p][k] for n in noisy if p in n]) for k in SUMMARY_KEYS} for p in noisy[0]}
    drawn = between_draws(per_split)
    if drawn:
        out["draws"] = drawn
    return out


def between_draws(per_split: list[SplitResult]) -> dict[str, Any]:
    """With ``protocol.draws``: per level, every draw's mean ± std of the weighted F1 over its splits, and the spread
    between the draws (the std of the draws' means; the mean ± std over draws x splits is the summary's)."""
    draws = list(dict.fromkeys(r.draw for r in per_split if r.draw is not None))
    if not draws:
        return {}
    out: dict[str, Any] = {}
    for level in per_split[0].levels:
        per_draw = {str(d): mean_std([r.levels[level]["f1_weighted"] for r in per_split if r.draw == d]) for d in draws}
        means = [v["mean"] for v in per_draw.values()]
        out[level] = {"per_draw": per_draw, "between_draws": mean_std(means)}
    return out


def aggregate(per_split: list[SplitResult], classes: list[str]) -> dict[str, Any]:
    """Mean and std over splits of every headline and per-class score; the mean normalised confusion matrix."""
    out: dict[str, Any] = {}
    for level in per_split[0].levels:
        runs = [r.levels[level] for r in per_split]
        summary = {
            k: {"mean": float(np.mean([r[k] for r in runs])), "std": float(np.std([r[k] for r in runs]))}
            for k in SUMMARY_KEYS
        }
        # a class held out of training (an unknown anomaly) has no identification score in its splits
        scored = [c for c in classes if any(c in r["per_class"] for r in runs)]
        per_class = {
            c: {
                m: mean_std([r["per_class"][c][m] for r in runs if c in r["per_class"]])
                for m in ("precision", "recall", "f1")
            }
            for c in scored
        }
        for c in scored:
            lengths = [r["per_class"][c]["mean_steps"] for r in runs if "mean_steps" in r["per_class"].get(c, {})]
            lengths = [v for v in lengths if not np.isnan(v)]
            if lengths:
                per_class[c]["mean_steps"] = mean_std(lengths)
        out[level] = {
            **summary,
            "per_class": per_class,
            "confusion_normalized": np.mean([r["confusion_normalized"] for r in runs], axis=0).tolist(),
            "confusion": np.sum([r["confusion"] for r in runs], axis=0).astype(int).tolist(),
        }
    return out


PAIRED_TEST = "Wilcoxon signed-rank"


def paired_test(a: list[float], b: list[float]) -> dict[str, Any]:
    """Whether scores ``a`` differ from ``b`` over the same splits: the two-sided Wilcoxon signed-rank test on the
    paired differences (no normality assumed; a handful of seeds is the usual case), with the matched-pairs
    rank-biserial correlation as effect size (-1..1: the share of rank mass where ``a`` wins minus where it loses)
    and the mean difference. With n pairs the smallest possible p is 2 / 2**n, said as ``p_min``."""
    d = np.asarray(a, float) - np.asarray(b, float)
    n = len(d)
    nonzero = d[d != 0]
    out: dict[str, Any] = {
        "test": PAIRED_TEST,
        "n": n,
        "delta": float(np.mean(d)) if n else 0.0,
        "p_min": 2.0 / 2 ** max(len(nonzero), 1),
    }
    if len(nonzero) == 0:
        return {**out, "p": 1.0, "effect": 0.0}
    from scipy.stats import rankdata, wilcoxon

    ranks = rankdata(np.abs(nonzero))
    plus, minus = ranks[nonzero > 0].sum(), ranks[nonzero < 0].sum()
    p = float(wilcoxon(nonzero, zero_method="wilcox", alternative="two-sided").pvalue)
    return {**out, "p": p, "effect": float((plus - minus) / (plus + minus))}


EPISODE_TEST = "exact McNemar"


def mcnemar(a_right: list[bool], b_right: list[bool]) -> dict[str, Any]:
    """Whether two classifiers tested on the same episodes differ in how often they are right: the exact (binomial)
    two-sided McNemar test on the discordant episodes, ``a_only`` (``a`` right where ``b`` is wrong) against
    ``b_only``; the concordant ones carry no information. Pairs must be independent: each episode once."""
    a, b = np.asarray(a_right, bool), np.asarray(b_right, bool)
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    out: dict[str, Any] = {"test": EPISODE_TEST, "n": int(len(a)), "a_only": a_only, "b_only": b_only}
    if a_only + b_only == 0:
        return {**out, "p": 1.0}
    from scipy.stats import binomtest

    return {**out, "p": float(binomtest(min(a_only, b_only), a_only + b_only, 0.5).pvalue)}


def holm(pvalues: dict[str, float], alpha: float = 0.05) -> dict[str, bool]:
    """Holm-Bonferroni: which of several p-values stay significant at ``alpha`` together."""
    out, order = {}, sorted(pvalues, key=lambda key: pvalues[key])
    still = True
    for i, key in enumerate(order):
        still = still and pvalues[key] <= alpha / (len(order) - i)
        out[key] = still
    return out


def online_metrics(online: dict[str, Any]) -> dict[str, float]:
    """The numbers of :func:`evaluate_online` as flat MLflow metric names."""
    out: dict[str, float] = {}

    def put(prefix: str, b: dict[str, Any]) -> None:
        out[f"{prefix}detection_rate"] = b["detection_rate"]
        out[f"{prefix}accuracy_at_detection"] = b["accuracy_at_detection"]
        out[f"{prefix}delay_mean_s"] = b["delay_s"]["mean"]
        out[f"{prefix}delay_median_s"] = b["delay_s"]["median"]
        out[f"{prefix}delay_p90_s"] = b["delay_s"].get("p90", float("nan"))
        out[f"{prefix}early_alarms"] = b.get("early_alarms", float("nan"))
        out[f"{prefix}onset_error_mean_s"] = b["onset_error_s"]["mean"]

    put("online_", online["overall"])
    for c, b in online["per_class"].items():
        put(f"online_{c}_", b)
    out["online_false_alarm_rate"] = online["false_alarms"]["rate"]
    out["online_auroc"] = online.get("auroc", float("nan"))
    out["online_identification_f1"] = online.get("identification", float("nan"))
    for point in online["earliness"]:
        out[f"online_f1_at_{point['after_onset_s']:g}s"] = point["f1_weighted"]
    out["online_latency_p50_ms"] = online["latency_ms"]["p50"]
    out["online_latency_p99_ms"] = online["latency_ms"]["p99"]
    return {k: float(v) for k, v in out.items() if v is not None and np.isfinite(v)}


def online_table(online: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per class and overall, pooled over the splits' test episodes: delay (mean, median s), identification
    accuracy at detection, detection rate, onset error; and the false alarms on safe episodes."""
    rows = [r for o in online for r in o["episodes"]]
    safe_rows = [r for o in online for r in o["episodes"] if r["true"] not in o["per_class"]]
    anomaly_classes = list(dict.fromkeys(c for o in online for c in o["per_class"]))

    def line(subset: list[dict[str, Any]]) -> dict[str, float]:
        alarmed = [r for r in subset if r["detected"] is not None]
        early = [r for r in alarmed if r["onset"] is not None and r["detected_at"] < r["onset"] - 1e-9]
        det = [r for r in alarmed if r not in early]
        timed = [r["detected_at"] - r["onset"] for r in det if r["onset"] is not None]
        err = [
            abs(r["estimated_onset"] - r["onset"])
            for r in det
            if r["onset"] is not None and r["estimated_onset"] is not None
        ]
        nan = float("nan")
        return {
            "episodes": len(subset),
            "detected": len(det),
            "early": len(early),
            "delay_median_s": float(np.median(timed)) if timed else nan,
            "delay_p90_s": float(np.percentile(timed, 90)) if timed else nan,
            "accuracy_at_detection": float(np.mean([r["detected"] == r["true"] for r in det])) if det else nan,
            "onset_error_s": float(np.mean(err)) if err else nan,
        }

    table = {c: line([r for r in rows if r["true"] == c]) for c in anomaly_classes}
    table["all anomalies"] = line([r for r in rows if r["true"] in anomaly_classes])
    table["false alarms"] = {"episodes": len(safe_rows), "detected": sum(r["detected"] is not None for r in safe_rows)}
    return table


# ---- unknown anomalies: known versus unknown ----------------------------------------------------
def auroc(scores_known: np.ndarray, scores_unknown: np.ndarray) -> float:
    """The area under the ROC curve of telling unknown (positive) from known episodes by a score that is higher
    for unknown ones: the chance that an unknown episode scores above a known one (ties count half)."""
    a, b = np.asarray(scores_unknown, float), np.asarray(scores_known, float)
    if not len(a) or not len(b):
        return float("nan")
    above = (a[:, None] > b[None, :]).sum() + 0.5 * (a[:, None] == b[None, :]).sum()
    return float(above / (len(a) * len(b)))


def fpr_at_tpr(scores_known: np.ndarray, scores_unknown: np.ndarray, tpr: float = 0.95) -> float:
    """The share of known episodes called unknown at the threshold that catches ``tpr`` of the unknown ones
    (positives: unknown; the threshold is the largest that reaches the rate)."""
    a, b = np.asarray(scores_unknown, float), np.asarray(scores_known, float)
    if not len(a) or not len(b):
        return float("nan")
    k = int(np.ceil(tpr * len(a)))  # unknown episodes that must score at or above the threshold
    threshold = np.sort(a)[::-1][k - 1]
    return float(np.mean(b >= threshold))


def unknown_metrics(
    scores: dict[str, np.ndarray], is_unknown: np.ndarray, thresholds: dict[str, float] | None = None
) -> dict[str, dict[str, float]]:
    """Per score: AUROC and FPR at 95 % TPR of known versus unknown test episodes, and with the thresholds fitted
    on the training split, the shares of unknown (``tpr_at_threshold``) and known (``fpr_at_threshold``) episodes
    above them."""
    u = np.asarray(is_unknown, bool)
    out = {}
    for name, s in scores.items():
        s = np.asarray(s, float)
        row = {"auroc": auroc(s[~u], s[u]), "fpr95": fpr_at_tpr(s[~u], s[u], 0.95)}
        if thresholds and name in thresholds:
            row["tpr_at_threshold"] = float(np.mean(s[u] > thresholds[name])) if u.any() else float("nan")
            row["fpr_at_threshold"] = float(np.mean(s[~u] > thresholds[name])) if (~u).any() else float("nan")
        out[name] = row
    return out


def aggregate_unknown(per_split: list[SplitResult]) -> dict[str, Any]:
    """Mean and std over splits of every unknown-anomaly metric, overall and per held-out class set (the
    leave-one-class-out table: one row per held-out class)."""
    rows = [r.unknown for r in per_split if r.unknown]
    if not rows:
        return {}

    def stats(subset: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
        return {
            score: {
                m: mean_std(
                    [r["scores"][score][m] for r in subset if not np.isnan(r["scores"][score][m])] or [float("nan")]
                )
                for m in subset[0]["scores"][score]
            }
            for score in subset[0]["scores"]
        }

    held = list(dict.fromkeys(r["held_out"] for r in rows))
    return {
        "all": stats(rows),
        "per_held_out": {h: stats([r for r in rows if r["held_out"] == h]) for h in held},
        "chosen": rows[0]["chosen"],
    }


# ---- simultaneous anomalies: sets of classes ---------------------------------------------------
def multilabel_scores(y_true: np.ndarray, y_pred: np.ndarray, classes: list[str]) -> dict[str, Any]:
    """Indicator matrices N x C (1: the class happened / was decided): per-class precision, recall and F-score,
    their macro mean, subset accuracy (the whole set right) and Hamming loss (the share of wrong class bits)."""
    t, p = np.asarray(y_true, bool), np.asarray(y_pred, bool)
    per_class = {}
    for i, c in enumerate(classes):
        tp, fp, fn = int((t[:, i] & p[:, i]).sum()), int((~t[:, i] & p[:, i]).sum()), int((t[:, i] & ~p[:, i]).sum())
        prec = tp / (tp + fp) if tp + fp else 0.0
        rec = tp / (tp + fn) if tp + fn else 0.0
        per_class[c] = {
            "precision": prec,
            "recall": rec,
            "f1": 2 * prec * rec / (prec + rec) if prec + rec else 0.0,
            "support": int(t[:, i].sum()),
        }
    present = [c for c in classes if per_class[c]["support"]]
    return {
        "subset_accuracy": float(np.mean(np.all(t == p, axis=1))) if len(t) else 0.0,
        "hamming_loss": float(np.mean(t != p)) if t.size else 0.0,
        "f1_macro": float(np.mean([per_class[c]["f1"] for c in present])) if present else 0.0,
        "per_class": per_class,
    }


def aggregate_multilabel(runs: list[dict[str, Any]], classes: list[str]) -> dict[str, Any]:
    """Mean and std over splits of the multi-label scores (each split's :func:`multilabel_scores`)."""
    out: dict[str, Any] = {k: mean_std([r[k] for r in runs]) for k in ("subset_accuracy", "hamming_loss", "f1_macro")}
    out["per_class"] = {
        c: {m: mean_std([r["per_class"][c][m] for r in runs]) for m in ("precision", "recall", "f1")} for c in classes
    }
    for part in ("combined", "single"):  # the same scores on the episodes with two anomalies / with one label
        sub = [r[part] for r in runs if r.get(part)]
        if sub:
            out[part] = {k: mean_std([r[k] for r in sub]) for k in ("subset_accuracy", "hamming_loss", "f1_macro")}
    return out
