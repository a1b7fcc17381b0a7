"""The symbol-based framework: symbolic encoders, the sound SVM, early-window fusion (Fig. 5.5),
the step heads (LSTM/GRU/RNN/transformer/HMM/CRF), safe save/load, and the UCI peer baseline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fw.framework.contract import Features
from fw.framework.compose import compose
from fw.framework.episodes import Episode, Stream
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.pipeline import Pipeline
from fw.framework.protocol import splits
from fw.framework.registry import load_registry
from fw.framework.runner import run
from fw.framework.splitrun import run_split
from fw.framework.studyfile import study_from_dict
from fw.plugins.fusion.window import spread_events

DROP, EGO, NONE = 0, 1, 2


def test_fig_5_5_early_fusion_example_step_by_step():
    """Visual observations at t = 0..8; drop at 1, ego-noise at 2, drop at 6; ws = 1 (thesis Fig. 5.5)."""
    base = np.arange(9, dtype=float)
    events_t, events_c = np.array([1.0, 2.0, 6.0]), np.array([DROP, EGO, DROP])
    # after the first event: drop spreads to 0..2
    assert list(spread_events(base, events_t[:1], events_c[:1], 3, 1.0)[:3]) == [DROP] * 3
    # the ego-noise at 2 reaches 1..3 but does not override drop (lower priority) at 1 and 2
    two = spread_events(base, events_t[:2], events_c[:2], 3, 1.0)
    assert list(two[:4]) == [DROP, DROP, DROP, EGO]
    fused = spread_events(base, events_t, events_c, 3, 1.0)
    assert list(fused) == [DROP, DROP, DROP, EGO, NONE, DROP, DROP, DROP, NONE]
    # the order of the events does not matter: priorities decide
    assert list(spread_events(base, events_t[::-1], events_c[::-1], 3, 1.0)) == list(fused)


def test_early_window_complements_each_visual_step_with_sound_and_the_closest_gripper_reading():
    fusion = load_registry().build("fusion", "early-window", {"ws": 1.0, "base": "vision", "events": ["audio"]})
    vision = Features(np.arange(9, dtype=np.float32)[:, None] * 10, np.arange(9, dtype=float))
    audio = Features(np.eye(3, dtype=np.float32)[[DROP, EGO, DROP]], np.array([1.0, 2.0, 6.0]))
    gripper = Features(np.array([[0.1], [0.2], [0.3]], np.float32), np.array([0.0, 3.4, 7.9]))
    out = fusion.combine({"vision": vision, "audio": audio, "gripper": gripper})
    assert out.values.shape == (9, 1 + 3 + 1) and np.allclose(out.times, vision.times)
    assert list(out.values[:, 1:4].argmax(1)) == [DROP, DROP, DROP, EGO, NONE, DROP, DROP, DROP, NONE]
    assert np.allclose(out.values[:, 4], [0.1, 0.1, 0.2, 0.2, 0.2, 0.2, 0.3, 0.3, 0.3])


def test_symbolic_maps_objects_to_slots_by_role_whatever_their_names():
    enc = load_registry().build("encoder", "symbolic", {"slots_per_role": 1})
    rec_a = {
        "phase": "pick-started",
        "skill": "pick-up",
        "on": [["cup_red", "plate", 0.01]],
        "objects": {
            "cup_red": {"role": "target", "exists": "yes", "moved": True, "displacement": 0.2, "tilt": 45},
            "plate": {"role": "support", "exists": "unknown"},
        },
    }
    rec_b = {
        "phase": "pick-started",
        "skill": "pick-up",
        "on": [],
        "objects": {"fruit_green": {"role": "target", "exists": "no"}},
    }
    stream = Stream("symbols", np.array([0.0, 0.1]), [rec_a, rec_b])
    enc.fit([stream], [])
    names = enc.feature_names()
    a, b = enc.transform(stream).values
    at = {n: i for i, n in enumerate(names)}
    assert a[at["target0.present"]] == 1 and b[at["target0.present"]] == 1  # both targets land in one slot
    assert a[at["target0.exists_yes"]] == 1 and b[at["target0.exists_no"]] == 1
    assert a[at["target0.moved"]] == 1 and a[at["target0.tilt"]] == pytest.approx(0.5)
    assert a[at["target0.on_top"]] == 1 and a[at["target0.on_offset"]] == pytest.approx(0.01)
    assert a[at["support0.below"]] == 1 and a[at["support0.exists_unknown"]] == 1
    assert b[at["support0.present"]] == 0  # the missing object leaves its slot empty
    assert a[at["phase=pick-started"]] == 1 and a[at["n_on"]] == 1
    unseen = enc.vector({"phase": "never-seen", "objects": {}})
    assert unseen[at["phase=other"]] == 1


def test_gripper_symbols_threshold_and_ranges():
    enc = load_registry().build("encoder", "gripper-symbols", {})
    stream = Stream(
        "gripper",
        np.array([0.0, 0.02]),
        np.array([[0.08, 0.0, 0.3], [0.02, 35.0, 0.1]]),
        columns=["opening", "force", "laser"],
    )
    v = enc.transform(stream).values
    assert list(v[:, 0]) == [0.0, 1.0]  # closed below 5 cm
    assert np.allclose(v[:, 1], [1.0, 0.25]) and np.allclose(v[:, 2], [0.0, 1.0]) and np.allclose(v[:, 3], [0.3, 0.1])


# ---- a small symbolic data set with sounds -------------------------------------------------------


def sound(kind: str, seconds: float, rng: np.random.Generator) -> np.ndarray:
    n = int(seconds * 16000)
    t = np.arange(n) / 16000
    if kind == "drop":
        return (rng.normal(0, 0.6, n) * np.exp(-t * 12)).astype(np.float32)
    if kind == "ego-noise":
        return (0.2 * np.sin(2 * np.pi * 180 * t) + rng.normal(0, 0.01, n)).astype(np.float32)
    return rng.normal(0, 0.002, n).astype(np.float32)


def saif_episode(i: int, label: str, rng: np.random.Generator) -> Episode:
    """Ten visual updates; from the onset (t = 0.5 s) the target's predicates tell the class, a drop is heard for
    EUA and the gripper opens for DIS."""
    onset = 0.5 if label != "safe" else None
    records, times = [], np.arange(10) * 0.1
    for t in times:
        after = onset is not None and t >= onset
        obj = {
            "role": "target",
            "exists": "no" if (after and label == "DIS") else "yes",
            "moved": bool(after and label in ("LOC", "EUA")),
            "tilt": 80.0 if (after and label == "EUA") else 0.0,
            "displacement": 0.1 if (after and label == "LOC") else 0.0,
        }
        records.append(
            {"phase": "push-started" if t < 0.5 else "pushing", "skill": "push", "objects": {f"obj{i}": obj}, "on": []}
        )
    pieces, events, t0 = [], [], 0.0
    for kind, length in (("ego-noise", 0.4), ("drop" if label == "EUA" else "no-sound", 0.3), ("ego-noise", 0.3)):
        pieces.append(sound(kind, length, rng))
        events.append({"start": t0, "end": t0 + length, "class": kind})
        t0 += length
    grip = np.stack(
        [
            np.where(np.arange(20) * 0.05 >= 0.5, 0.02 if label == "DIS" else 0.08, 0.08),
            rng.normal(5, 0.3, 20),
            np.full(20, 0.3),
        ],
        axis=1,
    )
    streams = {
        "symbols": Stream("symbols", times, records),
        "audio": Stream.audio(np.concatenate(pieces), 16000),
        "gripper": Stream("gripper", np.arange(20) * 0.05, grip, columns=["opening", "force", "laser"]),
    }
    return Episode(f"s{i:03d}", label, streams, onset=onset, meta={"sound_events": events})


CLASSES = ["safe", "LOC", "DIS", "EUA"]


@pytest.fixture(scope="module")
def saif_data(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    root = tmp_path_factory.mktemp("saif") / "set"
    with DatasetWriter(root, "saif-tiny", CLASSES, "safe") as w:
        for i in range(24):
            w.add(saif_episode(i, CLASSES[i % 4], rng))
    return root


def saif_study(root: Path, head, **extra) -> dict:
    raw = {
        "name": "tiny-saif",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {
            "vision": {"modality": "symbols", "encoders": ["symbolic"]},
            "audio": {"modality": "audio", "encoders": [{"sound-classes": {"window": 0.2, "hop": 0.1}}]},
            "gripper": {"modality": "gripper", "encoders": ["gripper-symbols"]},
        },
        "fusion": {"early-window": {"ws": 0.2, "base": "vision", "events": ["audio"]}},
        "head": head,
        "decision": "majority-vote",
        "train": {
            "epochs": 60,
            "lr": 1e-2,
            "batch_size": 8,
            "val_fraction": 0.0,
            "progress": False,
            "early_stopping": {"patience": 0},
        },
        "protocol": {"seeds": 1, "test_size": 0.25},
    }
    raw.update(extra)
    return raw


@pytest.mark.parametrize(
    "head",
    [
        {"lstm": {"hidden": 32, "layers": 2}},
        {"gru": {"hidden": 32, "layers": 2}},
        {"rnn": {"hidden": 32, "layers": 1}},
        {"transformer": {"layers": 1, "heads": 2, "d_model": 32, "dropout": 0.0}},
        "hmm",
        {"crf": {"algorithm": "lbfgs"}},
        {"crf": {"algorithm": "arow"}},
    ],
)
def test_each_step_head_learns_the_separable_task(saif_data, head):
    result = run(study_from_dict(saif_study(saif_data, head)))
    assert result.summary["case"]["f1_weighted"]["mean"] >= 0.8, head
    assert result.summary["state"]["f1_weighted"]["mean"] >= 0.7, head
    state = result.summary["state"]["per_class"]
    assert state["EUA"]["mean_steps"]["mean"] == pytest.approx(10.0)  # Table 5.1's sequence length row


def test_the_sound_svm_learns_only_from_the_train_split(saif_data, monkeypatch):
    from fw.plugins.encoders.audio import SoundClasses

    seen: list[list[str]] = []
    original = SoundClasses.fit
    monkeypatch.setattr(
        SoundClasses, "fit", lambda self, inputs, eps: seen.append([e.id for e in eps]) or original(self, inputs, eps)
    )
    study = study_from_dict(saif_study(saif_data, "hmm", protocol={"seeds": 2, "test_size": 0.25}))
    plan = compose(study)
    data = open_dataset(saif_data)
    for split in splits(study.protocol, data.labels, data.groups):
        seen.clear()
        pipe, result = run_split(plan, data, split)
        test_ids = {data.episodes[i].id for i in split.test}
        assert seen and not set(seen[0]) & test_ids
        assert set(seen[0]) == {data.episodes[i].id for i in split.train}
        enc = pipe.fit_encoders["audio"][0]
        assert set(enc.trained_on) == set(seen[0])
        # its own accuracy: cross-validated on the train events, measured on the test events
        assert result.components["audio.sound-classes.sound_accuracy"] > 0.8
        assert "audio.sound-classes.sound_cv_accuracy_train" in result.components


def test_sound_classes_finds_the_drop_and_its_time(saif_data):
    data = open_dataset(saif_data)
    enc = load_registry().build("encoder", "sound-classes", {"window": 0.2, "hop": 0.1})
    enc.fit([e.streams["audio"] for e in data.episodes[:16]], data.episodes[:16])
    eua = next(e for e in data.episodes[16:] if e.label == "EUA")
    centres, labels = enc.events(eua.streams["audio"])
    drops = centres[labels == 0]
    assert len(drops) and np.all((drops > 0.3) & (drops < 0.8))


def fitted(head: str, params: dict, X, y, y_steps):
    h = load_registry().build("head", head, params)
    if hasattr(h, "bind"):
        h.bind(CLASSES, "safe")
    h.fit(X, y, y_steps)
    return h


def toy_sequences(n: int = 30, seed: int = 0):
    rng = np.random.default_rng(seed)
    X, y, steps = [], [], []
    for i in range(n):
        c = i % 4
        length = int(rng.integers(8, 14))
        onset = length // 2 if c else length
        v = rng.normal(0, 0.3, (length, 3))
        if c:
            v[onset:, c - 1] += 3.0
        X.append(Features(v.astype(np.float32), np.arange(length) * 0.1))
        y.append(c)
        steps.append(np.array([0] * onset + [c] * (length - onset)))
    return X, np.array(y), steps


@pytest.mark.parametrize(
    "head, params",
    [
        ("hmm", {}),
        ("ipca-hmm", {"components": 2, "passthrough": 1}),
        ("crf", {"algorithm": "lbfgs"}),
        ("crf", {"algorithm": "arow"}),
    ],
)
def test_graphical_heads_save_and_load_without_pickles(tmp_path, head, params):
    X, y, steps = toy_sequences()
    h = fitted(head, params, X, y, steps)
    before = h.predict_steps(X)
    assert np.mean([np.mean(a == b) for a, b in zip(before, steps)]) > 0.8
    h.save(tmp_path)
    for f in tmp_path.iterdir():
        assert f.suffix in (".npz", ".json", ".crfsuite")
        if f.suffix == ".npz":
            np.load(f, allow_pickle=False).files  # readable without pickle
    again = load_registry().build("head", head, params)
    if hasattr(again, "bind"):
        again.bind(CLASSES, "safe")
    again.load(tmp_path)
    assert all(np.array_equal(a, b) for a, b in zip(before, again.predict_steps(X)))
    assert np.allclose(h.predict_proba(X), again.predict_proba(X))


@pytest.mark.parametrize("head, params, pooled", [("logreg", {}, True), ("minirocket", {"kernels": 84}, False)])
def test_baselines_learn_and_round_trip(tmp_path, head, params, pooled):
    X, y, _ = toy_sequences(40)
    if pooled:
        X = [Features.vector(np.concatenate([f.values.mean(0), f.values.max(0)])) for f in X]
    h = fitted(head, params, X, y, None)
    p = h.predict_proba(X)
    assert p.shape == (40, 4) and np.mean(p.argmax(1) == y) > 0.9
    h.save(tmp_path)
    again = load_registry().build("head", head, params)
    again.bind(CLASSES, "safe")
    again.load(tmp_path)
    assert np.allclose(again.predict_proba(X), p, atol=1e-6)


def test_a_saved_hmm_pipeline_predicts_the_same_after_loading(saif_data, tmp_path):
    study = study_from_dict(saif_study(saif_data, "hmm"))
    plan = compose(study)
    data = open_dataset(saif_data)
    pipe = Pipeline(plan, data.classes, data.safe_class, 0).fit(data.episodes[:16])
    pipe.save(tmp_path / "model")
    doc = json.loads((tmp_path / "model" / "pipeline.json").read_text())
    assert doc["encoder_states"]["audio.0"]["classes"] == ["drop", "ego-noise", "no-sound"]
    loaded = Pipeline.load(tmp_path / "model", lambda d: compose(study_from_dict(d)))
    a, b = pipe.predict(data.episodes[16:]), loaded.predict(data.episodes[16:])
    assert [p.pred for p in a] == [p.pred for p in b]
    assert all(np.array_equal(x.step_pred, z.step_pred) for x, z in zip(a, b))
    # Fig. 5.7: the contact sheet with the model's belief in every class at each step and each step's label
    from PIL import Image
    from fw.framework.report import contact_sheet

    ep = data.episodes[16]
    plain = contact_sheet(saif_data, ep.id, tmp_path / "plain.png")
    sheet = contact_sheet(saif_data, ep.id, tmp_path / "belief.png", model=loaded)
    with Image.open(plain) as a_img, Image.open(sheet) as b_img:
        assert b_img.size[1] > a_img.size[1] + 200  # two more rows


def test_table_5_1_prints_per_class_rows_and_the_sequence_length(saif_data, capsys):
    from fw.framework.comparison import run_variants

    raw = saif_study(saif_data, "hmm", variants={"HMM": {}, "CRF (AROW)": {"head": {"crf": {"algorithm": "arow"}}}})
    result = run_variants(study_from_dict(raw))
    out = capsys.readouterr().out
    assert "mean steps per sequence" in out and "CRF (AROW)" in out and "overall" in out
    assert set(result.rows) == {"HMM", "CRF (AROW)"}


def test_uci_methods_study_puts_the_peer_on_the_same_splits(tmp_path):
    from fw.framework.comparison import run_variants
    from fw.framework.studyfile import load_study

    root = Path(__file__).resolve().parents[1]
    study = load_study(root / "studies" / "uci_lp1_methods.yaml", ["protocol.seeds=1"])
    raw = study.to_dict()
    raw["variants"] = {k: v for k, v in raw["variants"].items() if "MiniRocket" in k or "HMM" in k}
    raw["tracking"] = {"uri": f"sqlite:///{tmp_path / 'm.db'}"}
    raw["variants"]["MiniRocket + ridge (aeon peer)"]["head"] = {"minirocket": {"kernels": 840}}
    result = run_variants(study_from_dict(raw, root / "studies" / "uci_lp1_methods.yaml"))
    supports = [
        [{c: v["support"] for c, v in split.case["per_class"].items()} for split in r.per_split.values()]
        for r in result.rows.values()
    ]
    assert supports[0] == supports[1]  # the same test episodes, class by class
    peer = next(r for k, r in result.rows.items() if "MiniRocket" in k)
    assert peer.summary["case"]["f1_weighted"]["mean"] > 0.6
