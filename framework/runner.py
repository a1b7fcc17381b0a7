"""`fw run`: a study's protocol, split by split, with results printed, saved and tracked.

A run is an MLflow parent run with one child run per split. An interrupted run is marked
KILLED; `fw run --resume` re-opens the newest unfinished run of the same resolved study and
runs only the splits that have no finished child run.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from . import report
from .compose import Plan, compose
from .episodes import EpisodeSet
from .errors import DataError
from .metrics import SUMMARY_KEYS, aggregate, evaluate
from .pipeline import Pipeline
from .protocol import Split, splits
from .study import Study, flatten
from .tracking import Tracker, resolve_uri

# (split index, epoch, that epoch's metrics) for every epoch of every split, e.g. to prune a trial
EpochHook = Callable[[int, int, dict[str, float]], None]
HISTORY_KEYS = ("train_loss", "val_loss", "train_acc", "val_acc")


@dataclass
class RunResult:
    study: Study
    classes: list[str]
    per_split: dict[str, dict[str, Any]]
    summary: dict[str, Any]
    run_id: str | None = None
    artifact_uri: str | None = None
    skipped: list[tuple[str, str]] = field(default_factory=list)
    resumed: list[str] = field(default_factory=list)

    def objective(self, metric: str) -> float:
        """A summary metric by name: ``f1_weighted`` (case level) or ``state_f1_weighted``, ``case_accuracy`` ..."""
        level, _, name = metric.partition("_")
        if level not in self.summary or name not in SUMMARY_KEYS:
            level, name = "case", metric
        if name not in SUMMARY_KEYS:
            from .errors import FwError
            raise FwError(f"unknown metric '{metric}'; choose from "
                          + ", ".join([*SUMMARY_KEYS, *(f"{lv}_{k}" for lv in self.summary for k in SUMMARY_KEYS)]))
        return float(self.summary[level][name]["mean"])


def config_hash(study: Study) -> str:
    """Identifies a resolved study (tracking settings aside): what `--resume` matches on."""
    doc = {k: v for k, v in study.to_dict().items() if k != "tracking"}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def is_main_process() -> bool:
    """False in the extra processes that DDP launches: they train, they do not report."""
    return int(os.environ.get("LOCAL_RANK", "0")) == 0 and int(os.environ.get("NODE_RANK", "0")) == 0


def load_episodes(plan: Plan, skip_bad: bool, console: Console) -> tuple[EpisodeSet, list[tuple[str, str]]]:
    """The study's data set; bad episodes stop the run unless skipped (and then they are counted)."""
    data = plan.dataset.make().open(plan.study.base_dir)
    if data.problems:
        if not (skip_bad or plan.study.data.skip_bad):
            raise DataError(f"{len(data.problems)} bad episode(s) in {data.root or data.name}; fix them, or run with "
                            "--skip-bad (or data.skip_bad: true) to leave them out:", data.problems)
        console.print(f"[yellow]skipped {len(data.problems)} bad episode(s)[/yellow] (see `fw data check`)")
    missing = [c for c in data.classes if c not in set(data.labels)]
    if missing:
        console.print(f"[yellow]no episodes of class {', '.join(missing)}[/yellow]")
    return data, data.problems


def run_split(plan: Plan, data: EpisodeSet, split: Split, epoch_callbacks=()) -> tuple[Pipeline, dict[str, Any]]:
    train = [data.episodes[i] for i in split.train]
    test = [data.episodes[i] for i in split.test]
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=split.seed, fingerprint=data.fingerprint)
    pipe.fit(train, epoch_callbacks)
    return pipe, evaluate(pipe.predict(test), data.classes)


def _split_metrics(result: dict[str, Any], classes: list[str]) -> dict[str, float]:
    out = {}
    for level, res in result.items():
        for k in SUMMARY_KEYS:
            out[f"{level}_{k}"] = res[k]
        for c in classes:
            out[f"{level}_f1_{c}"] = res["per_class"][c]["f1"]
    out["f1_weighted"] = result["case"]["f1_weighted"]  # the headline: case-level weighted F1
    return out


def _mean_curve(histories: dict[str, list[dict[str, float]]]) -> list[dict[str, float]]:
    """The per-epoch mean over splits (over the splits still training at that epoch)."""
    longest = max((len(h) for h in histories.values()), default=0)
    rows = []
    for epoch in range(longest):
        at = [h[epoch] for h in histories.values() if len(h) > epoch]
        row = {"epoch": epoch}
        for key in HISTORY_KEYS:
            values = [r[key] for r in at if key in r]
            if values:
                row[f"mean_{key}"] = float(np.mean(values))
        rows.append(row)
    return rows


class _NullTracker:
    """Stands in for MLflow in DDP's extra processes."""

    uri = "-"

    def __getattr__(self, name: str) -> Any:
        return lambda *a, **k: None

    def run(self, *a: Any, **k: Any):
        from contextlib import nullcontext
        return nullcontext("-")


def _finished_splits(tracker: Tracker, parent: str) -> dict[str, tuple[str, dict[str, Any], list[dict[str, float]]]]:
    """Splits of a run that already have a FINISHED child: (child id, result, per-epoch history)."""
    done = {}
    children = tracker.client.search_runs([tracker.experiment_id], f"tags.mlflow.parentRunId = '{parent}'")
    with tempfile.TemporaryDirectory() as tmp:
        for child in children:
            name = child.data.tags.get("fw.split")
            if child.info.status != "FINISHED" or not name or name in done:
                continue
            path = tracker.client.download_artifacts(child.info.run_id, "result.json", tmp)
            result = json.loads(Path(path).read_text())
            steps: dict[int, dict[str, float]] = {}
            for key in HISTORY_KEYS:
                for m in tracker.client.get_metric_history(child.info.run_id, key):
                    steps.setdefault(m.step, {"epoch": m.step})[key] = m.value
            done[name] = (child.info.run_id, result, [steps[k] for k in sorted(steps)])
    return done


def _resumable_run(tracker: Tracker, study: Study) -> str | None:
    found = tracker.client.search_runs(
        [tracker.experiment_id],
        f"tags.`fw.config` = '{config_hash(study)}' and tags.`fw.kind` = 'run' and attributes.status != 'FINISHED'",
        order_by=["attributes.start_time DESC"], max_results=1)
    return found[0].info.run_id if found else None


def run(study: Study, tracking_uri: str | None = None, skip_bad: bool = False, console: Console | None = None,
        tags: dict[str, str] | None = None, parent_run: str | None = None, resume: bool = False,
        epoch_hook: EpochHook | None = None, on_start: Callable[[str], None] | None = None,
        name: str | None = None) -> RunResult:
    main = is_main_process()
    console = console or Console()
    if not main:
        console = Console(quiet=True)
    plan = compose(study)
    data, skipped = load_episodes(plan, skip_bad, console)
    all_splits = splits(study.protocol, data.labels, data.groups)
    tracker: Any = Tracker(resolve_uri(tracking_uri, study.tracking.uri), study.tracking.experiment or study.name) \
        if main else _NullTracker()
    previous = _resumable_run(tracker, study) if resume and main else None
    done = _finished_splits(tracker, previous) if previous else {}
    if resume and main:
        console.print(f"resuming run {previous}: {len(done)} of {len(all_splits)} splits already finished"
                      if previous else "nothing to resume: no unfinished run of this study; starting a new one")
    per_split: dict[str, dict[str, Any]] = {name: result for name, (_, result, _) in done.items()}
    histories: dict[str, list[dict[str, float]]] = {name: hist for name, (_, _, hist) in done.items()}
    console.print(f"[b]{study.name}[/b]: {len(data.episodes)} episodes of {len(data.classes)} classes "
                  f"({data.name}), {len(all_splits)} splits, head {plan.head.name}, decision {study.decision}")
    run_tags = {"fw.kind": "run", "fw.study": study.name, "fw.config": config_hash(study), **(tags or {})}
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    with tracker.run(name or f"{study.name} {started}", parent=parent_run, tags=run_tags, run_id=previous) as run_id, \
            tempfile.TemporaryDirectory() as tmp:
        if on_start:
            on_start(run_id)
        out = Path(tmp)
        if not previous:
            tracker.params(run_id, flatten(study.to_dict()))
            (out / "study.yaml").write_text(study.to_yaml())
            tracker.artifact(run_id, out / "study.yaml")
        progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                            console=console, transient=True)
        with progress:
            task = progress.add_task("splits", total=len(all_splits), completed=len(done))
            for index, split in enumerate(all_splits):
                if split.name in done:
                    continue
                progress.update(task, description=split.name)
                hooks = [lambda epoch, m, i=index: epoch_hook(i, epoch, m)] if epoch_hook else []
                with tracker.run(split.name, parent=run_id, tags={"fw.split": split.name, "fw.study": study.name}) as child:
                    tracker.params(child, {"seed": split.seed, "train_size": len(split.train), "test_size": len(split.test)})
                    pipe, result = run_split(plan, data, split, hooks)
                    per_split[split.name] = result
                    histories[split.name] = pipe.history
                    tracker.params(child, {"world_size": pipe.world_size})
                    tracker.history(child, pipe.history)
                    tracker.metrics(child, _split_metrics(result, data.classes))
                    if main:
                        _split_artifacts(tracker, child, out / split.name, study, split.name, result, data.classes,
                                         pipe if study.tracking.save_models else None)
                progress.advance(task)
        order = [s.name for s in all_splits]
        per_split = {name: per_split[name] for name in order}
        summary = aggregate(list(per_split.values()), data.classes)
        if main:
            _run_artifacts(tracker, run_id, out, study, data, per_split, summary, histories, skipped)
        artifact_uri = tracker.artifact_uri(run_id)
    report.print_results(console, summary, data.classes, study.name, len(per_split))
    console.print(f"MLflow run {run_id} in {tracker.uri}\nartifacts: {artifact_uri}")
    return RunResult(study, data.classes, per_split, summary, run_id, artifact_uri, skipped, sorted(done))


def _split_artifacts(tracker: Tracker, child: str, folder: Path, study: Study, name: str, result: dict[str, Any],
                     classes: list[str], pipe: Pipeline | None) -> None:
    folder.mkdir()
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    for level, res in result.items():
        report.plot_confusion(res["confusion_normalized"], classes, f"{study.name} {name} ({level})",
                              folder / f"confusion_{level}.png")
    if pipe is not None:
        pipe.save(folder / "model")
    tracker.artifact(child, folder)


def _run_artifacts(tracker: Tracker, run_id: str, out: Path, study: Study, data: EpisodeSet,
                   per_split: dict[str, Any], summary: dict[str, Any], histories: dict[str, list[dict[str, float]]],
                   skipped: list[tuple[str, str]]) -> None:
    results = {"study": study.name, "classes": data.classes, "splits": list(per_split), "summary": summary,
               "per_split": per_split, "skipped": skipped}
    report.save_results(out, results)
    for level, res in summary.items():
        report.plot_confusion(res["confusion_normalized"], data.classes,
                              f"{study.name}: mean normalised confusion ({level})", out / f"confusion_{level}.png")
    report.plot_learning_curves(histories, f"{study.name}: learning curves", out / "learning_curves.png")
    tracker.history(run_id, _mean_curve(histories))
    flat = {f"{level}_{k}_{stat}": res[k][stat] for level, res in summary.items() for k in SUMMARY_KEYS
            for stat in ("mean", "std")}
    flat["f1_weighted"] = summary["case"]["f1_weighted"]["mean"]
    tracker.metrics(run_id, flat)
    for name in ("results.json", "results.csv", "confusion_case.png", "confusion_state.png", "learning_curves.png"):
        if (out / name).exists():
            tracker.artifact(run_id, out / name)
