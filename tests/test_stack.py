"""late-stack: a classifier per stream, their out-of-fold class log-probabilities as the fused vector."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fw.framework.compose import compose
from fw.framework.contract import Features
from fw.framework.episodes import Episode, Stream
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.errors import FwError
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import study_from_dict

CLASSES = ["safe", "A", "B"]


def _write(folder, n=20, seed=0, wide=400):
    """A wide stream of noise (400 channels) beside a narrow one (2 channels) whose first channel tells the class."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(folder, "toy", CLASSES, "safe") as w:
        for k, c in enumerate(CLASSES):
            for i in range(n):
                t = np.arange(10) * 0.1
                w.add(
                    Episode(
                        f"{c}{i}",
                        c,
                        {
                            "wide": Stream("wide", t, rng.normal(0, 1, (10, wide))),
                            "narrow": Stream("narrow", t, rng.normal([k * 1.0, 0], 1.0, (10, 2))),
                        },
                        group=f"{c}{i}",
                    )
                )
    return folder


def _study(folder, fusion="late-stack", wide_encoders=({"pool": {"stats": ["mean"]}},)):
    return study_from_dict(
        {
            "name": "toy-stack",
            "data": {"source": "episodes", "params": {"path": str(folder)}},
            "streams": {
                "wide": {"modality": "wide", "encoders": list(wide_encoders)},
                "narrow": {"modality": "narrow", "encoders": [{"pool": {"stats": ["mean"]}}]},
            },
            "fusion": fusion,
            "head": "logreg",
            "protocol": {"seeds": 1, "test_size": 0.3},
        }
    )


def _halves(folder):
    eps = open_dataset(folder).episodes
    return [e for i, e in enumerate(eps) if i % 3], [e for i, e in enumerate(eps) if not i % 3]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_each_stream_gets_its_own_say_where_concatenation_drowns_the_narrow_stream_in_the_wide_one(tmp_path, seed):
    folder = _write(tmp_path / "toy", seed=seed)
    train, test = _halves(folder)
    acc = {}
    for fusion in ("late-concat", "late-stack"):
        pipe = Pipeline(compose(_study(folder, fusion)), CLASSES, "safe").fit(train)
        acc[fusion] = np.mean([p.pred == p.true for p in pipe.predict(test)])
    # measured: concat 0.55 / 0.30 / 0.40, stack 0.90 / 0.85 / 0.75 on seeds 0 / 1 / 2
    assert acc["late-stack"] >= 0.7 and acc["late-stack"] >= acc["late-concat"] + 0.25, acc


def test_the_train_episodes_fused_vectors_are_out_of_fold_not_what_the_fit_remembers():
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    rng = np.random.default_rng(0)
    y = np.array([0, 1] * 20)
    noise = [Features.vector(rng.normal(0, 1, 300)) for _ in y]  # nothing to learn, 300 numbers to learn it by heart
    stack = LateStack(LateStackConfig(C=[1.0]))
    stack.bind(["safe", "A"], "safe")
    oof = np.stack([f.values for f in stack.fit({"noise": noise}, y)])
    own = np.stack([stack.combine({"noise": f}).values for f in noise])
    true_p = lambda logp: float(np.exp(logp[np.arange(len(y)), y]).mean())  # noqa: E731
    assert true_p(own) > 0.9  # the fitted classifier remembers its train episodes
    assert true_p(oof) < 0.65  # out of fold it is at chance, as it will be on the test episodes
    assert oof.shape == (len(y), 2) and stack.chosen == {"noise": 1.0}


def test_out_of_fold_keeps_a_group_and_an_episodes_prefix_cuts_in_one_fold():
    """Noise with a fingerprint per recording: folds that split a recording let a stream seem to know the class."""
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    rng = np.random.default_rng(0)
    recordings = rng.normal(0, 1, (20, 50))  # 20 recordings, nothing in them tells the class
    labels = rng.integers(0, 2, 20)
    y = np.repeat(labels, 3)  # each recording three times (three cuts of it, or three takes of one group)
    feats = [Features.vector(recordings[i // 3] + rng.normal(0, 0.01, 50)) for i in range(60)]
    groups = [f"rec{i // 3}" for i in range(60)]
    accuracy = {}
    for name, g in (("split", None), ("kept", groups)):
        stack = LateStack(LateStackConfig(C=[1.0]))
        stack.bind(["safe", "A"], "safe")
        oof = np.stack([f.values for f in stack.fit({"noise": feats}, y, g)])
        accuracy[name] = float((oof.argmax(1) == y).mean())
    assert accuracy["split"] > 0.9 and accuracy["kept"] < 0.75, accuracy


def test_a_tiny_train_split_still_fits_or_says_why():
    from fw.framework.errors import DataError
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    one_each = [Features.vector(np.array([float(k), 1.0])) for k in range(3)]
    stack = LateStack(LateStackConfig())
    stack.bind(CLASSES, "safe")
    out = stack.fit({"s": one_each}, np.array([0, 1, 2]))  # every class once: folds that cannot be stratified
    assert len(out) == 3 and all(np.all(np.isfinite(f.values)) for f in out)
    with pytest.raises(DataError, match="at least 2 train episodes in 2 groups"):
        LateStack(LateStackConfig()).fit({"s": one_each[:1]}, np.array([0]))


def test_each_stream_keeps_the_C_of_least_out_of_fold_loss():
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    rng = np.random.default_rng(0)
    y = np.array([0, 1, 2] * 20)
    clean = [Features.vector(np.r_[rng.normal(k * 3.0, 0.3, 2)]) for k in y]  # separable: little regularisation
    # nothing to learn: the strongest regularisation (on 7 of 8 such draws measured; noise can look like a signal)
    noise = [Features.vector(rng.normal(0, 1, 1000)) for _ in y]
    stack = LateStack(LateStackConfig(C=[0.001, 1.0, 100.0]))
    stack.bind(CLASSES, "safe")
    stack.fit({"clean": clean, "noise": noise}, y)
    assert stack.chosen == {"clean": 100.0, "noise": 0.001}


def test_a_saved_pipeline_reloads_its_stream_classifiers_and_predicts_and_monitors_alike(tmp_path, fw):
    folder = _write(tmp_path / "toy")
    train, test = _halves(folder)
    pipe = Pipeline(compose(_study(folder)), CLASSES, "safe").fit(train)
    pipe.save(tmp_path / "model")
    saved = json.loads((tmp_path / "model" / "pipeline.json").read_text())
    assert saved["encoder_states"]["@fusion"]["order"] == ["wide", "narrow"]
    code, out, err = fw("predict", tmp_path / "model", folder, "--json")
    assert code == 0, err
    rows = {r["episode"]: r for r in json.loads(out)}
    for p, ep in zip(pipe.predict(test), test):
        assert rows[ep.id]["class"] == CLASSES[p.pred]
    code, out, err = fw(
        "monitor",
        tmp_path / "model",
        "--source",
        "replay",
        folder / "episodes" / "A3",
        "--out",
        tmp_path / "mon",
        "--speed",
        "max",
        "--no-stop",
    )
    assert code == 0, err
    summary = json.loads((tmp_path / "mon" / "A3.summary.json").read_text())
    whole = [p for p in pipe.predict([e for e in open_dataset(folder).episodes if e.id == "A3"])][0]
    assert summary["final_class"] == CLASSES[whole.pred]  # the last tick sees the whole episode


def test_a_damaged_saved_state_is_refused_in_one_line_not_used(tmp_path, fw):
    folder = _write(tmp_path / "toy", n=6)
    train, _ = _halves(folder)
    Pipeline(compose(_study(folder)), CLASSES, "safe").fit(train).save(tmp_path / "model")
    doc = json.loads((tmp_path / "model" / "pipeline.json").read_text())

    def predict_with(edit) -> str:
        broken = json.loads(json.dumps(doc))
        edit(broken["encoder_states"])
        (tmp_path / "model" / "pipeline.json").write_text(json.dumps(broken))
        code, out, err = fw("predict", tmp_path / "model", folder)
        assert code != 0 and "Traceback" not in err, err
        return err

    assert "fitted on the streams narrow, wide in that order, given wide, narrow" in predict_with(
        lambda st: st["@fusion"].update(order=["narrow", "wide"])
    )
    assert "saved state is damaged" in predict_with(
        lambda st: st["@fusion"].update(order=["narrow"]) or st["@fusion"].update(n_classes=5)
    )
    assert "no state of the fusion 'late-stack'" in predict_with(lambda st: st.pop("@fusion"))


def test_what_late_stack_cannot_fuse_is_refused_in_one_line(tmp_path):
    folder = _write(tmp_path / "toy", n=4)
    with pytest.raises(FwError, match="late-stack.*fuses vectors, but stream 'wide' gives a sequence.*pool"):
        compose(_study(folder, wide_encoders=["standardize"]))
    with pytest.raises(FwError, match="every C must be a finite number > 0"):
        compose(_study(folder, fusion={"late-stack": {"C": [0.1, 0]}}))
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    with pytest.raises(FwError, match="combine before fit"):
        LateStack(LateStackConfig()).combine({"wide": Features.vector(np.zeros(3))})


def test_a_stream_wider_than_its_episodes_is_fitted_in_their_span_to_the_same_model():
    """More numbers than episodes: the classifier is fitted on the rows' coordinates in their span (fast) and gives
    the model the full fit gives (the L2 optimum lies in that span), to the solver's tolerance."""
    import warnings

    from sklearn.linear_model import LogisticRegression

    from fw.plugins.classifiers.classical import linear_arrays
    from fw.plugins.fusion.stack import LateStack, LateStackConfig

    rng = np.random.default_rng(0)
    y = np.arange(30) % 3
    Z = rng.normal(size=(30, 400)) + 0.5 * y[:, None] * rng.normal(size=(1, 400))
    Z = (Z - Z.mean(0)) / Z.std(0)
    stack = LateStack(LateStackConfig())
    stack.n_classes = 3
    for C in (0.01, 1.0):
        coef, intercept = stack._fit_one(Z, y, C)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = LogisticRegression(C=C, max_iter=3000, class_weight="balanced").fit(Z, y)
        ref_coef, ref_intercept = linear_arrays(full, 3, 400)
        assert coef.shape == (3, 400)
        assert np.abs(coef - ref_coef).max() < 2e-2 * np.abs(ref_coef).max()  # (lbfgs stops at its tolerance)
        probs, ref = LateStack._log_proba(Z, coef, intercept), LateStack._log_proba(Z, ref_coef, ref_intercept)
        assert np.abs(np.exp(probs) - np.exp(ref)).max() < 1e-3
    zeros = stack._fit_one(np.zeros((30, 400)), y, 1.0)  # a constant stream: nothing to reduce, still fitted
    assert zeros[0].shape == (3, 400) and np.all(zeros[0] == 0)
