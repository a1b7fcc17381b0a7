"""Every study shipped in studies/ runs end to end at a tiny size (the smoke tests CI runs).

Each study is run as a user runs it (`run`, or `run_variants` for comparison studies, every row), with
only its size shrunk: a tiny simulated set (9 episodes of 3 classes, 32 x 32 frames; seen by the row's
camera, so two sets) shared by all studies through one session cache, one seed, 2 epochs, one thread, frame CNNs at 32 px and 1 frame/s
with weights that exist offline (torchvision's ImageNet files are not on every machine: those CNNs
get `weights: none`; EfficientNet-Lite0 keeps the ImageNet weights its wheel ships)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
from rich.console import Console

from fw.framework.runner import run
from fw.framework.comparison import run_variants
from fw.framework.study import Study
from fw.framework.studyfile import load_raw, study_from_dict, variant_studies

STUDIES = Path(__file__).resolve().parents[1] / "studies"
FILES = sorted(STUDIES.glob("*.yaml"))
CNNS = {"vgg16", "alexnet", "resnet18", "resnet101", "efficientnet-lite0"}
TINY_SIM = {
    "episodes": 9,
    "seed": 0,
    "classes": ["safe", "LOC", "OTA"],
    "proportions": "uniform",
    "image_size": 32,
    "workers": 2,
}


def _shrink_encoder(ref):
    name, params = (ref, {}) if isinstance(ref, str) else next(iter(ref.items()))
    params = dict(params or {})
    if name in CNNS:
        if name != "efficientnet-lite0":
            params["weights"] = "none"
        params.update(image_size=64 if name == "alexnet" else 32, fps=1.0)  # AlexNet's pools need 63 px
    if name == "ipca-hmm":
        params["components"] = min(int(params.get("components", 4)), 4)
    return {name: params} if params or not isinstance(ref, str) else ref


def shrink(raw: dict) -> dict:
    """The same study at a size that runs in seconds (what it composes, streams and heads, unchanged)."""
    raw = copy.deepcopy(raw)
    data = raw["data"]
    if data["source"] == "sim-tabletop":
        params = data.get("params", {})
        placed = {k: v for k, v in params.items() if k == "camera"}  # a sensor the row is about
        if params.get("extra_cameras"):  # further cameras, at the tiny size
            placed["extra_cameras"] = {c: TINY_SIM["image_size"] for c in params["extra_cameras"]}
        data["params"] = {**TINY_SIM, **placed}
        raw["protocol"] = {**raw.get("protocol", {}), "test_size": 0.34}
    raw["protocol"] = {**raw.get("protocol", {}), "seeds": 1, "first_seed": 0}
    if raw["protocol"].get("split") == "kfold":
        raw["protocol"]["folds"] = 2  # 3 episodes per class
    # no validation part: a train split of 6 episodes cannot spare one per fold; but a row of the inner folds' ensemble
    # keeps a validation part too small to decide, so that its folds run (3 folds of the 6 episodes)
    ensemble = raw.get("train", {}).get("early_stopping", {}).get("final") == "ensemble"
    raw["train"] = {
        **raw.get("train", {}),
        "epochs": 2,
        "threads": 1,
        "progress": False,
        "val_fraction": 0.34 if ensemble else 0.0,
    }
    for stream in (raw.get("streams") or {}).values():
        if stream:
            stream["encoders"] = [_shrink_encoder(e) for e in stream.get("encoders", [])]
    if isinstance(raw.get("head"), dict) and "ipca-hmm" in raw["head"]:
        raw["head"] = _shrink_encoder(raw["head"])
    if raw.get("explain"):
        raw["explain"] = {"episodes": min(1, raw["explain"].get("episodes", 0)), "frames": 1}
    if raw.get("robustness"):
        raw["robustness"] = {"pixel_dropout": raw["robustness"]["pixel_dropout"][:2]}
    raw.pop("search", None)
    return raw


def tiny_study(path: Path) -> Study:
    """The study file at a tiny size; a comparison study keeps every row (each row shrunk after its overrides)."""
    study = study_from_dict(load_raw(path), path)
    base = shrink(study.to_dict())
    if not study.variants:
        return study_from_dict(base, path)
    fields = [k for k in Study.model_fields if k not in ("name", "variants", "search")]
    rows = {}
    for label, row in variant_studies(study):
        small = shrink(row.to_dict())
        rows[label] = {k: small.get(k) for k in fields}  # whole fields: the row as shrunk, nothing inherited
    base["variants"] = rows
    return study_from_dict(base, path)


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """One cache for every smoke test: the tiny simulated set and frozen CNN features are made once."""
    return tmp_path_factory.mktemp("smoke-cache")


def _scores_ok(result) -> None:
    assert result.per_split, "no split ran"
    f1 = result.summary["case"]["f1_weighted"]["mean"]
    assert math.isfinite(f1) and 0.0 <= f1 <= 1.0


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_smoke_every_study_runs_at_a_tiny_size(path, smoke_cache, monkeypatch):
    monkeypatch.setenv("FW_CACHE_DIR", str(smoke_cache))
    study = tiny_study(path)
    console = Console(quiet=True)
    if study.variants:
        result = run_variants(study, console=console)
        assert list(result.rows) == list(study.variants)
        for row in result.rows.values():
            _scores_ok(row)
    else:
        _scores_ok(run(study, console=console))


def test_smoke_shrinking_keeps_what_a_study_composes():
    """The shrunk study differs from the file only in its size: same streams, encoders, fusion and head."""
    path = STUDIES / "table_6_8_modalities.yaml"
    full = study_from_dict(load_raw(path), path)
    small = tiny_study(path)
    for (label, a), (_, b) in zip(variant_studies(full), variant_studies(small)):
        assert list(a.streams) == list(b.streams), label
        for name in a.streams:
            assert [e.name for e in a.streams[name].encoders] == [e.name for e in b.streams[name].encoders]
        assert a.head.name == b.head.name and a.fusion == b.fusion and a.decision == b.decision
        assert b.protocol.seeds == 1 and b.train.epochs == 2 and b.data.params["episodes"] == 9
    cnn = variant_studies(small)[-1][1].streams["vision"].encoders[0]
    assert cnn.name == "efficientnet-lite0" and cnn.params["image_size"] == 32 and "weights" not in cnn.params
    assert _shrink_encoder({"vgg16": {"weights": "imagenet", "fps": 2}}) == {
        "vgg16": {"weights": "none", "image_size": 32, "fps": 1.0}
    }  # torchvision's ImageNet files may be missing
