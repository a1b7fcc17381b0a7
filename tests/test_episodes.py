"""The on-disk episode format: round trip, laziness, step labels, atomic writes, and every check."""

from __future__ import annotations

import json
import shutil
import sys

import numpy as np
import pytest

from conftest import TESTS, make_episode
from fw.framework.episodes import Episode, Stream, summarize
from fw.framework.dataformat import FrameSequence, check_dataset, open_dataset, read_episode
from fw.framework.datawriter import DatasetWriter
from fw.framework.errors import DataError

sys.path.insert(0, str(TESTS / "data"))
from make_broken_dataset import EXPECTED  # noqa: E402

BROKEN = TESTS / "data" / "broken-dataset"


def test_round_trip_keeps_every_stream_exactly(tmp_path):
    rng = np.random.default_rng(1)
    ep = make_episode(0, "LOC", 1.2, rng)
    with DatasetWriter(tmp_path / "ds", "rt", ["safe", "LOC"], "safe") as w:
        w.add(ep)
    back = read_episode(tmp_path / "ds" / "episodes" / "ep000", lazy=False)
    assert back.label == "LOC" and back.onset == 1.2 and back.group == "g0" and back.meta == {"task": "pick"}
    for name in ("gripper",):
        np.testing.assert_array_equal(back.streams[name].times, ep.streams[name].times)
        np.testing.assert_array_equal(back.streams[name].data, ep.streams[name].data)
        assert back.streams[name].columns == ["opening", "force"]
    np.testing.assert_array_equal(np.stack(list(back.streams["frames"].data)), np.stack(ep.streams["frames"].data))
    np.testing.assert_allclose(back.streams["audio"].data, ep.streams["audio"].data, atol=1 / 32767)
    assert back.streams["audio"].rate == 16000
    assert back.streams["symbols"].data[0] == {"phase": "pick-started", "exists": {"cube": "yes"}}
    np.testing.assert_array_equal(back.streams["symbols"].times, ep.streams["symbols"].times)


def test_a_second_camera_is_a_frames_stream_and_odd_modality_names_are_refused(tmp_path):
    """KIND.QUALIFIER is a second sensor of the kind, stored and read as it; a name that is not one folder name of
    that form, or images under a table's name, is refused on writing and on reading, never stored as something else."""
    frames = [np.full((4, 4, 3), i, np.uint8) for i in range(3)]
    side = Episode("e0", "safe", {"frames.left": Stream("frames.left", np.arange(3.0), frames)})
    with DatasetWriter(tmp_path / "ds", "two", ["safe"], "safe") as w:
        w.add(side)
    back = read_episode(tmp_path / "ds" / "episodes" / "e0", lazy=False).streams["frames.left"]
    assert isinstance(back.data, FrameSequence) and back.data[2].tolist() == frames[2].tolist()
    for name, word in (
        ("frames.a/b", "KIND.QUALIFIER"),
        (".frames", "KIND.QUALIFIER"),
        ("frames.", "KIND.QUALIFIER"),
        ("frames/../x", "KIND.QUALIFIER"),
        ("Frames.x", "lower case"),
        ("images", "not a table"),
    ):
        w = DatasetWriter(tmp_path / f"bad{len(word)}{name.count('.')}", "x", ["safe"], "safe")
        with pytest.raises(DataError, match=word):
            w.add(Episode("e0", "safe", {name: Stream(name, np.arange(3.0), frames)}))
    doc_path = tmp_path / "ds" / "episodes" / "e0" / "episode.json"
    doc = json.loads(doc_path.read_text())
    entry = doc["streams"]["frames.left"]
    for name, storage, word in ((".frames", "images", "KIND.QUALIFIER"), ("wrench.left", "images", "stored as table")):
        doc["streams"] = {name: {**entry, "modality": name, "storage": storage}}
        doc_path.write_text(json.dumps(doc))
        with pytest.raises(DataError, match=word):
            read_episode(tmp_path / "ds" / "episodes" / "e0", lazy=False).streams[name].data


def test_reader_is_lazy_and_frames_are_read_one_at_a_time(tiny_dataset):
    data = open_dataset(tiny_dataset)
    ep = data.episodes[0]
    frames = ep.streams["frames"]
    assert frames._loaded is None  # nothing read yet
    seq = frames.data
    assert isinstance(seq, FrameSequence) and len(seq) == 4
    assert seq[1].shape == (16, 16, 3) and seq[1].dtype == np.uint8


def test_step_labels_follow_the_onset():
    ep = Episode("e", "DIS", {}, onset=1.0)
    assert ep.step_labels(np.array([0.0, 0.5, 1.0, 2.0]), "safe") == ["safe", "safe", "DIS", "DIS"]
    assert Episode("s", "safe", {}, onset=None).step_labels(np.array([0.0, 3.0]), "safe") == ["safe", "safe"]
    assert Episode("n", "LOC", {}, onset=None).step_labels(np.array([0.0]), "safe") == ["LOC"]


def test_a_failing_write_leaves_no_partial_episode(tmp_path):
    class Exploding(list):
        def __iter__(self):
            yield np.zeros((4, 4, 3), np.uint8)
            raise OSError("disk full")

    ep = Episode("bad", "safe", {"frames": Stream("frames", np.arange(2.0), Exploding([None, None]))})
    writer = DatasetWriter(tmp_path / "ds", "x", ["safe"], "safe")
    with pytest.raises(OSError):
        writer.add(ep)
    assert list((tmp_path / "ds" / "episodes").iterdir()) == []


def test_the_writer_refuses_frames_it_would_store_wrong(tmp_path):
    writer = DatasetWriter(tmp_path / "ds", "x", ["safe"], "safe")
    frames = [np.zeros((4, 4, 3), np.uint8)] * 3
    for data, times, phrase in (
        (frames, np.arange(2.0), "3 frames and 2 times"),
        ([np.full((4, 4, 3), 0.5)] * 2, np.arange(2.0), "float64 pixels"),
        ([np.full((4, 4, 3), 300, np.int32)] * 2, np.arange(2.0), "from 300 to 300"),
    ):
        with pytest.raises(DataError, match=phrase):
            writer.add(Episode("e", "safe", {"frames": Stream("frames", times, data)}))
    with pytest.raises(DataError, match="stored under its modality's name"):
        writer.add(Episode("e", "safe", {"frames.top": Stream("frames", np.arange(3.0), frames)}))
    writer.add(Episode("e", "safe", {"frames": Stream("frames", np.arange(2.0), [np.ones((4, 4, 3), np.int64)] * 2)}))
    assert [p.name for p in (tmp_path / "ds" / "episodes").iterdir()] == ["e"]


def test_writer_refuses_an_unknown_label(tmp_path):
    writer = DatasetWriter(tmp_path / "ds", "x", ["safe"], "safe")
    with pytest.raises(DataError, match="not one of"):
        writer.add(Episode("e", "LOC", {}))


@pytest.mark.parametrize("episode", sorted(EXPECTED))
def test_check_names_the_damage_of_each_broken_episode(episode):
    problems = dict(check_dataset(BROKEN))
    if EXPECTED[episode] is None:
        assert episode not in problems
    else:
        assert EXPECTED[episode] in problems[episode]


def test_check_lists_episodes_missing_from_the_manifest(tiny_dataset):
    shutil.copytree(tiny_dataset / "episodes" / "ep000", tiny_dataset / "episodes" / "stray")
    assert ("stray", "not listed in dataset.json") in check_dataset(tiny_dataset)


def test_a_modified_file_is_a_checksum_mismatch(tiny_dataset):
    path = tiny_dataset / "episodes" / "ep001" / "gripper.csv"
    path.write_text(path.read_text().replace("0.1,", "0.15,", 1))
    problems = dict(check_dataset(tiny_dataset))
    assert "checksum mismatch in gripper.csv" in problems["ep001"]


def test_not_a_dataset_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="has no dataset.json"):
        open_dataset(tmp_path / "empty")


def test_summary_counts_classes_and_rates(tiny_dataset):
    info = summarize(open_dataset(tiny_dataset))
    assert info["episodes"] == 6 and info["classes"] == {"safe": 2, "LOC": 2, "DIS": 2}
    assert info["modalities"]["gripper"]["rate_hz"] == pytest.approx(10.0)
    assert info["modalities"]["audio"]["rate_hz"] == 16000
    assert info["groups"] == 3


def test_manifest_lists_classes_modalities_and_checksums(tiny_dataset):
    manifest = json.loads((tiny_dataset / "dataset.json").read_text())
    assert manifest["classes"] == ["safe", "LOC", "DIS"]
    assert manifest["modalities"] == ["audio", "frames", "gripper", "symbols"]
    files = manifest["episodes"][0]["files"]
    assert "episode.json" in files and "frames/000000.png" in files and len(files["audio.wav"]) == 64
