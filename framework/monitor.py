"""``fw monitor``'s loop: Algorithm 1 over one live episode, tick by tick, and what it writes.

:func:`run_online` routes a source's messages to the study's detector (a :class:`~fw.framework.detection.Watch`) and,
where the detector reads the identifier's probabilities (``probability-rule``, also what runs for a study without
``detect:``), to an :class:`~fw.framework.session.OnlineSession`. Every tick the detector scores; at its alarm the
identifier labels the history up to that tick (the most probable anomaly class), the onset is estimated, the source
is asked to stop the robot (``halt``, where it has one) and the monitor stops. :func:`timeline_png` draws the tick
rows, :func:`write_log` stores them (JSONL) with the summary.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .decision import onset_of
from .errors import ComponentError, DataError, FwError
from .messages import LiveEpisode, Message, check_message, history, message_shape, tick_batches
from .session import OnlineSession


@dataclass
class OnlineSettings:
    tick: float = 0.1
    threshold: float = 0.8
    persistence: int = 3
    background_lag: float = (
        0.2  # s a background encoder (a frame CNN) may take before the decision needs it; 0: on the tick
    )
    background_wait: bool = (
        True  # a tick waits for the background features due (False: takes what is ready, never waits)
    )


def rule_detection(pipe: Any, settings: OnlineSettings) -> Any:
    """A study without ``detect:``: the ``probability-rule`` detector with the settings' threshold and persistence."""
    from .detection import FittedDetection
    from .registry import load_registry

    registry = load_registry()
    rule = registry.build(
        "detector", "probability-rule", {"threshold": settings.threshold, "persistence": settings.persistence}
    )
    rule.bind(pipe.classes, pipe.safe_class)
    return FittedDetection(
        "probability-rule",
        rule,
        "probabilities",
        settings.tick,
        settings.threshold,
        {"method": "own", "false_alarms": None},
    )


def _anomaly_class(probs: np.ndarray, safe: int | None) -> int:
    """The most probable anomaly class (a detection says something went wrong; the identifier says what)."""
    p = np.asarray(probs, dtype=np.float64).copy()
    if safe is not None and len(p) > 1:
        p[safe] = -np.inf
    return int(np.argmax(p))


def identify(pipe: Any, episode: Any) -> tuple[np.ndarray, float | None]:
    """The identifier on the history so far: its class probabilities and, for a per-step head, the onset of the
    most probable anomaly class (the first step of its first run)."""
    pred = pipe.predict([episode])[0]
    probs = np.asarray(pred.probs, dtype=np.float64)
    onset = None
    if pred.step_pred is not None and pred.step_times is not None:
        onset = onset_of(
            np.asarray(pred.step_times),
            np.asarray(pred.step_pred),
            _anomaly_class(probs, pipe.index.get(pipe.safe_class)),
        )
    return probs, onset


def _finite(probs: Any, t: float, episode: str) -> Any:
    """The model's class probabilities, checked: a NaN or infinite one never becomes a decision."""
    if probs is not None and not np.isfinite(np.asarray(probs, dtype=np.float64)).all():
        raise ComponentError(
            f"{episode}: the model's class probabilities at {t:.2f} s are not finite (NaN or "
            "infinite): the monitor stops without a decision (check the components' outputs on this "
            "stream)"
        )
    return probs


def run_online(
    pipe: Any,
    live: LiveEpisode,
    settings: OnlineSettings,
    stop_at_detection: bool = True,
    speed: float | None = None,
    window: int | None = None,
    on_tick: Callable[[dict[str, Any]], None] | None = None,
    on_message: Callable[[Message], None] | None = None,
    on_detect: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Algorithm 1 over one live episode. Returns the tick rows and the summary (``ticks``, ``summary``).
    ``on_tick`` sees every tick's row, ``on_message`` every message as it arrives (a live view), ``on_detect`` the
    detection (class, time, episode) the moment it happens (``fw monitor --on-detect``)."""
    fitted = pipe.detection if pipe.detection is not None else rule_detection(pipe, settings)
    watch = fitted.watch()
    per_tick = fitted.reads == "probabilities"  # the identifier steps every tick (else: once, at the detection)
    session = OnlineSession(pipe, window, settings.background_lag, settings.background_wait) if per_tick else None
    tick_s = settings.tick if pipe.detection is None else fitted.tick
    classes = pipe.classes
    safe = pipe.index.get(pipe.safe_class)
    modalities = sorted({p.modality for p in pipe.plan.streams.values()})
    seen: dict[str, list[Message]] = {m: [] for m in modalities}  # the history the identifier labels at a detection
    rows: list[dict[str, Any]] = []
    detection: dict[str, Any] | None = None
    halted: dict[str, Any] | None = None
    started = time.perf_counter()
    current: np.ndarray | None = None

    def tick(t: float, final: bool) -> dict[str, Any] | None:
        nonlocal detection, current, halted
        if speed:
            wait = started + t / speed - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        t0, c0 = time.perf_counter(), time.thread_time()
        decision = None
        probs: Any = None  # the identifier's class probabilities at this tick (with a per-tick session)
        if session is not None:
            result, decision = session.finish(t) if final else (session.tick(t), None)
            probs = current = _finite(result.probs, t, live.id)
            steps = result.new_steps
        else:
            steps = 0
        score, alarm = watch.tick(t, probs, final)  # after a detection too (--no-stop; the ticks' AUROC)
        found = None
        if alarm and detection is None:
            halt = getattr(live, "halt", None)
            if stop_at_detection and halt is not None:
                halted = halt(t)  # the robot first: the source stops it (the sim source halts the arm)
            problem = None
            if session is not None:
                at_probs = probs
                onset = session.onset(_anomaly_class(at_probs, safe)) if session.steps else None
            else:
                t_id = time.perf_counter()
                try:
                    at_probs, onset = identify(pipe, history(live.id, seen))
                    at_probs = _finite(at_probs, t, live.id)
                except FwError as exc:  # e.g. a stream the identifier reads has not sent anything yet
                    at_probs, onset, problem = None, None, str(exc)
                current = at_probs
            found = _anomaly_class(at_probs, safe) if at_probs is not None else None
            est = watch.onset() if onset is None and session is None else onset
            detection = {
                "t": t,
                "class": classes[found] if found is not None else None,
                "onset": est,
                "score": score,
                "probs": None if at_probs is None else {c: round(float(p), 5) for c, p in zip(classes, at_probs)},
            }
            if problem:
                detection["identify_error"] = problem
            if session is None:
                detection["identify_ms"] = round((time.perf_counter() - t_id) * 1000, 3)
        latency, cpu = time.perf_counter() - t0, time.thread_time() - c0
        row: dict[str, Any] = {
            "t": round(t, 4),
            "probs": None if probs is None else {c: round(float(p), 5) for c, p in zip(classes, probs)},
            "score": None if not np.isfinite(score) else round(score, 6),
            "detected": detection is not None,
            "class": classes[int(np.argmax(probs))] if probs is not None else None,
            "steps": steps,
            "latency_ms": round(latency * 1000, 3),
            "cpu_ms": round(cpu * 1000, 3),
        }
        if session is not None and session.background:  # the workers' CPU for the features taken back, the wait
            cpu_ms, wait_ms = session.take_background_ms()
            row["background_cpu_ms"], row["wait_ms"] = round(cpu_ms, 3), round(wait_ms, 3)
            row["background_behind"] = sum(b.behind for b in session.background.values())
        if detection is not None and detection["t"] == t:
            row["class"] = detection["class"]
            row["onset"] = detection["onset"]
            if detection.get("identify_ms") is not None:
                row["identify_ms"] = detection["identify_ms"]
            if on_detect:
                on_detect({"class": detection["class"] or "unidentified", "t": t, "episode": live.id})
        rows.append(row)
        if on_tick:
            on_tick(row)
        return decision

    decision = None
    wanted = set(modalities) | set(fitted.modalities)
    arrived: set[str] = set()

    def checked() -> Any:
        """The source's messages, each checked before anything reads it; a source that fails says so in one line."""
        last_t = 0.0
        shapes: dict[str, tuple[int, ...] | None] = {}
        stream = iter(live.messages)
        while True:
            try:
                msg = next(stream)
            except StopIteration:
                return
            except FwError:
                raise
            except Exception as exc:
                raise DataError(
                    f"{live.id}: the source failed after {last_t:.2f} s: {type(exc).__name__}: {exc}".splitlines()[0]
                ) from None
            problem = check_message(msg, last_t)
            if problem is None:
                shape, first = message_shape(msg), shapes.setdefault(msg.modality, message_shape(msg))
                if shape != first:
                    what = "reading" if len(first or ()) == 1 else "frame"
                    problem = (
                        f"the '{msg.modality}' {what} at {msg.t:.4f} s has shape {shape}, the first one had "
                        f"{first}: every {what} of a stream has the same"
                    )
            if problem:
                raise DataError(f"{live.id}: {problem}; the monitor stops (fix the source or the recording)")
            last_t = msg.t
            arrived.add(msg.modality)
            yield msg

    try:
        for t, batch, last in tick_batches(checked(), tick_s):
            for msg in batch:
                watch.push(msg)
                if session is not None:
                    session.push(msg)
                elif msg.modality in seen:
                    seen[msg.modality].append(msg)
                if on_message:
                    on_message(msg)
            decision = tick(t, last)
            if detection is not None and stop_at_detection:
                decision = None
                break
        missing = sorted(wanted - arrived)
        if missing and detection is None:  # "no anomaly" would be a claim about sensors never heard
            raise DataError(
                f"{live.id}: the source sent no {', '.join(missing)} message(s) in the whole episode, and "
                f"the model reads {', '.join(sorted(wanted))}: no decision (check the source's topics or "
                "the recording's streams)"
            )
        if decision is None and (detection is None or not stop_at_detection) and session is None:
            probs, _ = identify(pipe, history(live.id, seen)) if any(seen.values()) else (None, None)
            probs = _finite(probs, rows[-1]["t"] if rows else 0.0, live.id)
            if probs is not None:
                decision = {"pred": int(np.argmax(probs)), "probs": probs}
    finally:
        if session is not None:
            session.close()
        live.close()
    if decision is None:  # stopped at the detection: the decision is the detection
        decision = {
            "pred": classes.index(detection["class"]) if detection and detection["class"] else (safe or 0),
            "probs": current if current is not None else None,
        }
    truth = live.label
    summary: dict[str, Any] = {
        "episode": live.id,
        "detected": detection is not None,
        "detected_at": None if detection is None else round(detection["t"], 4),
        "class": detection["class"] if detection else classes[decision["pred"]],
        "final_class": classes[decision["pred"]],
        "onset": None if detection is None or detection["onset"] is None else round(detection["onset"], 4),
        "true": truth,
        "true_onset": live.onset,
        "source": dict(live.meta),
        "ticks": len(rows),
        "lag_s": session.lag_s if session is not None else 0.0,
        "lags_s": session.lags if session is not None else {},
        "background": sorted(session.background) if session is not None else [],
        "detector": fitted.summary(),
        "settings": {
            "tick": tick_s,
            "threshold": fitted.threshold,
            "persistence": settings.persistence,
            "window": window,
            "background_lag": settings.background_lag,
            "background_wait": settings.background_wait,
        },
    }
    if detection is not None:
        summary["score_at_detection"] = detection["score"]
        summary["identified"] = detection["probs"]
        if "identify_error" in detection:
            summary["identify_error"] = detection["identify_error"]
        if "identify_ms" in detection:
            summary["identify_ms"] = detection["identify_ms"]
    if halted is not None:
        summary["halted"] = halted
    if getattr(pipe, "detector", None) is not None:  # unknown anomalies: the decided tick's probabilities (msp)
        from .openset import unknown_from_probs

        at = list(detection["probs"].values()) if detection is not None and detection["probs"] else decision["probs"]
        if at is not None:
            summary["unknown"] = unknown_from_probs(pipe.detector, np.asarray(at, dtype=float))
    if detection is not None and live.onset is not None:
        summary["delay_s"] = round(detection["t"] - live.onset, 4)
    if detection is not None and detection["onset"] is not None and live.onset is not None:
        summary["onset_error_s"] = round(detection["onset"] - live.onset, 4)
    if session is not None and session.steps and "step_pred" in decision and truth is not None:
        pred_cls = decision["pred"]
        if pred_cls != session.safe:
            onset = onset_of(decision["step_times"], decision["step_pred"], pred_cls)
            summary["final_onset"] = None if onset is None else round(onset, 4)
    # the first tick also pays one-time set-up (lazy imports, JIT compilation, weights): reported on its own
    latencies = (
        np.array([r["latency_ms"] for r in rows[1:] if "identify_ms" not in r]) if len(rows) > 1 else np.zeros(1)
    )
    latencies = latencies if len(latencies) else np.zeros(1)
    summary["latency_ms"] = {
        "p50": float(np.percentile(latencies, 50)),
        "p99": float(np.percentile(latencies, 99)),
        "max": float(latencies.max()),
        "first_tick": rows[0]["latency_ms"] if rows else 0.0,
    }
    return {"ticks": rows, "summary": summary, "decision": decision}


# ---- the picture ----------------------------------------------------------------------------------------


def timeline_png(rows: list[dict[str, Any]], summary: dict[str, Any], classes: list[str], path: Path) -> Path:
    """The detector's score against its threshold (a detector that reads the streams) or the identifier's class
    probabilities over time (one that reads them), the detection, the estimated and the true onset, the arm's halt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    det = summary.get("detector") or {}
    scored = det.get("reads") == "streams"
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=110)
    threshold = summary["settings"]["threshold"]
    if scored:
        t = np.array([r["t"] for r in rows if r.get("score") is not None])
        v = np.array([r["score"] for r in rows if r.get("score") is not None])
        ax.plot(t, v, color="tab:blue", lw=1.4, label=f"{det.get('detector')} score")
        ax.axhline(
            threshold,
            color="red",
            lw=1.0,
            ls=":",
            label=f"threshold {threshold:.3g} (calibrated for {det.get('false_alarms', 0) * 100:g} % false alarms)",
        )
        ax.set_ylabel("anomaly score")
        top = max([threshold] + v.tolist()) if len(v) else threshold
        low = min([0.0] + v.tolist()) if len(v) else 0.0
        ax.set_ylim(low - 0.05 * (top - low + 1e-9), top + 0.1 * (top - low + 1e-9))
    else:
        t = np.array([r["t"] for r in rows if r["probs"] is not None])
        for c in classes:
            p = np.array([r["probs"][c] for r in rows if r["probs"] is not None])
            if len(p):
                ax.plot(t, p, label=c, lw=1.6 if p.max() > 0.3 else 0.9)
        ax.axhline(threshold, color="grey", lw=0.8, ls=":", label=f"threshold {threshold:g}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("probability")
    if summary.get("true_onset") is not None:
        ax.axvline(
            summary["true_onset"], color="black", ls="--", lw=1.2, label=f"true onset {summary['true_onset']:.2f} s"
        )
    if summary.get("detected"):
        ax.axvline(
            summary["detected_at"],
            color="magenta",
            lw=2.0,
            label=f"detected {summary['class']} at {summary['detected_at']:.2f} s",
        )
    if summary.get("onset") is not None:
        ax.axvline(summary["onset"], color="magenta", ls=":", lw=1.6, label=f"estimated onset {summary['onset']:.2f} s")
    halted = summary.get("halted")
    if halted and halted.get("halted_at") is not None:
        ax.axvline(
            halted["halted_at"],
            color="tab:orange",
            lw=2.4,
            alpha=0.8,
            label=f"arm halted at {halted['halted_at']:.2f} s",
        )
    ax.set_xlim(left=0.0)
    ax.set_xlabel("time in the episode (s)")
    truth = f", labelled {summary['true']}" if summary.get("true") else ""
    ax.set_title(
        f"{summary['episode']}{truth}: {'detected ' + summary['class'] if summary['detected'] else 'no anomaly detected'}"
        f" (final decision {summary['final_class']})",
        fontsize=10,
    )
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
