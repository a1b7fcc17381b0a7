"""train.early_stopping.final: ensemble — the inner folds' models, each at its best epoch, answer together
(their probabilities averaged) instead of one model refitted on the whole train split."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from test_clueai import clue_study, write_clue_set
from test_online import _online

from fw.framework import epochs, model
from fw.framework.compose import compose
from fw.framework.contract import optional
from fw.framework.dataformat import open_dataset
from fw.framework.errors import FwError, StudyError
from fw.framework.explain import explain_episodes
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import study_from_dict


@pytest.fixture
def clue_data(tmp_path):
    return write_clue_set(tmp_path / "clue")


def _study(root, vision=None, final="ensemble") -> dict:
    raw = clue_study(root)
    if vision is not None:
        raw["streams"]["vision"]["encoders"] = vision
    # 12 episodes: a validation part of 2 is too small to decide, so the epochs come from 3 inner folds
    raw["train"].update(epochs=5, val_fraction=0.15, threads=1, early_stopping={"patience": 2, "final": final})
    return raw


PIXELS = [{"frame-pixels": {"size": 6}}, "standardize", {"lstm": {"hidden": 8, "layers": 1, "attention": True}}]


def _fit(raw: dict, root) -> tuple[Pipeline, list]:
    data = open_dataset(root)
    pipe = Pipeline(compose(study_from_dict(raw)), data.classes, data.safe_class, seed=0)
    return pipe.fit(data.episodes), data.episodes


def test_the_folds_models_at_their_best_epochs_answer_with_their_mean_probability(clue_data, monkeypatch):
    calls = []
    original = epochs.train_once

    def watched(*args, **kw):
        trained, rows, world = original(*args, **kw)
        calls.append(
            {
                "keep_best": kw["keep_best"],
                "watched": len(args[2]),
                "rows": rows,
                "state": {k: v.clone() for k, v in trained.state_dict().items()},
            }
        )
        return trained, rows, world

    monkeypatch.setattr(epochs, "train_once", watched)
    pipe, episodes = _fit(_study(clue_data, PIXELS), clue_data)
    # three folds, each keeping its best epoch, and no training on the whole split after them
    assert [(c["keep_best"], c["watched"]) for c in calls] == [(True, 4)] * 3
    assert isinstance(pipe.model, model.Ensemble) and len(pipe.model.members) == 3
    for call, member in zip(calls, pipe.model.members):
        state = member.state_dict()
        assert all(torch.equal(state[k], v) for k, v in call["state"].items())
    best = [epochs.best_epoch(c["rows"], "val_loss") for c in calls]
    assert pipe.notes["epochs_rule"].startswith("inner-cv ensemble: the 3 folds' models")
    assert f"({', '.join(map(str, best))})" in pipe.notes["epochs_rule"]
    # the ensemble's probabilities are the mean of its members'
    feats = pipe.features(episodes)
    each = [model.predict_model(m, feats, steps=False) for m in pipe.model.members]
    assert not np.allclose(each[0], each[1])  # the folds trained on different episodes
    np.testing.assert_allclose([p.probs for p in pipe.predict(episodes)], np.mean(each, axis=0), atol=1e-6)
    # what the unknown-anomaly scores read: the ensemble's logits, the members' embeddings side by side
    logits, embeddings = pipe.logits_embeddings(feats)
    one = model.model_outputs(pipe.model.members[0], feats, False, optional(pipe.head, "embedding"))[1]
    assert embeddings.shape == (len(episodes), 3 * one.shape[1])
    np.testing.assert_allclose(torch.softmax(torch.as_tensor(logits), -1).numpy(), np.mean(each, axis=0), atol=1e-5)
    members = [model.model_outputs(m, feats, False, optional(pipe.head, "embedding"))[0] for m in pipe.model.members]
    energy = -torch.logsumexp(torch.as_tensor(np.stack(members)), -1).mean(0).numpy()  # the members' mean energy
    np.testing.assert_allclose(-torch.logsumexp(torch.as_tensor(logits), -1).numpy(), energy, atol=1e-5)


def test_a_saved_ensemble_loads_and_predicts_the_same(clue_data, tmp_path):
    pipe, episodes = _fit(_study(clue_data, PIXELS), clue_data)
    before = [p.probs for p in pipe.predict(episodes)]
    pipe.save(tmp_path / "model")
    loaded = Pipeline.load(tmp_path / "model", lambda doc: compose(study_from_dict(doc)))
    assert isinstance(loaded.model, model.Ensemble) and len(loaded.model.members) == 3
    np.testing.assert_allclose([p.probs for p in loaded.predict(episodes)], before, atol=1e-6)


def test_an_ensemble_online_agrees_with_offline_at_the_end(clue_data):
    pipe, episodes = _fit(_study(clue_data, PIXELS), clue_data)
    for ep in episodes[:3]:
        (offline,) = pipe.predict([ep])
        result = _online(pipe, ep)
        np.testing.assert_allclose(result["decision"]["probs"], offline.probs, rtol=1e-4, atol=1e-5)


def test_grad_cam_of_an_ensemble_weighs_every_members_cnn(clue_data, tmp_path, monkeypatch):
    vision = [
        {"resnet18": {"weights": "none", "image_size": 32, "frozen": False}},
        {"lstm": {"hidden": 8, "layers": 1, "attention": True}},
    ]
    raw = _study(clue_data, vision)
    raw["streams"] = {"vision": raw["streams"]["vision"]}
    raw["train"]["epochs"] = 2
    pipe, episodes = _fit(raw, clue_data)
    import pytorch_grad_cam

    layers = []
    original = pytorch_grad_cam.GradCAM.__init__

    def init(self, model, target_layers, *args, **kw):
        layers.append(list(target_layers))
        original(self, model, target_layers, *args, **kw)

    monkeypatch.setattr(pytorch_grad_cam.GradCAM, "__init__", init)
    written = explain_episodes(pipe, episodes[:1], tmp_path / "cam", frames=2)
    assert [p.name.split("_")[0] for p in written] == ["gradcam", "attention"]
    trunks = [m.chains["vision"][0].net.trunk[-1] for m in pipe.model.members]
    assert all(len(found) == 3 and all(a is b for a, b in zip(found, trunks)) for found in layers)
    heat = np.load(next((tmp_path / "cam").glob("*.npz")))["heatmaps"]
    assert heat.shape[1:] == (32, 32) and np.isfinite(heat).all()


@pytest.mark.parametrize(
    "train, says",
    [
        ({"early_stopping": {"small": "fixed", "final": "ensemble"}}, "it needs small: inner-cv"),
        ({"early_stopping": {"patience": 0, "final": "ensemble"}}, "it needs patience >= 1 and min_val_episodes >= 1"),
        (
            {"early_stopping": {"min_val_episodes": 0, "final": "ensemble"}},
            "it needs patience >= 1 and min_val_episodes",
        ),
        ({"val_fraction": 0, "early_stopping": {"final": "ensemble"}}, "it needs val_fraction > 0"),
    ],
    ids=["fixed", "patience-0", "min-val-0", "no-validation-part"],
)
def test_an_ensemble_that_could_never_be_built_is_refused(train, says):
    with pytest.raises(StudyError, match=says):
        study_from_dict(
            {
                "name": "x",
                "data": {"source": "episodes", "params": {"path": "."}},
                "streams": {"g": {"modality": "gripper", "encoders": ["standardize"]}},
                "head": {"lstm": {"hidden": 4}},
                "train": train,
            }
        )


def test_a_fitted_head_cannot_be_an_ensemble(clue_data):
    raw = _study(clue_data)
    raw["streams"] = {
        "gripper": {"modality": "gripper", "encoders": [{"channels": {"names": ["opening", "force"]}}, "standardize"]}
    }
    raw["head"], raw["fusion"] = "hmm", None
    with pytest.raises(FwError, match="an ensemble of the inner folds' models needs a neural head; 'hmm'"):
        compose(study_from_dict(raw))


def test_a_validation_part_large_enough_to_decide_says_the_ensemble_went_unused(clue_data):
    raw = _study(clue_data, PIXELS)
    raw["train"]["early_stopping"]["min_val_episodes"] = 1
    pipe, _ = _fit(raw, clue_data)
    assert isinstance(pipe.model, model.ComposedModel)
    assert "final ensemble unused: the validation part of 2 >= 1 episodes decides" in pipe.notes["epochs_rule"]


def test_inner_folds_under_a_spawning_strategy_stop_in_one_line_before_training(clue_data):
    raw = _study(clue_data, PIXELS)
    raw["train"]["strategy"] = "ddp_spawn"
    with pytest.raises(FwError, match="processes started by train.strategy ddp_spawn do not hand back"):
        _fit(raw, clue_data)
