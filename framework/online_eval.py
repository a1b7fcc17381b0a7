"""A study's ``evaluate: {online: ...}``: every test episode replayed through the monitor, and the figures a robot
user picks a method by (detection rate, delay, false alarms, identification at the detection, earliness)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .episodes import Episode
from .messages import LiveEpisode, episode_messages
from .monitor import OnlineSettings, run_online


def _prediction_at(row: dict[str, Any], at: float, classes: list[str], safe: int | None) -> int:
    """What the monitor said by time ``at``: the detected class once detected, the end-of-task decision after
    the end, else the safe class."""
    if row["detected_at"] is not None and row["detected_at"] <= at + 1e-9:
        return classes.index(row["detected"])
    if at >= row["end"]:
        return classes.index(row["final"])
    return safe if safe is not None else classes.index(row["final"])


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"mean": float("nan"), "median": float("nan"), "p90": float("nan"), "n": 0}
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "n": int(len(v)),
    }


def tick_auroc(rows: list[dict[str, Any]]) -> float:
    """The detector's scores as a tick classifier: ticks at or after the true onset of an anomalous episode against
    every tick of the safe episodes and the ticks before the onset (a tick without a score ranks lowest)."""
    pos: list[float] = []
    neg: list[float] = []
    for r in rows:
        if r["anomalous"] and r["onset"] is None:  # which of its ticks are anomalous is not known: left out
            continue
        for t, s in zip(r["tick_times"], r["scores"]):
            s = -np.inf if s is None or not np.isfinite(s) else s
            (pos if r["onset"] is not None and r["anomalous"] and t >= r["onset"] else neg).append(s)
    if not pos or not neg:
        return float("nan")
    from sklearn.metrics import roc_auc_score

    y = np.r_[np.ones(len(pos)), np.zeros(len(neg))]
    v = np.r_[pos, neg]
    finite = np.isfinite(v)
    low = v[finite].min() - 1.0 if finite.any() else 0.0
    return float(roc_auc_score(y, np.where(finite, v, low)))


def evaluate_online(pipe: Any, episodes: list[Episode], spec: Any) -> dict[str, Any]:
    """Algorithm 1 over every episode (as fast as possible, to the end of each; the first alarm is the detection):
    per class and overall the detection rate (an alarm at or after the true onset), the delay from the true onset
    (median, 90th percentile), alarms before the onset, identification at the detection, the onset error; false
    alarms on safe episodes; the detector's AUROC over ticks; the identification F1 at the detection (an episode
    without a detection counts as safe) and the earliness curve (weighted F at seconds after the onset)."""
    from .metrics import scores

    settings = OnlineSettings(spec.tick, spec.threshold, spec.persistence, spec.background_lag)
    classes, safe = pipe.classes, pipe.index.get(pipe.safe_class)
    rows = []
    latencies: list[float] = []
    identify_ms: list[float] = []
    modalities = sorted(
        {p.modality for p in pipe.plan.streams.values()}
        | set(pipe.detection.modalities if pipe.detection is not None else ())
    )
    for ep in episodes:
        live = LiveEpisode(ep.id, episode_messages(ep, modalities), label=ep.label, onset=ep.onset)
        result = run_online(pipe, live, settings, stop_at_detection=False, window=spec.window)
        s = result["summary"]
        ticks = result["ticks"]
        latencies.extend(r["latency_ms"] for r in ticks[1:] if "identify_ms" not in r)  # the first: one-time set-up
        if "identify_ms" in s:
            identify_ms.append(s["identify_ms"])
        rows.append(
            {
                "episode": ep.id,
                "true": ep.label,
                "onset": ep.onset,
                "detected_at": s["detected_at"],
                "anomalous": ep.label != pipe.safe_class,
                "detected": s["class"] if s["detected"] else None,
                "estimated_onset": s["onset"],
                "final": s["final_class"],
                "end": ticks[-1]["t"] if ticks else 0.0,
                "tick_times": [r["t"] for r in ticks],
                "scores": [r.get("score") for r in ticks],
            }
        )
    anomalies = [r for r in rows if r["anomalous"]]

    def block(subset: list[dict[str, Any]]) -> dict[str, Any]:
        alarmed = [r for r in subset if r["detected"] is not None]
        early = [r for r in alarmed if r["onset"] is not None and r["detected_at"] < r["onset"] - 1e-9]
        det = [r for r in alarmed if r not in early]
        tim = [r for r in det if r["onset"] is not None]
        est = [r for r in tim if r["estimated_onset"] is not None]
        return {
            "episodes": len(subset),
            "detection_rate": len(det) / len(subset) if subset else float("nan"),
            "accuracy_at_detection": float(np.mean([r["detected"] == r["true"] for r in det])) if det else float("nan"),
            "delay_s": _stats([r["detected_at"] - r["onset"] for r in tim]),
            "early_alarms": len(early),
            "onset_error_s": _stats([abs(r["estimated_onset"] - r["onset"]) for r in est]),
        }

    safe_rows = [r for r in rows if not r["anomalous"]]
    out: dict[str, Any] = {
        "overall": block(anomalies),
        "per_class": {c: block([r for r in anomalies if r["true"] == c]) for c in classes if c != pipe.safe_class},
    }
    out["false_alarms"] = {
        "safe_episodes": len(safe_rows),
        "alarms": sum(r["detected"] is not None for r in safe_rows),
        "rate": float(np.mean([r["detected"] is not None for r in safe_rows])) if safe_rows else float("nan"),
    }
    out["auroc"] = tick_auroc(rows)
    y_true = np.array([classes.index(r["true"]) for r in rows])
    # what the monitor said when it stopped the robot (the detected class), or safe when it never alarmed
    at_detection = np.array(
        [
            classes.index(r["detected"])
            if r["detected"] is not None
            else (safe if safe is not None else classes.index(r["final"]))
            for r in rows
        ]
    )
    out["identification"] = scores(y_true, at_detection, classes)["f1_weighted"]
    reference = (
        float(np.median([r["onset"] for r in anomalies if r["onset"] is not None]))
        if any(r["onset"] is not None for r in anomalies)
        else 0.0
    )
    curve = []
    for after in spec.after_onset:
        y_pred = np.array(
            [
                _prediction_at(r, (r["onset"] if r["onset"] is not None else reference) + after, classes, safe)
                for r in rows
            ]
        )
        curve.append({"after_onset_s": float(after), "f1_weighted": scores(y_true, y_pred, classes)["f1_weighted"]})
    out["earliness"] = curve
    lat = np.asarray(latencies or [0.0])
    out["latency_ms"] = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
    if identify_ms:
        out["identify_ms"] = {"p50": float(np.percentile(identify_ms, 50)), "max": float(np.max(identify_ms))}
    out["detector"] = (
        pipe.detection.summary()
        if pipe.detection is not None
        else {
            "detector": "probability-rule",
            "reads": "probabilities",
            "threshold": spec.threshold,
            "persistence": spec.persistence,
            "method": "own",
        }
    )
    out["episodes"] = [{k: v for k, v in r.items() if k not in ("tick_times", "scores")} for r in rows]
    return out


def earliness_png(curves: dict[str, list[list[dict[str, float]]]], title: str, path: Path) -> Path:
    """Weighted F against seconds after the onset: one line per row (mean over splits, band: ± std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import textwrap

    # several rows: the legend goes below the axes, each name wrapped (long row names over the curves hid them)
    names = {label: textwrap.fill(label, 70, break_long_words=False) for label in curves}
    legend_lines = sum(n.count("\n") + 1 for n in names.values()) if len(curves) > 1 else 0
    fig, ax = plt.subplots(figsize=(6.4, 3.8 + 0.16 * legend_lines), dpi=110)
    cmap = plt.get_cmap("tab10" if len(curves) <= 10 else "tab20")
    for i, (label, per_split) in enumerate(curves.items()):
        x = np.array([p["after_onset_s"] for p in per_split[0]])
        f = np.array([[p["f1_weighted"] for p in c] for c in per_split])
        mean, std = f.mean(0), f.std(0)
        colour = cmap(i % cmap.N)
        ax.plot(x, mean * 100, marker="o", label=names[label], color=colour)
        ax.fill_between(x, (mean - std) * 100, (mean + std) * 100, alpha=0.15, color=colour)
    ax.set_xlabel("seconds after the anomaly's onset")
    ax.set_ylabel("weighted F-score (%)")
    ax.set_ylim(0, 100)
    ax.set_title("\n".join(textwrap.wrap(title, 80)), fontsize=9)  # a row's long label stays inside the picture
    ax.grid(alpha=0.3)
    if len(curves) > 1:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")  # the legend below kept whole
    plt.close(fig)
    return path
