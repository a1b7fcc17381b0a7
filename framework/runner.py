"""`fw run`: a study's protocol, split by split, with results printed, saved and tracked."""
from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from . import report
from .compose import Plan, compose
from .episodes import EpisodeSet
from .errors import DataError
from .metrics import aggregate, evaluate
from .pipeline import Pipeline
from .protocol import Split, splits
from .study import Study, flatten
from .tracking import Tracker, resolve_uri


@dataclass
class RunResult:
    study: Study
    classes: list[str]
    per_split: dict[str, dict[str, Any]]
    summary: dict[str, Any]
    run_id: str | None = None
    artifact_uri: str | None = None
    skipped: list[tuple[str, str]] = field(default_factory=list)


def load_episodes(plan: Plan, skip_bad: bool, console: Console) -> tuple[EpisodeSet, list[tuple[str, str]]]:
    """The study's data set; bad episodes stop the run unless skipped (and then they are counted)."""
    data = plan.dataset.make().open(plan.study.base_dir)
    if data.problems:
        if not (skip_bad or plan.study.data.skip_bad):
            raise DataError(f"{len(data.problems)} bad episode(s) in {data.root or data.name}; fix them, or run with "
                            "--skip-bad (or data.skip_bad: true) to leave them out:", data.problems)
        console.print(f"[yellow]skipped {len(data.problems)} bad episode(s)[/yellow] (see `fw data check`)")
    labels = set(data.labels)
    missing = [c for c in data.classes if c not in labels]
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
        for k in ("precision_weighted", "recall_weighted", "f1_weighted", "accuracy"):
            out[f"{level}_{k}"] = res[k]
        for c in classes:
            out[f"{level}_f1_{c}"] = res["per_class"][c]["f1"]
    # the headline metric has a short, stable name: case-level weighted F1
    out["f1_weighted"] = result["case"]["f1_weighted"]
    return out


def run(study: Study, tracking_uri: str | None = None, skip_bad: bool = False, console: Console | None = None,
        tags: dict[str, str] | None = None, parent_run: str | None = None) -> RunResult:
    console = console or Console(stderr=False)
    plan = compose(study)
    data, skipped = load_episodes(plan, skip_bad, console)
    all_splits = splits(study.protocol, data.labels, data.groups)
    tracker = Tracker(resolve_uri(tracking_uri, study.tracking.uri), study.tracking.experiment or study.name)
    per_split: dict[str, dict[str, Any]] = {}
    histories: dict[str, list[dict[str, float]]] = {}
    console.print(f"[b]{study.name}[/b]: {len(data.episodes)} episodes of {len(data.classes)} classes "
                  f"({data.name}), {len(all_splits)} splits, head {plan.head.name}, decision {study.decision}")
    with tracker.run(study.name, parent=parent_run, tags={"fw.kind": "run", "fw.study": study.name, **(tags or {})}) \
            as run_id, tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        tracker.params(run_id, flatten(study.to_dict()))
        (out / "study.yaml").write_text(study.to_yaml())
        tracker.artifact(run_id, out / "study.yaml")
        progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                            console=console, transient=True)
        with progress:
            task = progress.add_task("splits", total=len(all_splits))
            for split in all_splits:
                progress.update(task, description=f"{split.name}")
                with tracker.run(split.name, parent=run_id, tags={"fw.split": split.name, "fw.study": study.name}) as child:
                    tracker.params(child, {"seed": split.seed, "train_size": len(split.train), "test_size": len(split.test)})
                    pipe, result = run_split(plan, data, split)
                    per_split[split.name] = result
                    histories[split.name] = pipe.history
                    tracker.history(child, pipe.history)
                    tracker.metrics(child, _split_metrics(result, data.classes))
                    sdir = out / split.name
                    sdir.mkdir()
                    (sdir / "result.json").write_text(json.dumps(result, indent=1))
                    for level, res in result.items():
                        report.plot_confusion(res["confusion_normalized"], data.classes,
                                              f"{study.name} {split.name} ({level})", sdir / f"confusion_{level}.png")
                    if study.tracking.save_models:
                        pipe.save(sdir / "model")
                    tracker.artifact(child, sdir)
                progress.advance(task)
        summary = aggregate(list(per_split.values()), data.classes)
        results = {"study": study.name, "classes": data.classes, "splits": list(per_split), "summary": summary,
                   "per_split": per_split, "skipped": skipped}
        report.save_results(out, results)
        for level, res in summary.items():
            report.plot_confusion(res["confusion_normalized"], data.classes,
                                  f"{study.name}: mean normalised confusion ({level})", out / f"confusion_{level}.png")
        report.plot_learning_curves(histories, f"{study.name}: learning curves", out / "learning_curves.png")
        flat = {f"{level}_{k}_{stat}": v[stat] for level, res in summary.items()
                for k, v in res.items() if k in ("precision_weighted", "recall_weighted", "f1_weighted", "accuracy")
                for stat in ("mean", "std")}
        flat["f1_weighted"] = summary["case"]["f1_weighted"]["mean"]
        tracker.metrics(run_id, flat)
        for name in ("results.json", "results.csv", "confusion_case.png", "confusion_state.png", "learning_curves.png"):
            if (out / name).exists():
                tracker.artifact(run_id, out / name)
        artifact_uri = tracker.artifact_uri(run_id)
    report.print_results(console, summary, data.classes, study.name, len(per_split))
    console.print(f"MLflow run {run_id} in {tracker.uri}\nartifacts: {artifact_uri}")
    return RunResult(study, data.classes, per_split, summary, run_id, artifact_uri, skipped)
