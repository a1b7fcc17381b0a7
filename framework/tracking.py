"""MLflow tracking: one experiment per study, a parent run per `fw run`/`fw tune`, a child run per
seed or trial. The default store is a SQLite file in the working folder and needs no server.

The only module of fw that talks to MLflow: the rest asks a :class:`Tracker`."""

from __future__ import annotations

import logging
import os
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from .errors import FwError, cut, first_line, redact

PARAM_VALUE_LIMIT = 6000
BATCH = 100


def default_uri() -> str:
    return f"sqlite:///{(Path.cwd() / 'mlflow.db').as_posix()}"


def resolve_uri(cli_uri: str | None = None, study_uri: str | None = None) -> str:
    """--tracking-uri, then MLFLOW_TRACKING_URI, then the study's tracking.uri, then ./mlflow.db."""
    return cli_uri or os.environ.get("MLFLOW_TRACKING_URI") or study_uri or default_uri()


SQL_SCHEMES = ("postgresql", "mysql", "mssql", "oracle")  # MLflow's database stores served by a server
CONNECT_TIMEOUT_S = 5
WHERE_URI = "--tracking-uri / MLFLOW_TRACKING_URI / tracking.uri"


def check_reachable(uri: str, what: str = "the MLflow store", where: str = WHERE_URI) -> None:
    """One connection to a database store, with a short timeout: MLflow tries a database it cannot connect to ten
    times with a growing wait (about 100 s) before it fails, and a host that does not answer waits on the system's
    TCP timeout; this says at once what is wrong. A SQLite file or an HTTP server is left to MLflow."""
    scheme = uri.partition("://")[0].partition("+")[0].lower() if "://" in uri else ""
    if scheme not in SQL_SCHEMES:
        return
    import sqlalchemy
    from sqlalchemy.pool import NullPool

    timeout = {"connect_timeout": CONNECT_TIMEOUT_S} if scheme in ("postgresql", "mysql") else {}
    try:
        engine = sqlalchemy.create_engine(uri, poolclass=NullPool, connect_args=timeout)
        try:
            with engine.connect():
                pass
        finally:
            engine.dispose()
    except ImportError as exc:
        extra = " (pip install 'fw[postgres]')" if scheme == "postgresql" else ""
        raise FwError(f"cannot open {what} {uri}: its database driver is not installed{extra}: {exc}") from None
    except Exception as exc:
        cause = getattr(exc, "orig", None) or exc
        reason = cut(first_line(cause), 200) or type(cause).__name__
        reason += f" after {CONNECT_TIMEOUT_S} s" if "timeout" in reason.lower() else ""
        raise FwError(
            f"cannot open {what} {uri}: no connection ({reason}); check that its database server "
            f"runs and accepts connections, and the host, port, user, password and database name in {where}"
        ) from None


_OWN_TABLES = {"an MLflow store": ("experiments", WHERE_URI), "an Optuna storage": ("studies", "--storage")}


def check_own_tables(uri: str, what: str, where: str) -> None:
    """Refuse a SQLite file that holds another program's tables (an Optuna storage given as the MLflow store, an
    MLflow store as --storage): the program would add its own tables to the file and then fail on the schema,
    with advice about versions that does not apply. A new or empty file, or one that is no database, is left to
    the program."""
    import sqlite3
    from contextlib import closing

    db = sqlite_file(uri)
    if db is None or not db.is_file() or db.stat().st_size == 0:
        return
    try:
        with closing(sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)) as connection:
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    except sqlite3.Error:
        return
    own = _OWN_TABLES[what][0]
    if not tables or own in tables:
        return
    other = next((name for name, (table, _) in _OWN_TABLES.items() if table in tables), None)
    said = f"{other}: give it as {_OWN_TABLES[other][1]}" if other else ", ".join(sorted(tables)[:4])
    raise FwError(f"{uri} is not {what}: it holds another program's tables ({said}); give {where} a new file or {what}")


def _quiet() -> None:
    for name in ("alembic", "mlflow", "mlflow.store", "mlflow.tracking"):
        logging.getLogger(name).setLevel(logging.WARNING)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def experiment_problem(name: str) -> str | None:
    """Why ``name`` cannot be an experiment of fw's store: beside a SQLite store its artifacts and models are kept in
    the folder ``mlruns/<name>``, so a name must be one folder name (no path that leads elsewhere)."""
    if "/" in name or "\\" in name or "\x00" in name or name.strip(". ") == "" or name.startswith("~"):
        return (
            "not an experiment name: it names the folder of its artifacts, so no '/', '\\' or a name of dots "
            "only (e.g. my-study_v2)"
        )
    return None


def sqlite_file(uri: str) -> Path | None:
    """The database file of a ``sqlite:///PATH`` URI (MLflow's store or Optuna's storage), else None."""
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


def _artifact_root(uri: str) -> str | None:
    """For a local SQLite store, artifacts go beside the database (found from any working folder)."""
    db = sqlite_file(uri)
    return None if db is None else (db.parent / "mlruns").resolve().as_uri()


@contextmanager
def store_lock(uri: str) -> Iterator[None]:
    """For a SQLite store, one process at a time creates or migrates it (two `fw run` in a fresh folder would
    otherwise race on MLflow's schema migrations: "duplicate column name"); other stores need no lock."""
    db = sqlite_file(uri)
    if db is None:
        yield
        return
    from .locks import exclusive

    with exclusive(db.with_name(db.name + ".fw-lock")):
        yield


def create_sqlite_store(uri: str) -> None:
    """A new SQLite store made whole, then moved into place: MLflow creates its tables in many steps, and a command
    killed among them (Ctrl-C, kill, a closed terminal) would leave a store that every later command fails to open
    ("table ... already exists"). Called under :func:`store_lock`; a store that exists is left as it is."""
    db = sqlite_file(uri)
    if db is None or (db.exists() and db.stat().st_size > 0):
        return
    from mlflow.tracking import MlflowClient

    for stale in db.parent.glob(f".{db.name}.creating-*"):  # left by a command killed while it created the store
        stale.unlink(missing_ok=True)
    # a name of its own each time: MLflow keeps a store per URI open for the process' life
    partial = db.with_name(f".{db.name}.creating-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        MlflowClient(tracking_uri=f"sqlite:///{partial.as_posix()}").search_experiments(max_results=1)
        os.replace(partial, db)
    finally:
        partial.unlink(missing_ok=True)


def retry_concurrent(action, what: str, attempts: int = 6):
    """Run ``action``; when several workers create the same store, table or experiment at once, one of them
    wins and the others see an integrity error: wait and try again (it then exists)."""
    for attempt in range(attempts):
        try:
            return action()
        except Exception as exc:
            text = f"{type(exc).__name__}: {exc}"
            racing = any(
                word in text
                for word in (
                    "IntegrityError",
                    "UniqueViolation",
                    "already exists",
                    "RESOURCE_ALREADY_EXISTS",
                    "database is locked",
                    "duplicate column name",
                )
            )
            if not racing or attempt == attempts - 1:
                raise FwError(f"cannot open {what}: {text.splitlines()[0]}") from None
            time.sleep(0.5 * (attempt + 1))


def _process_start(pid: int) -> str:
    """When a process started (clock ticks since boot, from /proc), to tell a live process from a reused pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def owner_tags() -> dict[str, str]:
    """Which process runs a run: tagged on every run, so that a later start can tell a run whose process died
    (kill -9, power loss) from one that is still going."""
    import socket

    pid = os.getpid()
    return {"fw.host": socket.gethostname(), "fw.pid": str(pid), "fw.pid_start": _process_start(pid)}


def owner_alive(tags: dict[str, str]) -> bool | None:
    """Whether the process that runs a run is alive: True, False, or None when it runs on another machine."""
    import socket

    if tags.get("fw.host") != socket.gethostname() or not tags.get("fw.pid", "").isdigit():
        return None
    pid = int(tags["fw.pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's live process
    started = tags.get("fw.pid_start")
    return not started or _process_start(pid) in ("", started)  # the same pid now naming another process is dead


class Tracker:
    def __init__(self, uri: str, experiment: str):
        _quiet()
        problem = experiment_problem(experiment)
        if problem:
            raise FwError(f"MLflow experiment {cut(repr(experiment), 80)}: {problem}")
        from mlflow.tracking import MlflowClient

        check_reachable(uri)
        check_own_tables(uri, "an MLflow store", WHERE_URI)
        self.uri = uri
        self.experiment = experiment

        def open_store() -> tuple[Any, str]:
            with store_lock(uri):
                create_sqlite_store(uri)
                return create()

        def create() -> tuple[Any, str]:
            client = MlflowClient(tracking_uri=uri)
            found = client.get_experiment_by_name(experiment)
            if found is not None:
                return client, found.experiment_id
            root = _artifact_root(uri)
            # the MLflow UI opens such an experiment in its model-training view
            return client, client.create_experiment(
                experiment,
                artifact_location=f"{root}/{experiment}" if root else None,
                tags={"mlflow.experimentKind": "custom_model_development"},
            )

        self.client, self.experiment_id = retry_concurrent(
            open_store, f"the MLflow store {uri} (check --tracking-uri / MLFLOW_TRACKING_URI / tracking.uri)"
        )
        self.reap_dead()

    def reap_dead(self) -> list[str]:
        """Mark FAILED the RUNNING runs of this experiment whose process on this machine is gone (killed with
        kill -9, or the machine went down): without this they would show RUNNING forever."""
        try:
            running = self.client.search_runs([self.experiment_id], "attributes.status = 'RUNNING'", max_results=1000)
        except Exception:
            return []
        reaped = []
        for r in running:
            if owner_alive(r.data.tags) is False:
                try:
                    self.client.set_tag(
                        r.info.run_id,
                        "fw.end",
                        f"process {r.data.tags.get('fw.pid')} ended without "
                        "closing the run (killed?); marked FAILED at the next start",
                    )
                    self.client.set_terminated(r.info.run_id, status="FAILED")
                    reaped.append(r.info.run_id)
                except Exception:
                    pass  # another process reaps it at the same moment
        return reaped

    def claim(self, run_id: str) -> None:
        """Take over an unfinished run (for --resume): refused while the process that ran it is alive."""
        run = self.client.get_run(run_id)
        alive = owner_alive(run.data.tags)
        if run.info.status == "RUNNING" and alive is not False:
            where = (
                f"process {run.data.tags.get('fw.pid')}"
                if alive
                else f"host {run.data.tags.get('fw.host', '?')} (resume it there, where fw can tell whether it still runs)"
            )
            raise FwError(
                f"run {run_id} of this study is still running in {where}; --resume would train its splits "
                "twice. Wait for it to end, or stop it first"
            )
        mine = owner_tags()
        for k, v in {**mine, "fw.end": f"resumed by process {mine['fw.pid']}"}.items():
            self.client.set_tag(run_id, k, v)
        self.client.update_run(run_id, status="RUNNING")
        time.sleep(0.2)  # two resumes at once: the last to tag wins, the other sees it and stops
        if {k: self.client.get_run(run_id).data.tags.get(k) for k in mine} != mine:
            raise FwError(f"run {run_id} was just resumed by another process; wait for it to end")

    @classmethod
    def existing(cls, uri: str, experiment: str) -> "Tracker":
        """A tracker over an experiment that must exist (for reading)."""
        missing = missing_store(uri)
        if missing is not None:  # (MLflow would create an empty store there)
            raise FwError(
                f"no MLflow store at {missing}: nothing has been run with it; give --tracking-uri of the store "
                "fw run wrote (or run fw there)"
            )
        _quiet()
        check_reachable(uri)
        check_own_tables(uri, "an MLflow store", WHERE_URI)
        from mlflow.tracking import MlflowClient

        try:
            client = MlflowClient(tracking_uri=uri)  # a URI MLflow cannot open fails here already
            found = client.get_experiment_by_name(experiment)
            names = [e.name for e in client.search_experiments()] if found is None else []
        except Exception as exc:
            if "maintenance mode" in str(exc):  # a plain folder: MLflow's file store, which it no longer opens
                raise FwError(
                    f"cannot open the MLflow store {uri}: a folder is MLflow's old file store; give "
                    "sqlite:///PATH.db (what fw run writes by default) or http://HOST:PORT"
                ) from None
            raise FwError(f"cannot open the MLflow store {uri}: {type(exc).__name__}: {exc}") from None
        if found is None:
            from .registry import did_you_mean

            raise FwError(
                f"no experiment '{experiment}' in {uri}{did_you_mean(experiment, names)} "
                f"Experiments: {', '.join(names) or 'none'}"
            )
        return cls(uri, experiment)

    def start(self, name: str, parent: str | None = None, tags: dict[str, str] | None = None) -> str:
        all_tags = {**owner_tags(), **{k: redact(str(v)) for k, v in (tags or {}).items()}}
        if parent:
            all_tags["mlflow.parentRunId"] = parent
        run = self.client.create_run(self.experiment_id, run_name=name, tags=all_tags)
        return run.info.run_id

    def reopen(self, run_id: str) -> None:
        """Mark a run RUNNING again (a resumed run, a tuning parent another worker joins)."""
        self.client.update_run(run_id, status="RUNNING")

    def end(self, run_id: str, status: str = "FINISHED") -> None:
        self.client.set_terminated(run_id, status=status)

    @contextmanager
    def run(
        self, name: str, parent: str | None = None, tags: dict[str, str] | None = None, run_id: str | None = None
    ) -> Iterator[str]:
        """A run that ends FINISHED, FAILED on an error, KILLED on Ctrl-C (re-opened when ``run_id`` is given)."""
        if run_id:
            self.claim(run_id)
        else:
            run_id = self.start(name, parent, tags)
        try:
            yield run_id
        except (KeyboardInterrupt, SystemExit):
            self._end_quietly(run_id, "KILLED")
            raise
        except BaseException as exc:  # an exception may say how its run ends (a pruned trial: KILLED)
            self._end_quietly(run_id, getattr(exc, "fw_run_status", "FAILED"))
            raise
        self.end(run_id, "FINISHED")

    def _end_quietly(self, run_id: str, status: str) -> None:
        """End a run that failed; when the store itself cannot be written (a full disk), the first error is the
        one to report, and the next start marks the run FAILED (see reap_dead)."""
        try:
            self.end(run_id, status)
            # a child whose own ending failed (the disk was full then) ends with its parent
            for child in self.client.search_runs(
                [self.experiment_id], f"tags.mlflow.parentRunId = '{run_id}' and attributes.status = 'RUNNING'"
            ):
                self.end(child.info.run_id, status)
        except Exception:
            pass

    def params(self, run_id: str, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        # MLflow names allow no brackets: streams.vision.encoders[2].gru.hidden -> streams.vision.encoders.2.gru.hidden
        items = [
            Param(k.replace("[", ".").replace("]", "")[:250], redact(str(v))[:PARAM_VALUE_LIMIT])  # no credential
            for k, v in params.items()
        ]
        for i in range(0, len(items), BATCH):
            self.client.log_batch(run_id, params=items[i : i + BATCH])

    def metrics(self, run_id: str, metrics: dict[str, float], step: int = 0) -> None:
        self.history(run_id, [{**metrics, "epoch": step}])

    def history(self, run_id: str, rows: list[dict[str, float]]) -> None:
        """Per-epoch metrics, each at its epoch as the step (in batches of at most 1000)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, int(r["epoch"])) for r in rows for k, v in r.items() if k != "epoch"]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i : i + 1000])

    def tags(self, run_id: str, tags: dict[str, str]) -> None:
        for k, v in tags.items():
            self.client.set_tag(run_id, k, redact(str(v)))

    def artifact(self, run_id: str, path: Path, subdir: str | None = None) -> None:
        if path.is_dir():
            self.client.log_artifacts(run_id, str(path), subdir)
        else:
            self.client.log_artifact(run_id, str(path), subdir)

    def artifact_uri(self, run_id: str) -> str:
        return self.client.get_run(run_id).info.artifact_uri

    # ---- tables and reading ---------------------------------------------------------------
    def table(self, run_id: str, frame: Any, artifact_file: str) -> None:
        """A table the MLflow UI shows (its artifact view renders it; the evaluation view can join several)."""
        self.client.log_table(run_id, data=frame, artifact_file=artifact_file)

    def all_runs(self) -> list[Any]:
        return self.client.search_runs([self.experiment_id], max_results=5000)

    def search(self, query: str = "", order_by: list[str] | None = None, max_results: int = 5000) -> list[Any]:
        """Runs of this experiment matching an MLflow filter string."""
        return self.client.search_runs([self.experiment_id], query, order_by=order_by, max_results=max_results)

    def children(self, parent: str, order_by: list[str] | None = None) -> list[Any]:
        return self.search(f"tags.mlflow.parentRunId = '{parent}'", order_by)

    def get(self, run_id: str) -> Any:
        return self.client.get_run(run_id)

    def delete(self, run_id: str) -> None:
        self.client.delete_run(run_id)

    def download(self, run_id: str, path: str, dst: str | Path) -> Path:
        return Path(self.client.download_artifacts(run_id, path, str(dst)))

    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float]]:
        """(step, value) of every logged value of one metric."""
        return [(m.step, m.value) for m in self.client.get_metric_history(run_id, key)]


# ---- `fw compare` ---------------------------------------------------------------------------

NOT_COMPARED = ("name", "seed", "train_size", "test_size", "world_size")


def _slot(key: str) -> tuple[str, str] | None:
    """(slot, component) of a component parameter: head.lstm.hidden -> (head, lstm),
    streams.vision.encoders.1.lstm.hidden -> (streams.vision.encoders.1, lstm)."""
    parts = key.split(".")
    if parts[0] in ("head", "fusion") and len(parts) >= 3:
        return parts[0], parts[1]
    if parts[0] == "streams" and len(parts) >= 6 and parts[2] == "encoders":
        return ".".join(parts[:4]), parts[4]
    return None


def _differing(runs: list[Any]) -> tuple[dict[str, list[str]], list[str]]:
    """What differs between these runs: a slot (head, a stream's n-th encoder, fusion) that holds different
    components is one column naming the component; otherwise each parameter whose values differ (a run without
    one counts as '-'). Returns ({slot: component per run}, parameter keys)."""
    keys = sorted({k for r in runs for k in r.data.params})
    slots: dict[str, list[str]] = {}
    for k in keys:
        found = _slot(k)
        if found:
            slots.setdefault(found[0], [])
    components = {}
    for slot in slots:
        per_run = []
        for r in runs:
            held = [_slot(k) for k in r.data.params]
            names = {h[1] for h in held if h is not None and h[0] == slot}
            per_run.append("/".join(sorted(names)) or "-")
        if len(set(per_run)) > 1:
            components[slot] = per_run
    out = []
    for k in keys:
        if k in NOT_COMPARED or k.startswith(("tracking.", "search.", "variants.", "fw.")):
            continue
        found = _slot(k)
        if found and found[0] in components:
            continue
        if len({r.data.params.get(k, "-") for r in runs}) > 1:
            out.append(k)
    return components, out


def _latest(runs: list[Any], kind: str) -> Any | None:
    found = [r for r in runs if r.data.tags.get("fw.kind") == kind]
    return max(found, key=lambda r: r.info.start_time) if found else None


def _selection(tracker: Tracker, metric: str) -> tuple[str, list[dict[str, Any]], list[Any]]:
    """What `fw compare` lists of one experiment: the rows of its newest comparison, else the trials of its newest
    tune, else its runs. Returns (what it is, one record per row, the MLflow runs)."""
    runs = tracker.all_runs()
    comparison, tune = _latest(runs, "comparison"), _latest(runs, "tune")
    if comparison is not None and (tune is None or comparison.info.start_time >= tune.info.start_time):
        chosen = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == comparison.info.run_id]
        what = f"comparison run {comparison.info.run_id[:8]} ({comparison.info.run_name})"
    elif tune is not None:
        name = tune.data.tags.get("fw.optuna_study")
        chosen = [
            r for r in runs if r.data.tags.get("fw.kind") == "trial" and r.data.tags.get("fw.optuna_study") == name
        ]
        what = f"Optuna study '{name}' (tune run {tune.info.run_id[:8]})"
    else:
        chosen = [r for r in runs if r.data.tags.get("fw.kind") == "run" and "mlflow.parentRunId" not in r.data.tags]
        what = "runs"
    records = []
    for r in chosen:
        m = r.data.metrics
        records.append(
            {
                "study": tracker.experiment,
                "row": r.data.tags.get("fw.variant")
                or (f"trial {r.data.tags['fw.trial']}" if "fw.trial" in r.data.tags else r.info.run_name),
                "state": r.data.tags.get("fw.trial_state") or r.info.status,
                metric: m.get(metric),
                "std": m.get(f"case_{metric}_std"),
                "delta_vs_best": m.get("vs_best_delta"),
                "p_vs_best": m.get("vs_best_p"),
                "effect_vs_best": m.get("vs_best_effect"),
                "vs_best": r.data.tags.get("fw.vs_best", ""),
                "run_id": r.info.run_id,
            }
        )
    return what, records, chosen


def compare(uri: str, experiments: list[str], metric: str = "f1_weighted") -> tuple[Any, list[str]]:
    """One table (a pandas DataFrame) of the rows of comparisons, trials of tunes or runs of the named
    experiments, with the parameters that differ between them as columns, best first; and a line per experiment
    saying what was listed."""
    import pandas as pd

    notes, records, runs = [], [], []
    for name in experiments:
        tracker = Tracker.existing(uri, name)
        what, recs, chosen = _selection(tracker, metric)
        notes.append(f"{name}: {what}, {len(recs)} row(s)")
        records += recs
        runs += chosen
    logged = sorted({k for r in runs for k in r.data.metrics})
    if runs and metric not in logged:  # else an empty column, sorted on nothing, would still show a best row
        from .registry import did_you_mean

        raise FwError(
            f"no row of {', '.join(experiments)} has the metric '{metric}'{did_you_mean(metric, logged)} "
            f"Metrics: {cut(', '.join(logged), 600)}"
        )
    components, differing = _differing(runs)
    for i, (rec, r) in enumerate(zip(records, runs)):
        rec.update({slot: names[i] for slot, names in components.items()})
        rec.update({k: r.data.params.get(k, "-") for k in differing})
    frame = pd.DataFrame.from_records(records)
    if len(frame):
        frame = frame.sort_values(metric, ascending=False, na_position="last", kind="stable").reset_index(drop=True)
    return frame, notes


def missing_store(uri: str) -> Path | None:
    """The file of a ``sqlite:///`` store that does not exist (reading it would create an empty one), else None."""
    path = sqlite_file(uri)
    return None if path is None or path.exists() or str(path) in ("", ":memory:") else path


def model_of_run(run_id: str, tracking_uri: str, tmp: Path) -> Path:
    """The saved model of a run's best finished split (or of the split run itself), downloaded into ``tmp``."""
    missing = missing_store(tracking_uri)
    if missing is not None:
        raise FwError(
            f"'{run_id}' is neither a model folder (with pipeline.json) nor a run: there is no MLflow store at "
            f"{missing} (give the model folder, or --tracking-uri of the store fw run wrote)"
        )
    _quiet()
    check_reachable(tracking_uri)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    try:
        run = client.get_run(run_id)
    except Exception:
        raise FwError(
            f"'{run_id}' is neither a model folder (with pipeline.json) nor a run in {tracking_uri}"
        ) from None
    children = client.search_runs(
        [run.info.experiment_id], f"tags.mlflow.parentRunId = '{run_id}'", order_by=["metrics.f1_weighted DESC"]
    )
    chosen = next((c for c in children if c.info.status == "FINISHED"), run)  # a run's best split
    try:
        return Path(client.download_artifacts(chosen.info.run_id, "model", str(tmp)))
    except Exception:
        raise FwError(f"run {chosen.info.run_id} has no saved model (tracking.save_models was off?)") from None


def ui_command(uri: str, port: int) -> list[str]:
    """The command that serves the MLflow UI over ``uri`` on 127.0.0.1: one process (:func:`serve_ui`)."""
    import sys

    return [sys.executable, "-m", "fw.framework.tracking", "ui", uri, str(port)]


def serve_ui(uri: str, port: int, host: str = "127.0.0.1") -> None:
    """The MLflow UI over ``uri`` in this process: what ``mlflow ui`` sets up (the stores, the server's environment),
    then MLflow's own app under uvicorn with one worker and MLflow's job execution off.

    ``mlflow ui`` imports MLflow twice, in its command line and again in the uvicorn worker it starts: about 3 s of
    CPU and 250 MB more, most of the UI's start-up on a busy machine. Here MLflow is imported once. An MLflow without
    the FastAPI app (before 3.x) gets its own ``mlflow ui`` command instead."""
    import sys
    import warnings

    os.environ["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"
    warnings.filterwarnings("ignore", message="starlette.middleware.wsgi is deprecated")  # MLflow's, not ours
    try:
        from mlflow.server import _UVICORN_LOG_CONFIG
        from mlflow.server.constants import (
            ARTIFACT_ROOT_ENV_VAR,
            BACKEND_STORE_URI_ENV_VAR,
            REGISTRY_STORE_URI_ENV_VAR,
            SERVE_ARTIFACTS_ENV_VAR,
        )
        from mlflow.server.handlers import initialize_backend_stores
        import uvicorn
    except ImportError:
        os.execv(
            sys.executable,
            [
                sys.executable,
                "-m",
                "mlflow",
                "ui",
                "--backend-store-uri",
                uri,
                "--host",
                host,
                "--port",
                str(port),
                "--workers",
                "1",
            ],
        )
    # fw's runs keep their artifacts beside the store (file URIs the UI reads directly), so the UI proxies none
    root = _artifact_root(uri) or "./mlruns"
    os.environ.update(
        {
            BACKEND_STORE_URI_ENV_VAR: uri,
            REGISTRY_STORE_URI_ENV_VAR: uri,
            ARTIFACT_ROOT_ENV_VAR: root,
            SERVE_ARTIFACTS_ENV_VAR: "false",
            "_MLFLOW_SGI_NAME": "uvicorn",
        }
    )
    with store_lock(uri):  # a new or old SQLite file is created or migrated once, before the first request
        initialize_backend_stores(uri, uri, root)
    uvicorn.run("mlflow.server.fastapi_app:app", host=host, port=port, workers=1, log_config=str(_UVICORN_LOG_CONFIG))


if __name__ == "__main__":  # python -m fw.framework.tracking ui URI PORT: what `fw ui` starts (see ui_command)
    import sys

    if len(sys.argv) != 4 or sys.argv[1] != "ui":
        raise SystemExit("usage: python -m fw.framework.tracking ui TRACKING_URI PORT")
    serve_ui(sys.argv[2], int(sys.argv[3]))
