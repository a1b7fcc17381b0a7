"""CLUE-AI components: frame CNNs, their cache, the audio and gripper CNNs, attention, the transformer,
stream switches (variants), test-time noise, Grad-CAM."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from fw.framework.cache import FeatureCache
from fw.framework.compose import compose
from fw.framework.contract import Features
from fw.framework.episodes import Episode, Stream
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.errors import FwError
from fw.framework.pipeline import Pipeline
from fw.framework.registry import load_registry
from fw.framework.robustness import pixel_dropout
from fw.framework.runner import run
from fw.framework.comparison import run_variants
from fw.framework.studyfile import load_study, study_from_dict, variant_studies

FINO = Path(__file__).resolve().parents[2] / "shared" / "data" / "fino-net-clips" / "put_in_s.gif"


def frames_stream(n: int = 3, size: int = 40, seed: int = 0) -> Stream:
    rng = np.random.default_rng(seed)
    return Stream(
        "frames", np.arange(n) * 0.1, [rng.integers(0, 255, (size, size + 8, 3), dtype=np.uint8) for _ in range(n)]
    )


@pytest.mark.parametrize(
    "name, pool, dim",
    [
        ("vgg16", None, 512 * 2 * 2),
        ("alexnet", None, 256),
        ("resnet18", None, 512),
        ("resnet18", False, 512 * 2 * 2),
        ("resnet101", None, 2048),
        ("efficientnet-lite0", None, 1280),
    ],
)
def test_frame_cnn_output_shapes(name, pool, dim):
    params = {"weights": "none", "image_size": 64}
    if pool is not None:
        params["pool"] = pool
    enc = load_registry().build("encoder", name, params)
    feats = enc.transform(frames_stream())
    assert feats.values.shape == (3, dim) and feats.kind == "sequence"
    assert np.allclose(feats.times, [0, 0.1, 0.2])
    assert np.isfinite(feats.values).all()


def test_frame_sampling_rate_keeps_one_frame_per_interval():
    enc = load_registry().build("encoder", "resnet18", {"weights": "none", "image_size": 32, "fps": 5})
    feats = enc.transform(frames_stream(n=10))  # 10 Hz frames sampled at 5 Hz
    assert np.allclose(feats.times, [0.0, 0.2, 0.4, 0.6, 0.8])


def test_preprocessing_crops_the_centre_square_and_normalises():
    enc = load_registry().build("encoder", "resnet18", {"weights": "none", "image_size": 32})
    frame = np.zeros((40, 80, 3), np.uint8)
    frame[:, 20:60] = 255  # the centre square is white, the sides black
    x = enc.preprocess([frame])
    assert x.shape == (1, 3, 32, 32)
    white = (1.0 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    assert np.allclose(x[0].mean(axis=(1, 2)), white, atol=1e-4)


def test_efficientnet_lite0_ships_real_imagenet_weights():
    from sklearn.datasets import load_sample_image
    from torchvision.models import ResNet18_Weights

    enc = load_registry().build("encoder", "efficientnet-lite0", {})
    x = torch.from_numpy(enc.preprocess([load_sample_image("flower.jpg")]))
    with torch.no_grad():
        logits = enc.network().trunk.model(x)  # the package's classifier on the same trunk
    categories = ResNet18_Weights.IMAGENET1K_V1.meta["categories"]
    top5 = [categories[i] for i in logits[0].topk(5).indices]
    assert "daisy" in top5


def test_weights_from_a_state_dict_file(tmp_path):
    import torchvision

    torch.manual_seed(123)
    model = torchvision.models.resnet18(weights=None)
    path = tmp_path / "my-resnet18.pth"
    torch.save(model.state_dict(), path)
    enc = load_registry().build("encoder", "resnet18", {"weights": str(path), "image_size": 32})
    stream = frames_stream()
    got = enc.transform(stream).values
    trunk = torch.nn.Sequential(*list(model.children())[:-2]).eval()
    with torch.no_grad():
        want = trunk(torch.from_numpy(enc.preprocess(stream.data))).mean(dim=(2, 3)).numpy()
    assert np.allclose(got, want, atol=1e-5)
    assert "file:" in enc.cache_token()
    bad = tmp_path / "alexnet.pth"
    torch.save(torchvision.models.alexnet(weights=None).state_dict(), bad)
    with pytest.raises(FwError, match="do not fit"):
        load_registry().build("encoder", "resnet18", {"weights": str(bad)}).network()


def test_imagenet_weights_offline_fail_fast_saying_which_file_goes_where(tmp_path, monkeypatch):
    import time

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    enc = load_registry().build("encoder", "vgg16", {})
    start = time.monotonic()
    try:
        enc.preflight()
    except FwError as exc:
        message = str(exc)
    else:
        pytest.skip("download.pytorch.org is reachable here: torchvision would download the weights")
    assert time.monotonic() - start < 20
    assert "vgg16-397923af.pth" in message and str(tmp_path / "torch" / "hub" / "checkpoints") in message
    monkeypatch.setenv("FW_OFFLINE", "1")
    with pytest.raises(FwError, match="vgg16-397923af.pth"):
        enc.transform(frames_stream())


# ---- a tiny multimodal data set ----------------------------------------------------------------


def clue_episode(i: int, label: str, rng: np.random.Generator) -> Episode:
    """Frames whose colour, audio whose loudness and a gripper whose force tell the class."""
    k = {"safe": 0, "LOC": 1, "DIS": 2}[label]
    frames = []
    for _ in range(4):
        f = rng.integers(0, 60, (32, 32, 3), dtype=np.uint8)
        f[8:24, 8:24, k] = 250
        frames.append(f)
    audio = rng.normal(0, 0.02 + 0.2 * k, 8000).astype(np.float32)
    grip = np.stack(
        [np.full(20, 0.08 - 0.03 * k), np.full(20, 10.0 * k) + rng.normal(0, 0.5, 20), np.full(20, 0.3)], axis=1
    )
    streams = {
        "frames": Stream("frames", np.arange(4) * 0.25, frames),
        "audio": Stream.audio(audio, 16000),
        "gripper": Stream("gripper", np.arange(20) * 0.05, grip, columns=["opening", "force", "laser"]),
    }
    return Episode(f"ep{i:03d}", label, streams, onset=None if label == "safe" else 0.3, meta={})


@pytest.fixture
def clue_data(tmp_path) -> Path:
    return write_clue_set(tmp_path / "clue")


def write_clue_set(root: Path) -> Path:
    """12 episodes, 4 of each of safe, LOC and DIS, with frames, audio and gripper readings."""
    rng = np.random.default_rng(0)
    with DatasetWriter(root, "clue", ["safe", "LOC", "DIS"], "safe") as w:
        for i in range(12):
            w.add(clue_episode(i, ("safe", "LOC", "DIS")[i % 3], rng))
    return root


def clue_study(root: Path, **extra) -> dict:
    raw = {
        "name": "tiny-clue",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {
            "vision": {
                "modality": "frames",
                "encoders": [
                    {"resnet18": {"weights": "none", "image_size": 32}},
                    {"lstm": {"hidden": 16, "layers": 1, "attention": True, "input_dropout": 0.4}},
                ],
            },
            "audio": {"modality": "audio", "encoders": ["mfcc", {"mfcc-cnn": {"channels": [4, 4, 8, 8], "out": 8}}]},
            "gripper": {
                "modality": "gripper",
                "encoders": [{"channels": {"names": ["opening", "force"]}}, "standardize", {"gripper-cnn": {"out": 8}}],
            },
        },
        "fusion": "late-concat",
        "head": {"mlp": {"hidden": [16], "dropout": 0.4}},
        "train": {
            "epochs": 40,
            "lr": 3e-3,
            "batch_size": 4,
            "val_fraction": 0.0,
            "progress": False,
            "early_stopping": {"patience": 0},
        },
        "protocol": {"seeds": 1, "test_size": 0.5},
    }
    raw.update(extra)
    return raw


def test_a_second_run_does_not_call_the_frozen_cnn_again(clue_data, tmp_path, monkeypatch):
    from fw.plugins.encoders import cnn

    calls = []
    original = cnn.FrameCnn.transform
    monkeypatch.setattr(cnn.FrameCnn, "transform", lambda self, s: calls.append(1) or original(self, s))
    study = study_from_dict(clue_study(clue_data, train={"epochs": 2, "val_fraction": 0.0, "progress": False}))
    plan = compose(study)
    data = open_dataset(clue_data)
    cache = FeatureCache(tmp_path / "cache")
    Pipeline(plan, data.classes, data.safe_class, 0, data.fingerprint, cache).fit(data.episodes)
    assert len(calls) == len(data.episodes)
    calls.clear()
    Pipeline(plan, data.classes, data.safe_class, 1, data.fingerprint, FeatureCache(tmp_path / "cache")).fit(
        data.episodes
    )
    assert calls == []  # every frame feature came from the cache
    # another config of the CNN is another cache entry
    other = clue_study(clue_data)
    other["streams"]["vision"]["encoders"][0] = {"resnet18": {"weights": "none", "image_size": 32, "pool": False}}
    other["train"] = {"epochs": 1, "val_fraction": 0.0, "progress": False}
    Pipeline(
        compose(study_from_dict(other)),
        data.classes,
        data.safe_class,
        0,
        data.fingerprint,
        FeatureCache(tmp_path / "cache"),
    ).fit(data.episodes[:2])
    assert len(calls) == 2


def test_the_three_stream_model_learns_and_reports_times(clue_data):
    result = run(study_from_dict(clue_study(clue_data)))
    assert result.summary["case"]["f1_weighted"]["mean"] > 0.8
    timing = result.extras["timing"]
    assert timing["train_epoch_s"]["mean"] > 0 and timing["test_s"]["mean"] > 0


def test_the_fused_vector_is_1152_wide_in_the_thesis_setting(clue_data):
    study = study_from_dict(clue_study(clue_data))
    raw = study.to_dict()
    raw["streams"]["vision"]["encoders"][1] = {"lstm": {"hidden": 512, "layers": 1, "attention": True}}
    raw["streams"]["audio"]["encoders"][1] = "mfcc-cnn"
    raw["streams"]["gripper"]["encoders"][2] = "gripper-cnn"
    plan = compose(study_from_dict(raw))
    data = open_dataset(clue_data)
    pipe = Pipeline(plan, data.classes, data.safe_class, 0)
    model = pipe.build_model(pipe.features(data.episodes[:2], fit=True))
    assert model.fusion.out_dim == 1024 + 64 + 64


def test_attention_concatenates_and_can_be_switched_off():
    reg = load_registry()
    on = reg.build("encoder", "lstm", {"hidden": 8, "layers": 1, "attention": True}).build(5)
    off = reg.build("encoder", "lstm", {"hidden": 8, "layers": 1, "attention": False}).build(5)
    x, mask = torch.randn(2, 6, 5), torch.tensor([[True] * 6, [True] * 3 + [False] * 3])
    assert on(x, mask).shape == (2, 16) and off(x, mask).shape == (2, 8)
    weights = on.last_attention
    assert weights.shape == (2, 6) and torch.allclose(weights[1, 3:], torch.zeros(3))
    assert torch.allclose(weights.sum(1), torch.ones(2), atol=1e-5)
    for cell in ("gru", "rnn"):
        assert reg.build("encoder", cell, {"hidden": 8, "layers": 1, "attention": True}).build(5)(x, mask).shape == (
            2,
            16,
        )


def test_transformer_encoder_and_step_head():
    reg = load_registry()
    enc = reg.build("encoder", "transformer", {"layers": 2, "heads": 2, "d_model": 16}).build(5)
    x, mask = torch.randn(3, 7, 5), torch.ones(3, 7, dtype=torch.bool)
    assert enc(x, mask).shape == (3, 16)
    head = reg.build("head", "transformer", {"layers": 1, "heads": 4, "d_model": 16}).build(5, 4, True)
    head.eval()
    out = head(x, mask)
    assert out.shape == (3, 7, 4)
    x2 = x.clone()
    x2[:, 5:] = 100.0  # a causal step head: the future does not change earlier steps
    assert torch.allclose(head(x2, mask)[:, :5], out[:, :5], atol=1e-5)
    with pytest.raises(Exception, match="multiple of heads"):
        reg.build("head", "transformer", {"heads": 3, "d_model": 16})


@pytest.mark.parametrize("kernel, stride", [([3, 3], None), ([16, 4], [16, 4]), ([16, 5], [16, 5])])
def test_mfcc_cnn_kernel_shapes(kernel, stride):
    params = {"kernel": kernel, **({"stride": stride} if stride else {})}
    module = load_registry().build("encoder", "mfcc-cnn", params).build(20)
    convs = list(module.convs)
    assert len(convs) == 4 and all(c.kernel_size == tuple(kernel) for c in convs)
    assert all(c.stride == tuple(stride or (1, 1)) for c in convs)
    for t in (5, 40, 300):  # short sequences still give a vector
        assert module(torch.randn(2, t, 20), None).shape == (2, 64)


def test_mfcc_frames_are_32_ms_at_16_khz():
    enc = load_registry().build("encoder", "mfcc", {})
    feats = enc.transform(
        Stream.audio(np.random.default_rng(0).normal(0, 0.1, 16000).astype(np.float32), 16000, start=0.5)
    )
    assert feats.values.shape[1] == 20
    assert np.allclose(np.diff(feats.times), 0.016) and feats.times[0] == pytest.approx(0.516)
    resampled = enc.transform(Stream.audio(np.zeros(8000, np.float32), 8000))
    assert abs(len(resampled.values) - len(feats.values)) <= 2  # 1 s at 8 kHz is resampled to 16 kHz


def test_gripper_cnn_pools_over_valid_steps_only():
    module = load_registry().build("encoder", "gripper-cnn", {"out": 8, "dropout": 0.0}).build(2)
    x = torch.randn(1, 10, 2)
    mask = torch.tensor([[True] * 6 + [False] * 4])
    padded = x.clone()
    padded[:, 6:] = 1000.0
    assert torch.allclose(module(x, mask), module(padded, mask))


def test_stream_switches_and_attention_rows_of_table_6_8():
    study = load_study(
        Path(__file__).resolve().parents[1] / "studies" / "table_6_8_modalities.yaml",
        ["streams.vision.encoders[0]=efficientnet-lite0"],
    )
    rows = dict(variant_studies(study))
    assert set(rows["sp"].streams) == {"gripper"}
    assert set(rows["sa"].streams) == {"audio"}
    assert set(rows["sv+sa (attention)"].streams) == {"vision", "audio"}
    assert rows["sv+sa+sp (no attention)"].streams["vision"].encoders[1].params["attention"] is False
    assert all(
        r.streams["vision"].encoders[0].name == "efficientnet-lite0" for r in rows.values() if "vision" in r.streams
    )
    for variant in rows.values():
        compose(variant)


def test_set_with_a_wildcard_reaches_every_row(tmp_path):
    study = load_study(
        Path(__file__).resolve().parents[1] / "studies" / "table_6_4_feature_extractors.yaml",
        ["streams.vision.encoders[0].*.weights=none", "protocol.seeds=1"],
    )
    rows = variant_studies(study)
    assert len(rows) == 7
    assert all(v.streams["vision"].encoders[0].params["weights"] == "none" for _, v in rows)
    assert {v.streams["vision"].encoders[0].params.get("pool") for label, v in rows if "ResNet" in label} == {
        True,
        False,
    }


def test_a_comparison_study_runs_every_row_and_prints_one_table(clue_data, capsys):
    raw = clue_study(clue_data, variants={"sv+sa+sp": {}, "sp only": {"streams.vision": None, "streams.audio": None}})
    raw["train"]["epochs"] = 3
    result = run_variants(study_from_dict(raw))
    assert list(result.rows) == ["sv+sa+sp", "sp only"]
    assert set(result.rows["sp only"].study.streams) == {"gripper"}
    out = capsys.readouterr().out
    assert "sp only" in out and "F-score" in out and "Train s/epoch" in out and "Params (M)" in out
    sizes = {label: r.extras["parameters"] for label, r in result.rows.items()}
    assert 0 < sizes["sp only"]["trained"]["mean"] < sizes["sv+sa+sp"]["trained"]["mean"]  # Table 6.3's counts
    assert sizes["sp only"]["fixed"]["mean"] == 0 and 11.1e6 < sizes["sv+sa+sp"]["fixed"]["mean"] < 11.2e6  # ResNet18


def test_pixel_dropout_zeroes_that_share_of_pixels():
    ep = clue_episode(0, "LOC", np.random.default_rng(1))
    for f in ep.streams["frames"].data:
        f[:] = np.maximum(f, 1)
    noisy = pixel_dropout(ep, 0.3, seed=4)
    assert noisy.id != ep.id and noisy.streams["audio"] is ep.streams["audio"]
    zero = np.mean([np.all(np.asarray(f) == 0, axis=2).mean() for f in noisy.streams["frames"].data])
    assert 0.25 < zero < 0.35
    again = pixel_dropout(ep, 0.3, seed=4)
    assert np.array_equal(again.streams["frames"].data[2], noisy.streams["frames"].data[2])
    assert pixel_dropout(ep, 0.0, seed=4) is ep
    # a second camera is noised as much, with its own draw; the head camera's noise stays what it was
    frames = ep.streams["frames"]
    two = dataclasses.replace(
        ep,
        streams={**ep.streams, "frames.wrist": Stream("frames.wrist", frames.times, [f.copy() for f in frames.data])},
    )
    both = pixel_dropout(two, 0.3, seed=4)
    assert np.array_equal(both.streams["frames"].data[2], noisy.streams["frames"].data[2])
    wrist = [np.all(np.asarray(f) == 0, axis=2) for f in both.streams["frames.wrist"].data]
    assert 0.25 < np.mean(wrist) < 0.35
    assert not np.array_equal(wrist[2], np.all(np.asarray(noisy.streams["frames"].data[2]) == 0, axis=2))


def test_noise_curve_and_explanations_are_logged(clue_data, tmp_path):
    raw = clue_study(clue_data, robustness={"pixel_dropout": [0.0, 0.5, 0.9]}, explain={"per_class": True, "frames": 2})
    raw["streams"]["vision"]["encoders"][0] = {"resnet18": {"weights": "none", "image_size": 96}}  # a 3 x 3 map
    result = run(study_from_dict(raw))
    noise = result.extras["noise"]
    assert list(noise) == ["0", "0.5", "0.9"]
    assert noise["0"]["f1_weighted"]["mean"] == pytest.approx(result.summary["case"]["f1_weighted"]["mean"])
    art = Path(result.artifact_uri.removeprefix("file://"))
    assert (art / "noise_curve.png").stat().st_size > 1000
    pngs = sorted(p.name for p in (art / "explain").glob("*.png"))
    cams = [p for p in pngs if p.startswith("gradcam_")]
    assert len(cams) == 3 and len([p for p in pngs if p.startswith("attention_")]) == 3  # one episode per class
    labels = {
        json.loads((clue_data / "episodes" / p[len("gradcam_") : -4] / "episode.json").read_text())["label"]
        for p in cams
    }
    assert labels == {"safe", "LOC", "DIS"}
    heat = np.load(next((art / "explain").glob("gradcam_*.npz")))["heatmaps"]
    assert heat.shape[1:] == (96, 96) and heat.max() > heat.min()


def test_grad_cam_on_the_real_fino_net_clip(clue_data, tmp_path, fw):
    if not FINO.exists():
        pytest.skip("the fino-net clip is not beside the project")
    raw = clue_study(clue_data)
    raw["streams"] = {"vision": raw["streams"]["vision"]}
    raw["streams"]["vision"]["encoders"][0] = {"efficientnet-lite0": {"image_size": 224}}
    raw["train"]["epochs"] = 3
    result = run(study_from_dict(raw))
    code, out, err = fw("data", "import", "files", "--out", str(tmp_path / "fino"), str(FINO), "--label", "safe")
    assert code == 0, err
    code, out, err = fw(
        "explain", result.run_id, str(tmp_path / "fino"), "--out", str(tmp_path / "cam"), "--frames", "3"
    )
    assert code == 0, err
    pictures = sorted((tmp_path / "cam").glob("*.png"))
    assert [p.name.split("_")[0] for p in pictures] == ["attention", "gradcam"]
    heat = np.load(next((tmp_path / "cam").glob("*.npz")))["heatmaps"]
    assert heat.shape == (3, 224, 224) and np.ptp(heat) > 0.1


def test_a_cnn_with_frozen_false_is_trained_with_the_model(clue_data, tmp_path):
    raw = clue_study(clue_data)
    raw["streams"] = {"vision": raw["streams"]["vision"]}
    raw["streams"]["vision"]["encoders"][0] = {"resnet18": {"weights": "none", "image_size": 32, "frozen": False}}
    raw["train"]["epochs"] = 2
    plan = compose(study_from_dict(raw))
    assert [s.name for s in plan.streams["vision"].fit] == []  # no cached features: the CNN is trained
    assert [s.name for s in plan.streams["vision"].neural] == ["resnet18", "lstm"]
    data = open_dataset(clue_data)
    pipe = Pipeline(plan, data.classes, data.safe_class, 0)
    start = {k: v.clone() for k, v in pipe.build_model(pipe.features(data.episodes[:1])).state_dict().items()}
    pipe.fit(data.episodes)
    trained = pipe.model.state_dict()
    conv = next(k for k in trained if k.startswith("chains.vision.0.") and k.endswith("conv1.weight"))
    assert not torch.allclose(trained[conv], start[conv])  # the CNN's own weights moved
    before = [p.probs for p in pipe.predict(data.episodes[:3])]
    pipe.save(tmp_path / "model")
    loaded = Pipeline.load(tmp_path / "model", lambda doc: compose(study_from_dict(doc)))
    assert np.allclose(before, [p.probs for p in loaded.predict(data.episodes[:3])], atol=1e-5)


def test_a_frame_size_too_small_for_the_network_is_a_clear_error():
    with pytest.raises(FwError, match="image_size >= 63"):
        load_registry().build("encoder", "alexnet", {"weights": "none", "image_size": 32})


def test_fig_6_17_the_noise_curve_falls_as_the_noise_grows(clue_data):
    """Trained on clean frames, tested on frames with more and more pixels zeroed: the F-score only falls."""
    raw = clue_study(clue_data, robustness={"pixel_dropout": [0.0, 0.3, 0.6, 0.9]})
    raw["streams"] = {"vision": raw["streams"]["vision"]}  # the frames alone carry the class here
    result = run(study_from_dict(raw))
    curve = [result.extras["noise"][p]["f1_weighted"]["mean"] for p in ("0", "0.3", "0.6", "0.9")]
    assert curve[0] > 0.8
    assert all(a >= b - 0.05 for a, b in zip(curve, curve[1:])), curve  # never rises (one test episode of slack)
    assert curve[0] - curve[-1] > 0.3, curve


def test_spatial_grid_features_keep_where_things_are():
    enc = load_registry().build("encoder", "resnet18", {"weights": "none", "image_size": 64, "grid": 2})
    frame = np.zeros((64, 64, 3), np.uint8)
    left, right = frame.copy(), frame.copy()
    left[:, :32] = 255
    right[:, 32:] = 255
    a, b = enc.transform(Stream("frames", np.arange(2) * 0.1, [left, right])).values
    assert a.shape == (512 * 4,)
    pooled = load_registry().build("encoder", "resnet18", {"weights": "none", "image_size": 64})
    pa, pb = pooled.transform(Stream("frames", np.arange(2) * 0.1, [left, right])).values
    assert np.allclose(a.reshape(512, 4).mean(1), pa, atol=1e-5)  # the cells average to the global pool
    # the global pool tells a mirrored scene apart less well than the 2 x 2 cells do
    assert np.linalg.norm(a - b) / np.linalg.norm(a) > 1.5 * np.linalg.norm(pa - pb) / np.linalg.norm(pa)


def test_delta_adds_the_change_since_the_first_step_offline_and_online():
    from fw.framework.contract import Features

    enc = load_registry().build("encoder", "delta", {})
    f = Features(np.array([[1.0, 2.0], [3.0, 5.0], [0.0, 2.0]], np.float32), np.array([0.0, 0.5, 1.0]), "sequence")
    out = enc.transform(f)
    assert np.allclose(out.values, [[1, 2, 0, 0], [3, 5, 2, 3], [0, 2, -1, 0]]) and np.allclose(out.times, f.times)
    online = enc.online()
    rows = [online.push(Features(f.values[i : i + 1], f.times[i : i + 1], "sequence")).values for i in range(3)]
    assert np.allclose(np.concatenate(rows), out.values)
    assert np.allclose(
        load_registry().build("encoder", "delta", {"keep": False}).transform(f).values, [[0, 0], [2, 3], [-1, 0]]
    )


@pytest.mark.parametrize("name, millions", [("vgg16", 14.7), ("alexnet", 2.4), ("resnet18", 11.1), ("resnet101", 42.5)])
def test_table_6_3_parameter_counts_of_the_feature_networks(name, millions):
    count = load_registry().build("encoder", name, {"weights": "none", "image_size": 64}).parameter_count()
    assert abs(count / 1e6 - millions) < 0.1, count  # the thesis rounds down (ResNet18: 11.18 M)


def test_delta_after_s_takes_its_reference_once_the_scene_is_set():
    from fw.framework.contract import Features

    enc = load_registry().build("encoder", "delta", {"keep": False, "after_s": 0.5})
    f = Features(np.array([[9.0], [1.0], [3.0], [4.0]], np.float32), np.array([0.0, 0.5, 1.0, 1.5]), "sequence")
    assert np.allclose(enc.transform(f).values[:, 0], [8, 0, 2, 3])
    online = enc.online()
    assert online.push(Features(f.values[:1], f.times[:1], "sequence")) is None  # waits for its reference
    rows = [online.push(Features(f.values[i : i + 1], f.times[i : i + 1], "sequence")) for i in range(1, 4)]
    assert np.allclose(np.concatenate([r.values for r in rows])[:, 0], [8, 0, 2, 3])
    assert np.allclose(np.concatenate([r.times for r in rows]), f.times)
    short = enc.online()
    assert short.push(Features(f.values[:1], f.times[:1], "sequence")) is None
    assert np.allclose(short.finish().values, [[0.0]])  # a stream shorter than after_s: its last step is the reference


def _scene(spots: list[tuple[int, int]], size: int = 64) -> np.ndarray:
    """A grey table with a red 8 px square at each (row, column)."""
    img = np.full((size, size, 3), 120, np.uint8)
    for r, c in spots:
        img[r : r + 8, c : c + 8] = (200, 30, 30)
    return img


def test_difference_frames_show_what_changed_since_the_scene_was_set_offline_and_online():
    from fw.plugins.encoders.cnn import changed

    # 0.0 s: before the scene is set (the block still in the air), 0.5 s: the reference, later: slid (two patches:
    # where it was, where it is), then taken away (one patch)
    frames = [_scene([(4, 4)]), _scene([(30, 10)]), _scene([(30, 10)]), _scene([(30, 40)]), _scene([])]
    stream = Stream("frames", np.array([0.0, 0.5, 1.0, 1.5, 2.0]), frames)
    reg = load_registry()
    enc = reg.build("encoder", "resnet18", {"weights": "none", "image_size": 64, "difference_after_s": 0.5})
    seen, times = enc._sampled(stream)
    patches = [int((f.max(axis=2) > 0).sum()) // 64 for f in seen]
    assert patches == [2, 0, 0, 2, 1]  # 8 x 8 px patches changed: first frame and the slide two, the removal one
    assert not seen[1].any() and seen[3][30:38, 10:18].min() > 0 and seen[3][30:38, 40:48].min() > 0
    assert np.array_equal(changed(frames[0], frames[1]), changed(frames[1], frames[0]))  # where it was = where it is
    offline = enc.transform(stream)
    plain = reg.build("encoder", "resnet18", {"weights": "none", "image_size": 64}).transform(stream)
    assert not np.allclose(offline.values, plain.values)
    online = enc.online()
    assert online.push(Stream("frames", stream.times[:1], frames[:1])) is None  # waits for its reference frame
    rows = [online.push(Stream("frames", stream.times[i : i + 1], frames[i : i + 1])) for i in range(1, 5)]
    assert np.allclose(np.concatenate([r.values for r in rows]), offline.values, atol=1e-5)
    assert np.allclose(np.concatenate([r.times for r in rows]), stream.times)
    short = enc.online()  # a stream that ends before the reference: its last frame is it, as offline
    assert short.push(Stream("frames", stream.times[:1], frames[:1])) is None
    one = Stream("frames", stream.times[:1], frames[:1])
    assert np.allclose(short.finish().values, enc.transform(one).values, atol=1e-5)
    with pytest.raises(FwError, match="one size"):
        enc._sampled(Stream("frames", np.array([0.0, 1.0]), [_scene([]), _scene([], 32)]))
    with pytest.raises(FwError, match="one number of channels"):
        enc._sampled(Stream("frames", np.array([0.0, 1.0]), [_scene([]), _scene([])[..., 0]]))
    with pytest.raises(FwError, match="needs frozen: true"):  # online, a trained CNN's ticks lack the reference
        reg.build("encoder", "resnet18", {"weights": "none", "frozen": False, "difference_after_s": 0.5})
    with pytest.raises(Exception, match="finite"):
        reg.build("encoder", "resnet18", {"weights": "none", "difference_after_s": float("inf")})
    # unset, the field leaves the config's dump (and so the feature cache's keys) as before it existed
    assert "difference_after_s" not in reg.build("encoder", "resnet18", {"weights": "none"}).config.model_dump()
    assert enc.config.model_dump(mode="json")["difference_after_s"] == 0.5


def test_stream_dropout_zeroes_whole_streams_while_training_only():
    fusion = load_registry().build("fusion", "late-concat", {"stream_dropout": 0.5}).build({"a": 3, "b": 2, "c": 4})
    vectors = {"a": torch.ones(400, 3), "b": torch.ones(400, 2), "c": torch.ones(400, 4)}
    torch.manual_seed(0)
    out = fusion(vectors)
    kept = torch.stack([out[:, :3].amax(1), out[:, 3:5].amax(1), out[:, 5:].amax(1)], dim=1)
    # a stream of an episode is all there or all zero, never every stream of one episode gone
    assert torch.equal(out[:, :3].amin(1), kept[:, 0]) and torch.equal(out[:, 5:].amin(1), kept[:, 2])
    assert kept.sum(1).min() >= 1
    assert 0.4 < 1 - kept.float().mean() < 0.6 and not kept.all()
    fusion.eval()
    assert torch.equal(fusion(vectors), torch.ones(400, 9))
    plain = load_registry().build("fusion", "late-concat", {}).build({"a": 3, "b": 2, "c": 4})
    assert torch.equal(plain(vectors), torch.ones(400, 9))


def test_pca_projects_rows_on_the_train_splits_components_offline_online_and_saved():
    from fw.framework.contract import Features

    rng = np.random.default_rng(0)
    # rows that vary along two directions only, plus a little noise, in 40 dimensions
    basis = rng.normal(size=(2, 40))

    def episode(n):
        return Features(
            (rng.normal(size=(n, 2)) * [5.0, 2.0] @ basis + 0.01 * rng.normal(size=(n, 40))).astype(np.float32),
            np.arange(n) * 0.5,
            "sequence",
        )

    train = [episode(n) for n in (7, 9, 11)]
    enc = load_registry().build("encoder", "pca", {"components": 2})
    enc.fit(train, [None] * 3)
    test = episode(5)
    out = enc.transform(test)
    assert out.values.shape == (5, 2) and np.allclose(out.times, test.times)
    # two components keep what the rows hold: projecting back gives them again
    back = out.values @ enc.components + enc.mean
    assert np.abs(back - test.values).max() < 0.1
    assert out.values[:, 0].std() > out.values[:, 1].std()  # the first component is the wider one
    online = enc.online()
    rows = [online.push(Features(test.values[i : i + 1], test.times[i : i + 1], "sequence")).values for i in range(5)]
    assert np.allclose(np.concatenate(rows), out.values, atol=1e-5)
    again = load_registry().build("encoder", "pca", {"components": 2})
    again.load_state(enc.state())
    assert np.allclose(again.transform(test).values, out.values)
    white = load_registry().build("encoder", "pca", {"components": 2, "whiten": True})
    white.fit(train, [None] * 3)
    stacked = np.concatenate([white.transform(f).values for f in train])
    assert np.allclose(stacked.std(0), 1.0, atol=0.05)
    # more components than the train split's rows can give: as many as they can
    few = load_registry().build("encoder", "pca", {"components": 50})
    few.fit([episode(4)], [None])
    assert few.transform(test).values.shape == (5, 3)
    # whitened components without spread (flat rows) stay as they are instead of being blown up
    flat = load_registry().build("encoder", "pca", {"components": 3, "whiten": True})
    line = np.zeros((6, 4), np.float32)
    line[:, 0] = np.arange(6)
    flat.fit([Features(line, np.arange(6.0), "sequence")], [None])
    assert np.abs(flat.transform(Features(line, np.arange(6.0), "sequence")).values).max() < 2
    # one vector per episode: one row each
    vec = load_registry().build("encoder", "pca", {"components": 2})
    vec.fit([Features.vector(rng.normal(size=40)) for _ in range(4)], [None] * 4)
    assert vec.transform(Features.vector(rng.normal(size=40))).values.shape == (2,)
    with pytest.raises(FwError, match="NaN or infinite"):
        load_registry().build("encoder", "pca", {}).fit([Features(np.full((3, 2), np.nan, np.float32), None)], [None])
    with pytest.raises(FwError, match="fit on 40 features per row; this stream gives 3"):
        enc.transform(Features(np.zeros((2, 3), np.float32), np.arange(2.0), "sequence"))


def test_a_learned_projection_before_the_cell_shrinks_its_input_weights_offline_and_online():
    from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule

    torch.manual_seed(0)
    full = RecurrentModule("lstm", 600, RecurrentConfig(hidden=16, layers=1, attention=True), None, steps=False)
    thin = RecurrentModule(
        "lstm", 600, RecurrentConfig(hidden=16, layers=1, attention=True, project=8), None, steps=False
    )
    assert thin.rnn.input_size == 8 and thin.project.weight.shape == (8, 600)
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    assert count(thin) < count(full) / 4
    thin.eval()
    x, mask = torch.randn(2, 7, 600), torch.tensor([[True] * 7, [True] * 4 + [False] * 3])
    offline = thin(x, mask)
    assert offline.shape == (2, 32)
    stepper = thin.online()
    for t in range(4):
        online = stepper.push(x[1, t : t + 1])
    assert torch.allclose(online, offline[1], atol=1e-5)
    with pytest.raises(ValueError):
        RecurrentConfig(project=0)


def test_a_projection_shared_by_the_grid_cells_reads_each_cells_channels_and_its_change():
    """``cells`` with ``project``: one layer for every cell of the CNN's grid, applied to that cell's features and
    their change (the layout the grid pooling and delta give), offline and online."""
    from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule
    from fw.plugins.encoders.cnn import _FeatureNet

    torch.manual_seed(0)
    channels, grid = 6, 2
    net = _FeatureNet(nn.Identity(), pool=True, grid=grid)
    maps = torch.randn(5, channels, 4, 4)  # five steps of a C x 4 x 4 feature map
    rows = net(maps).numpy()
    stepped = load_registry().build("encoder", "delta", {}).transform(Features(rows, np.arange(5.0), "sequence"))
    x = torch.from_numpy(stepped.values)[None]  # 1 x 5 x (2 * C * cells)
    m = RecurrentModule(
        "lstm", x.shape[-1], RecurrentConfig(hidden=4, layers=1, project=3, cells=grid * grid), None, steps=False
    )
    assert m.rnn.input_size == 3 * grid * grid and m.project.linear.weight.shape == (3, 2 * channels)
    m.eval()
    entered = m.enter(x)[0]  # 5 x (cells * 3)
    pooled = nn.functional.adaptive_avg_pool2d(maps, grid)  # 5 x C x g x g
    for cell in range(grid * grid):
        own = pooled[:, :, cell // grid, cell % grid]  # this cell's channels at every step
        expect = m.project.linear(torch.cat([own, own - own[0]], dim=1))
        assert torch.allclose(entered[:, cell * 3 : (cell + 1) * 3], expect, atol=1e-5)
    offline = m(x, None)
    stepper = m.online()
    for t in range(5):
        online = stepper.push(x[0, t : t + 1])
    assert torch.allclose(online, offline[0], atol=1e-5)
    with pytest.raises(ValueError, match="cells needs project"):
        RecurrentConfig(cells=4)
    with pytest.raises(FwError, match="not a whole number of channels"):
        RecurrentModule("lstm", 10, RecurrentConfig(project=2, cells=4), None, steps=False)


def test_delta_over_cells_gives_what_appeared_and_what_vanished_anywhere():
    """``delta: {cells: N}`` on a grid's layout: per channel, the cells' mean, the largest rise and the largest fall
    since the reference; a slid object (down in one cell, up in another) and a removed one (only down) differ."""
    from fw.plugins.encoders.cnn import _FeatureNet

    channels, grid = 3, 2
    net = _FeatureNet(nn.Identity(), pool=True, grid=grid)
    before = torch.zeros(1, channels, 4, 4)
    before[0, 1, 0:2, 0:2] = 4.0  # an object's feature (channel 1) in the top-left cell
    slid, removed = torch.zeros_like(before), torch.zeros_like(before)
    slid[0, 1, 2:4, 2:4] = 4.0  # the same object, bottom-right
    rows = {name: net(torch.cat([before, after])).numpy() for name, after in (("slid", slid), ("removed", removed))}
    enc = load_registry().build("encoder", "delta", {"cells": grid * grid})
    out = {name: enc.transform(Features(r, np.arange(2.0), "sequence")).values for name, r in rows.items()}
    assert out["slid"].shape == (2, 3 * channels)
    mean, rise, fall = np.split(out["slid"][1], 3)
    assert np.allclose(mean, [0, 1, 0]) and np.allclose(rise, [0, 4, 0]) and np.allclose(fall, [0, -4, 0])
    mean, rise, fall = np.split(out["removed"][1], 3)
    assert np.allclose(mean, [0, 0, 0]) and np.allclose(rise, [0, 0, 0]) and np.allclose(fall, [0, -4, 0])
    assert np.allclose(out["slid"][0], [0, 1, 0, 0, 0, 0, 0, 0, 0])  # the reference step: no change
    online = enc.online()
    pushed = [
        online.push(Features(rows["slid"][i : i + 1], np.arange(2.0)[i : i + 1], "sequence")).values for i in range(2)
    ]
    assert np.allclose(np.concatenate(pushed), out["slid"])
    only_change = load_registry().build("encoder", "delta", {"cells": 4, "keep": False})
    assert only_change.transform(Features(rows["slid"], np.arange(2.0), "sequence")).values.shape == (2, 2 * channels)
    with pytest.raises(FwError, match="not a multiple of 4"):
        enc.transform(Features(np.zeros((2, 10), np.float32), np.arange(2.0), "sequence"))


def test_cells_must_match_the_frame_cnns_grid_at_validation():
    """``cells: N`` (delta, or a recurrent encoder's projection) needs the g x g cells of a CNN's ``grid: g`` before
    it, through layout-keeping encoders only: a wrong N or a missing grid is one error at composition."""

    def study(vision):
        return study_from_dict(
            {
                "name": "c",
                "data": {"source": "sim-tabletop", "params": {"episodes": 14}},
                "streams": {"vision": {"modality": "frames", "encoders": vision}},
                "head": {"mlp": {}},
            }
        )

    lstm = {"lstm": {"hidden": 8}}
    compose(study([{"efficientnet-lite0": {"grid": 4}}, {"delta": {"cells": 16}}, "standardize", lstm]))
    compose(
        study(
            [
                {"efficientnet-lite0": {"grid": 2}},
                "delta",
                "standardize",
                {"lstm": {"hidden": 8, "project": 4, "cells": 4}},
            ]
        )
    )
    with pytest.raises(FwError, match="cells: 16, but the frame CNN before it gives 4 grid cells .* set cells: 4"):
        compose(study([{"efficientnet-lite0": {"grid": 2}}, {"delta": {"cells": 16}}, lstm]))
    with pytest.raises(FwError, match="no encoder before it gives grid cells"):
        compose(study([{"efficientnet-lite0": {}}, {"delta": {"cells": 16}}, lstm]))
    with pytest.raises(FwError, match="no encoder before it gives grid cells"):  # pca mixes the cells
        compose(
            study(
                [
                    {"efficientnet-lite0": {"grid": 2}},
                    {"pca": {"components": 8}},
                    {"lstm": {"hidden": 8, "project": 4, "cells": 4}},
                ]
            )
        )
    with pytest.raises(FwError, match="no encoder before it gives grid cells"):  # delta's cells summary drops them
        compose(
            study(
                [
                    {"efficientnet-lite0": {"grid": 2}},
                    {"delta": {"cells": 4}},
                    {"lstm": {"hidden": 8, "project": 4, "cells": 4}},
                ]
            )
        )
    empty = Features(np.zeros((0, 8), np.float32), np.zeros(0), "sequence")
    assert load_registry().build("encoder", "delta", {"cells": 4}).transform(empty).values.shape == (0, 6)
    assert load_registry().build("encoder", "delta", {}).online().push(empty) is None
