"""protocol.draws: independent simulated draws, split draw by draw, reported over draws x splits and between draws."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from mlflow.tracking import MlflowClient

from conftest import write_dataset
from fw.framework.metrics import between_draws
from fw.framework.protocol import splits
from fw.framework.splitresult import SplitResult
from fw.framework.study import ProtocolSpec

DRAWS_STUDY = {
    "name": "mini-draws",
    "data": {
        "source": "sim-tabletop",
        "params": {
            "episodes": 6,
            "classes": ["safe", "DIS"],
            "proportions": "uniform",
            "image_size": 32,
            "audio_rate": 8000,
            "workers": 1,
        },
    },
    "streams": {"gripper": {"modality": "gripper", "encoders": ["standardize", {"gru": {"hidden": 8, "layers": 1}}]}},
    "head": {"mlp": {"hidden": [8]}},
    "decision": "episode",
    "train": {"epochs": 2, "batch_size": 4, "val_fraction": 0.0, "threads": 1, "progress": False},
    "protocol": {"split": "kfold", "folds": 2, "seeds": 1, "draws": [101, 102]},
    "tracking": {"plots": False},
}


def write(tmp_path, doc, name="s.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def test_each_draw_is_split_on_its_own():
    labels = ["a", "b"] * 6
    draws = [7] * 6 + [9] * 6
    spec = ProtocolSpec(split="kfold", folds=3, seeds=2, draws=[7, 9])
    out = splits(spec, labels, None, None, draws)
    assert len(out) == 2 * 2 * 3
    assert out[0].name == "draw7-seed0-fold0" and out[-1].name == "draw9-seed1-fold2"
    for s in out:
        assert {draws[i] for i in (*s.train, *s.test)} == {s.draw}  # never trains on one draw and tests on another
    # a draw's splits are those of its episodes alone, the same as the set of that draw split by itself
    alone = splits(spec.model_copy(update={"draws": None}), labels[6:], None)
    assert [list(s.test) for s in alone] == [list(s.test - 6) for s in out[6:]]


def test_between_draws_is_the_spread_of_the_draws_means():
    per_split = [SplitResult({"f1_weighted": f}, draw=d) for f, d in ((0.8, 1), (0.6, 1), (0.4, 2), (0.2, 2))]
    out = between_draws(per_split)["case"]
    assert out["per_draw"]["1"]["mean"] == pytest.approx(0.7) and out["per_draw"]["2"]["mean"] == pytest.approx(0.3)
    assert out["between_draws"]["std"] == pytest.approx(0.2)
    assert between_draws([SplitResult({"f1_weighted": 0.5})]) == {}


@pytest.mark.parametrize(
    "draws, says",
    [
        ([], "at least one draw"),
        ([1, 1], "draw 1 is listed twice"),
        (["a"], "valid integer"),
        ([True], "valid integer"),
        ([-3], "greater than"),
    ],
)
def test_bad_draws_are_one_line(fw, tmp_path, draws, says):
    doc = {**DRAWS_STUDY, "protocol": {**DRAWS_STUDY["protocol"], "draws": draws}}
    code, out, err = fw("validate", write(tmp_path, doc))
    assert code == 3 and says in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_draws_of_a_source_without_a_seed_are_refused(fw, tmp_path):
    write_dataset(tmp_path / "data", n=6)
    doc = {**DRAWS_STUDY, "data": {"source": "episodes", "params": {"path": str(tmp_path / "data")}}}
    for command in ("validate", "run"):
        code, out, err = fw(command, write(tmp_path, doc))
        assert code == 3 and "has no seed parameter" in err and "Traceback" not in err, err


def test_a_run_over_two_draws_reports_each_and_the_spread(fw, tmp_path):
    code, out, err = fw("run", write(tmp_path, DRAWS_STUDY), "--tracking-uri", f"sqlite:///{tmp_path / 'd.db'}")
    assert code == 0, err
    flat = " ".join(out.split())
    assert "in each of 2 draws 101, 102" in flat and "draw 101" in flat and "spread between draws" in flat
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'd.db'}")
    runs = client.search_runs([client.get_experiment_by_name("mini-draws").experiment_id])
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert sorted((r.info.run_name, r.data.params["draw"]) for r in children) == [
        ("draw101-seed0-fold0", "101"),
        ("draw101-seed0-fold1", "101"),
        ("draw102-seed0-fold0", "102"),
        ("draw102-seed0-fold1", "102"),
    ]
    parent = next(r for r in runs if "mlflow.parentRunId" not in r.data.tags)
    assert "case_f1_weighted_between_draws_std" in parent.data.metrics
    results = json.loads(next(tmp_path.rglob("results.json")).read_text())  # the run's artifact
    assert set(results["draws"]["case"]["per_draw"]) == {"101", "102"}
    means = [v["mean"] for v in results["draws"]["case"]["per_draw"].values()]
    assert results["draws"]["case"]["between_draws"]["std"] == pytest.approx(float(np.std(means)))
    # the draws are independent sets: different episodes, the first draw's own ids prefixed
    assert results["splits"][0].startswith("draw101-")
