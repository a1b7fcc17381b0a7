"""The lean CPU loop trains exactly as Lightning's Trainer does: same weights, same per-epoch history."""

from __future__ import annotations

import pytest
import torch

from conftest import UCI
from fw.framework import batches, epochs, training
from fw.framework.compose import compose
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import study_from_dict

CASES = {
    # episode head, a validation part large enough to decide (early stopping restores the best epoch)
    "lstm-early-stopping": (
        {"lstm": {"hidden": 16, "layers": 2, "dropout": 0.3}},
        "episode",
        {"val_fraction": 0.4, "early_stopping": {"patience": 2, "min_val_episodes": 0}},
    ),
    # per-step head with majority vote, a small validation part (inner-cv), gradient clipping, class weights
    "gru-steps-inner-cv": (
        {"gru": {"hidden": 8, "layers": 1}},
        "majority-vote",
        {"val_fraction": 0.15, "gradient_clip": 0.5, "early_stopping": {"patience": 2}},
    ),
    # the same deciding by validation accuracy (most is best)
    "gru-steps-inner-cv-by-accuracy": (
        {"gru": {"hidden": 8, "layers": 1}},
        "majority-vote",
        {"val_fraction": 0.15, "early_stopping": {"patience": 2, "monitor": "val_acc"}},
    ),
    # the inner folds' models at their best epochs as an ensemble, no refit
    "gru-steps-inner-cv-ensemble": (
        {"gru": {"hidden": 8, "layers": 1}},
        "majority-vote",
        {"val_fraction": 0.15, "early_stopping": {"patience": 2, "final": "ensemble"}},
    ),
    "lstm-early-stopping-by-accuracy": (
        {"lstm": {"hidden": 16, "layers": 1}},
        "episode",
        {"val_fraction": 0.4, "early_stopping": {"patience": 2, "min_val_episodes": 0, "monitor": "val_acc"}},
    ),
    # no validation part: early stopping on the training loss, the last weights kept
    "lstm-no-validation": (
        {"lstm": {"hidden": 8, "layers": 1}},
        "episode",
        {"val_fraction": 0, "early_stopping": {"patience": 2}},
    ),
}


def _fit(case: str, lean: bool, monkeypatch) -> Pipeline:
    head, decision, train = CASES[case]
    study = study_from_dict(
        {
            "name": "lean-vs-lightning",
            "data": {"source": "uci-robot-failures", "params": {"root": str(UCI), "problems": ["lp1"]}},
            "streams": {"wrench": {"modality": "wrench", "encoders": ["standardize"]}},
            "head": head,
            "decision": decision,
            "vote": "all",
            "train": {
                "epochs": 6,
                "batch_size": 16,
                "lr": 3e-3,
                "class_weights": "balanced",
                "progress": False,
                "threads": 1,
                **train,
            },
        }
    )
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    monkeypatch.setattr(training, "lean", lambda spec: lean)
    return Pipeline(plan, data.classes, data.safe_class, seed=3).fit(data.episodes[:60])


@pytest.mark.parametrize("case", sorted(CASES))
def test_lean_loop_gives_lightnings_weights_and_history(case, monkeypatch):
    through_lightning = _fit(case, False, monkeypatch)
    lean = _fit(case, True, monkeypatch)
    a, b = through_lightning.model.state_dict(), lean.model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert len(lean.history) == len(through_lightning.history) > 0
    for x, y in zip(through_lightning.history, lean.history):
        keys = set(x) - {"epoch_seconds"}
        assert keys == set(y) - {"epoch_seconds"}
        assert {k: x[k] for k in keys} == {k: y[k] for k in keys}
    assert lean.notes == through_lightning.notes


def _watch(monitor: str, accuracies: list[float], losses: list[float], patience: int = 3) -> training.History:
    """A History fed these epochs (the weight holds the epoch's index), stopped where it says."""

    class Trainer:
        current_epoch, should_stop, callback_metrics = 0, False, {}

    class Module:
        model = torch.nn.Linear(1, 1)

    history, trainer, module = (
        training.History(monitor, patience=patience, min_delta=0.0, callbacks=[]),
        Trainer(),
        Module(),
    )
    for epoch, (acc, loss) in enumerate(zip(accuracies, losses)):
        trainer.current_epoch, trainer.callback_metrics = epoch, {"val_acc": acc, "val_loss": loss}
        module.model.weight.data.fill_(epoch)
        history.on_train_epoch_end(trainer, module)
        if trainer.should_stop:
            break
    return history


def test_early_stopping_by_accuracy_keeps_the_most_accurate_epoch_and_waits_patience_after_it():
    accuracies = [0.5, 0.7, 0.6, 0.7, 0.65, 0.6, 0.9]
    # the 4th epoch ties the 2nd on accuracy with more loss: not better; stopped 3 epochs after the 2nd
    by_acc = _watch("val_acc", accuracies, [1.0, 0.6, 0.7, 0.8, 0.9, 1.0, 0.5])
    assert len(by_acc.rows) == 5 and by_acc.best_state["weight"].item() == 1
    assert epochs.best_epoch(by_acc.rows, "val_acc") == 2
    # with less loss the tie goes to the 4th epoch, and patience counts from there
    falling = [1.0 / (epoch + 1) for epoch in range(8)]
    tie = _watch("val_acc", [0.5, 0.7, 0.6, 0.7, 0.65, 0.6, 0.6, 0.9], falling)
    assert len(tie.rows) == 7 and tie.best_state["weight"].item() == 3
    assert epochs.best_epoch(tie.rows, "val_acc") == 4
    # by the loss every epoch of a falling loss is best
    by_loss = _watch("val_loss", accuracies, falling)
    assert len(by_loss.rows) == 7 and by_loss.best_state["weight"].item() == 6
    assert epochs.best_epoch(by_loss.rows, "val_loss") == 7


def test_an_accuracy_that_never_moves_leaves_the_choice_to_the_loss_not_to_the_first_epoch():
    flat = _watch("val_acc", [0.0] * 6, [1.0, 0.8, 0.7, 0.75, 0.72, 0.9])
    assert flat.best_state["weight"].item() == 2 and epochs.best_epoch(flat.rows, "val_acc") == 3
    assert epochs.best_epoch(flat.rows, "val_loss") == 3
    assert epochs.best_epoch([{"val_acc": float("nan")}, {"val_acc": 0.5, "val_loss": 1.0}], "val_acc") == 2


def test_patience_0_trains_every_epoch_and_keeps_the_last_weights(monkeypatch):
    CASES["patience-0"] = (
        {"lstm": {"hidden": 8, "layers": 1}},
        "episode",
        {"val_fraction": 0.4, "early_stopping": {"patience": 0, "monitor": "val_acc"}},
    )
    kept, train_once = [], epochs.train_once
    monkeypatch.setattr(epochs, "train_once", lambda *a, **k: kept.append(k["keep_best"]) or train_once(*a, **k))
    try:
        pipe = _fit("patience-0", True, monkeypatch)
    finally:
        del CASES["patience-0"]
    assert kept == [False] and len(pipe.history) == 6  # the 24 validation episodes pick no epoch's weights
    assert pipe.notes["epochs_rule"] == "early stopping off (patience 0): 6 epochs, the last weights"


def test_only_one_cpu_process_takes_the_lean_loop():
    spec = study_from_dict(
        {
            "name": "x",
            "data": {"source": "episodes", "params": {"path": "."}},
            "streams": {"s": {"modality": "wrench"}},
            "head": "lstm",
        }
    ).train
    assert training.lean(spec)
    assert not training.lean(spec.model_copy(update={"strategy": "ddp", "devices": 2}))
    assert not training.lean(spec.model_copy(update={"num_nodes": 2}))


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_full_length_batches_skip_packing_with_the_same_numbers(cell):
    from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule

    torch.manual_seed(0)
    module = RecurrentModule(cell, 6, RecurrentConfig(hidden=16, layers=2), 4, steps=False)
    x = torch.randn(5, 15, 6)
    fast = module(x, torch.ones(5, 15, dtype=torch.bool))  # full mask: no packing
    out = _packed_outputs(module, x, torch.full((5,), 15))
    assert torch.equal(fast, module.out(out[:, -1]))


def _packed_outputs(module, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    from torch import nn

    packed = nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
    out, _ = module.rnn(packed)
    out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
    return out


@pytest.mark.parametrize("cell", ["lstm", "gru", "rnn"])
@pytest.mark.parametrize("attention", [False, True])
def test_padded_batches_give_the_valid_outputs_packing_gives(cell, attention):
    """One direction runs the padded batch unpacked: every valid step's output, the episode's (last valid step),
    the per-step logits and the weights' gradients are the packed run's up to rounding, and the padding, even
    non-finite, never reaches them."""
    from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule

    torch.manual_seed(0)
    lengths = torch.tensor([15, 4, 9, 1, 12])
    mask = torch.arange(15)[None, :] < lengths[:, None]
    x = torch.randn(5, 15, 6)
    noisy, broken = x.clone(), x.clone()
    noisy[~mask] = 1e3  # whatever stands in the padding
    broken[~mask] = float("nan")
    for steps in (False, True):
        module = RecurrentModule(cell, 6, RecurrentConfig(hidden=16, layers=2, attention=attention), 4, steps=steps)
        module.eval()

        def grads(logits: torch.Tensor) -> list[torch.Tensor]:
            module.zero_grad()
            (logits[mask] if steps else logits).square().sum().backward()
            return [p.grad.clone() for p in module.parameters()]

        out = _packed_outputs(module, x, lengths)
        if attention:
            out = module._attention(out, mask)
        want = module.out(out) if steps else module.out(out[torch.arange(5), lengths - 1])
        want_grads = grads(want)
        for inputs in (x, noisy, broken):
            got = module(inputs, mask)
            if steps:
                torch.testing.assert_close(got[mask], want[mask], rtol=1e-5, atol=1e-6)
            else:
                torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
            for g, w in zip(grads(got), want_grads):
                torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)


def test_bidirectional_padded_batches_stay_packed():
    """Both directions: the backward one must start at each sequence's own end, so the batch is packed (exactly
    the packed numbers, whatever the padding holds)."""
    from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule

    torch.manual_seed(0)
    module = RecurrentModule("lstm", 6, RecurrentConfig(hidden=16, layers=1, bidirectional=True), 4, steps=True)
    module.eval()
    lengths = torch.tensor([15, 4, 9])
    mask = torch.arange(15)[None, :] < lengths[:, None]
    x = torch.randn(3, 15, 6)
    noisy = x.clone()
    noisy[~mask] = 1e3
    want = module.out(_packed_outputs(module, x, lengths))
    assert torch.equal(module(noisy, mask)[mask], want[mask])


def _equal_batches(a: dict, b: dict) -> None:
    assert a.keys() == b.keys() == {"inputs", "y", "lengths"}
    assert a["inputs"].keys() == b["inputs"].keys()
    for name in a["inputs"]:
        (xa, ma), (xb, mb) = a["inputs"][name], b["inputs"][name]
        assert xa.dtype == xb.dtype and torch.equal(xa, xb), name
        assert (ma is None) == (mb is None) and (ma is None or (ma.dtype == mb.dtype and torch.equal(ma, mb))), name
    assert a["y"].dtype == b["y"].dtype and torch.equal(a["y"], b["y"])
    assert (a["lengths"] is None) == (b["lengths"] is None)
    assert a["lengths"] is None or torch.equal(a["lengths"], b["lengths"])


def _episodes(lengths: list[int], targets: str):
    import numpy as np
    from fw.framework.contract import Features

    rng = np.random.default_rng(0)
    feats = {
        "seq": [Features(rng.normal(size=(t, 3)).astype(np.float64)) for t in lengths],
        "vec": [Features.vector(rng.normal(size=4)) for _ in lengths],
    }
    ys = {
        "episode": [int(i % 3) for i in range(len(lengths))],
        "steps": [rng.integers(0, 3, t) for t in lengths],
        "sets": [rng.integers(0, 2, 3).astype(np.float64) for _ in lengths],
    }[targets]
    return batches.EpisodeData(feats, ys)


@pytest.mark.parametrize("targets", ["episode", "steps", "sets"])
@pytest.mark.parametrize("lengths", [[7] * 9, [7, 5, 7, 3, 7, 7, 6, 7, 7]])
def test_a_batch_is_the_same_stacked_or_collated(lengths, targets):
    data = _episodes(lengths, targets)
    assert data.stacked() == (len(set(lengths)) == 1)
    for index in ([0, 1, 2], [8, 3, 5, 0], [4]):
        _equal_batches(data.__getitems__(index), batches.collate([data[i] for i in index]))


@pytest.mark.parametrize("shuffle", [True, False])
def test_the_lean_loops_batches_are_the_loaders_with_the_same_random_numbers(shuffle):
    data = _episodes([7] * 11, "episode")
    assert data.stacked()
    a, b = batches.make_loader(data, 4, shuffle=shuffle, seed=5), batches.make_loader(data, 4, shuffle=shuffle, seed=5)
    torch.manual_seed(1)
    through_loader = [list(a) for _ in range(3)]
    after_loader = torch.rand(3), a.generator.get_state() if shuffle else None
    torch.manual_seed(1)
    lean = [list(training._batches(b)) for _ in range(3)]
    after_lean = torch.rand(3), b.generator.get_state() if shuffle else None
    for epoch_a, epoch_b in zip(through_loader, lean):
        assert len(epoch_a) == len(epoch_b) == 3
        for x, y in zip(epoch_a, epoch_b):
            _equal_batches(x, y)
    assert torch.equal(after_loader[0], after_lean[0])  # the global random numbers drawn alike
    assert not shuffle or torch.equal(after_loader[1], after_lean[1])


def test_epoch_accuracy_is_the_mean_of_the_batches_accuracies():
    import numpy as np

    lit = training.LitModule(torch.nn.Identity(), 1e-3, 0.0, None)
    gen = torch.Generator().manual_seed(0)
    for sizes in ([16, 16, 16, 16, 16, 8], [3, 7, 1, 13], [64] * 3 + [5]):
        kept = [(torch.randn(n, 4, generator=gen), torch.randint(0, 4, (n,), generator=gen)) for n in sizes]
        batchwise = training._EpochMean()
        for logits, y in kept:
            batchwise.add(lit._accuracy(logits, y), len(y))
        assert lit.epoch_accuracy(kept).value() == batchwise.value()
    hits = torch.ones(97)  # every share c / n a batch can have: float32(c / n) is torch's float32 mean
    for n in range(1, 97):
        for c in range(n + 1):
            assert np.float32(c / n) == hits[:n].index_fill(0, torch.arange(n - c), 0).mean().item()


def test_the_optimizer_step_does_not_load_nvml_where_there_is_no_gpu(monkeypatch):
    import os

    if torch.cuda.device_count():
        pytest.skip("a GPU is here: the NVML-based check stays")
    monkeypatch.setenv(training.NVML_CHECK, "1")
    with training.runtime_cuda_check():
        assert training.NVML_CHECK not in os.environ
    assert os.environ[training.NVML_CHECK] == "1"
    with pytest.raises(KeyboardInterrupt):
        with training.runtime_cuda_check():
            raise KeyboardInterrupt
    assert os.environ[training.NVML_CHECK] == "1"
    monkeypatch.delenv(training.NVML_CHECK)
    with training.runtime_cuda_check():  # not set: left alone
        assert training.NVML_CHECK not in os.environ
    assert training.NVML_CHECK not in os.environ


def _two_streams(stream_loss: float, streams: int = 2) -> dict:
    both = {
        "a": {"modality": "wrench", "encoders": ["standardize", {"lstm": {"hidden": 8, "layers": 1}}]},
        "b": {"modality": "wrench", "encoders": ["standardize", {"gru": {"hidden": 4, "layers": 1}}]},
    }
    return {
        "name": "stream-heads",
        "data": {"source": "uci-robot-failures", "params": {"root": str(UCI), "problems": ["lp1"]}},
        "streams": dict(list(both.items())[:streams]),
        "fusion": "late-concat" if streams > 1 else None,
        "head": {"mlp": {"hidden": [8]}},
        "decision": "episode",
        "vote": "all",
        "train": {
            "epochs": 3,
            "batch_size": 16,
            "lr": 3e-3,
            "val_fraction": 0,
            "progress": False,
            "threads": 1,
            "stream_loss": stream_loss,
        },
    }


def test_stream_loss_trains_a_classifier_per_stream_beside_the_head_that_never_answers(tmp_path, monkeypatch):
    import numpy as np
    from fw.framework.ablation import ablation_study
    from fw.framework.errors import CompositionError

    study = study_from_dict(_two_streams(0.5))
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    weights = []  # what fit hands the training module
    made = training.LitModule.__init__
    monkeypatch.setattr(
        training.LitModule,
        "__init__",
        lambda self, *a, **k: (weights.append(a[5] if len(a) > 5 else k.get("stream_loss")), made(self, *a, **k))[1],
    )
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=3).fit(data.episodes[:40])
    assert weights == [0.5]
    model = pipe.model
    assert set(model.stream_heads) == {"a", "b"}
    assert [h.out_features for h in model.stream_heads.values()] == [len(data.classes)] * 2
    feats = pipe.features(data.episodes[40:56])
    y = [pipe.index[e.label] for e in data.episodes[40:56]]
    batch = batches._batch(next(iter(batches.make_loader(batches.EpisodeData(feats, y), 16))))
    lit = training.LitModule(model, 1e-3, 0.0, None, stream_loss=0.5)
    for m in model.modules():  # no dropout here, so that every pass sees the same network
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    # what training minimises: the fused loss plus 0.5 x the mean of the two streams' losses; what is logged,
    # validated and early-stopped on (and what answers): the fused head's loss and logits alone
    model.train()
    objective, loss, logits, target = lit._objective(batch)
    fused, per_stream = model.forward_streams(batch["inputs"])
    assert torch.allclose(logits, fused) and torch.allclose(logits, model(batch["inputs"]))
    assert torch.allclose(loss, lit.loss(fused, target)) and torch.allclose(loss, lit._loss(batch)[0])
    streams = (lit.loss(per_stream["a"], target) + lit.loss(per_stream["b"], target)) / 2
    assert torch.allclose(objective, loss + 0.5 * streams) and objective > loss
    # the streams' losses reach the stream heads and, through them, each stream's own encoders
    model.zero_grad()
    streams.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.stream_heads.parameters())
    for name in ("a", "b"):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.chains[name].parameters()), name
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.head.parameters())
    # a finite training loss every epoch (that it is the fused head's loss, not the objective: the next test)
    assert all(np.isfinite(row["train_loss"]) for row in pipe.history)
    # saved and loaded with its stream heads, answering the same
    model.eval()
    pipe.save(tmp_path / "model")
    loaded = Pipeline.load(tmp_path / "model", lambda doc: compose(study_from_dict(doc)))
    assert set(loaded.model.stream_heads) == {"a", "b"}
    assert np.allclose(
        [p.probs for p in loaded.predict(data.episodes[40:50])], [p.probs for p in pipe.predict(data.episodes[40:50])]
    )
    # off (the default): no stream heads, the model as before
    off = compose(study_from_dict(_two_streams(0.0)))
    assert Pipeline(off, data.classes, data.safe_class).build_model(feats).stream_heads is None
    # one stream, streams fused before training, a fixed-feature stream beside a trained one: refused in one line
    with pytest.raises(CompositionError, match=r"train\.stream_loss: .*set it to 0"):
        compose(study_from_dict(_two_streams(0.5, streams=1)))
    fixed = _two_streams(0.5)
    fixed["streams"] = {n: {"modality": "wrench", "encoders": ["standardize", {"pool": {}}]} for n in ("a", "b")}
    with pytest.raises(CompositionError, match=r"train\.stream_loss"):
        compose(study_from_dict(fixed))
    fixed["streams"]["b"] = _two_streams(0.5)["streams"]["b"]
    with pytest.raises(CompositionError, match=r"train\.stream_loss"):
        compose(study_from_dict(fixed))
    # the ablation's one-stream rows train without it (their head is their one classifier), the two-stream row with it
    rows = ablation_study(study).variants
    assert rows["a + b"].get("train.stream_loss") is None
    assert rows["a"]["train.stream_loss"] == rows["b"]["train.stream_loss"] == 0.0


@pytest.mark.parametrize("lean", [True, False])
def test_the_logged_training_loss_is_the_fused_heads_not_what_the_stream_heads_add(lean, monkeypatch):
    """One epoch at a learning rate too small to move the weights: the logged train_loss is the fused head's loss of
    the training episodes, not the larger objective (through the lean loop and through Lightning's Trainer)."""
    import numpy as np

    raw = _two_streams(2.0)
    raw["head"] = {"mlp": {"hidden": [8], "dropout": 0.0}}
    raw["train"].update(epochs=1, lr=1e-12, early_stopping={"patience": 0})
    study = study_from_dict(raw)
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    monkeypatch.setattr(training, "lean", lambda spec: lean)
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=3).fit(data.episodes[:40])
    feats = pipe.features(data.episodes[:40])
    y = [pipe.index[e.label] for e in data.episodes[:40]]
    batch = batches._batch(next(iter(batches.make_loader(batches.EpisodeData(feats, y), 40))))
    lit = training.LitModule(pipe.model, 1e-12, 0.0, None, stream_loss=2.0)
    pipe.model.train()
    with torch.no_grad():
        objective, loss, _, _ = lit._objective(batch)
    assert np.isclose(pipe.history[0]["train_loss"], float(loss), rtol=1e-4)
    assert float(objective) > float(loss) * 1.5
