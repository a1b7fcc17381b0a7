"""`fw tune`: Optuna search over a study's `search:` block, tracked in MLflow.

Storage is Optuna's own relational storage: a SQLite file by default, a PostgreSQL URL to
share one search among workers on several machines. Trials carry a heartbeat, so a trial
whose worker was killed is marked FAIL (in Optuna and in MLflow) when any worker next
starts a trial, and the search goes on.
"""

from __future__ import annotations

import os
import signal
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rich.console import Console
from rich.table import Table

from .errors import CompositionError, FwError, StudyError, first_line, redact, shown
from .runner import RunResult, run
from .searchspace import _configured, check_space
from .study import MAX_TRIALS, Distribution, SearchSpec, Study
from .studyfile import study_from_dict
from .tracking import (
    Tracker,
    check_own_tables,
    check_reachable,
    owner_tags,
    resolve_uri,
    retry_concurrent,
    store_lock,
)


def default_storage() -> str:
    return f"sqlite:///{(Path.cwd() / 'optuna.db').as_posix()}"


def _optuna():
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


class Pruned(Exception):
    """Raised inside training when Optuna's pruner stops a trial; its MLflow runs end KILLED."""

    fw_run_status = "KILLED"


def sample(trial: Any, params: dict[str, Distribution]) -> dict[str, Any]:
    """Sample every parameter whose ``when`` conditions hold on the values sampled before it."""
    values: dict[str, Any] = {}
    for path, dist in params.items():
        if dist.when and any(values.get(k, _MISSING) != v for k, v in dist.when.items()):
            continue
        d = _distribution(dist)  # (one mapping of a search parameter to Optuna's, here and for check_stored)
        if dist.type == "categorical":
            values[path] = trial.suggest_categorical(path, d.choices)
        elif dist.type == "int":
            values[path] = trial.suggest_int(path, d.low, d.high, step=d.step, log=d.log)
        else:
            values[path] = trial.suggest_float(path, d.low, d.high, step=d.step, log=d.log)
    return values


_MISSING = object()


def _distribution(dist: Distribution) -> Any:
    """The Optuna distribution ``sample`` draws ``dist`` from (what a storage records for each trial)."""
    d = _optuna().distributions
    if dist.type == "categorical":
        return d.CategoricalDistribution(dist.choices)
    if dist.type == "int":
        return d.IntDistribution(int(dist.low), int(dist.high), step=int(dist.step or 1), log=dist.log)
    return d.FloatDistribution(dist.low, dist.high, step=dist.step, log=dist.log)


def check_stored(ostudy: Any, search: SearchSpec, name: str, storage: str) -> None:
    """Refuse, before any trial, a search that the Optuna study it continues cannot take: a parameter whose kind
    (int, float, categorical) or whose choices changed since its earlier trials. Optuna would fail the first trial
    that samples it, with a traceback; a range that moved is fine (Optuna allows it)."""
    optuna = _optuna()
    stored: dict[str, Any] = {}
    try:
        trials = ostudy.get_trials(deepcopy=False)
    except (ValueError, KeyError, TypeError) as exc:  # (a stored distribution that is not JSON, or not Optuna's)
        raise FwError(
            f"cannot read the trials of the Optuna study '{name}' in {storage}: a stored trial is damaged "
            f"({first_line(exc)}); tune under a new --study-name (or in another --storage)"
        ) from None
    for trial in trials:
        stored.update(trial.distributions)
    for path, dist in search.params.items():
        if path not in stored:
            continue
        new = _distribution(dist)
        try:
            optuna.distributions.check_distribution_compatibility(stored[path], new)
        except ValueError:
            raise FwError(
                f"the Optuna study '{name}' in {storage} searched {path} as {_said(stored[path])}; this search "
                f"gives it as {_said(new)}, which one Optuna study cannot mix: tune it under a new "
                "--study-name (or in another --storage)"
            ) from None


def _said(dist: Any) -> str:
    if hasattr(dist, "choices"):
        return f"a choice of {list(dist.choices)}"
    kind = "int" if isinstance(dist, _optuna().distributions.IntDistribution) else "float"
    return f"{'a log ' if dist.log else 'an ' if kind == 'int' else 'a '}{kind} from {dist.low} to {dist.high}"


def configure(study: Study, values: dict[str, Any], cheap: bool) -> Study:
    """A new study: a fresh copy of ``study`` with the sampled values at their config paths (and the search's
    cheaper protocol). ``study`` itself is never changed, so no value of one trial reaches another."""
    try:
        return study_from_dict(_configured(study, values, cheap), study.file)
    except StudyError as exc:
        raise StudyError(study.file, "search.params", f"a sampled configuration is not a valid study: {exc}") from None


def _sampler(search: SearchSpec, worker: int):
    optuna = _optuna()
    seed = search.seed + 1000 * worker  # workers of one search must not draw the same values
    return (
        optuna.samplers.TPESampler(seed=seed) if search.sampler == "tpe" else optuna.samplers.RandomSampler(seed=seed)
    )


def _pruner(search: SearchSpec, epochs: int):
    optuna = _optuna()
    if search.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=min(5, epochs))
    if search.pruner == "hyperband":
        return optuna.pruners.HyperbandPruner(min_resource=1, max_resource=epochs)
    return optuna.pruners.NopPruner()


@dataclass
class TuneResult:
    study_name: str
    best_value: float
    best_params: dict[str, Any]
    best_file: Path
    n_complete: int
    parent_run: str
    best_trial: int
    metric: str

    @property
    def said(self) -> str:
        """The line that ends a search: its best trial and the study file written for it."""
        return f"best: trial {self.best_trial}, {self.metric} = {self.best_value:.4f}; study file: {self.best_file}"


_PARENT_SETTLE_S = 2.0


def _parent_run(tracker: Tracker, name: str, storage: str) -> str:
    """One MLflow parent run per Optuna study, shared by every worker: the oldest one tagged with it wins."""
    query = f"tags.`fw.optuna_study` = '{name}' and tags.`fw.kind` = 'tune'"

    def oldest() -> str | None:  # the same choice, ties and all, for a worker that finds parents and one that made one
        found = tracker.search(query)
        return min(found, key=lambda r: (r.info.start_time, r.info.run_id)).info.run_id if found else None

    if (existing := oldest()) is not None:
        return existing
    mine = tracker.start(
        f"tune {name}", tags={"fw.kind": "tune", "fw.optuna_study": name, "fw.storage": redact(storage)}
    )
    # MLflow stamps a run's start time on the client before the run is stored: a worker that started at the same
    # moment may hold an older stamp and not be visible yet. Every run created before ours is taken to be stored by the time
    # ours is _PARENT_SETTLE_S old, so both workers then see both runs and keep the same one.
    time.sleep(_PARENT_SETTLE_S)
    winner = oldest() or mine
    if winner != mine:
        tracker.delete(mine)
    return winner


def _mark_failed(tracker: Tracker):
    """Optuna's callback for a trial whose heartbeat stopped: its MLflow runs end FAILED too."""

    def callback(study: Any, trial: Any) -> None:
        run_id = trial.user_attrs.get("mlflow_run_id")
        if not run_id:
            return
        tracker.tags(run_id, {"fw.trial_state": "FAIL"})
        for r in [*tracker.children(run_id), tracker.get(run_id)]:
            if r.info.status == "RUNNING":
                tracker.end(r.info.run_id, "FAILED")

    return callback


def tune(
    study: Study,
    trials: int | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    tracking_uri: str | None = None,
    out: Path | None = None,
    console: Console | None = None,
    heartbeat_s: int = 30,
    grace_s: int | None = None,
) -> TuneResult:
    if study.search is None:
        raise StudyError(
            study.file,
            "search",
            "the study has no search block; add `search: {params: {train.lr: "
            "{type: float, low: 1e-4, high: 1e-2, log: true}}}` to tune it",
        )
    if trials is not None and (
        isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= MAX_TRIALS
    ):
        raise FwError(
            f"trials {shown(trials)}: give a whole number from 1 to {MAX_TRIALS}, or leave it out for the "
            f"study's search.trials ({study.search.trials})"
        )
    optuna = _optuna()
    search = study.search
    check_space(study)
    console = console or Console()
    storage = storage or default_storage()
    name = study_name or study.name
    check_reachable(storage, "the Optuna storage", "--storage")
    check_own_tables(storage, "an Optuna storage", "--storage")
    tracker = Tracker(resolve_uri(tracking_uri, study.tracking.uri), study.tracking.experiment or study.name)

    def open_storage() -> Any:
        with store_lock(storage):  # two workers creating one SQLite storage would race on its schema
            rdb = optuna.storages.RDBStorage(
                storage,
                heartbeat_interval=heartbeat_s,
                grace_period=grace_s or 2 * heartbeat_s,
                heartbeat_stale_trial_callback=_mark_failed(tracker),
            )
            _sqlite_wal(rdb, storage)
            return rdb

    rdb = retry_concurrent(open_storage, f"the Optuna storage {storage}")
    ostudy = retry_concurrent(
        lambda: optuna.create_study(
            storage=rdb,
            study_name=name,
            direction=search.direction,
            load_if_exists=True,
            sampler=optuna.samplers.RandomSampler(),
            pruner=_pruner(search, study.train.epochs),
        ),
        f"the Optuna study '{name}' in {storage}",
    )
    check_stored(ostudy, search, name, storage)
    worker = sum(1 for k in ostudy.user_attrs if k.startswith("fw.worker:"))
    ostudy.set_user_attr(f"fw.worker:{socket.gethostname()}:{os.getpid()}:{worker}", True)
    ostudy.sampler = _sampler(search, worker)
    parent = _parent_run(tracker, name, storage)
    prune_metric = "val_acc" if search.direction == "maximize" else "val_loss"
    quiet = Console(quiet=True)

    def objective(trial: Any) -> float:
        values = sample(trial, search.params)
        try:
            trial_study = configure(study, values, cheap=True)
        except (StudyError, CompositionError) as exc:  # each value is valid alone (check_space), not this mix
            console.print(
                f"trial {trial.number}: "
                + ", ".join(f"{k}={v}" for k, v in values.items())
                + f": no valid study, the trial fails ({exc})",
                highlight=False,
                soft_wrap=True,
            )
            optuna.logging.set_verbosity(optuna.logging.ERROR)  # said above; Optuna's "nan" lines would repeat it
            return float("nan")
        epochs = trial_study.train.epochs

        def report(split: int, epoch: int, metrics: dict[str, float]) -> None:
            if _TERMINATED.is_set():
                raise KeyboardInterrupt
            if search.pruner != "none" and prune_metric in metrics:  # a write to the storage: only for a pruner
                trial.report(metrics[prune_metric], step=split * epochs + epoch)
                if trial.should_prune():
                    raise Pruned(f"trial {trial.number} pruned at split {split}, epoch {epoch}")

        def started(run_id: str) -> None:
            trial.set_user_attr("mlflow_run_id", run_id)
            tracker.tags(run_id, {"fw.trial_state": "RUNNING"})

        tags = {"fw.kind": "trial", "fw.optuna_study": name, "fw.trial": str(trial.number)}
        console.print(f"trial {trial.number}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
        try:
            result: RunResult = run(
                trial_study,
                tracking_uri=tracker.uri,
                console=quiet,
                tags=tags,
                parent_run=parent,
                epoch_hook=report,
                on_start=started,
                name=f"trial {trial.number}",
            )
        except Pruned:
            tracker.tags(trial.user_attrs["mlflow_run_id"], {"fw.trial_state": "PRUNED"})
            raise optuna.TrialPruned() from None
        except BaseException:
            if "mlflow_run_id" in trial.user_attrs:
                tracker.tags(trial.user_attrs["mlflow_run_id"], {"fw.trial_state": "FAIL"})
            raise
        if _TERMINATED.is_set():  # SIGTERM came while Python ran a finaliser, which swallows the exception
            tracker.tags(result.run_id, {"fw.trial_state": "FAIL"})
            tracker.end(result.run_id, "KILLED")
            raise KeyboardInterrupt
        value = result.objective(search.metric)
        tracker.tags(result.run_id, {"fw.trial_state": "COMPLETE"})
        tracker.metrics(result.run_id, {"objective": value})
        console.print(f"trial {trial.number}: {search.metric} = {value:.4f}")
        return value

    n = search.trials if trials is None else trials
    _TERMINATED.clear()
    previous = signal.signal(signal.SIGTERM, _terminate)
    tracker.tags(parent, owner_tags())  # this worker runs the shared parent now (a dead owner's run is reaped)
    tracker.reopen(parent)
    try:
        ostudy.optimize(
            objective, n_trials=n, catch=(), callbacks=[lambda *_: optuna.logging.set_verbosity(optuna.logging.WARNING)]
        )
        result = _finish(ostudy, study, tracker, parent, name, out or Path.cwd(), console)
    except (KeyboardInterrupt, SystemExit):
        tracker.end(parent, "KILLED")
        raise
    except BaseException:
        tracker.end(parent, "FAILED")
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    tracker.end(parent, "FINISHED")
    return result


_TERMINATED = threading.Event()


def _sqlite_wal(rdb: Any, storage: str) -> None:
    """A SQLite storage in write-ahead-log mode, synced at checkpoints: workers read while one writes, and a
    heartbeat or trial update is not an fsync each (a power cut may lose the last updates, never corrupt the file)."""
    if not storage.startswith("sqlite:"):
        return
    from sqlalchemy import event, text

    def pragmas(connection: Any, _: Any) -> None:
        cursor = connection.cursor()
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    event.listen(rdb.engine, "connect", pragmas)
    rdb.engine.dispose()  # connections opened before the listener
    with rdb.engine.connect() as connection:
        connection.execute(text("PRAGMA journal_mode=WAL"))  # kept by the file


def _terminate(signum: int, frame: Any) -> None:
    _TERMINATED.set()  # checked again after the trial: a signal handled inside a finaliser has its exception lost
    raise KeyboardInterrupt  # a killed worker marks its trial FAIL and its MLflow runs KILLED


def importance_min_trials(search: SearchSpec) -> int:
    """Complete trials needed before parameter importances mean something: fANOVA fits a random forest of the
    objective on the parameters, and with fewer than two finished trials per parameter (and at least 5) its
    ranking is noise."""
    return max(5, 2 * len(search.params))


def _finish(
    ostudy: Any, study: Study, tracker: Tracker, parent: str, name: str, out: Path, console: Console
) -> TuneResult:
    optuna = _optuna()
    search = study.search
    complete = [t for t in ostudy.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        raise FwError(f"no trial of '{name}' completed; see the failed trials in MLflow")
    best = ostudy.best_trial
    best_study = configure(study, best.params, cheap=False)  # a fresh copy with exactly the best trial's values
    doc = best_study.to_dict()
    doc.pop("search", None)
    out.mkdir(parents=True, exist_ok=True)
    best_file = out / f"{study.name}-best.yaml"
    best_file.write_text(
        f"# best of Optuna study '{name}': trial {best.number}, {search.metric} = "
        f"{best.value:.4f}\n" + yaml.safe_dump(doc, sort_keys=False)
    )
    table = Table(title=f"Optuna study '{name}': {len(ostudy.trials)} trials, {len(complete)} complete")
    for col in ("trial", "state", search.metric, "params"):
        table.add_column(col, overflow="fold")
    sign = -1 if search.direction == "maximize" else 1

    def order(t: Any) -> tuple:
        done = t.state == optuna.trial.TrialState.COMPLETE
        return (not done, sign * t.value if done else 0, t.number)

    for t in sorted(ostudy.trials, key=order):
        # only a complete trial has an objective (Optuna stores a pruned trial's last intermediate value)
        value = f"{t.value:.4f}" if t.state == optuna.trial.TrialState.COMPLETE else "-"
        table.add_row(
            str(t.number),
            t.state.name,
            value,
            ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in t.params.items()),
        )
    console.print(table)
    result = TuneResult(name, best.value, best.params, best_file, len(complete), parent, best.number, search.metric)
    console.print(result.said, soft_wrap=True)
    with tempfile.TemporaryDirectory() as tmp:
        pngs, note = _plots(ostudy, Path(tmp), search.metric, len(complete), importance_min_trials(search))
        for png in pngs:
            tracker.artifact(parent, png)
        tracker.artifact(parent, best_file)
    console.print(note)
    _best_trial_pictures(tracker, best, study.name)
    tracker.metrics(parent, {"best_objective": best.value, "trials_complete": len(complete)})
    tracker.tags(parent, {"fw.best_trial": str(best.number), "fw.metric": search.metric, "fw.importance": note})
    return result


def _best_trial_pictures(tracker: Tracker, best: Any, name: str) -> None:
    """The confusion matrices (mean over the trial's splits) of the best trial, from its logged results: trials
    draw no pictures while they run."""
    import json

    from . import report

    run_id = best.user_attrs.get("mlflow_run_id")
    if not run_id:
        return
    with tempfile.TemporaryDirectory() as tmp:
        try:
            results = json.loads(tracker.download(run_id, "results.json", Path(tmp)).read_text())
        except Exception:  # a store that lost the file: the tune's table and best study file stand without it
            return
        for level, res in results.get("summary", {}).items():
            png = Path(tmp) / f"confusion_{level}.png"
            report.plot_confusion(
                res["confusion_normalized"],
                results["classes"],
                f"{name} trial {best.number}: mean normalised confusion ({level})",
                png,
            )
            tracker.artifact(run_id, png)


def _plots(ostudy: Any, folder: Path, metric: str, n_complete: int, min_trials: int) -> tuple[list[Path], str]:
    """Optuna's optimisation history and (given enough complete trials) parameter importances as PNGs, both
    naming the metric; and a sentence saying whether importances were computed, over how many trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    out = []
    plots = [("optimization_history", ovm.plot_optimization_history, f"{metric}: optimisation history")]
    if n_complete >= min_trials:
        plots.append(
            (
                "param_importances",
                ovm.plot_param_importances,
                f"importance for {metric} (fANOVA over {n_complete} complete trials)",
            )
        )
        note = f"parameter importances over {n_complete} complete trials (param_importances.png)"
    else:
        note = (
            f"parameter importances not computed: {n_complete} complete trial(s), they need at least "
            f"{min_trials} (2 per parameter, at least 5)"
        )
    for name, plot, title in plots:
        try:
            ax = plot(ostudy, target_name=metric)
        except (ValueError, RuntimeError, ZeroDivisionError) as exc:
            if name == "param_importances":
                note = f"parameter importances not computed: {exc}"
            continue
        ax0 = ax if hasattr(ax, "figure") else ax[0]
        ax0.set_title(title)
        fig = ax0.figure
        fig.set_size_inches(8, 5)
        fig.tight_layout()
        path = folder / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out, note
