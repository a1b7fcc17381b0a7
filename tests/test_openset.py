"""Unknown anomalies: the scores, the hold-out protocol (one set and leave-one-class-out), fw run's known-vs-unknown
metrics and fw predict's "unknown anomaly"; and the multi-label metrics of simultaneous anomalies."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fw.framework.episodes import Episode, Stream
from fw.framework.datawriter import DatasetWriter
from fw.framework.errors import FwError
from fw.framework.metrics import auroc, fpr_at_tpr, multilabel_scores, unknown_metrics
from fw.framework.openset import UnknownDetector
from fw.framework.protocol import splits
from fw.framework.study import ProtocolSpec
from fw.framework.studyfile import study_from_dict

LABELS = ["safe"] * 8 + ["A"] * 8 + ["B"] * 8 + ["C"] * 8


def test_auroc_and_fpr_at_95_tpr():
    assert auroc(np.array([0.1, 0.2]), np.array([0.8, 0.9])) == 1.0
    assert auroc(np.array([0.8, 0.9]), np.array([0.1, 0.2])) == 0.0
    assert auroc(np.array([0.5, 0.5]), np.array([0.5])) == 0.5  # ties count half
    assert auroc(np.array([0.1, 0.6]), np.array([0.5, 0.9])) == 0.75
    known = np.linspace(0, 1, 20)
    # 20 unknown episodes: catching 19 of them needs the threshold at the 19th highest (0.05): 19 of 20 known above
    unknown = np.linspace(0.05, 1.0, 20)
    assert fpr_at_tpr(known, unknown, 0.95) == pytest.approx(np.mean(known >= unknown[1]))
    assert fpr_at_tpr(np.zeros(5), np.ones(5)) == 0.0
    m = unknown_metrics({"s": np.r_[known, unknown + 2]}, np.r_[np.zeros(20, bool), np.ones(20, bool)], {"s": 1.5})
    assert m["s"]["auroc"] == 1.0 and m["s"]["tpr_at_threshold"] == 1.0 and m["s"]["fpr_at_threshold"] == 0.0


def test_every_score_ranks_an_outlier_above_the_training_classes():
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1, 2], 30)
    centres = np.array([[4.0, 0, 0, 0], [0, 4.0, 0, 0], [0, 0, 4.0, 0]])
    emb = centres[y] + rng.normal(0, 0.3, (90, 4))
    logits = 3 * emb[:, :3]  # confident on the known classes
    det = UnknownDetector("mahalanobis", 0.95).fit(logits, emb, y)
    inside = centres + rng.normal(0, 0.3, (3, 4))
    outside = np.array([[2.0, 2.0, 2.0, 6.0], [0.5, 0.5, 0.5, -5.0]])  # between the classes, off their plane
    test_emb = np.r_[inside, outside]
    s = det.scores(3 * test_emb[:, :3] * np.r_[np.ones(3), 0.1, 0.1][:, None], test_emb)
    for name in ("msp", "energy", "mahalanobis", "knn"):
        assert s[name][3:].min() > s[name][:3].max(), name
    train = det.scores(logits, emb, leave_out_self=True)
    for name, t in det.thresholds.items():  # the threshold: the 95th percentile on the training split
        assert np.mean(train[name] > t) == pytest.approx(0.05, abs=0.02)
    assert det.decide(s).tolist() == [False, False, False, True, True]
    # kNN on its own training points leaves each point out (else every distance would be 0)
    assert np.all(train["knn"] > 0)


def test_detector_round_trips_without_pickles(tmp_path):
    rng = np.random.default_rng(1)
    y = np.repeat([0, 1], 10)
    emb = rng.normal(0, 1, (20, 3)) + y[:, None]
    det = UnknownDetector("knn", 0.9, k=3).fit(rng.normal(0, 1, (20, 2)), emb, y)
    det.save(tmp_path)
    back = UnknownDetector.load(tmp_path)
    z = rng.normal(0, 1, (4, 3))
    lg = rng.normal(0, 1, (4, 2))
    assert back.chosen == "knn" and back.thresholds == det.thresholds
    for k, v in det.scores(lg, z).items():
        assert np.allclose(back.scores(lg, z)[k], v)
    assert UnknownDetector.load(tmp_path / "nothing") is None


def test_held_out_classes_are_never_trained_on_and_always_tested():
    out = splits(ProtocolSpec(seeds=2, unknown=["B"]), LABELS, None, "safe")
    y = np.array(LABELS)
    assert len(out) == 2 and all(s.unknown == ("B",) for s in out)
    for s in out:
        assert "B" not in set(y[s.train])
        assert set(np.flatnonzero(y == "B")) <= set(s.test)
        assert not set(s.train) & set(s.test)
    plain = splits(ProtocolSpec(seeds=2), LABELS, None)
    # the known test episodes are those of the plain protocol: every score compares on the same episodes
    assert all(set(a.test) == set(b.test) | set(np.flatnonzero(y == "B")) for a, b in zip(out, plain))


def test_leave_one_class_out_holds_out_every_anomaly_class_in_turn():
    out = splits(ProtocolSpec(seeds=2, unknown="leave-one-class-out"), LABELS, None, "safe")
    assert [s.name for s in out] == [f"seed{k}-out-{c}" for c in "ABC" for k in (0, 1)]
    assert [s.unknown for s in out] == [(c,) for c in "ABC" for _ in (0, 1)]


@pytest.mark.parametrize(
    "unknown, message",
    [(["safe"], "is the safe class"), (["Z"], "has no class Z"), (["A", "B", "C"], "fewer than two known classes")],
)
def test_a_hold_out_the_data_cannot_give_is_refused(unknown, message):
    with pytest.raises(FwError, match=message):
        splits(ProtocolSpec(unknown=unknown), LABELS, None, "safe")


def _write_set(folder, n=10, seed=0):
    """Four classes of 6-channel sequences apart in their means; class C far from the others."""
    rng = np.random.default_rng(seed)
    shift = {"safe": 0.0, "A": 2.0, "B": -2.0, "C": 8.0}
    with DatasetWriter(folder, "toy", list(shift), "safe") as w:
        for c, m in shift.items():
            for i in range(n):
                t = np.arange(15) * 0.1
                w.add(
                    Episode(
                        f"{c}{i}",
                        c,
                        {"wrench": Stream("wrench", t, rng.normal(m, 1.0, (15, 6)), columns=list("abcdef"))},
                        onset=0.0,
                        group=f"{c}{i}",
                    )
                )
    return folder


def _study(folder, **protocol):
    return study_from_dict(
        {
            "name": "toy-unknown",
            "data": {"source": "episodes", "params": {"path": str(folder)}},
            "streams": {"wrench": {"modality": "wrench", "encoders": ["pool"]}},
            "head": "logreg",
            "protocol": {"seeds": 2, "test_size": 0.3, "groups": "off", **protocol},
        }
    )


def test_run_reports_known_vs_unknown_and_identification_on_the_known_classes(tmp_path):
    from fw.framework.runner import run
    from rich.console import Console

    data = _write_set(tmp_path / "toy")
    result = run(
        _study(data, unknown="leave-one-class-out", unknown_score="mahalanobis"),
        tracking_uri=f"sqlite:///{tmp_path / 'm.db'}",
        console=Console(quiet=True),
    )
    assert len(result.per_split) == 6  # 2 seeds x 3 anomaly classes
    table = result.extras["unknown"]["per_held_out"]
    assert list(table) == ["A", "B", "C"]
    for held, scores in table.items():
        assert set(scores) == {"msp", "energy", "mahalanobis", "knn"}
        for res in scores.values():
            assert 0 <= res["auroc"]["mean"] <= 1 and 0 <= res["fpr95"]["mean"] <= 1
    assert table["C"]["mahalanobis"]["auroc"]["mean"] == 1.0  # far from every known class
    assert table["C"]["knn"]["auroc"]["mean"] == 1.0
    for name, r in result.per_split.items():  # a held-out class is not identified in its own splits
        assert name.split("-out-")[1] not in r.case["per_class"]
    rows = [r for r in result.predictions if r["split"].endswith("-out-C")]
    assert {r["true"] for r in rows} == {"safe", "A", "B", "C"} and "unknown_knn" in rows[0]


def test_predict_says_unknown_anomaly_above_the_training_threshold(tmp_path, fw):
    from fw.framework.pipeline import Pipeline
    from fw.framework.compose import compose
    from fw.framework.dataformat import open_dataset

    data = _write_set(tmp_path / "toy")
    study = _study(data, unknown=["C"], unknown_score="mahalanobis")
    eps = open_dataset(data)
    pipe = Pipeline(compose(study), ["safe", "A", "B"], "safe")
    pipe.fit([e for e in eps.episodes if e.label != "C"])
    pipe.save(tmp_path / "model")
    code, out, err = fw("predict", tmp_path / "model", data, "--json")
    assert code == 0, err
    rows = {r["episode"]: r for r in json.loads(out)}
    c0 = rows["C0"]
    assert c0["class"] == "unknown anomaly" and c0["known_class"] in ("safe", "A", "B")
    assert c0["unknown"]["value"] > c0["unknown"]["threshold"] and c0["unknown"]["score"] == "mahalanobis"
    assert all(rows[f"C{i}"]["class"] == "unknown anomaly" for i in range(10))
    known = [r for e, r in rows.items() if not e.startswith("C")]
    # the threshold is the 95th percentile of the training episodes' scores: about 1 in 20 of them is above it
    assert sum(r["class"] == "unknown anomaly" for r in known) <= 3
    assert all(r["class"] == r["true"] for r in known if r["class"] != "unknown anomaly")
    code, out, _ = fw("predict", tmp_path / "model", data / "episodes" / "C0")
    assert "unknown anomaly" in out and "nearest known class" in out


def test_multilabel_metrics():
    classes = ["safe", "DIS", "SPC"]
    truth = np.array([[1, 0, 0], [0, 1, 1], [0, 1, 0], [0, 0, 1]])
    pred = np.array([[1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 1]])
    m = multilabel_scores(truth, pred, classes)
    assert m["subset_accuracy"] == 0.5  # episodes 0 and 2 wholly right
    assert m["hamming_loss"] == pytest.approx(2 / 12)  # two wrong bits of 12
    assert m["per_class"]["DIS"] == {"precision": 2 / 3, "recall": 1.0, "f1": pytest.approx(0.8), "support": 2}
    assert m["per_class"]["SPC"]["recall"] == 0.5 and m["per_class"]["SPC"]["precision"] == 1.0
    assert m["per_class"]["safe"]["f1"] == 1.0


def _write_multi(folder, n=12, seed=0):
    """safe, A (channel 0 up), B (channel 1 up) and A+B (both): a set with simultaneous anomalies."""
    rng = np.random.default_rng(seed)
    kinds = {"safe": (0, 0), "A": (3, 0), "B": (0, 3), "A+B": (3, 3)}
    with DatasetWriter(folder, "toy-multi", ["safe", "A", "B"], "safe") as w:
        for kind, (a, b) in kinds.items():
            for i in range(n):
                x = rng.normal(0, 0.5, (12, 4))
                x[:, 0] += a
                x[:, 1] += b
                labels = kind.split("+") if "+" in kind else None
                w.add(
                    Episode(
                        f"{kind.replace('+', '_')}{i}",
                        kind.split("+")[0],
                        {"wrench": Stream("wrench", np.arange(12) * 0.1, x, columns=list("abcd"))},
                        onset=0.0,
                        group=f"{kind}{i}",
                        labels=labels,
                    )
                )
    return folder


@pytest.mark.parametrize("mode", ["sigmoid", "scores"])
def test_multi_label_heads_decide_sets_and_report_subset_accuracy_and_hamming_loss(tmp_path, mode):
    from fw.framework.runner import run
    from rich.console import Console

    data = _write_multi(tmp_path / "toy")
    study = study_from_dict(
        {
            "name": f"toy-multi-{mode}",
            "data": {"source": "episodes", "params": {"path": str(data)}},
            "streams": {"wrench": {"modality": "wrench", "encoders": ["pool"]}},
            "head": {"mlp": {"hidden": [16]}},
            "multi_label": {"mode": mode},
            "train": {"epochs": 150, "lr": 0.01, "val_fraction": 0.0, "threads": 1},
            "protocol": {"seeds": 1, "test_size": 0.34, "groups": "off"},
        }
    )
    result = run(study, tracking_uri=f"sqlite:///{tmp_path / 'm.db'}", console=Console(quiet=True))
    multi = result.extras["multi_label"]
    assert set(multi["per_class"]) == {"safe", "A", "B"}
    assert multi["combined"]["subset_accuracy"]["mean"] >= 0.75  # both anomalies found in the A+B episodes
    assert multi["subset_accuracy"]["mean"] >= 0.75 and multi["hamming_loss"]["mean"] <= 0.15
    sets = {r["episode"]: r["predicted_set"] for r in result.predictions}
    assert sum(v == "A+B" for k, v in sets.items() if k.startswith("A_B")) >= 3


def test_episode_labels_round_trip_and_a_multi_label_fit_head_is_refused(tmp_path):
    from fw.framework.compose import compose
    from fw.framework.dataformat import open_dataset

    data = _write_multi(tmp_path / "toy", n=2)
    eps = {e.id: e for e in open_dataset(data).episodes}
    assert eps["A_B0"].label_set == ["A", "B"] and eps["A0"].label_set == ["A"] and eps["A0"].labels is None
    with pytest.raises(FwError, match="multi_label"):
        compose(
            study_from_dict(
                {
                    "name": "x",
                    "data": {"source": "episodes", "params": {"path": str(data)}},
                    "streams": {"wrench": {"modality": "wrench", "encoders": ["pool"]}},
                    "head": "logreg",
                    "multi_label": {"mode": "scores"},
                }
            )
        )


def test_monitor_gives_the_unknown_anomaly_verdict_of_the_decided_tick(tmp_path, fw):
    from fw.framework.compose import compose
    from fw.framework.dataformat import open_dataset
    from fw.framework.pipeline import Pipeline

    data = _write_set(tmp_path / "toy")
    pipe = Pipeline(compose(_study(data, unknown=["C"])), ["safe", "A", "B"], "safe")
    pipe.fit([e for e in open_dataset(data).episodes if e.label != "C"])
    pipe.save(tmp_path / "model")
    code, out, err = fw(
        "monitor",
        tmp_path / "model",
        "--source",
        "replay",
        data / "episodes" / "C3",
        "--out",
        tmp_path / "mon",
        "--speed",
        "max",
    )
    assert code == 0, err
    summary = json.loads((tmp_path / "mon" / "C3.summary.json").read_text())
    u = summary["unknown"]
    assert u["score"] == "msp" and u["threshold"] == pytest.approx(pipe.detector.thresholds["msp"])
    assert (u["value"] > u["threshold"]) == u["unknown_anomaly"]
    assert ("unknown anomaly" in out) == u["unknown_anomaly"]


def test_the_simulator_puts_two_anomalies_in_one_episode_and_labels_it_with_both(tmp_path):
    from fw.framework.dataformat import open_dataset
    from fw.plugins.datasets.sim import SimConfig, generate, intents

    config = SimConfig(
        episodes=1,
        classes=["safe", "DIS", "FCA"],
        image_size=16,
        audio_rate=8000,
        attempts=3,
        combined=["FCA+DIS"],
        combined_episodes=1,
    )
    assert config.combined == ["DIS+FCA"] and intents(config) == ["safe", "DIS+FCA"]
    data = open_dataset(generate(tmp_path / "set", config, progress=False))
    ep = data.episodes[1]
    assert ep.label_set == ["DIS", "FCA"] and ep.label == "FCA" and ep.onset is not None
    assert ep.meta["sim"]["outcomes"][-1] == "DIS+FCA"
    manifest = json.loads((tmp_path / "set" / "dataset.json").read_text())
    assert manifest["episodes"][1]["labels"] == ["DIS", "FCA"]
    # a set without simultaneous anomalies keeps the key it had before the option existed
    import hashlib
    from fw.plugins.datasets.sim import VERSION

    plain = SimConfig(episodes=1, classes=["safe", "DIS", "SPC"])
    before = plain.model_dump(
        exclude={
            "workers",
            "combined",
            "combined_episodes",
            "interpreter",
            "interpreter_noise",
            "camera",
            "extra_cameras",
            "difficulty",
        }
    )
    assert (
        plain.content_key() == hashlib.sha256(json.dumps([VERSION, before], sort_keys=True).encode()).hexdigest()[:16]
    )
    assert plain.content_key() != config.content_key()
    for bad in (["DIS+LOC"], ["SPC+FCA"], ["DIS"]):
        with pytest.raises(ValueError, match="DIS\\+X"):
            SimConfig(classes=["safe", "DIS", "SPC", "FCA", "LOC"], combined=bad, combined_episodes=1)
    with pytest.raises(ValueError, match="go together"):
        SimConfig(combined=["DIS+SPC"])
