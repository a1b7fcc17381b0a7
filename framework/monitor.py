"""``fw monitor``'s loop: Algorithm 1 over one live episode, tick by tick, and what it writes.

:func:`run_online` feeds a source's messages to an :class:`~fw.framework.session.OnlineSession` (the identifier),
checks for a detection at every tick and stops there; :func:`timeline_png` draws the tick rows, :func:`write_log`
stores them (JSONL) with the summary.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .decision import onset_of
from .messages import LiveEpisode, Message
from .session import OnlineSession

class Detector:
    """An anomaly class is detected once it is the most probable with probability >= ``threshold`` on
    ``persistence`` consecutive ticks."""

    def __init__(self, safe: int | None, threshold: float, persistence: int):
        self.safe, self.threshold, self.persistence = safe, threshold, persistence
        self.candidate: int | None = None
        self.run = 0

    def update(self, probs: np.ndarray | None) -> int | None:
        if probs is None:
            return None
        c = int(np.argmax(probs))
        if c != self.safe and probs[c] >= self.threshold:
            self.run = self.run + 1 if c == self.candidate else 1
            self.candidate = c
        else:
            self.candidate, self.run = None, 0
        return self.candidate if self.run >= self.persistence else None


@dataclass
class OnlineSettings:
    tick: float = 0.1
    threshold: float = 0.8
    persistence: int = 3
    background_lag: float = 0.2  # s a background encoder (a frame CNN) may take before the decision needs it; 0: on the tick
    background_wait: bool = True  # a tick waits for the background features due (False: takes what is ready, never waits)


def run_online(pipe: Any, live: LiveEpisode, settings: OnlineSettings, stop_at_detection: bool = True,
               speed: float | None = None, window: int | None = None,
               on_tick: Callable[[dict[str, Any]], None] | None = None,
               on_message: Callable[[Message], None] | None = None) -> dict[str, Any]:
    """Algorithm 1 over one live episode. Returns the tick rows and the summary (``ticks``, ``summary``).
    ``on_tick`` sees every tick's row, ``on_message`` every message as it arrives (a live view)."""
    session = OnlineSession(pipe, window, settings.background_lag, settings.background_wait)
    detector = Detector(session.safe, settings.threshold, settings.persistence)
    classes = pipe.classes
    rows: list[dict[str, Any]] = []
    detection: dict[str, Any] | None = None
    started = time.perf_counter()
    next_tick = settings.tick
    last_t = 0.0

    def tick(t: float, final: bool = False) -> dict[str, Any] | None:
        nonlocal detection
        if speed:
            wait = started + t / speed - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        t0, c0 = time.perf_counter(), time.thread_time()
        if final:
            result, decision = session.finish(t)
        else:
            result, decision = session.tick(t), None
        latency, cpu = time.perf_counter() - t0, time.thread_time() - c0
        found = detector.update(result.probs) if detection is None else None
        row: dict[str, Any] = {"t": round(t, 4), "probs": None if result.probs is None else
                               {c: round(float(p), 5) for c, p in zip(classes, result.probs)},
                               "detected": detection is not None or found is not None,
                               "class": classes[int(np.argmax(result.probs))] if result.probs is not None else None,
                               "steps": result.new_steps, "latency_ms": round(latency * 1000, 3),
                               "cpu_ms": round(cpu * 1000, 3)}
        if session.background:  # the workers' CPU for the features this tick took back, and the tick's wait for them
            cpu_ms, wait_ms = session.take_background_ms()
            row["background_cpu_ms"], row["wait_ms"] = round(cpu_ms, 3), round(wait_ms, 3)
            row["background_behind"] = sum(b.behind for b in session.background.values())
        if found is not None:
            detection = {"t": t, "class": classes[found], "onset": session.onset(found) if session.steps else None}
            row["class"] = classes[found]
            row["onset"] = detection["onset"]
        rows.append(row)
        if on_tick:
            on_tick(row)
        return decision

    decision = None
    try:
        for msg in live.messages:
            while msg.t > next_tick + 1e-9:
                tick(next_tick)
                last_t = next_tick
                next_tick = round(next_tick + settings.tick, 9)
                if detection is not None and stop_at_detection:
                    break
            if detection is not None and stop_at_detection:
                break
            session.push(msg)
            if on_message:
                on_message(msg)
            last_t = max(last_t, msg.t)
        if detection is None or not stop_at_detection:
            decision = tick(max(last_t, next_tick if next_tick <= last_t + settings.tick else last_t), final=True)
    finally:
        session.close()
        live.close()
    if decision is None:  # stopped at the detection: the decision is the detection
        decision = {"pred": classes.index(detection["class"]), "probs": session.current}
    truth = live.label
    summary: dict[str, Any] = {
        "episode": live.id, "detected": detection is not None,
        "detected_at": None if detection is None else round(detection["t"], 4),
        "class": detection["class"] if detection else classes[decision["pred"]],
        "final_class": classes[decision["pred"]],
        "onset": None if detection is None or detection["onset"] is None else round(detection["onset"], 4),
        "true": truth, "true_onset": live.onset, "source": dict(live.meta), "ticks": len(rows), "lag_s": session.lag_s,
        "lags_s": session.lags, "background": sorted(session.background),
        "settings": {"tick": settings.tick, "threshold": settings.threshold, "persistence": settings.persistence,
                     "window": window, "background_lag": settings.background_lag,
                     "background_wait": settings.background_wait},
    }
    if getattr(pipe, "detector", None) is not None:  # unknown anomalies: the decided tick's probabilities (msp)
        from .openset import unknown_from_probs
        at = next((list(r["probs"].values()) for r in rows if r["detected"] and r["probs"]), None)
        at = at if at is not None else decision["probs"]
        if at is not None:
            summary["unknown"] = unknown_from_probs(pipe.detector, np.asarray(at, dtype=float))
    if detection is not None and live.onset is not None:
        summary["delay_s"] = round(detection["t"] - live.onset, 4)
    if detection is not None and detection["onset"] is not None and live.onset is not None:
        summary["onset_error_s"] = round(detection["onset"] - live.onset, 4)
    if session.steps and "step_pred" in decision and truth is not None:
        pred_cls = decision["pred"]
        if pred_cls != session.safe:
            onset = onset_of(decision["step_times"], decision["step_pred"], pred_cls)
            summary["final_onset"] = None if onset is None else round(onset, 4)
    # the first tick also pays one-time set-up (lazy imports, JIT compilation, weights): reported on its own
    latencies = np.array([r["latency_ms"] for r in rows[1:]]) if len(rows) > 1 else np.zeros(1)
    summary["latency_ms"] = {"p50": float(np.percentile(latencies, 50)), "p99": float(np.percentile(latencies, 99)),
                             "max": float(latencies.max()), "first_tick": rows[0]["latency_ms"] if rows else 0.0}
    return {"ticks": rows, "summary": summary, "decision": decision}


# ---- the picture ----------------------------------------------------------------------------------------


def timeline_png(rows: list[dict[str, Any]], summary: dict[str, Any], classes: list[str], path: Path) -> Path:
    """Class probabilities over time, the detection, the estimated and the true onset."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=110)
    t = np.array([r["t"] for r in rows if r["probs"] is not None])
    for c in classes:
        p = np.array([r["probs"][c] for r in rows if r["probs"] is not None])
        if len(p):
            ax.plot(t, p, label=c, lw=1.6 if p.max() > 0.3 else 0.9)
    threshold = summary["settings"]["threshold"]
    ax.axhline(threshold, color="grey", lw=0.8, ls=":", label=f"threshold {threshold:g}")
    if summary.get("true_onset") is not None:
        ax.axvline(summary["true_onset"], color="black", ls="--", lw=1.2, label=f"true onset {summary['true_onset']:.2f} s")
    if summary.get("detected"):
        ax.axvline(summary["detected_at"], color="magenta", lw=2.0,
                   label=f"detected {summary['class']} at {summary['detected_at']:.2f} s")
    if summary.get("onset") is not None:
        ax.axvline(summary["onset"], color="magenta", ls=":", lw=1.6, label=f"estimated onset {summary['onset']:.2f} s")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(left=0.0)
    ax.set_xlabel("time in the episode (s)")
    ax.set_ylabel("probability")
    truth = f", labelled {summary['true']}" if summary.get("true") else ""
    ax.set_title(f"{summary['episode']}{truth}: {'detected ' + summary['class'] if summary['detected'] else 'no anomaly detected'}"
                 f" (final decision {summary['final_class']})", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_log(rows: list[dict[str, Any]], summary: dict[str, Any], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    log = out / f"{summary['episode']}.jsonl"
    with open(log, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    doc = out / f"{summary['episode']}.summary.json"
    doc.write_text(json.dumps(summary, indent=1))
    return log, doc

