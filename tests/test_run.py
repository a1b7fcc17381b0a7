"""`fw run` end to end on the real UCI LP1 data: results, MLflow tracking, determinism, models."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from conftest import ROOT, UCI, scores_only
from fw.framework.compose import compose
from fw.framework.pipeline import Pipeline
from fw.framework.runner import run
from fw.framework.studyfile import load_study, study_from_dict

FAST = ["protocol.seeds=2", "train.epochs=8", "train.progress=false"]


def uci_study(*overrides: str, name: str = "uci_lp1_lstm.yaml"):
    return load_study(ROOT / "studies" / name, [*FAST, *overrides])


def test_run_prints_the_table_and_logs_parent_and_child_runs(fw, tmp_path):
    code, out, err = fw("run", ROOT / "studies" / "uci_lp1_lstm.yaml", *sum((["--set", o] for o in FAST), []))
    assert code == 0, err
    flat = " ".join(out.split())
    assert "mean ± std over 2 splits" in flat and "f1_weighted" in flat
    for cls in ("normal", "collision", "fr_collision", "obstruction", "weighted"):
        assert cls in flat
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("uci-lp1-lstm")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parents[0].info.run_id]
    assert len(parents) == 1 and len(children) == 2
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    assert parent.data.params["head.lstm.hidden"] == "128" and parent.data.params["train.lr"] == "0.001"
    assert 0 <= parent.data.metrics["case_f1_weighted_mean"] <= 1
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"study.yaml", "results.json", "results.csv", "confusion_case.png", "learning_curves.png"} <= artifacts
    child = children[0]
    history = client.get_metric_history(child.info.run_id, "train_loss")
    assert len(history) >= 2 and sorted(h.step for h in history) == list(range(len(history)))
    assert {a.path for a in client.list_artifacts(child.info.run_id)} >= {"confusion_case.png", "model", "result.json"}


def test_results_json_holds_mean_std_per_class_and_confusion(tmp_path):
    result = run(uci_study(), console=None)
    case = result.summary["case"]
    assert set(case["per_class"]) == {"normal", "collision", "fr_collision", "obstruction"}
    assert np.allclose(np.sum(case["confusion_normalized"], axis=1), 1.0)
    local = Path(result.artifact_uri.removeprefix("file://"))
    saved = json.loads((local / "results.json").read_text())
    assert saved["summary"]["case"]["f1_weighted"] == case["f1_weighted"]
    header = (local / "results.csv").read_text().splitlines()[0]
    assert header == "level,class,metric,mean,std"


def test_the_same_study_twice_gives_identical_metrics():
    a = run(uci_study(), console=None)
    b = run(uci_study(), console=None)
    assert scores_only(a.per_split) == scores_only(b.per_split)  # everything but the wall-clock times


def test_group_aware_splits_never_share_a_recording():
    from fw.framework.protocol import splits

    study = load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["data.params.problems=[lp1, lp4]"])
    data = compose(study).dataset.make().open(study.base_dir)
    groups = np.array(data.groups)
    for split in splits(study.protocol, data.labels, data.groups):
        assert not set(groups[split.train]) & set(groups[split.test])


def test_majority_vote_gives_state_and_case_levels():
    result = run(uci_study("decision=majority-vote", "head.lstm.layers=1"), console=None)
    assert set(result.summary) == {"case", "state"}
    # UCI onsets are 0: every step carries the episode's class, 15 steps per episode
    one = next(iter(result.per_split.values()))
    assert np.sum(one.state["confusion"]) == 15 * np.sum(one.case["confusion"])


@pytest.mark.parametrize("head", ["gru", "rnn"])
def test_other_recurrent_heads_run(head):
    result = run(
        uci_study(f"head={head}", "search=null", name="uci_lp1_lstm.yaml"), console=None
    )  # its search is the lstm's
    assert 0 <= result.summary["case"]["f1_weighted"]["mean"] <= 1


def test_mlp_on_pooled_statistics_runs_and_learns():
    result = run(
        uci_study(
            "streams.wrench.encoders=[standardize, pool]",
            "head={mlp: {hidden: [64]}}",
            "search=null",
            "train.epochs=60",
            "train.lr=3e-3",
        ),
        console=None,
    )
    # four classes: chance is about 0.25; pooled force/torque statistics separate LP1 well
    assert result.summary["case"]["f1_weighted"]["mean"] > 0.5


def test_a_saved_pipeline_predicts_the_same_after_loading(tmp_path):
    study = uci_study()
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=0).fit(data.episodes[:60])
    before = pipe.predict(data.episodes[60:])
    pipe.save(tmp_path / "model")
    loaded = Pipeline.load(tmp_path / "model", lambda doc: compose(study_from_dict(doc)))
    after = loaded.predict(data.episodes[60:])
    assert [p.pred for p in before] == [p.pred for p in after]
    np.testing.assert_allclose([p.probs for p in before], [p.probs for p in after], rtol=1e-5)


def test_an_interrupted_run_is_marked_killed(tmp_path, monkeypatch):
    from fw.framework import runner

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_split", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run(uci_study(), console=None)
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("uci-lp1-lstm")
    statuses = sorted(r.info.status for r in client.search_runs([exp.experiment_id]))
    assert statuses == ["KILLED", "KILLED"]  # the parent and the split that was running


def test_tracking_uri_from_the_command_line(fw, tmp_path):
    uri = f"sqlite:///{tmp_path / 'elsewhere.db'}"
    code, _, err = fw(
        "run",
        ROOT / "studies" / "uci_lp1_lstm.yaml",
        "--tracking-uri",
        uri,
        *sum((["--set", o] for o in FAST + ["protocol.seeds=1"]), []),
    )
    assert code == 0, err
    assert (tmp_path / "elsewhere.db").exists() and not (tmp_path / "mlflow.db").exists()


def test_uci_data_is_read_in_place():
    assert UCI.is_dir(), "the UCI data must sit in ../shared/data beside the project"
