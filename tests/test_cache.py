"""Frozen features are computed once, cached atomically, and reused by every later split."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT
from fw.framework.cache import FeatureCache
from fw.framework.contract import Features
from fw.framework.compose import compose
from fw.framework.pipeline import Pipeline
from fw.framework.studyfile import load_study


def pooled_pipeline(cache):
    study = load_study(
        ROOT / "studies" / "uci_lp1_lstm.yaml",
        ["streams.wrench.encoders=[pool, standardize]", "head={mlp: {hidden: [8]}}", "train.epochs=1"],
    )
    plan = compose(study)
    data = plan.dataset.make().open(study.base_dir)
    return Pipeline(plan, data.classes, data.safe_class, 0, data.fingerprint, cache), data


def test_a_second_pass_reads_every_frozen_feature_from_the_cache(tmp_path):
    cache = FeatureCache(tmp_path / "c")
    pipe, data = pooled_pipeline(cache)
    first = pipe.features(data.episodes[:10], fit=True)["wrench"]
    assert (cache.hits, cache.misses) == (0, 10)
    again, _ = pooled_pipeline(cache)
    second = again.features(data.episodes[:10], fit=True)["wrench"]
    assert cache.hits == 10
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.values, b.values)


def test_a_failed_write_leaves_no_entry(tmp_path, monkeypatch):
    cache = FeatureCache(tmp_path / "c")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        cache.put("ab" * 32, Features.vector(np.ones(3)))
    assert [p for p in (tmp_path / "c").rglob("*") if p.is_file()] == []
    assert cache.get("ab" * 32) is None


def test_the_key_changes_with_the_chain_and_the_data():
    cache = FeatureCache()
    base = cache.key("fp", "ep1", "wrench", ["pool"])
    assert base != cache.key("fp2", "ep1", "wrench", ["pool"])
    assert base != cache.key("fp", "ep1", "wrench", ["pool", "x"])
    assert base == cache.key("fp", "ep1", "wrench", ["pool"])


@pytest.mark.parametrize("damage", ["half", "garbage", "empty", "other-arrays", "object-array"])
def test_a_damaged_entry_is_a_miss_and_is_written_anew(tmp_path, damage):
    cache = FeatureCache(tmp_path / "c")
    pipe, data = pooled_pipeline(cache)
    first = pipe.features(data.episodes[:3], fit=True)["wrench"]
    entries = sorted(p for p in (tmp_path / "c").rglob("*.npz"))
    assert len(entries) == 3
    victim = entries[0]
    raw = victim.read_bytes()
    if damage == "half":
        victim.write_bytes(raw[: len(raw) // 2])
    elif damage == "garbage":
        victim.write_bytes(b"\x00not a zip" * 10)
    elif damage == "empty":
        victim.write_bytes(b"")
    elif damage == "other-arrays":
        np.savez(victim, values=np.ones(3), times=np.zeros(5), has_times=True, kind="sequence")
    else:
        np.savez(victim, values=np.array([object()], dtype=object), times=np.zeros(0), has_times=False, kind="vector")
    again, _ = pooled_pipeline(cache)
    second = again.features(data.episodes[:3], fit=True)["wrench"]
    assert cache.misses == 3 + 1 and cache.hits == 2  # the damaged one was computed again ...
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.values, b.values)
    third, _ = pooled_pipeline(cache)
    third.features(data.episodes[:3], fit=True)
    assert cache.hits == 2 + 3  # ... and rewritten: now every entry is read back
