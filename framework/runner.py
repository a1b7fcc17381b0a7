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
from .errors import DataError, FwError
from .metrics import SUMMARY_KEYS, aggregate, aggregate_extras, evaluate, levels
from .robustness import pixel_dropout
from .pipeline import Pipeline
from .protocol import Split, splits
from .study import Study, flatten, variant_studies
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
    extras: dict[str, Any] = field(default_factory=dict)  # timing and noise curves (mean, std over splits)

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


def preflight(plan: Plan) -> None:
    """Components that can tell up front that they will fail (missing weights, say) do so before any work."""
    for stream in plan.streams.values():
        for step in (*stream.fit, *stream.neural):
            check = getattr(step.component.factory, "preflight", None)
            if check is not None:
                step.make().preflight()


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
    result: dict[str, Any] = evaluate(pipe.predict(test), data.classes)
    result["timing"] = dict(pipe.timing)
    components = pipe.component_scores(test)
    if components:
        result["components"] = components
    noise = {}
    for p in plan.study.robustness.pixel_dropout:
        if p == 0:
            scores = result["case"]
        else:
            noisy = [pixel_dropout(ep, p, split.seed) for ep in test]
            scores = evaluate(pipe.predict(noisy), data.classes)["case"]
        noise[f"{p:g}"] = {k: scores[k] for k in SUMMARY_KEYS}
    if noise:
        result["noise"] = noise
    return pipe, result


def _split_metrics(result: dict[str, Any], classes: list[str]) -> dict[str, float]:
    out = {f"time_{k}": v for k, v in result.get("timing", {}).items()}
    for p, res in result.get("noise", {}).items():
        out[f"noise_{p}_f1_weighted"] = res["f1_weighted"]
    out.update(result.get("components", {}))
    for level, res in levels(result).items():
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
    preflight(plan)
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
        explained: tuple[Pipeline, list[Any]] | None = None  # the first split's model and test episodes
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
                    if explained is None:
                        explained = (pipe, [data.episodes[i] for i in split.test])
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
        extras = aggregate_extras(list(per_split.values()))
        if main:
            _run_artifacts(tracker, run_id, out, study, data, per_split, summary, histories, skipped, extras)
            if study.explain.episodes and explained is not None:
                _explain(tracker, run_id, out, study, explained, data, console)
        artifact_uri = tracker.artifact_uri(run_id)
    report.print_results(console, summary, data.classes, study.name, len(per_split))
    report.print_extras(console, extras)
    console.print(f"MLflow run {run_id} in {tracker.uri}\nartifacts: {artifact_uri}")
    return RunResult(study, data.classes, per_split, summary, run_id, artifact_uri, skipped, sorted(done), extras)


def _split_artifacts(tracker: Tracker, child: str, folder: Path, study: Study, name: str, result: dict[str, Any],
                     classes: list[str], pipe: Pipeline | None) -> None:
    folder.mkdir()
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    for level, res in levels(result).items():
        report.plot_confusion(res["confusion_normalized"], classes, f"{study.name} {name} ({level})",
                              folder / f"confusion_{level}.png")
    if pipe is not None:
        pipe.save(folder / "model")
    tracker.artifact(child, folder)


def _run_artifacts(tracker: Tracker, run_id: str, out: Path, study: Study, data: EpisodeSet,
                   per_split: dict[str, Any], summary: dict[str, Any], histories: dict[str, list[dict[str, float]]],
                   skipped: list[tuple[str, str]], extras: dict[str, Any]) -> None:
    results = {"study": study.name, "classes": data.classes, "splits": list(per_split), "summary": summary,
               "per_split": per_split, "skipped": skipped, **extras}
    report.save_results(out, results)
    if "noise" in extras:
        report.plot_noise_curve(extras["noise"], f"{study.name}: F1 under test-time pixel dropout",
                                out / "noise_curve.png")
    for level, res in summary.items():
        report.plot_confusion(res["confusion_normalized"], data.classes,
                              f"{study.name}: mean normalised confusion ({level})", out / f"confusion_{level}.png")
    report.plot_learning_curves(histories, f"{study.name}: learning curves", out / "learning_curves.png")
    tracker.history(run_id, _mean_curve(histories))
    flat = {f"{level}_{k}_{stat}": res[k][stat] for level, res in summary.items() for k in SUMMARY_KEYS
            for stat in ("mean", "std")}
    flat["f1_weighted"] = summary["case"]["f1_weighted"]["mean"]
    for k, stat in extras.get("timing", {}).items():
        flat[f"time_{k}_mean"], flat[f"time_{k}_std"] = stat["mean"], stat["std"]
    for p, res in extras.get("noise", {}).items():
        flat[f"noise_{p}_f1_weighted_mean"] = res["f1_weighted"]["mean"]
    tracker.metrics(run_id, flat)
    for name in ("results.json", "results.csv", "confusion_case.png", "confusion_state.png", "learning_curves.png",
                 "noise_curve.png"):
        if (out / name).exists():
            tracker.artifact(run_id, out / name)


def _explain(tracker: Tracker, run_id: str, out: Path, study: Study, explained: tuple[Pipeline, list[Any]],
             data: EpisodeSet, console: Console) -> None:
    """Grad-CAM overlays and attention plots of the first test episodes, logged under explain/."""
    from .explain import explain_episodes
    pipe, test = explained
    folder = out / "explain"
    try:
        paths = explain_episodes(pipe, test[:study.explain.episodes], folder, frames=study.explain.frames)
    except FwError as exc:
        console.print(f"[yellow]no explanation pictures:[/yellow] {exc}")
        return
    if paths:
        tracker.artifact(run_id, folder, subdir="explain")
        console.print(f"explanations: {len(paths)} pictures under explain/ of the run")


@dataclass
class ComparisonResult:
    study: Study
    rows: dict[str, RunResult]
    run_id: str | None = None


def run_variants(study: Study, tracking_uri: str | None = None, skip_bad: bool = False, console: Console | None = None,
                 resume: bool = False, rows: list[str] | None = None) -> ComparisonResult:
    """Every row of ``variants`` as its own run (same protocol, same splits) under one comparison run,
    ending with the table of all rows (mean ± std, time per epoch) and a bar chart."""
    console = console or Console()
    variants = variant_studies(study)
    if rows:
        chosen = [(label, v) for label, v in variants if any(r.lower() in label.lower() for r in rows)]
        if not chosen:
            raise FwError(f"no row of {study.name} matches {', '.join(rows)}; rows: {', '.join(l for l, _ in variants)}")
        variants = chosen
    for _, variant in variants:  # refuse a broken row before any work
        preflight(compose(variant))
    main = is_main_process()
    tracker: Any = Tracker(resolve_uri(tracking_uri, study.tracking.uri), study.tracking.experiment or study.name) \
        if main else _NullTracker()
    results: dict[str, RunResult] = {}
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    tags = {"fw.kind": "comparison", "fw.study": study.name, "fw.config": config_hash(study)}
    with tracker.run(f"{study.name} {started}", tags=tags) as parent, tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "study.yaml").write_text(study.to_yaml())
        tracker.artifact(parent, Path(tmp) / "study.yaml")
        for i, (label, variant) in enumerate(variants):
            console.rule(f"[b]{study.name}[/b] row {i + 1}/{len(variants)}: {label}")
            results[label] = run(variant, tracking_uri=tracking_uri, skip_bad=skip_bad, console=console,
                                 parent_run=parent, resume=resume, tags={"fw.variant": label}, name=label)
        rows = {label: {"summary": r.summary, "timing": r.extras.get("timing", {}), "run_id": r.run_id}
                for label, r in results.items()}
        level = "case"
        n = len(next(iter(results.values())).per_split) if results else 0
        tables = [report.comparison_table(rows, f"{study.name}: {report.LEVEL_TITLE[lv]}, weighted scores, mean ± std "
                                                f"over {n} splits (%)", lv)
                  for lv in ("state", "case") if all(lv in r.summary for r in results.values())]
        classes = next(iter(results.values())).classes if results else []
        if all("state" in r.summary for r in results.values()) and results:
            tables.insert(0, report.per_class_comparison(rows, classes, f"{study.name}: state level (every step), "
                                                                        f"mean ± std over {n} splits (%)"))
        if main:
            out = Path(tmp)
            report.save_comparison(out, rows, level)
            report.plot_comparison(rows, f"{study.name} ({level} level, mean ± std over {n} splits)",
                                   out / "comparison.png", level)
            for lv in ("case", "state"):
                if results and all(lv in r.summary for r in results.values()):
                    report.plot_confusions(rows, classes, f"{study.name}: mean normalised confusion ({lv} level)",
                                           out / f"confusions_{lv}.png", lv)
            for name in ("comparison.csv", "comparison.json", "comparison.png", "confusions_case.png",
                         "confusions_state.png"):
                if not (out / name).exists():
                    continue
                tracker.artifact(parent, out / name)
            best = max(rows, key=lambda k: rows[k]["summary"][level]["f1_weighted"]["mean"])
            tracker.metrics(parent, {"f1_weighted": rows[best]["summary"][level]["f1_weighted"]["mean"]})
            tracker.tags(parent, {"fw.best": best})
        artifact_uri = tracker.artifact_uri(parent)
    console.rule(f"[b]{study.name}[/b]: all rows")
    wide = Console(width=max(console.width, 140), file=console.file) if not console.quiet else console
    for table in tables:
        wide.print(table)
    console.print(f"MLflow comparison run {parent} in {tracker.uri}\nartifacts: {artifact_uri} (comparison.png)")
    return ComparisonResult(study, results, parent)
