"""`fw run`: a study's protocol, split by split, with results printed, saved and tracked.

A run is an MLflow parent run with one child run per split. An interrupted run is marked
KILLED; `fw run --resume` re-opens the newest unfinished run of the same resolved study and
runs only the splits that have no finished child run.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Generator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from . import report
from .artifacts import (
    HISTORY_KEYS,
    explain_pictures,
    explain_run,
    log_explanations,
    read_rows,
    resolved_yaml,
    run_artifacts,
    split_artifacts,
    write_rows,
    write_split_folder,
)
from .compose import Plan, compose, resolved
from .draws import draws_of, open_draws
from .episodes import DataPreview, EpisodeSet
from .errors import DataError, FwError, StudyError
from .executor import Executor, Failure, settle
from .metrics import SUMMARY_KEYS, aggregate, aggregate_extras
from .pipeline import Pipeline
from .protocol import Split, described, splits
from .preflight import check_data, preflight
from .provenance import environment
from .splitresult import SplitResult
from .splitrun import run_split
from .study import Study
from .studyfile import flatten, study_from_dict
from .tracking import Tracker, resolve_uri

# (split index, epoch, that epoch's metrics) for every epoch of every split, e.g. to prune a trial
EpochHook = Callable[[int, int, dict[str, float]], None]


@dataclass
class RunResult:
    study: Study
    classes: list[str]
    per_split: dict[str, SplitResult]
    summary: dict[str, Any]
    run_id: str | None = None
    artifact_uri: str | None = None
    skipped: list[tuple[str, str]] = field(default_factory=list)
    resumed: list[str] = field(default_factory=list)
    extras: dict[str, Any] = field(default_factory=dict)  # timing and noise curves (mean, std over splits)
    predictions: list[dict[str, Any]] = field(default_factory=list)  # one row per test episode of every split
    step_predictions: list[dict[str, Any]] = field(default_factory=list)  # one row per step (per-step heads)
    resolved: dict[str, Any] = field(default_factory=dict)  # the study with every default
    protocol: str = ""  # which protocol ran, in words (protocol.described)

    def objective(self, metric: str) -> float:
        """A summary metric by name: ``f1_weighted`` (case level) or ``state_f1_weighted``, ``case_accuracy`` ..."""
        level, _, name = metric.partition("_")
        if level not in self.summary or name not in SUMMARY_KEYS:
            level, name = "case", metric
        if name not in SUMMARY_KEYS:
            from .errors import FwError

            raise FwError(
                f"unknown metric '{metric}'; choose from "
                + ", ".join([*SUMMARY_KEYS, *(f"{lv}_{k}" for lv in self.summary for k in SUMMARY_KEYS)])
            )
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
    data = open_draws(plan)
    if data.problems:
        if not (skip_bad or plan.study.data.skip_bad):
            raise DataError(
                f"{len(data.problems)} bad episode(s) in {data.root or data.name}; fix them, or run with "
                "--skip-bad (or data.skip_bad: true) to leave them out:",
                data.problems,
            )
        console.print(f"[yellow]skipped {len(data.problems)} bad episode(s)[/yellow] (see `fw data check`)")
    missing = [c for c in data.classes if c not in set(data.labels)]
    if missing:
        console.print(f"[yellow]no episodes of class {', '.join(missing)}[/yellow]")
    return data, data.problems


def _split_metrics(result: SplitResult, classes: list[str]) -> dict[str, float]:
    """A split's numbers as the flat metrics of its MLflow run."""
    out = {f"time_{k}": v for k, v in result.timing.items()}
    for p, res in (result.noise or {}).items():
        out[f"noise_{p}_f1_weighted"] = res["f1_weighted"]
    out.update(result.components or {})
    if result.detection is not None:
        out["detector_threshold"] = float(result.detection["threshold"])
        share = result.detection.get("calibration_alarm_share")
        if share is not None:
            out["detector_calibration_alarm_share"] = float(share)
    if result.online is not None:
        from .metrics import online_metrics

        out.update(online_metrics(result.online))
    for level, scores in result.levels.items():
        for k in SUMMARY_KEYS:
            out[f"{level}_{k}"] = scores[k]
        for c in classes:
            if c in scores["per_class"]:
                out[f"{level}_f1_{c}"] = scores["per_class"][c]["f1"]
    if result.multi_label is not None:
        for k in ("subset_accuracy", "hamming_loss", "f1_macro"):
            out[f"multi_{k}"] = result.multi_label[k]
    for score, metrics in (result.unknown or {}).get("scores", {}).items():
        out.update({f"unknown_{k}_{score}": v for k, v in metrics.items()})
    out["f1_weighted"] = result.case["f1_weighted"]  # the headline: case-level weighted F1
    return out


class NullTracker:
    """Stands in for MLflow in DDP's extra processes."""

    uri = "-"

    def __getattr__(self, name: str) -> Any:
        return lambda *a, **k: None

    def run(self, *a: Any, **k: Any):
        from contextlib import nullcontext

        return nullcontext("-")


def _finished_splits(tracker: Tracker, parent: str) -> dict[str, SplitResult]:
    """The results of a run's splits that already have a FINISHED child, rebuilt from what the child logged."""
    done = {}
    children = tracker.children(parent)
    with tempfile.TemporaryDirectory() as tmp:
        for child in children:
            name = child.data.tags.get("fw.split")
            if child.info.status != "FINISHED" or not name or name in done:
                continue
            folder = Path(tmp) / child.info.run_id
            folder.mkdir()
            doc = json.loads(tracker.download(child.info.run_id, "result.json", folder).read_text())
            rows = {}
            for file in ("predictions.csv", "step_predictions.csv"):
                try:
                    rows[file] = read_rows(tracker.download(child.info.run_id, file, folder))
                except Exception:  # a split without steps has no step_predictions.csv
                    rows[file] = []
            steps: dict[int, dict[str, float]] = {}
            for key in HISTORY_KEYS:
                for step, value in tracker.metric_history(child.info.run_id, key):
                    steps.setdefault(step, {"epoch": step})[key] = value
            done[name] = SplitResult.from_dict(
                doc, rows["predictions.csv"], rows["step_predictions.csv"], [steps[k] for k in sorted(steps)]
            )
    return done


def _resumable_run(tracker: Tracker, study: Study) -> str | None:
    found = tracker.search(
        f"tags.`fw.config` = '{config_hash(study)}' and tags.`fw.kind` = 'run' and attributes.status != 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return found[0].info.run_id if found else None


def _plain(console: Console, verbosity: int) -> bool:
    """One plain line per split and phase when the output is not a terminal (batch-job logs), or with -v."""
    return not console.quiet and (verbosity > 0 or not console.is_terminal)


def run(
    study: Study,
    tracking_uri: str | None = None,
    skip_bad: bool = False,
    console: Console | None = None,
    tags: dict[str, str] | None = None,
    parent_run: str | None = None,
    resume: bool = False,
    epoch_hook: EpochHook | None = None,
    on_start: Callable[[str], None] | None = None,
    name: str | None = None,
    experiment: str | None = None,
    verbosity: int = 0,
    executor: Executor | None = None,
) -> RunResult:
    """``experiment``: the MLflow experiment (default the study's); a comparison puts its rows in its own.
    ``executor``: where the splits run side by side (default: one after another in this process)."""
    return finish(
        run_steps(
            study,
            tracking_uri,
            skip_bad,
            console,
            tags,
            parent_run,
            resume,
            epoch_hook,
            on_start,
            name,
            experiment,
            verbosity,
            executor,
        )
    )


RunSteps = Generator[None, None, RunResult]


def advance(steps: RunSteps) -> RunResult | None:
    """Take a run as far as its splits' tasks being submitted (a run in this process: to its end, its result)."""
    try:
        next(steps)
    except StopIteration as stop:
        return stop.value
    return None


def finish(steps: RunSteps) -> RunResult:
    while True:
        done = advance(steps)
        if done is not None:
            return done


def run_steps(
    study: Study,
    tracking_uri: str | None = None,
    skip_bad: bool = False,
    console: Console | None = None,
    tags: dict[str, str] | None = None,
    parent_run: str | None = None,
    resume: bool = False,
    epoch_hook: EpochHook | None = None,
    on_start: Callable[[str], None] | None = None,
    name: str | None = None,
    experiment: str | None = None,
    verbosity: int = 0,
    executor: Executor | None = None,
) -> RunSteps:
    """:func:`run`, as steps: with an executor it pauses once its splits are submitted, so that a comparison submits
    every row's splits before it waits on any (rows x splits are independent tasks)."""
    main = is_main_process()
    if executor is not None and (study.train.strategy != "auto" or study.train.num_nodes > 1 or epoch_hook):
        raise FwError(
            "--workers and --executor run the splits side by side, each in one process; this study trains "
            "one split on several (train.strategy, train.num_nodes): leave out one or the other"
        )
    console = console or Console()
    if not main:
        console = Console(quiet=True)
    plan = compose(study)
    resolved_doc = resolved(study, plan)
    preflight(plan)
    if study.search is not None:  # what `fw validate` refuses of a search: block, `fw run` refuses too
        from .searchspace import check_space

        try:
            check_space(study)
        except StudyError as exc:
            raise StudyError(
                None,
                "",
                f"{exc} (fw run checks the search block as fw validate and fw tune do: fix it, "
                "or leave it out with --set search=null)",
            ) from None
    if study.train.threads:  # from the start: the frozen features are computed with them too, not only the training
        import torch

        torch.set_num_threads(study.train.threads)
    data, skipped = load_episodes(plan, skip_bad, console)
    repeats: list[str] | None = None
    if study.protocol.dedupe:
        data, repeats = data.without_repeats()
    protocol = described(study.protocol, data.groups, None if repeats is None else len(repeats))
    for note in check_data(plan, DataPreview.of(data)):
        console.print(f"[yellow]note:[/yellow] {note}", highlight=False)
    all_splits = splits(study.protocol, data.labels, data.groups, data.safe_class, draws_of(data))
    tracker: Any = (
        Tracker(resolve_uri(tracking_uri, study.tracking.uri), experiment or study.tracking.experiment or study.name)
        if main
        else NullTracker()
    )
    previous = _resumable_run(tracker, study) if resume and main else None
    done = _finished_splits(tracker, previous) if previous else {}
    if resume and main:
        console.print(
            f"resuming run {previous}: {len(done)} of {len(all_splits)} splits already finished"
            if previous
            else "nothing to resume: no unfinished run of this study; starting a new one"
        )
    per_split: dict[str, SplitResult] = dict(done)
    console.print(
        f"[b]{study.name}[/b]: {len(data.episodes)} episodes of {len(data.classes)} classes "
        f"({data.name}), {len(all_splits)} splits ({protocol}), head {plan.head.name}, decision "
        f"{study.decision}"
    )
    if repeats:
        console.print(f"repeated recordings removed (protocol.dedupe): {', '.join(repeats)}", highlight=False)
    env = environment(study, data.fingerprint)
    run_tags = {
        "fw.kind": "run",
        "fw.study": study.name,
        "fw.config": config_hash(study),
        "fw.protocol": protocol,
        **(tags or {}),
        **{f"fw.env.{k}": str(v) for k, v in env.items()},
    }
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    plain = _plain(console, verbosity)
    every = 1 if verbosity > 0 else max(1, study.train.epochs // 10)
    with (
        tracker.run(name or f"{study.name} {started}", parent=parent_run, tags=run_tags, run_id=previous) as run_id,
        tempfile.TemporaryDirectory() as tmp,
    ):
        if on_start:
            on_start(run_id)
        out = Path(tmp)
        if not previous:
            tracker.params(run_id, flatten(resolved_doc))
            (out / "study.yaml").write_text(study.to_yaml())
            (out / "resolved_study.yaml").write_text(resolved_yaml(resolved_doc, env))
            tracker.artifact(run_id, out / "study.yaml")
            tracker.artifact(run_id, out / "resolved_study.yaml")
        progress = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
            disable=plain,
        )
        explained: tuple[Pipeline, list[Any]] | None = None  # the first split's model and test episodes
        failed: dict[str, Failure] = {}
        todo = [split for split in all_splits if split.name not in done]
        if executor is not None:
            futures, resubmit = submit_splits(executor, study, todo, data.fingerprint, skip_bad)
            yield  # a comparison submits every row's tasks before it waits on any
        with progress:
            task = progress.add_task("splits", total=len(all_splits), completed=len(done))
            for index, split in enumerate(all_splits if executor is None else ()):
                if split.name in done:
                    continue
                progress.update(task, description=split.name)
                where = f"{study.name} [{index + 1}/{len(all_splits)}] {split.name}"
                hooks = [lambda epoch, m, i=index: epoch_hook(i, epoch, m)] if epoch_hook else []
                lines = _PlainLines(console, where, every) if plain else None
                if lines:
                    lines.phase(f"features and training on {len(split.train)} episodes")
                with tracker.run(
                    split.name, parent=run_id, tags={"fw.split": split.name, "fw.study": study.name}
                ) as child:
                    tracker.params(
                        child,
                        {
                            "seed": split.seed,
                            "train_size": len(split.train),
                            "test_size": len(split.test),
                            **({"draw": split.draw} if split.draw is not None else {}),
                        },
                    )
                    pipe, result = run_split(plan, data, split, hooks, lines)
                    if explained is None:
                        explained = (pipe, [data.episodes[i] for i in split.test])
                    per_split[split.name] = result
                    _log_split(tracker, child, result, pipe.world_size, pipe.notes, data.classes)
                    if main:
                        split_artifacts(
                            tracker,
                            child,
                            out / split.name,
                            study,
                            split.name,
                            result,
                            data.classes,
                            pipe if study.tracking.save_models else None,
                            data.episodes[split.train[0]],
                        )
                if plain:
                    console.print(_split_line(where, result), highlight=False, soft_wrap=True)
                progress.advance(task)
            if executor is not None:
                progress.update(task, description=f"splits ({executor.slots} at once)")
                index_of = {split.name: i for i, split in enumerate(all_splits)}

                def retried(split_name: str, error: str) -> None:
                    console.print(
                        f"[yellow]{study.name} {split_name}: {error}; running it once more[/yellow]",
                        highlight=False,
                        soft_wrap=True,
                    )

                for split_name, outcome in settle(futures, resubmit, on_retry=retried):
                    split = all_splits[index_of[split_name]]
                    where = f"{study.name} [{index_of[split_name] + 1}/{len(all_splits)}] {split.name}"
                    if isinstance(outcome, Failure):
                        failed[split.name] = outcome
                        _log_failure(tracker, run_id, study, split, outcome, out)
                        console.print(
                            f"[red]{where} failed twice[/red] (the split was run once more after its first "
                            f"error): {outcome.error}",
                            highlight=False,
                            soft_wrap=True,
                        )
                    else:
                        with tracker.run(
                            split.name, parent=run_id, tags={"fw.split": split.name, "fw.study": study.name}
                        ) as child:
                            tracker.params(
                                child,
                                {"seed": split.seed, "train_size": len(split.train), "test_size": len(split.test)},
                            )
                            per_split[split.name] = outcome.result
                            _log_split(tracker, child, outcome.result, outcome.world_size, outcome.notes, data.classes)
                            tracker.artifact(child, outcome.unpack(out / split.name))
                        if outcome.explain:
                            log_explanations(
                                tracker, run_id, outcome.unpack_explain(out / "explain"), len(outcome.explain), console
                            )
                        if plain:
                            console.print(_split_line(where, outcome.result), highlight=False, soft_wrap=True)
                    progress.advance(task)
        if not per_split:
            first = next(iter(failed.values()))
            raise FwError(f"every split of {study.name} failed; the first error: {first.error}")
        histories = {name: result.history for name, result in per_split.items()}  # in the order the splits ended
        order = [s.name for s in all_splits if s.name in per_split]
        per_split = {name: per_split[name] for name in order}
        episodes_rows = [r for result in per_split.values() for r in result.predictions]
        step_rows = [r for result in per_split.values() for r in result.step_predictions]
        summary = aggregate(list(per_split.values()), data.classes)
        extras = aggregate_extras(list(per_split.values()))
        if main:
            run_artifacts(tracker, run_id, out, study, data, per_split, summary, histories, skipped, extras)
            for file, rows in (("predictions.csv", episodes_rows), ("step_predictions.csv", step_rows)):
                if write_rows(out / file, rows):
                    tracker.artifact(run_id, out / file)
            if (study.explain.episodes or study.explain.per_class) and explained is not None:
                explain_run(tracker, run_id, out, study, explained, data, console)
        artifact_uri = tracker.artifact_uri(run_id)
        if failed:
            tracker.tags(run_id, {"fw.failed": " ".join(failed)})
    if failed:  # not FINISHED: fw run --resume runs the failed splits again
        tracker.end(run_id, "FAILED")
    report.print_results(console, summary, data.classes, study.name, len(per_split))
    if failed:
        console.print(
            f"[red]{len(failed)} of {len(all_splits)} splits failed[/red] and are not in the table: "
            + "; ".join(f"{name}: {f.error}" for name, f in failed.items())
            + " (their split runs are FAILED with the error; fw run --resume runs them again)",
            highlight=False,
            soft_wrap=True,
        )
    report.print_extras(console, extras)
    console.print(f"MLflow run {run_id} in {tracker.uri}\nartifacts: {artifact_uri}", soft_wrap=True)
    return RunResult(
        study,
        data.classes,
        per_split,
        summary,
        run_id,
        artifact_uri,
        skipped,
        sorted(done),
        extras,
        episodes_rows,
        step_rows,
        resolved_doc,
        protocol,
    )


def _split_line(where: str, result: SplitResult) -> str:
    t = result.timing
    return (
        f"{where}: test f1_weighted {result.case['f1_weighted']:.4f} (features {t.get('features_s', 0):.1f} s, "
        f"train {t.get('train_s', 0):.1f} s, test {t.get('test_s', 0):.2f} s)"
    )


def _log_split(
    tracker: Any,
    child: str,
    result: SplitResult,
    world_size: int,
    notes: dict[str, Any],
    classes: list[str],
) -> None:
    tracker.params(child, {"world_size": world_size, **notes})
    tracker.history(child, result.history)
    tracker.metrics(child, _split_metrics(result, classes))


def _log_failure(tracker: Any, run_id: str, study: Study, split: Split, failure: Failure, out: Path) -> None:
    """A split whose task failed twice: a FAILED split run with the error as a tag and the traceback as error.txt."""
    child = tracker.start(
        split.name, run_id, {"fw.split": split.name, "fw.study": study.name, "fw.error": failure.error[:4000]}
    )
    folder = out / f"{split.name}-error"
    folder.mkdir(exist_ok=True)
    (folder / "error.txt").write_text(failure.details or failure.error)
    tracker.artifact(child, folder / "error.txt")
    tracker.end(child, "FAILED")


@dataclass
class SplitOutcome:
    """What the task of one split gives back to the driver, which may be on another machine: the result (with its
    predictions and learning curve), and the split run's artifact folder (and the explanation pictures) as bytes."""

    result: SplitResult
    world_size: int
    notes: dict[str, Any]
    files: dict[str, bytes]
    explain: dict[str, bytes] = field(default_factory=dict)

    def unpack(self, folder: Path) -> Path:
        return _unpack(self.files, folder)

    def unpack_explain(self, folder: Path) -> Path:
        return _unpack(self.explain, folder)


def _pack(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _unpack(files: dict[str, bytes], folder: Path) -> Path:
    for rel, content in files.items():
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
    return folder


def run_task(
    doc: dict[str, Any], file: str | None, split: Split, fingerprint: str, skip_bad: bool, threads: int, explain: bool
) -> SplitOutcome:
    """One split of a study, in a worker process (of this machine or another): a pure function of its arguments.
    The data set is read where the driver read it (a shared folder; features from the shared cache)."""
    import torch

    torch.set_num_threads(threads)
    plan, data = _task_data(json.dumps(doc, sort_keys=True), file, skip_bad)
    study = plan.study
    if data.fingerprint != fingerprint:
        raise DataError(
            f"the data set this worker reads ({data.root or data.name}) is not the driver's: every worker "
            "must read the same files (a shared folder; FW_CACHE_DIR for simulated sets and features)"
        )
    pipe, result = run_split(plan, data, split)
    with tempfile.TemporaryDirectory() as tmp:
        folder, pictures = Path(tmp) / split.name, Path(tmp) / "explain"
        write_split_folder(
            folder,
            study,
            split.name,
            result,
            data.classes,
            pipe if study.tracking.save_models else None,
            data.episodes[split.train[0]],
        )
        if explain:
            try:
                explain_pictures(pictures, study, (pipe, [data.episodes[i] for i in split.test]), data.classes)
            except FwError:  # a model that cannot be explained: no pictures, as in fw's own process
                pass
        return SplitOutcome(
            result,
            pipe.world_size,
            dict(pipe.notes),
            _pack(folder),
            _pack(pictures) if pictures.is_dir() else {},
        )


@functools.lru_cache(maxsize=8)
def _task_data(doc: str, file: str | None, skip_bad: bool) -> tuple[Plan, EpisodeSet]:
    """A worker's studies and data sets, kept for its next tasks (a worker runs many splits of a few rows)."""
    study = study_from_dict(json.loads(doc), file)
    plan = compose(study)
    data, _ = load_episodes(plan, skip_bad, Console(quiet=True))
    if study.protocol.dedupe:
        data, _ = data.without_repeats()
    return plan, data


def submit_splits(
    executor: Executor, study: Study, todo: list[Split], fingerprint: str, skip_bad: bool
) -> tuple[dict[str, Any], Callable[[str], Any]]:
    """One task per split, each a pure function of the study, the split and the thread count (the first also makes
    the explanation pictures when the study asks for them): their futures, and how to submit one again."""
    doc, file = study.to_dict(), str(study.file) if study.file else None
    threads = study.train.threads or executor.threads or 1
    wants = bool(study.explain.episodes or study.explain.per_class)
    jobs = {
        split.name: (doc, file, split, fingerprint, skip_bad, threads, wants and i == 0) for i, split in enumerate(todo)
    }

    def submit(name: str) -> Any:
        return executor.submit(run_task, *jobs[name])

    return {name: submit(name) for name in jobs}, submit


class _PlainLines:
    """The plain progress lines of one split (training.TrainingLines): every phase, and every ``every``-th epoch
    of each (and its last), each line starting with where it is."""

    def __init__(self, console: Console, where: str, every: int):
        self.console, self.where, self.every = console, where, every

    def phase(self, text: str) -> None:
        self.console.print(f"{self.where}: {text}", highlight=False, soft_wrap=True)

    def epoch(self, phase: str, epoch: int, epochs: int, metrics: dict[str, float]) -> None:
        if (epoch + 1) % self.every and epoch + 1 != epochs:
            return
        shown = " ".join(f"{k} {metrics[k]:.4f}" for k in HISTORY_KEYS if k in metrics)
        self.phase(f"{phase}: epoch {epoch + 1}/{epochs} {shown}")
