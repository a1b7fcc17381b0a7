"""What a run leaves behind: per split its result, predictions, confusion matrices and model; per run the
results, pictures, mean learning curve and flattened metrics in MLflow; the explanation pictures."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from . import report
from .episodes import EpisodeSet, storage_of
from .errors import FwError
from .metrics import SUMMARY_KEYS
from .persist import save_pipeline
from .pipeline import Pipeline
from .splitresult import SplitResult
from .study import Study
from .tracking import Tracker

HISTORY_KEYS = ("train_loss", "val_loss", "train_acc", "val_acc")


def write_rows(path: Path, rows: list[dict[str, Any]]) -> Path | None:
    if not rows:
        return None
    import csv

    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def read_rows(path: Path) -> list[dict[str, Any]]:
    import csv

    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            if k in ("seed", "step"):
                r[k] = int(v)
            elif k.startswith(("p_", "unknown_")) or k == "time":
                r[k] = float(v)
    return rows


def mean_curve(histories: dict[str, list[dict[str, float]]]) -> list[dict[str, float]]:
    """The per-epoch mean over splits (over the splits still training at that epoch)."""
    longest = max((len(h) for h in histories.values()), default=0)
    rows = []
    for epoch in range(longest):
        at = [h[epoch] for h in histories.values() if len(h) > epoch]
        row: dict[str, float] = {"epoch": epoch}
        for key in HISTORY_KEYS:
            values = [r[key] for r in at if key in r]
            if values:
                row[f"mean_{key}"] = float(np.mean(values))
        rows.append(row)
    return rows


def resolved_yaml(doc: dict[str, Any], env: dict[str, Any]) -> str:
    import yaml

    head = "".join(f"# {k}: {v}\n" for k, v in env.items())
    return "# the study as run, with every default; what it ran on:\n" + head + yaml.safe_dump(doc, sort_keys=False)


STREAMS_FILE = "streams.json"  # beside a saved model: the table columns and frame sizes each stream was trained on


def save_stream_columns(folder: Path, pipe: Pipeline, episode: Any) -> None:
    """The columns (by name) of every table stream the model reads, so that `fw predict` matches them by name, and
    the size of every frame stream's frames, so that it can say when new frames are unlike them."""
    doc = {}
    for name, stream in pipe.plan.streams.items():
        found = next((s for s in episode.streams.values() if s.modality == stream.modality), None)
        columns = getattr(found, "columns", None) if found is not None else None
        doc[name] = {"modality": stream.modality, "columns": list(columns) if columns else None}
        if found is not None and storage_of(stream.modality) == "images" and len(found.data):
            doc[name]["frame_size"] = [int(n) for n in np.asarray(found.data[0]).shape[:2]]
    (folder / STREAMS_FILE).write_text(json.dumps(doc, indent=1))


def split_artifacts(
    tracker: Tracker,
    child: str,
    folder: Path,
    study: Study,
    name: str,
    result: SplitResult,
    classes: list[str],
    pipe: Pipeline | None,
    train_episode: Any = None,
) -> None:
    write_split_folder(folder, study, name, result, classes, pipe, train_episode)
    tracker.artifact(child, folder)


def write_split_folder(
    folder: Path,
    study: Study,
    name: str,
    result: SplitResult,
    classes: list[str],
    pipe: Pipeline | None,
    train_episode: Any = None,
) -> None:
    """A split run's artifacts in ``folder`` (where a worker makes them; the driver logs them)."""
    folder.mkdir()
    (folder / "result.json").write_text(json.dumps(result.to_dict(), indent=1))
    write_rows(folder / "predictions.csv", result.predictions)
    write_rows(folder / "step_predictions.csv", result.step_predictions)
    for level, res in (result.levels if study.tracking.plots else {}).items():
        report.plot_confusion(
            res["confusion_normalized"], classes, f"{study.name} {name} ({level})", folder / f"confusion_{level}.png"
        )
    if pipe is not None:
        save_pipeline(pipe, folder / "model")
        if train_episode is not None:
            save_stream_columns(folder / "model", pipe, train_episode)


def run_artifacts(
    tracker: Tracker,
    run_id: str,
    out: Path,
    study: Study,
    data: EpisodeSet,
    per_split: dict[str, SplitResult],
    summary: dict[str, Any],
    histories: dict[str, list[dict[str, float]]],
    skipped: list[tuple[str, str]],
    extras: dict[str, Any],
) -> None:
    results = {
        "study": study.name,
        "classes": data.classes,
        "splits": list(per_split),
        "summary": summary,
        "per_split": {name: result.to_dict() for name, result in per_split.items()},
        "skipped": skipped,
        **extras,
    }
    report.save_results(out, results)
    if study.tracking.plots:
        run_plots(out, study, data, summary, histories, extras)
    tracker.history(run_id, mean_curve(histories))
    flat = {
        f"{level}_{k}_{stat}": res[k][stat]
        for level, res in summary.items()
        for k in SUMMARY_KEYS
        for stat in ("mean", "std")
    }
    flat["f1_weighted"] = summary["case"]["f1_weighted"]["mean"]
    for k, stat in extras.get("timing", {}).items():
        flat[f"time_{k}_mean"], flat[f"time_{k}_std"] = stat["mean"], stat["std"]
    for p, res in extras.get("noise", {}).items():
        flat[f"noise_{p}_f1_weighted_mean"] = res["f1_weighted"]["mean"]
    for level, drawn in extras.get("draws", {}).items():
        flat[f"{level}_f1_weighted_between_draws_std"] = drawn["between_draws"]["std"]
    for k, stat in extras.get("online", {}).items():
        flat[f"{k}_mean"], flat[f"{k}_std"] = stat["mean"], stat["std"]
    for k in ("subset_accuracy", "hamming_loss", "f1_macro"):
        if k in extras.get("multi_label", {}):
            flat[f"multi_{k}_mean"], flat[f"multi_{k}_std"] = (
                extras["multi_label"][k]["mean"],
                extras["multi_label"][k]["std"],
            )
    unknown = extras.get("unknown", {})
    for score, res in unknown.get("all", {}).items():
        for k, stat in res.items():
            flat[f"unknown_{k}_{score}_mean"], flat[f"unknown_{k}_{score}_std"] = stat["mean"], stat["std"]
    if len(unknown.get("per_held_out", {})) > 1:  # leave-one-class-out: each held-out class' AUROC per score
        for held, scores in unknown["per_held_out"].items():
            for score, res in scores.items():
                flat[f"unknown_auroc_{score}_{re.sub(r'[^A-Za-z0-9_.-]', '_', held)}_mean"] = res["auroc"]["mean"]
    online = {n: r.online["earliness"] for n, r in per_split.items() if r.online is not None}
    if online and study.tracking.plots:
        from .online_eval import earliness_png

        earliness_png(
            {study.name: list(online.values())},
            f"{study.name}: earliness (mean ± std over splits)",
            out / "earliness.png",
        )
    tracker.metrics(run_id, flat)
    for name in (
        "results.json",
        "results.csv",
        "confusion_case.png",
        "confusion_state.png",
        "learning_curves.png",
        "noise_curve.png",
        "earliness.png",
    ):
        if (out / name).exists():
            tracker.artifact(run_id, out / name)


def run_plots(
    out: Path,
    study: Study,
    data: EpisodeSet,
    summary: dict[str, Any],
    histories: dict[str, list[dict[str, float]]],
    extras: dict[str, Any],
) -> None:
    """The run's pictures: noise curve, mean confusion matrices, learning curves."""
    if "noise" in extras:
        report.plot_noise_curve(
            extras["noise"], f"{study.name}: F1 under test-time pixel dropout", out / "noise_curve.png"
        )
    for level, res in summary.items():
        report.plot_confusion(
            res["confusion_normalized"],
            data.classes,
            f"{study.name}: mean normalised confusion ({level})",
            out / f"confusion_{level}.png",
        )
    report.plot_learning_curves(histories, f"{study.name}: learning curves", out / "learning_curves.png")


def explain_run(
    tracker: Tracker,
    run_id: str,
    out: Path,
    study: Study,
    explained: tuple[Pipeline, list[Any]],
    data: EpisodeSet,
    console: Console,
) -> None:
    """Grad-CAM overlays and attention plots of the first test episodes, logged under explain/."""
    folder = out / "explain"
    try:
        paths = explain_pictures(folder, study, explained, data.classes)
    except FwError as exc:
        console.print(f"[yellow]no explanation pictures:[/yellow] {exc}")
        return
    log_explanations(tracker, run_id, folder, len(paths), console)


def explain_pictures(
    folder: Path, study: Study, explained: tuple[Pipeline, list[Any]], classes: list[str]
) -> list[Path]:
    """The pictures of :func:`explain_run` in ``folder`` (where a worker makes them; the driver logs them)."""
    from .explain import explain_episodes

    pipe, test = explained
    if study.explain.per_class:  # the first test episode of each class
        chosen = [next(e for e in test if e.label == c) for c in classes if any(e.label == c for e in test)]
    else:
        chosen = test[: study.explain.episodes]
    return explain_episodes(pipe, chosen, folder, frames=study.explain.frames)


def log_explanations(tracker: Tracker, run_id: str, folder: Path, count: int, console: Console) -> None:
    if count:
        tracker.artifact(run_id, folder, subdir="explain")
        console.print(f"explanations: {count} pictures under explain/ of the run")
