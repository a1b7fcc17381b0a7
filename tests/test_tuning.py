"""`fw tune`: search spaces, pruning, MLflow parent/trial runs, best study file, kill and resume,
several workers on one PostgreSQL study; and `fw run --resume`, `fw compare`."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient

from fw.framework.errors import EXIT_ERROR
from conftest import ROOT, fw_subprocess, scores_only
from fw.framework import runner as runner_module
from fw.framework.runner import run
from fw.framework.studyfile import load_study
from fw.framework.tracking import store_lock
from fw.framework.tuning import sample, tune

STUDY = ROOT / "studies" / "uci_lp1_lstm.yaml"
FAST = ["train.epochs=3", "train.progress=false", "search.protocol.seeds=1", "protocol.seeds=2"]


def client(tmp_path) -> MlflowClient:
    """A client of the store an fw process in ``tmp_path`` writes; opened under fw's store lock, as fw opens it
    (a first open creates the schema, and two at once race on it: "table ... already exists")."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with store_lock(uri):
        return MlflowClient(tracking_uri=uri)


def runs_of(c: MlflowClient, experiment: str = "uci-lp1-lstm"):
    exp = c.get_experiment_by_name(experiment)
    return c.search_runs([exp.experiment_id], max_results=1000)


def fw_argv(*overrides: str) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def test_conditional_parameters_are_sampled_only_when_their_condition_holds():
    study = load_study(STUDY)
    params = study.search.params
    one = sample(optuna.trial.FixedTrial({"train.lr": 1e-3, "head.lstm.hidden": 32, "head.lstm.layers": 1}), params)
    assert "head.lstm.dropout" not in one
    two = sample(
        optuna.trial.FixedTrial(
            {"train.lr": 1e-3, "head.lstm.hidden": 32, "head.lstm.layers": 2, "head.lstm.dropout": 0.3}
        ),
        params,
    )
    assert two["head.lstm.dropout"] == 0.3


def test_a_search_choice_or_bound_that_makes_no_valid_study_stops_fw_validate_and_fw_tune_before_any_trial(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        f"extends: {STUDY}\nsearch:\n  trials: 3\n  params:\n"
        "    train.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}\n"
        "    train.early_stopping.monitor: {type: categorical, choices: [val_loss, val_f1]}\n"
    )
    for command in (
        ["validate", str(bad)],
        [
            "tune",
            str(bad),
            "--tracking-uri",
            f"sqlite:///{tmp_path / 'm.db'}",
            "--storage",
            f"sqlite:///{tmp_path / 'o.db'}",
        ],
    ):
        result = fw_subprocess(*command, cwd=tmp_path)
        assert result.returncode == EXIT_ERROR, result.stderr
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert lines[-1] == (
            f"error: {bad}: search.params.train.early_stopping.monitor: 'val_f1' does not make a "
            "valid study: train.early_stopping.monitor: Input should be 'val_loss' or 'val_acc' "
            "(got 'val_f1')"
        ), result.stderr
        assert "Traceback" not in result.stderr
    assert not (tmp_path / "o.db").exists()  # stopped before the Optuna storage was opened: no trial ran
    ok = fw_subprocess("validate", str(STUDY), cwd=tmp_path)
    assert ok.returncode == 0 and "choices and bounds checked" in ok.stdout


def test_a_mix_of_valid_values_that_makes_no_valid_study_fails_its_trial_in_one_line_and_the_search_goes_on(
    tmp_path, monkeypatch, capfd
):
    from rich.console import Console
    from fw.framework import tuning

    drawn = tuning.sample

    def sample(trial, params):  # each value alone passes check_space; together they make no study
        values = drawn(trial, params)
        if trial.number == 0:
            values.update({"train.early_stopping.small": "fixed", "train.early_stopping.final": "ensemble"})
        return values

    monkeypatch.setattr(tuning, "sample", sample)
    monkeypatch.setattr(tuning, "importance_min_trials", lambda search: 3)
    console = Console(record=True, width=300)
    result = tune(
        load_study(STUDY, FAST), trials=3, out=tmp_path, tracking_uri=f"sqlite:///{tmp_path / 'm.db'}", console=console
    )
    assert result.n_complete == 2
    said = [line for line in console.export_text().splitlines() if line.startswith("trial 0:")]
    assert (
        len(said) == 1
        and "small=fixed, train.early_stopping.final=ensemble: no valid study, the trial fails (" in said[0]
        and said[0].endswith("final: ensemble averages the inner folds' models: it needs small: inner-cv)")
    ), said
    assert "nan" not in capfd.readouterr().err  # Optuna's own lines about the failed trial are not added


def test_configure_gives_each_trial_a_fresh_copy_and_never_changes_the_study():
    from fw.framework.tuning import configure

    study = load_study(STUDY)
    before = study.to_dict()
    two = configure(study, {"head.lstm.layers": 2, "head.lstm.dropout": 0.45}, cheap=True)
    assert two.head.params["dropout"] == 0.45
    assert study.to_dict() == before and "dropout" not in study.head.params
    one = configure(study, {"head.lstm.layers": 1}, cheap=True)
    assert one.head.params == {"hidden": 128, "layers": 1}  # the dropout of the earlier trial does not leak
    edited = study.head.to_yaml()
    edited["lstm"]["hidden"] = 1
    assert study.head.params["hidden"] == 128  # to_yaml hands out a copy


def test_tune_writes_a_runnable_best_study_and_tracks_every_trial(tmp_path, monkeypatch):
    from fw.framework import tuning

    monkeypatch.setattr(tuning, "importance_min_trials", lambda search: 3)
    result = tune(load_study(STUDY, FAST), trials=3, out=tmp_path)
    best = load_study(result.best_file)
    assert best.search is None and best.protocol.seeds == 2  # the full protocol, not the cheaper one
    for path, value in result.best_params.items():
        section, *rest = path.split(".")
        node = best.to_dict()[section]
        for key in rest:
            node = node[key]
        assert node == value
    ostudy = optuna.load_study(study_name="uci-lp1-lstm", storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert [t.state.name for t in ostudy.trials] == ["COMPLETE"] * 3
    # the pruner is fed by Lightning's per-epoch metrics
    assert all(len(t.intermediate_values) == 3 for t in ostudy.trials)
    runs = runs_of(client(tmp_path))
    parent = [r for r in runs if r.data.tags.get("fw.kind") == "tune"]
    trials = [r for r in runs if r.data.tags.get("fw.kind") == "trial"]
    assert len(parent) == 1 and len(trials) == 3
    assert parent[0].info.status == "FINISHED"
    assert parent[0].data.tags["fw.importance"].startswith("parameter importances over 3 complete trials")
    # the best file holds exactly the best trial's configuration: the head of that trial's own run, no more
    best_run = [r for r in trials if r.data.tags["fw.trial"] == str(ostudy.best_trial.number)][0]
    logged = {k[len("head.lstm.") :]: v for k, v in best_run.data.params.items() if k.startswith("head.lstm.")}
    assert {k: str(v) for k, v in best.head.params.items()} == {
        k: v for k, v in logged.items() if k in best.head.params
    }
    assert ("dropout" in best.head.params) == (best.head.params["layers"] == 2)
    assert {r.data.tags["mlflow.parentRunId"] for r in trials} == {parent[0].info.run_id}
    assert sorted(r.data.tags["fw.trial"] for r in trials) == ["0", "1", "2"]
    assert {r.data.tags["fw.trial_state"] for r in trials} == {"COMPLETE"}
    for r, t in zip(sorted(trials, key=lambda r: r.data.tags["fw.trial"]), ostudy.trials):
        assert float(r.data.params["train.lr"]) == pytest.approx(t.params["train.lr"])
        assert r.data.metrics["objective"] == pytest.approx(t.value)
    c = client(tmp_path)
    assert len(c.get_metric_history(trials[0].info.run_id, "mean_train_loss")) == 3
    artifacts = {a.path for a in c.list_artifacts(parent[0].info.run_id)}
    assert {"optimization_history.png", "param_importances.png", "uci-lp1-lstm-best.yaml"} <= artifacts


def test_a_pruned_trial_is_pruned_in_optuna_and_killed_in_mlflow(tmp_path, monkeypatch):
    monkeypatch.setattr(optuna.trial.Trial, "should_prune", lambda self: self.number == 1)
    tune(load_study(STUDY, FAST), trials=2, out=tmp_path)
    ostudy = optuna.load_study(study_name="uci-lp1-lstm", storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert [t.state.name for t in ostudy.trials] == ["COMPLETE", "PRUNED"]
    pruned = [r for r in runs_of(client(tmp_path)) if r.data.tags.get("fw.trial") == "1"][0]
    assert pruned.info.status == "KILLED" and pruned.data.tags["fw.trial_state"] == "PRUNED"
    assert "objective" not in pruned.data.metrics and "f1_weighted" not in pruned.data.metrics
    parent = [r for r in runs_of(client(tmp_path)) if r.data.tags.get("fw.kind") == "tune"][0]
    assert parent.info.status == "FINISHED"
    assert "not computed: 1 complete trial" in parent.data.tags["fw.importance"]


def test_the_tune_table_shows_no_objective_for_a_pruned_trial(tmp_path, monkeypatch, capsys):
    from rich.console import Console

    monkeypatch.setattr(optuna.trial.Trial, "should_prune", lambda self: self.number == 1)
    tune(load_study(STUDY, FAST), trials=2, out=tmp_path, console=Console(width=200))
    rows = [l for l in capsys.readouterr().out.splitlines() if "PRUNED" in l]
    assert len(rows) == 1 and rows[0].split("│")[3].strip() == "-"


def test_fw_tune_and_fw_compare_on_the_command_line(fw, tmp_path):
    code, out, err = fw("tune", STUDY, "--trials", "2", "-q", *fw_argv(*FAST))
    assert code == 0, err
    assert (tmp_path / "uci-lp1-lstm-best.yaml").is_file()
    assert out.startswith("best: trial ") and "uci-lp1-lstm-best.yaml" in out and len(out.splitlines()) == 1, out
    code, out, err = fw("compare", "uci-lp1-lstm", "--csv")
    assert code == 0 and "Optuna study 'uci-lp1-lstm'" in err
    import io
    import pandas as pd

    frame = pd.read_csv(io.StringIO(out))
    assert sorted(frame["row"]) == ["trial 0", "trial 1"] and set(frame["state"]) == {"COMPLETE"}
    assert frame["f1_weighted"].is_monotonic_decreasing  # best first
    assert "train.lr" in frame.columns  # a parameter that differs between the trials is a column
    code, out, _ = fw("compare", "uci-lp1-lstm")
    assert code == 0 and "trial 0" in out and "train.lr" in out
    code, _, err = fw("compare", "uci-lp1-lstn")
    assert code == EXIT_ERROR and "did you mean 'uci-lp1-lstm'?" in err


def test_fw_tune_of_a_study_with_rows_says_it_tunes_the_base_and_the_best_study_keeps_them(fw, tmp_path):
    study = tmp_path / "rows.yaml"
    study.write_text(f"extends: {STUDY}\nname: rows\nvariants: {{first: {{}}, second: {{train.lr: 0.01}}}}\n")
    code, out, err = fw("tune", study, "--trials", "1", *fw_argv(*FAST))  # (--set search.x reaches no row)
    assert code == 0, err
    assert "fw tune searches the study's base; its 2 row(s) of variants (first, second) are not tuned" in out + err
    import yaml

    best = yaml.safe_load((tmp_path / "rows-best.yaml").read_text())
    assert set(best["variants"]) == {"first", "second"}


def test_a_search_whose_parameter_changed_kind_since_the_stored_trials_is_refused_before_any_trial(fw, tmp_path):
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    earlier = optuna.create_study(storage=storage, study_name="uci-lp1-lstm", direction="maximize")
    earlier.add_trial(  # an earlier search drew the hidden size as an int range; the shipped study makes it a choice
        optuna.trial.create_trial(
            params={"head.lstm.hidden": 48},
            distributions={"head.lstm.hidden": optuna.distributions.IntDistribution(16, 64)},
            value=0.5,
        )
    )
    code, out, err = fw("tune", STUDY, "--trials", "1", "--storage", storage, *fw_argv(*FAST))
    assert code == EXIT_ERROR
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "searched head.lstm.hidden as an int from 16 to 64; this search gives it as a choice of [32, 64, 128]" in err
    assert "--study-name" in err
    assert len(earlier.get_trials()) == 1  # no trial started
    code, _, err = fw("tune", STUDY, "--trials", "1", "--storage", storage, "--study-name", "again", *fw_argv(*FAST))
    assert code == 0, err


def test_a_damaged_stored_trial_and_another_programs_database_are_one_line_each(fw, tmp_path):
    import sqlite3

    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    earlier = optuna.create_study(storage=storage, study_name="uci-lp1-lstm", direction="maximize")
    earlier.add_trial(
        optuna.trial.create_trial(
            params={"train.lr": 1e-3},
            distributions={"train.lr": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True)},
            value=0.5,
        )
    )
    with sqlite3.connect(tmp_path / "optuna.db") as db:
        db.execute("UPDATE trial_params SET distribution_json = '{garbage'")
    code, _, err = fw("tune", STUDY, "--trials", "1", "--storage", storage, *fw_argv(*FAST))
    assert code == EXIT_ERROR and err.count("\n") == 1 and "a stored trial is damaged" in err, err
    # an MLflow store given as --storage, and an Optuna storage as the MLflow store: refused, the file untouched
    code, _, err = fw("run", ROOT / "studies" / "uci_lp1_trees.yaml", "--set", "protocol.seeds=1", "-q")
    assert code == 0, err
    mlflow_db = tmp_path / "mlflow.db"
    before = mlflow_db.read_bytes()
    code, _, err = fw("tune", STUDY, "--trials", "1", "--storage", f"sqlite:///{mlflow_db}", *fw_argv(*FAST))
    assert code == EXIT_ERROR and "is not an Optuna storage" in err and "give it as --tracking-uri" in err, err
    assert mlflow_db.read_bytes() == before
    code, _, err = fw("compare", "uci-lp1-lstm", "--tracking-uri", storage)
    assert code == EXIT_ERROR and "is not an MLflow store" in err and "give it as --storage" in err, err


def test_tune_without_search_block_says_what_to_add(fw, tmp_path):
    code, _, err = fw("tune", STUDY, "--set", "search=null")
    assert code == EXIT_ERROR and "has no search block" in err


def _wait_for_running_trial(c: MlflowClient, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            runs = runs_of(c)
        except Exception:
            runs = []
        if any(r.data.tags.get("fw.kind") == "trial" and r.info.status == "RUNNING" for r in runs):
            return
        time.sleep(0.5)
    raise AssertionError("no trial started")


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill", "sigterm"])
def test_a_killed_tune_continues_and_its_trial_is_failed_everywhere(tmp_path, how):
    slow = ["train.epochs=400", "train.early_stopping.patience=0", "train.progress=false", "search.protocol.seeds=1"]
    args = ["tune", STUDY, "--trials", "1", "--heartbeat", "1", "--grace", "2", *fw_argv(*slow)]
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), *map(str, args)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    _wait_for_running_trial(client(tmp_path))
    time.sleep(1.0)
    proc.send_signal(how)
    proc.wait(timeout=60)
    time.sleep(3)  # past the grace period: the killed trial's heartbeat has stopped
    again = fw_subprocess(
        "tune", STUDY, "--trials", "1", "--heartbeat", "1", "--grace", "2", *fw_argv(*FAST), cwd=tmp_path
    )
    assert again.returncode == 0, again.stdout + again.stderr
    ostudy = optuna.load_study(study_name="uci-lp1-lstm", storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert [t.state.name for t in ostudy.trials] == ["FAIL", "COMPLETE"]
    trials = {r.data.tags["fw.trial"]: r for r in runs_of(client(tmp_path)) if r.data.tags.get("fw.kind") == "trial"}
    assert set(trials) == {"0", "1"}
    assert trials["0"].data.tags["fw.trial_state"] == "FAIL"
    assert trials["0"].info.status == ("FAILED" if how == signal.SIGKILL else "KILLED")
    assert trials["1"].info.status == "FINISHED"


def test_run_resume_finishes_only_the_missing_splits(tmp_path, monkeypatch):
    study = load_study(STUDY, ["protocol.seeds=3", "train.epochs=3", "train.progress=false"])
    real = runner_module.run_split
    calls = []

    def interrupted_on_the_second(plan, data, split, *rest):
        calls.append(split.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(plan, data, split, *rest)

    monkeypatch.setattr(runner_module, "run_split", interrupted_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        run(study, console=None)
    monkeypatch.setattr(runner_module, "run_split", real)
    resumed = run(study, console=None, resume=True)
    assert resumed.resumed == ["seed0"] and list(resumed.per_split) == ["seed0", "seed1", "seed2"]
    c = client(tmp_path)
    parents = [r for r in runs_of(c) if r.data.tags.get("fw.kind") == "run"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert parents[0].info.run_id == resumed.run_id
    fresh = run(study, console=None)
    assert scores_only(fresh.per_split) == scores_only(resumed.per_split)  # resuming changes nothing in the numbers


def test_ddp_with_two_cpu_processes(tmp_path):
    result = fw_subprocess(
        "run",
        STUDY,
        *fw_argv("protocol.seeds=1", "train.epochs=2", "train.strategy=ddp", "train.devices=2", "train.progress=false"),
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.count("f1_weighted =") == 1  # one process reports
    runs = runs_of(client(tmp_path))
    assert len(runs) == 2  # one parent and one split, not one per process
    split = [r for r in runs if "fw.split" in r.data.tags][0]
    assert split.data.params["world_size"] == "2"


# ---- several workers on one PostgreSQL study ------------------------------------------------


def _pg_bin() -> Path | None:
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    return found[-1].parent if found else None


@pytest.fixture(scope="module")
def postgres():
    """A private PostgreSQL server on localhost (Debian's package), with databases optuna and mlflow."""
    bindir = _pg_bin()
    if bindir is None:
        if os.environ.get("FW_REQUIRE_POSTGRES") == "1":
            pytest.fail("PostgreSQL is not installed (apt-get install postgresql)")
        pytest.skip("PostgreSQL is not installed")
    data = Path(tempfile.mkdtemp(prefix="fw-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root
        shutil.chown(data, "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    subprocess.run(
        [*as_user, str(bindir / "initdb"), "-D", str(data / "db"), "-U", "postgres", "--auth=trust"],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [
            *as_user,
            str(bindir / "pg_ctl"),
            "-D",
            str(data / "db"),
            "-w",
            "-l",
            str(data / "log"),
            "-o",
            f"-p {port} -k {data} -c listen_addresses=127.0.0.1",
            "start",
        ],
        check=True,
        capture_output=True,
    )
    try:
        for db in ("optuna", "mlflow"):
            subprocess.run(
                [
                    str(bindir / "psql"),
                    "-h",
                    "127.0.0.1",
                    "-p",
                    str(port),
                    "-U",
                    "postgres",
                    "-c",
                    f"create database {db}",
                ],
                check=True,
                capture_output=True,
            )
        yield f"postgresql://postgres@127.0.0.1:{port}"
    finally:
        subprocess.run(
            [*as_user, str(bindir / "pg_ctl"), "-D", str(data / "db"), "-m", "fast", "stop"], capture_output=True
        )
        shutil.rmtree(data, ignore_errors=True)


def test_two_workers_share_one_study_on_postgresql(tmp_path, postgres):
    storage, tracking = f"{postgres}/optuna", f"{postgres}/mlflow"
    args = [
        "tune",
        STUDY,
        "--trials",
        "2",
        "--storage",
        storage,
        "--study-name",
        "shared",
        "--tracking-uri",
        tracking,
        *fw_argv(*FAST),
    ]
    exe = str(Path(sys.executable).with_name("fw"))
    workers = [
        subprocess.Popen(
            [exe, *map(str, args)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        for _ in range(2)
    ]
    outputs = [w.communicate(timeout=600)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], "\n".join(o[-2000:] for o in outputs)
    ostudy = optuna.load_study(study_name="shared", storage=storage)
    assert sorted(t.number for t in ostudy.trials) == [0, 1, 2, 3]
    assert {t.state.name for t in ostudy.trials} == {"COMPLETE"}
    assert len({tuple(sorted(t.params.items())) for t in ostudy.trials}) == 4  # the workers drew different values
    c = MlflowClient(tracking_uri=tracking)
    runs = runs_of(c)
    trials = [r for r in runs if r.data.tags.get("fw.kind") == "trial"]
    assert sorted(r.data.tags["fw.trial"] for r in trials) == ["0", "1", "2", "3"]  # each recorded once
    parents = [r for r in runs if r.data.tags.get("fw.kind") == "tune"]
    assert len(parents) == 1
    assert {r.data.tags["mlflow.parentRunId"] for r in trials} == {parents[0].info.run_id}


def test_param_names_with_list_indices_are_logged(tmp_path):
    from fw.framework.tracking import Tracker

    tracker = Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "names")
    run_id = tracker.start("r")
    tracker.params(run_id, {"search.params.streams.vision.encoders[2].gru.hidden.type": "categorical"})
    assert tracker.client.get_run(run_id).data.params == {
        "search.params.streams.vision.encoders.2.gru.hidden.type": "categorical"
    }


@pytest.mark.parametrize(
    "dist, says",
    [
        ("{type: float, low: 0, high: 2, log: true}", "a log float distribution needs 'low' > 0 (got 0"),
        ("{type: int, low: -1, high: 8, log: true}", "a log int distribution needs 'low' > 0 (got -1"),
        ("{type: float, low: 0.1, high: 2, log: true, step: 0.1}", "a log float distribution takes no 'step'"),
        ("{type: int, low: 1, high: 8, log: true, step: 2}", "a log int distribution takes no 'step'"),
    ],
)
def test_a_log_scale_optuna_cannot_sample_is_refused_by_fw_validate_in_one_line(fw, tmp_path, dist, says):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {STUDY}\nsearch:\n  trials: 3\n  params:\n    train.lr: {dist}\n")
    code, out, err = fw("validate", str(bad))
    assert code == EXIT_ERROR and says in err and "Traceback" not in err, err
    assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    good = tmp_path / "good.yaml"  # a log int with step 1 is what Optuna takes
    good.write_text(
        f"extends: {STUDY}\nsearch:\n  trials: 3\n  params:\n"
        "    train.batch_size: {type: int, low: 4, high: 32, log: true, step: 1}\n"
    )
    assert fw("validate", str(good))[0] == 0
