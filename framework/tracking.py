"""MLflow tracking: one experiment per study, a parent run per `fw run`/`fw tune`, a child run per
seed or trial. The default store is a SQLite file in the working folder and needs no server."""
from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from .errors import FwError

PARAM_VALUE_LIMIT = 6000
BATCH = 100


def default_uri() -> str:
    return f"sqlite:///{(Path.cwd() / 'mlflow.db').as_posix()}"


def resolve_uri(cli_uri: str | None = None, study_uri: str | None = None) -> str:
    """--tracking-uri, then MLFLOW_TRACKING_URI, then the study's tracking.uri, then ./mlflow.db."""
    return cli_uri or os.environ.get("MLFLOW_TRACKING_URI") or study_uri or default_uri()


def _quiet() -> None:
    for name in ("alembic", "mlflow", "mlflow.store", "mlflow.tracking"):
        logging.getLogger(name).setLevel(logging.WARNING)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def _artifact_root(uri: str) -> str | None:
    """For a local SQLite store, artifacts go beside the database (found from any working folder)."""
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///"):])
        return (db.parent / "mlruns").resolve().as_uri()
    return None


def retry_concurrent(action, what: str, attempts: int = 6):
    """Run ``action``; when several workers create the same store, table or experiment at once, one of them
    wins and the others see an integrity error: wait and try again (it then exists)."""
    for attempt in range(attempts):
        try:
            return action()
        except Exception as exc:
            text = f"{type(exc).__name__}: {exc}"
            racing = any(word in text for word in ("IntegrityError", "UniqueViolation", "already exists",
                                                  "RESOURCE_ALREADY_EXISTS", "database is locked"))
            if not racing or attempt == attempts - 1:
                raise FwError(f"cannot open {what}: {text.splitlines()[0]}") from None
            time.sleep(0.5 * (attempt + 1))


class Tracker:
    def __init__(self, uri: str, experiment: str):
        _quiet()
        from mlflow.tracking import MlflowClient
        self.uri = uri
        self.experiment = experiment

        def open_store() -> tuple[Any, str]:
            client = MlflowClient(tracking_uri=uri)
            found = client.get_experiment_by_name(experiment)
            if found is not None:
                return client, found.experiment_id
            root = _artifact_root(uri)
            # the MLflow UI opens such an experiment in its model-training view
            return client, client.create_experiment(experiment, artifact_location=f"{root}/{experiment}" if root else None,
                                                    tags={"mlflow.experimentKind": "custom_model_development"})

        self.client, self.experiment_id = retry_concurrent(
            open_store, f"the MLflow store {uri} (check --tracking-uri / MLFLOW_TRACKING_URI / tracking.uri)")

    @classmethod
    def existing(cls, uri: str, experiment: str) -> "Tracker":
        """A tracker over an experiment that must exist (for reading)."""
        _quiet()
        from mlflow.tracking import MlflowClient
        client = MlflowClient(tracking_uri=uri)
        try:
            found = client.get_experiment_by_name(experiment)
            names = [e.name for e in client.search_experiments()] if found is None else []
        except Exception as exc:
            raise FwError(f"cannot open the MLflow store {uri}: {type(exc).__name__}: {exc}") from None
        if found is None:
            from .registry import did_you_mean
            raise FwError(f"no experiment '{experiment}' in {uri}{did_you_mean(experiment, names)} "
                          f"Experiments: {', '.join(names) or 'none'}")
        return cls(uri, experiment)

    def start(self, name: str, parent: str | None = None, tags: dict[str, str] | None = None) -> str:
        all_tags = dict(tags or {})
        if parent:
            all_tags["mlflow.parentRunId"] = parent
        run = self.client.create_run(self.experiment_id, run_name=name, tags=all_tags)
        return run.info.run_id

    def end(self, run_id: str, status: str = "FINISHED") -> None:
        self.client.set_terminated(run_id, status=status)

    @contextmanager
    def run(self, name: str, parent: str | None = None, tags: dict[str, str] | None = None,
            run_id: str | None = None) -> Iterator[str]:
        """A run that ends FINISHED, FAILED on an error, KILLED on Ctrl-C (re-opened when ``run_id`` is given)."""
        if run_id:
            self.client.update_run(run_id, status="RUNNING")
        else:
            run_id = self.start(name, parent, tags)
        try:
            yield run_id
        except (KeyboardInterrupt, SystemExit):
            self.end(run_id, "KILLED")
            raise
        except BaseException as exc:  # an exception may say how its run ends (a pruned trial: KILLED)
            self.end(run_id, getattr(exc, "fw_run_status", "FAILED"))
            raise
        self.end(run_id, "FINISHED")

    def params(self, run_id: str, params: dict[str, Any]) -> None:
        from mlflow.entities import Param
        # MLflow names allow no brackets: streams.vision.encoders[2].gru.hidden -> streams.vision.encoders.2.gru.hidden
        items = [Param(k.replace("[", ".").replace("]", "")[:250], str(v)[:PARAM_VALUE_LIMIT]) for k, v in params.items()]
        for i in range(0, len(items), BATCH):
            self.client.log_batch(run_id, params=items[i:i + BATCH])

    def metrics(self, run_id: str, metrics: dict[str, float], step: int = 0) -> None:
        self.history(run_id, [{**metrics, "epoch": step}])

    def history(self, run_id: str, rows: list[dict[str, float]]) -> None:
        """Per-epoch metrics, each at its epoch as the step (in batches of at most 1000)."""
        from mlflow.entities import Metric
        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, int(r["epoch"])) for r in rows for k, v in r.items() if k != "epoch"]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i:i + 1000])

    def tags(self, run_id: str, tags: dict[str, str]) -> None:
        for k, v in tags.items():
            self.client.set_tag(run_id, k, v)

    def artifact(self, run_id: str, path: Path, subdir: str | None = None) -> None:
        if path.is_dir():
            self.client.log_artifacts(run_id, str(path), subdir)
        else:
            self.client.log_artifact(run_id, str(path), subdir)

    def artifact_uri(self, run_id: str) -> str:
        return self.client.get_run(run_id).info.artifact_uri
