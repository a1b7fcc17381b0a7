"""Comparisons a researcher can trust: one MLflow experiment per comparison (comparison -> rows -> splits), the
paired test of each row against the best, `fw compare`, per-episode predictions, `fw ablate`, the Python API,
provenance and the resolved study."""

from __future__ import annotations

import json


import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient

from conftest import ROOT, fw_subprocess
from fw.framework.ablation import ablation_study
from fw.framework.compose import compose
from fw.framework.metrics import holm, mcnemar, paired_test
from fw.framework.comparison import run_variants
from fw.framework.studyfile import load_study, variant_studies

METHODS = ROOT / "studies" / "uci_lp1_methods.yaml"
GRU = ROOT / "studies" / "uci_lp1_gru.yaml"
SMALL = ["protocol.seeds=2", "train.epochs=2", "train.threads=1", "train.progress=false"]


def test_the_paired_test_names_itself_and_gives_p_and_effect_size():
    better = paired_test([0.9, 0.8, 0.85, 0.7, 0.95, 0.9], [0.5, 0.6, 0.55, 0.5, 0.6, 0.4])
    assert better["test"] == "Wilcoxon signed-rank" and better["n"] == 6
    assert better["p"] == pytest.approx(2 / 2**6) and better["effect"] == 1.0
    assert better["delta"] == pytest.approx(0.325)
    same = paired_test([0.5, 0.6], [0.5, 0.6])
    assert same["p"] == 1.0 and same["effect"] == 0.0
    mixed = paired_test([0.5, 0.7, 0.6, 0.4], [0.6, 0.6, 0.5, 0.5])
    assert mixed["p"] > 0.5 and -1 < mixed["effect"] < 1
    assert holm({"a": 0.01, "b": 0.04, "c": 0.03}) == {"a": True, "b": False, "c": False}
    assert holm({"a": 0.01, "b": 0.02}) == {"a": True, "b": True}


def test_the_per_episode_test_counts_the_discordant_episodes_only():
    a = [True] * 10 + [True] * 8 + [False] * 2  # right on the 10 both get, and on 8 of the 10 where they differ
    b = [True] * 10 + [False] * 8 + [True] * 2
    t = mcnemar(a, b)
    assert (t["test"], t["n"], t["a_only"], t["b_only"]) == ("exact McNemar", 20, 8, 2)
    assert t["p"] == pytest.approx(0.109375)  # 2 * P(X <= 2), X ~ Binomial(10, 1/2)
    assert mcnemar([True, False], [True, False])["p"] == 1.0  # no discordant episode: nothing to tell
    assert mcnemar([True] * 9, [False] * 9)["p"] == pytest.approx(2 / 2**9)


def test_k_folds_of_one_seed_add_the_paired_test_over_the_test_episodes(tmp_path):
    over = ["protocol.split=kfold", "protocol.folds=3", "protocol.seeds=1", *SMALL[1:]]
    result = run_variants(load_study(METHODS, over), rows=["logistic", "HMM"])
    assert set(result.episode_tests) == set(result.rows) - {result.best}
    t = next(iter(result.episode_tests.values()))
    assert t["n"] == 88 and t["a_only"] + t["b_only"] <= 88 and 0 < t["p"] <= 1  # every UCI LP1 episode once
    best = {p["episode"]: p["true"] == p["predicted"] for p in result.rows[result.best].predictions}
    other = {
        p["episode"]: p["true"] == p["predicted"] for p in result.rows[next(iter(result.episode_tests))].predictions
    }
    assert t["a_only"] == sum(other[e] and not best[e] for e in best)
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    row = c.get_run(result.rows[next(iter(result.episode_tests))].run_id)
    assert row.data.tags["fw.vs_best_episodes"] in ("differs", "n.s.") and "vs_best_episodes_p" in row.data.metrics


def test_a_comparison_is_one_experiment_with_rows_and_splits_nested_and_a_table(tmp_path):
    result = run_variants(load_study(METHODS, SMALL), rows=["LSTM", "HMM", "logistic"])
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exps = c.search_experiments()
    assert [e.name for e in exps if e.name != "Default"] == ["uci-lp1-methods"]
    runs = c.search_runs(
        [exps[0].experiment_id if exps[0].name != "Default" else exps[1].experiment_id], max_results=100
    )
    by_id = {r.info.run_id: r for r in runs}
    parent = by_id[result.run_id]
    rows = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == result.run_id]
    assert sorted(r.data.tags["fw.variant"] for r in rows) == sorted(result.rows)
    for row in rows:
        splits = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == row.info.run_id]
        assert sorted(r.data.tags["fw.split"] for r in splits) == ["seed0", "seed1"]
        assert row.data.tags["fw.vs_best"] in ("best", "differs", "n.s.")
    assert len(runs) == 1 + 3 + 3 * 2 and parent.info.status == "FINISHED"
    # the comparison table is an MLflow table with the test against the best row
    table = json.loads(
        (tmp_path / "mlruns" / "uci-lp1-methods" / result.run_id / "artifacts" / "comparison_table.json").read_text()
    )
    frame = pd.DataFrame(table["data"], columns=table["columns"])
    assert set(frame["setting"]) == set(result.rows)
    assert (frame["vs_best"] == "best").sum() == 1 and set(frame["test"]) - {""} == {"Wilcoxon signed-rank"}
    assert set(result.tests) == set(result.rows) - {result.best}
    assert result.episode_tests == {}  # 2 holdout seeds test some episodes twice: no per-episode test
    # every run has its predictions: every test episode of every split, with every class probability
    lstm = result.rows["LSTM (2 x 128)"]
    preds = pd.DataFrame(lstm.predictions)
    assert list(preds.columns[:5]) == ["split", "seed", "episode", "true", "predicted"]
    assert {f"p_{c}" for c in lstm.classes} <= set(preds.columns)
    assert len(preds) == sum(r.case["per_class"][c]["support"] for r in lstm.per_split.values() for c in lstm.classes)
    assert preds[[f"p_{c}" for c in lstm.classes]].sum(axis=1).round(5).eq(1).all()
    # a head that labels steps gives one row per step too
    hmm = result.rows["HMM (per-class, Viterbi + vote)"]
    steps = pd.DataFrame(hmm.step_predictions)
    assert {"split", "episode", "step", "time", "true", "predicted"} <= set(steps.columns)
    assert len(steps) == 15 * len(hmm.predictions)  # the UCI sequences have 15 steps
    artifacts = {a.path for a in c.list_artifacts(hmm.run_id)}
    assert {"predictions.csv", "step_predictions.csv", "resolved_study.yaml"} <= artifacts
    split = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == hmm.run_id][0]
    assert "predictions.csv" in {a.path for a in c.list_artifacts(split.info.run_id)}


def test_fw_compare_lists_rows_best_first_with_what_differs_and_across_studies(fw, tmp_path):
    code, out, err = fw("run", METHODS, "--rows", "LSTM", "logistic", *[a for s in SMALL for a in ("--set", s)])
    assert code == 0, err
    assert "Wilcoxon signed-rank" in out and "p=" in out
    code, out, err = fw("run", GRU, *[a for s in SMALL for a in ("--set", s)])
    assert code == 0, err
    code, out, err = fw("compare", "uci-lp1-methods", "--csv")
    assert code == 0, err
    frame = pd.read_csv(__import__("io").StringIO(out))
    assert (
        list(frame["row"]) == ["logistic regression on pooled stats (classical)", "LSTM (2 x 128)"]
        or frame["f1_weighted"].is_monotonic_decreasing
    )
    assert frame["f1_weighted"].is_monotonic_decreasing
    assert "head" in frame.columns and set(frame["head"]) == {"lstm", "logreg"}
    assert "comparison run" in err
    code, out, err = fw("compare", "uci-lp1-methods", "uci-lp1-gru", "--csv")
    assert code == 0, err
    both = pd.read_csv(__import__("io").StringIO(out))
    assert set(both["study"]) == {"uci-lp1-methods", "uci-lp1-gru"} and len(both) == 3
    assert set(both["head"]) == {"lstm", "logreg", "gru"}
    code, out, err = fw("compare", "uci-lp1-methods")
    assert code == 0 and "LSTM (2 x 128)" in out


def test_ablate_builds_every_subset_of_streams_with_attention_on_and_off():
    study = load_study(ROOT / "studies" / "quickstart.yaml")
    ablated = ablation_study(study)
    labels = list(ablated.variants)
    assert len(labels) == 4 * 2 + 3  # 7 subsets of 3 streams; the 4 with vision twice (its LSTM has attention)
    assert labels[:2] == ["vision + audio + gripper, attention on", "vision + audio + gripper, attention off"]
    assert "audio + gripper" in labels and "gripper" in labels
    rows = dict(variant_studies(ablated))
    assert set(rows["audio + gripper"].streams) == {"audio", "gripper"}
    assert rows["vision, attention off"].streams["vision"].encoders[1].params["attention"] is False
    for variant in rows.values():
        compose(variant)  # every row is a valid study
    saif = ablation_study(load_study(ROOT / "studies" / "saif.yaml"))
    for variant in dict(variant_studies(saif)).values():
        compose(variant)  # a fusion naming a removed stream falls back to its default


def test_fw_ablate_says_how_many_rows_and_refuses_above_max_rows(fw, tmp_path):
    quick = ROOT / "studies" / "quickstart.yaml"  # 3 streams, vision with attention: 11 rows
    code, _, err = fw("ablate", quick, "--max-rows", "10")
    assert (
        code == 3
        and "fw ablate would run 11 rows (every subset of 3 streams, attention on and off), more "
        "than --max-rows 10: pick rows with --rows TEXT, or raise --max-rows"
        in err
    )
    code, _, err = fw("ablate", quick, "--max-rows", "0")
    assert code == 3 and "--max-rows 0: give a number of rows, 1 or more" in err
    many = {
        "name": "many",
        "data": {
            "source": "uci-robot-failures",
            "params": {"root": str(ROOT.parent / "shared/data/uci-robot-execution-failures"), "problems": ["lp1"]},
        },
        "streams": {f"s{i}": {"modality": "wrench", "encoders": ["standardize", {"pool": {}}]} for i in range(40)},
        "fusion": "late-stack",
        "head": "logreg",
    }
    study = tmp_path / "many.yaml"
    study.write_text(__import__("yaml").safe_dump(many))
    code, _, err = fw("ablate", study)  # 2^40 - 1 subsets: refused before they are planned (planning them would hang)
    assert code == 3 and "would run 1099511627775 rows (every subset of 40 streams)" in err


def test_fw_ablate_runs_the_rows_as_one_comparison(fw, tmp_path):
    code, _, err = fw("ablate", GRU)
    assert code == 3 and "nothing to ablate" in err
    code, out, err = fw(
        "ablate",
        GRU,
        "--set",
        "head.gru.attention=true",
        "-q",
        *[a for s in ["protocol.seeds=1", "train.epochs=2", "train.threads=1"] for a in ("--set", s)],
    )
    assert code == 0, err
    assert [l.split(":")[0] for l in out.splitlines()] == ["wrench, attention on", "wrench, attention off"]
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = c.get_experiment_by_name("uci-lp1-gru-ablation")
    runs = c.search_runs([exp.experiment_id])
    assert {r.data.params.get("head.gru.attention") for r in runs if r.data.tags.get("fw.variant")} == {"True", "False"}


def test_fw_ablate_says_it_leaves_the_studys_own_rows_out(fw, tmp_path):
    study = tmp_path / "rows.yaml"
    study.write_text(
        f"extends: {GRU}\nname: rows\nhead: {{gru: {{attention: true}}}}\n"
        "variants: {first: {}, second: {train.lr: 0.01}}\n"
    )
    small = [a for s in ["protocol.seeds=1", "train.epochs=1", "train.threads=1"] for a in ("--set", s)]
    code, out, err = fw("ablate", study, "--rows", "attention off", *small)
    assert code == 0, err
    assert "fw ablate takes the study's base and leaves out its 2 row(s) of variants ('first', 'second')" in out + err


def test_validate_print_is_the_resolved_study_as_pure_yaml(tmp_path):
    done = fw_subprocess("validate", GRU, "--print", "--set", "train.lr=0.002", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    doc = yaml.safe_load(done.stdout)
    assert doc["train"]["weight_decay"] == 0.0 and doc["train"]["lr"] == 0.002
    assert doc["head"] == {
        "gru": {
            "hidden": 128,
            "layers": 2,
            "dropout": 0.0,
            "bidirectional": False,
            "attention": False,
            "input_dropout": 0.0,
            "project": None,
            "cells": None,
        }
    }
    assert "valid study" in done.stderr and "valid study" not in done.stdout
    again = tmp_path / "resolved.yaml"
    again.write_text(done.stdout)
    assert yaml.safe_load(fw_subprocess("validate", again, "--print", cwd=tmp_path).stdout)["head"] == doc["head"]


def test_version_flag_and_plain_progress_lines_when_not_a_terminal(tmp_path):
    version = fw_subprocess("--version")
    assert version.returncode == 0 and version.stdout.startswith("fw 0.")
    done = fw_subprocess(
        "run",
        GRU,
        *[a for s in ["protocol.seeds=1", "train.epochs=3", "train.threads=1"] for a in ("--set", s)],
        cwd=tmp_path,
        timeout=900,
    )  # 4 trainings
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()

    def first(text: str) -> int:
        return next(i for i, l in enumerate(lines) if text in l)

    assert any(l.startswith("uci-lp1-gru [1/1] seed0: features and training on") for l in lines)
    # the validation part is small: inner cross-validation, each of its folds and phases as it happens
    order = [
        first("seed0: features of"),
        first("seed0: inner fold 1/3: training on"),
        first("seed0: inner fold 1/3: epoch 3/3 train_loss"),
        first("seed0: inner fold 1/3: best epoch"),
        first("seed0: inner fold 3/3: best epoch"),
        first("seed0: final training: inner-cv: 3 folds"),
        first("seed0: final training: epoch"),
        first("seed0: test f1_weighted"),
    ]
    assert order == sorted(order), lines
    artifacts = [l for l in lines if l.startswith("artifacts: ")]
    assert artifacts and artifacts[0].endswith("/artifacts")  # a path is one unbroken line
    quiet = fw_subprocess(
        "run",
        GRU,
        "-q",
        *[a for s in ["protocol.seeds=1", "train.epochs=2", "train.threads=1"] for a in ("--set", s)],
        cwd=tmp_path,
    )
    assert quiet.returncode == 0 and len(quiet.stdout.splitlines()) == 1 and "f1_weighted" in quiet.stdout


def test_every_run_records_what_repeating_it_needs(tmp_path):
    import fw

    r = fw.run(GRU, set=["protocol.seeds=1", "train.epochs=2", "train.threads=1"], quiet=True)
    run = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}").get_run(r.run_id)
    tags = run.data.tags
    for key in ("fw_version", "python", "torch", "numpy", "threads", "device", "data_fingerprint", "git_commit"):
        assert tags[f"fw.env.{key}"], key
    assert tags["fw.env.threads"] == "1" and len(tags["fw.env.git_commit"].split("+")[0]) == 40
    assert run.data.params["train.weight_decay"] == "0.0" and run.data.params["head.gru.bidirectional"] == "False"
    assert r.resolved["head"]["gru"]["dropout"] == 0.0


def test_the_python_api_returns_dataframes_and_the_run_id(tmp_path):
    import fw

    assert fw.__version__.count(".") >= 1
    r = fw.run(GRU, set=["protocol.seeds=2", "train.epochs=2", "train.threads=1"], quiet=True)
    assert isinstance(r.metrics, pd.DataFrame) and list(r.metrics["split"]) == ["seed0", "seed1"]
    assert set(r.summary["metric"]) >= {"f1_weighted", "accuracy"}
    assert r.f1 == pytest.approx(r.metrics["f1_weighted"].mean())
    assert {"episode", "true", "predicted"} <= set(r.predictions.columns) and r.steps.empty
    assert len(r.run_id) == 32
    assert fw.validate(GRU)["train"]["weight_decay"] == 0.0
    table = fw.compare("uci-lp1-gru")
    assert list(table["run_id"]) == [r.run_id]
    with pytest.raises(fw.FwError):
        fw.compare("no-such-study")


@pytest.mark.parametrize(
    "setting, rule",
    [
        ([], "inner-cv"),
        (["train.early_stopping.small=fixed"], "fixed"),
        (["train.early_stopping.min_val_episodes=0"], "early stopping"),
    ],
)
def test_a_small_validation_part_does_not_decide_when_to_stop(tmp_path, setting, rule):
    import fw

    r = fw.run(GRU, set=["protocol.seeds=1", "train.epochs=5", "train.threads=1", *setting], quiet=True)
    c = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    split = c.search_runs([c.get_run(r.run_id).info.experiment_id], f"tags.mlflow.parentRunId = '{r.run_id}'")[0]
    said, epochs = split.data.params["epochs_rule"], int(split.data.params["epochs_trained"])
    assert said.startswith(rule)
    if rule != "early stopping":  # LP1: 70 train episodes, a validation part of 10 < 30
        assert "validation part of 10 < 30 episodes" in said
    val = [m.value for m in sorted(c.get_metric_history(split.info.run_id, "val_loss"), key=lambda m: m.step)]
    if rule == "inner-cv":  # the budget is the median of the inner folds' best epochs
        assert said.startswith(f"inner-cv: 3 folds of the 70 train episodes chose {epochs} epochs")
        best = [int(b) for b in said.split("best epochs ")[1].split(")")[0].split(", ")]
        assert len(best) == 3 and epochs == sorted(best)[1] and 1 <= epochs <= 5
        assert len(val) == 5  # the learning curve shows the folds' mean validation loss
    if rule == "fixed":
        assert epochs == 5 and not val
