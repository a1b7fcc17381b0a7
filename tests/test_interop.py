"""Robot data in and out: audio of any soundfile format, LeRobot v3 import/export, HDF5 (robomimic) import,
`fw data show/info` on dataset plugins, rerun recordings."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from conftest import ROOT, SHARED_DATA, TESTS, UCI, write_dataset
from fw.framework.episodes import Episode, Stream
from fw.framework.dataformat import open_dataset
from fw.framework.datawriter import DatasetWriter
from fw.framework.errors import EXIT_ERROR
from fw.framework.registry import load_registry
from fw.framework.testing import assert_conforms

GIF = SHARED_DATA / "fino-net-clips" / "put_in_s.gif"
LEROBOT_FIXTURE = TESTS / "data" / "lerobot-v3-tiny"  # written by LeRobot 0.4.4 (tests/data/make_lerobot_fixture.py)


def refused(fw, *args, phrase: str, mistakes: int = 1) -> str:
    """The command fails with exit code 3 and one line per mistake, no traceback."""
    code, out, err = fw(*args)
    assert code == EXIT_ERROR, (code, out, err)
    assert "Traceback" not in err and err.startswith("error:") and len(err.strip().splitlines()) == mistakes, err
    assert phrase in " ".join(err.split()), err
    return err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---- audio ------------------------------------------------------------------------------------

TONE = (0.3 * np.sin(np.arange(16000) / 8)).astype("float32")


@pytest.mark.parametrize(
    "name,subtype",
    [
        ("f32.wav", "FLOAT"),
        ("s24.wav", "PCM_24"),
        ("s32.wav", "PCM_32"),
        ("s16.wav", "PCM_16"),
        ("a.flac", None),
        ("d.wav", "DOUBLE"),
    ],
)
def test_audio_import_reads_what_soundfile_reads(fw, tmp_path, name, subtype):
    sf.write(tmp_path / name, TONE, 16000, **({"subtype": subtype} if subtype else {}))
    code, out, err = fw("data", "import", "files", "--out", tmp_path / "ds", "--label", "safe", tmp_path / name)
    assert code == 0, err
    assert fw("data", "check", tmp_path / "ds")[0] == 0
    audio = open_dataset(tmp_path / "ds").episodes[0].streams["audio"]
    assert audio.rate == 16000 and len(audio.data) == len(TONE)
    assert np.max(np.abs(np.asarray(audio.data) - TONE)) < 1e-3  # 16-bit storage


def test_stereo_is_folded_and_resampled_with_a_note(fw, tmp_path):
    rate = 44100
    tone = (0.3 * np.sin(np.arange(rate) / 8 * 16000 / rate)).astype("float32")  # one second
    sf.write(tmp_path / "st.wav", np.stack([tone, -tone * 0.5], axis=1), rate, subtype="PCM_24")
    code, out, err = fw("data", "import", "files", "--out", tmp_path / "ds", tmp_path / "st.wav")
    assert code == 0, err
    assert "2 channels folded to mono" in err and "resampled from 44100 Hz to 16000 Hz" in err
    audio = open_dataset(tmp_path / "ds").episodes[0].streams["audio"]
    assert audio.rate == 16000 and len(audio.data) == 16000
    assert np.max(np.abs(np.asarray(audio.data)[100:-100] - 0.25 * TONE[100:-100])) < 0.02  # (l + r) / 2
    code, _, err = fw("data", "import", "files", "--out", tmp_path / "keep", "--audio-rate", "0", tmp_path / "st.wav")
    assert code == 0 and open_dataset(tmp_path / "keep").episodes[0].streams["audio"].rate == rate


def test_bad_audio_is_one_line_and_leaves_out_alone(fw, tmp_path):
    (tmp_path / "bad.flac").write_bytes(b"fLaC not really")
    write_dataset(tmp_path / "ds", n=2)
    before = snapshot(tmp_path / "ds")
    refused(
        fw,
        "data",
        "import",
        "files",
        "--out",
        tmp_path / "ds",
        "--id",
        "new",
        tmp_path / "bad.flac",
        phrase="not a readable audio file",
    )
    assert snapshot(tmp_path / "ds") == before


# ---- LeRobot ----------------------------------------------------------------------------------


def robot_set(root: Path, n: int = 3, size: int = 32, wrist: bool = False, prefix: str = "run") -> Path:
    """Episodes as a robot records them: a 10 Hz camera, 16 kHz audio, gripper at 50 Hz, wrench at 100 Hz,
    symbols; anomalies with an onset; with ``wrist`` a second camera (``frames.wrist``, 24 px, the camera's
    frames mirrored and darker)."""
    rng = np.random.default_rng(3)
    classes = ["safe", "DIS", "LOC"]
    with DatasetWriter(root, "robot", classes, "safe") as w:
        for i in range(n):
            t0 = 0.02 * i
            frames = [
                np.full((size, size, 3), 20 * k, np.uint8) + rng.integers(0, 20, (size, size, 3), dtype=np.uint8)
                for k in range(12)
            ]
            tg = t0 + np.arange(60) / 50.0
            tw = t0 + np.arange(120) / 100.0
            streams = {
                "frames": Stream("frames", t0 + np.arange(12) / 10.0, frames),
                "audio": Stream.audio(0.2 * np.sin(np.arange(19200) / 5.0).astype(np.float32), 16000, start=t0),
                "gripper": Stream("gripper", tg, np.stack([np.sin(tg), np.cos(tg)], 1), columns=["width", "force"]),
                "wrench": Stream(
                    "wrench", tw, np.stack([tw * k for k in range(6)], 1), columns=["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
                ),
                "symbols": Stream("symbols", t0 + np.arange(3) * 0.4, [{"phase": "pick"}] * 3),
            }
            if wrist:
                streams["frames.wrist"] = Stream(
                    "frames.wrist",
                    streams["frames"].times,
                    [np.ascontiguousarray(f[:24, ::-1][:, :24] // 2) for f in frames],
                )
            label = classes[i % 3]
            w.add(
                Episode(
                    f"{prefix}{i}",
                    label,
                    streams,
                    onset=None if label == "safe" else 0.55,
                    group=f"g{i}",
                    meta={"task": "pick the cube"},
                )
            )
    return root


def test_lerobot_round_trip_keeps_episodes_labels_frames_state_and_audio(fw, tmp_path):
    src = robot_set(tmp_path / "ds")
    code, out, err = fw("data", "export", "lerobot", src, "--out", tmp_path / "lr")
    assert code == 0, err
    assert "symbols" in err and "resampled onto the 10 fps frames clock" in err  # what did not survive as it was
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["total_frames"] == 36
    assert info["features"]["observation.gripper"]["names"] == ["width", "force"]
    assert info["features"]["observation.images.camera"]["info"]["has_audio"] is True
    code, out, err = fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")
    assert code == 0, err
    assert fw("data", "check", tmp_path / "back")[0] == 0
    a, b = open_dataset(src), open_dataset(tmp_path / "back")
    assert [(e.id, e.label, e.onset, e.group) for e in a.episodes] == [
        (e.id, e.label, e.onset, e.group) for e in b.episodes
    ]
    for ea, eb in zip(a.episodes, b.episodes):
        fa, fb = ea.streams["frames"], eb.streams["frames"]
        assert len(fa) == len(fb) and np.allclose(fa.times, fb.times, atol=1e-6)
        assert np.abs(np.stack(list(fa.data)).astype(float) - np.stack(list(fb.data)).astype(float)).mean() < 8
        g = eb.streams["gripper"]
        assert g.columns == ["width", "force"] and np.allclose(g.times, fb.times)
        assert np.allclose(g.data[:, 0], np.sin(g.times), atol=1e-3)
        assert eb.streams["wrench"].columns == ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
        sa, sb = np.asarray(ea.streams["audio"].data), np.asarray(eb.streams["audio"].data)
        assert eb.streams["audio"].rate == 16000 and abs(len(sb) - 12 / 10 * 16000) < 2048
        lag = 2048  # AAC's priming: compare the middle of the episode
        assert np.corrcoef(sa[lag:8000], sb[lag:8000])[0, 1] > 0.9
        assert eb.meta["task"] == "pick the cube" and "symbols" not in eb.streams


def test_a_second_camera_goes_to_lerobot_and_back_and_a_foreign_one_imports_when_asked(fw, tmp_path):
    src = robot_set(tmp_path / "ds", n=2, wrist=True)
    code, out, err = fw("data", "export", "lerobot", src, "--out", tmp_path / "lr")
    assert code == 0, err
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.wrist"]["shape"] == [24, 24, 3]
    assert info["fw"]["cameras"] == {"observation.images.wrist": "frames.wrist"}
    assert fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")[0] == 0
    a, b = open_dataset(src), open_dataset(tmp_path / "back")
    for ea, eb in zip(a.episodes, b.episodes):
        wa, wb = ea.streams["frames.wrist"], eb.streams["frames.wrist"]
        assert len(wa) == len(wb) and np.allclose(wa.times, wb.times, atol=1e-6)
        diff = np.stack(list(wa.data)).astype(float) - np.stack(list(wb.data)).astype(float)
        assert np.abs(diff).mean() < 8 and wb.data[0].shape == (24, 24, 3)
    # a set another tool wrote: its second camera stays out unless asked for, and is named after its key
    foreign = tmp_path / "foreign"
    shutil.copytree(tmp_path / "lr", foreign)
    doc = json.loads((foreign / "meta" / "info.json").read_text())
    del doc["fw"]["cameras"]
    (foreign / "meta" / "info.json").write_text(json.dumps(doc))
    code, out, err = fw("data", "import", "lerobot", foreign, "--out", tmp_path / "one")
    assert code == 0, err
    assert "observation.images.wrist left out" in err and "--extra-camera" in err
    assert "frames.wrist" not in open_dataset(tmp_path / "one").episodes[0].streams
    for asked in ("all", "observation.images.wrist"):
        code, out, err = fw("data", "import", "lerobot", foreign, "--out", tmp_path / asked, "--extra-camera", asked)
        assert code == 0, err
        assert open_dataset(tmp_path / asked).episodes[0].streams["frames.wrist"].data[0].shape == (24, 24, 3)
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        foreign,
        "--out",
        tmp_path / "x",
        "--extra-camera",
        "observation.images.top",
        phrase="not a video feature",
    )
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        foreign,
        "--out",
        tmp_path / "x",
        "--extra-camera",
        "observation.images.camera",
        phrase="imported as frames already",
    )
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        foreign,
        "--out",
        tmp_path / "x",
        "--extra-camera",
        "all",
        "--extra-camera",
        "observation.images.top",
        phrase="not a video feature",
    )  # 'all' hides no mistake
    assert not (tmp_path / "x").exists()
    # the one set is added to only by episodes with its streams (else fw data check calls the old ones bad)
    refused(fw, "data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "one", phrase="the same streams")

    def damaged(name: str, info=None, episodes=None) -> Path:
        import pyarrow.parquet as pq

        copy = tmp_path / name
        shutil.copytree(tmp_path / "lr", copy)
        if info:
            doc = json.loads((copy / "meta" / "info.json").read_text())
            info(doc)
            (copy / "meta" / "info.json").write_text(json.dumps(doc))
        if episodes:
            path = copy / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
            pq.write_table(episodes(pq.read_table(path)), path)
        return copy

    def rename(doc):
        doc["features"]["observation.images.a/../../../../outside"] = doc["features"].pop("observation.images.wrist")
        doc["fw"]["cameras"] = {}

    def two_names(doc):
        doc["features"]["observation.images.b"] = doc["features"]["observation.images.wrist"]
        doc["fw"]["cameras"] = {"observation.images.wrist": "frames.z", "observation.images.b": "frames.z"}

    nulled = lambda t: t.set_column(
        t.column_names.index("videos/observation.images.wrist/chunk_index"),
        "videos/observation.images.wrist/chunk_index",
        pa_nulls(len(t)),
    )
    dropped = lambda t: t.drop_columns([c for c in t.column_names if c.startswith("videos/observation.images.wrist/")])
    for root, phrase in (
        (damaged("dup", info=two_names), "the one stream frames.z"),
        (damaged("null", episodes=nulled), "no videos/observation.images.wrist/chunk_index"),
        (damaged("nocols", episodes=dropped), "no videos/observation.images.wrist/chunk_index"),
    ):
        refused(fw, "data", "import", "lerobot", root, "--out", tmp_path / "x", phrase=phrase)
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        damaged("trav", info=rename),
        "--out",
        tmp_path / "x",
        "--extra-camera",
        "all",
        phrase="outside the dataset",
    )
    assert not (tmp_path / "x").exists()


def pa_nulls(n: int):
    import pyarrow as pa

    return pa.nulls(n, pa.int64())


def test_a_set_whose_only_camera_is_a_further_one_keeps_its_name_and_its_sound_in_lerobot(fw, tmp_path):
    with DatasetWriter(tmp_path / "ds", "top", ["safe"], "safe") as w:
        for i in range(2):
            frames = [np.full((16, 16, 3), 30 * k, np.uint8) for k in range(6)]
            w.add(
                Episode(
                    f"e{i}",
                    "safe",
                    {
                        "frames.top": Stream("frames.top", np.arange(6) / 10, frames),
                        "audio": Stream.audio(0.2 * np.sin(np.arange(9600) / 5.0).astype(np.float32), 16000),
                    },
                )
            )
    code, out, err = fw("data", "export", "lerobot", tmp_path / "ds", "--out", tmp_path / "lr")
    assert code == 0, err
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.top"]["info"]["has_audio"] is True
    assert fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")[0] == 0
    (ep, _) = open_dataset(tmp_path / "back").episodes
    assert set(ep.streams) == {"frames.top", "audio"}


def test_without_a_main_camera_the_export_clock_is_the_first_camera_by_name_in_whatever_order_they_come(tmp_path):
    from fw.framework.episodes import EpisodeSet
    from fw.plugins.datasets.lerobot import export_lerobot

    rate = {"frames.top": 10, "frames.side": 5}
    for order in (("frames.top", "frames.side"), ("frames.side", "frames.top")):  # an in-memory set keeps its order
        streams = {
            n: Stream(n, np.arange(6) / rate[n], [np.full((16, 16, 3), 30 * k, np.uint8) for k in range(6)])
            for n in order
        }
        streams["audio"] = Stream.audio(0.2 * np.sin(np.arange(9600) / 5.0).astype(np.float32), 16000)
        out = tmp_path / "-".join(order)
        export_lerobot(EpisodeSet("two", ["safe"], "safe", [Episode("e0", "safe", streams)], "f"), out)
        info = json.loads((out / "meta" / "info.json").read_text())
        assert info["fps"] == 5, order  # frames.side's rate: its name sorts first
        assert info["features"]["observation.images.side"]["info"]["has_audio"] is True


def test_lerobot_labels_from_a_column_a_task_or_a_csv(fw, tmp_path):
    src = robot_set(tmp_path / "ds")
    assert fw("data", "export", "lerobot", src, "--out", tmp_path / "lr", "--task", "stack")[0] == 0
    code, _, err = fw(
        "data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "col", "--label-column", "annotation.label"
    )
    assert code == 0, err
    got = [(e.label, e.onset) for e in open_dataset(tmp_path / "col").episodes]
    assert got[0] == ("safe", None) and got[1][0] == "DIS" and abs(got[1][1] - 0.62) < 1e-6  # frames at 0.02 + k / 10
    assert fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "task", "--label-from-task")[0] == 0
    assert {e.label for e in open_dataset(tmp_path / "task").episodes} == {"stack"}
    (tmp_path / "labels.csv").write_text("episode_index,label,onset\n0,OTA,0.3\n1,safe,\n2,FCA,\n")
    assert (
        fw(
            "data",
            "import",
            "lerobot",
            tmp_path / "lr",
            "--out",
            tmp_path / "csv",
            "--labels",
            tmp_path / "labels.csv",
            "--episodes",
            "0-1",
        )[0]
        == 0
    )
    assert [(e.label, e.onset) for e in open_dataset(tmp_path / "csv").episodes] == [("OTA", 0.3), ("safe", None)]


def test_the_gif_clip_survives_lerobot_and_back(fw, tmp_path):
    assert fw("data", "import", "files", "--out", tmp_path / "ds", GIF)[0] == 0
    assert fw("data", "export", "lerobot", tmp_path / "ds", "--out", tmp_path / "lr")[0] == 0
    assert fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")[0] == 0
    assert len(list((tmp_path / "back").rglob("*.png"))) == len(list((tmp_path / "ds").rglob("*.png"))) == 39


@pytest.mark.skipif(not LEROBOT_FIXTURE.is_dir(), reason="the LeRobot-written fixture is not in tests/data")
def test_a_set_lerobot_wrote_imports(fw, tmp_path):
    info = json.loads((LEROBOT_FIXTURE / "meta" / "info.json").read_text())
    code, out, err = fw(
        "data",
        "import",
        "lerobot",
        LEROBOT_FIXTURE,
        "--out",
        tmp_path / "ds",
        "--stream",
        "observation.state=gripper",
        "--label-from-task",
    )
    assert code == 0, err
    assert fw("data", "check", tmp_path / "ds")[0] == 0
    data = open_dataset(tmp_path / "ds")
    assert len(data.episodes) == info["total_episodes"]
    assert sum(len(e.streams["frames"]) for e in data.episodes) == info["total_frames"]
    names = info["features"]["observation.state"]["names"]
    assert data.episodes[0].streams["gripper"].columns == names
    expected = json.loads((LEROBOT_FIXTURE.parent / "lerobot-v3-tiny.expected.json").read_text())
    for ep, want in zip(data.episodes, expected["episodes"]):
        assert ep.label == want["task"]
        assert np.allclose(ep.streams["gripper"].data, want["state"], atol=1e-6)
        assert np.allclose(
            np.asarray(ep.streams["frames"].data[0], float).mean(axis=(0, 1)), want["first_frame_mean"], atol=6
        )


def test_a_set_lerobot_wrote_without_videos_imports(fw, tmp_path):
    """LeRobot's use_videos=False: the frames are PNG bytes in the parquet rows."""
    code, out, err = fw(
        "data",
        "import",
        "lerobot",
        TESTS / "data" / "lerobot-v3-images",
        "--out",
        tmp_path / "ds",
        "--stream",
        "observation.state=gripper",
    )
    assert code == 0, err
    assert "every episode is 'unlabeled'" in err
    (ep,) = open_dataset(tmp_path / "ds").episodes
    assert [int(np.asarray(f).mean()) for f in ep.streams["frames"].data] == [0, 50, 100]
    assert np.allclose(ep.streams["frames"].times, [0, 0.2, 0.4], atol=1e-6)
    assert ep.streams["gripper"].data.tolist() == [[0, 0], [1, -1], [2, -2]] and "action" in ep.streams


def test_a_killed_export_leaves_nothing_in_the_way(fw, tmp_path):
    src = robot_set(tmp_path / "ds", n=1)
    stale = tmp_path / ".lr.tmp-999999999"  # what an export killed with -9 left (no such process)
    (stale / "meta").mkdir(parents=True)
    assert fw("data", "export", "lerobot", src, "--out", tmp_path / "lr")[0] == 0
    assert not stale.exists() and (tmp_path / "lr" / "meta" / "info.json").is_file()


def test_hostile_lerobot_sets_fail_in_one_line_and_never_touch_out(fw, tmp_path):
    src = robot_set(tmp_path / "ds", n=2)
    assert fw("data", "export", "lerobot", src, "--out", tmp_path / "lr")[0] == 0
    # a set the user has, with the streams an import of these adds (and other ids)
    assert (
        fw("data", "export", "lerobot", robot_set(tmp_path / "ds2", n=2, prefix="other"), "--out", tmp_path / "lr2")[0]
        == 0
    )
    out = tmp_path / "out"
    assert fw("data", "import", "lerobot", tmp_path / "lr2", "--out", out)[0] == 0
    before = snapshot(out)

    def broken(name: str, damage) -> Path:
        copy = tmp_path / name
        shutil.copytree(tmp_path / "lr", copy)
        damage(copy)
        return copy

    cases = [
        (broken("noinfo", lambda p: (p / "meta" / "info.json").unlink()), "has no meta/info.json"),
        (
            broken(
                "v21",
                lambda p: (p / "meta" / "info.json").write_text(
                    json.dumps({**json.loads((p / "meta" / "info.json").read_text()), "codebase_version": "v2.1"})
                ),
            ),
            "convert_dataset_v21",
        ),
        (
            broken(
                "cut",
                lambda p: (p / "data" / "chunk-000" / "file-001.parquet").write_bytes(
                    (p / "data" / "chunk-000" / "file-001.parquet").read_bytes()[:200]
                ),
            ),
            "not a readable parquet file",
        ),
        (broken("noeps", lambda p: shutil.rmtree(p / "meta" / "episodes")), "no episodes table"),
        (broken("novideo", lambda p: shutil.rmtree(p / "videos")), "is missing"),
        (broken("badjson", lambda p: (p / "meta" / "info.json").write_text("{")), "not valid JSON"),
    ]
    for root, phrase in cases:
        refused(fw, "data", "import", "lerobot", root, "--out", out, phrase=phrase)
        assert snapshot(out) == before, root.name
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        tmp_path / "lr",
        "--out",
        out,
        "--camera",
        "observation.images.top",
        phrase="not a video feature",
    )
    refused(
        fw,
        "data",
        "import",
        "lerobot",
        tmp_path / "lr",
        "--out",
        out,
        "--label-column",
        "nope",
        phrase="has no such feature",
    )
    refused(fw, "data", "import", "lerobot", tmp_path / "lr", "--out", out, "--episodes", "7", phrase="no episode 7")
    assert snapshot(out) == before
    refused(fw, "data", "export", "lerobot", src, "--out", out, phrase="not an empty folder")
    assert snapshot(out) == before
    refused(fw, "data", "info", tmp_path / "lr", phrase="is a LeRobot dataset; import it first")
    mixed = tmp_path / "mixed"
    with DatasetWriter(mixed, "mixed", ["safe"], "safe") as w:
        for i, size in enumerate((32, 16)):
            w.add(
                Episode(
                    f"e{i}",
                    "safe",
                    {"frames": Stream("frames", np.arange(3) / 10, [np.zeros((size, size, 3), np.uint8)] * 3)},
                )
            )
    refused(
        fw, "data", "export", "lerobot", mixed, "--out", tmp_path / "lr-mixed", phrase="a LeRobot feature has one shape"
    )
    assert not (tmp_path / "lr-mixed").exists() and not list(tmp_path.glob(".lr-mixed.tmp-*"))


def test_a_simulated_set_exports(fw, tmp_path):
    pytest.importorskip("pybullet")
    assert (
        fw(
            "data",
            "simulate",
            "--out",
            tmp_path / "sim",
            "--episodes",
            "2",
            "--seed",
            "5",
            "--image-size",
            "32",
            "--classes",
            "safe",
            "DIS",
        )[0]
        == 0
    )
    code, _, err = fw("data", "export", "lerobot", tmp_path / "sim", "--out", tmp_path / "lr")
    assert code == 0, err
    assert fw("data", "import", "lerobot", tmp_path / "lr", "--out", tmp_path / "back")[0] == 0
    a, b = open_dataset(tmp_path / "sim"), open_dataset(tmp_path / "back")
    assert [(e.id, e.label) for e in a.episodes] == [(e.id, e.label) for e in b.episodes]
    assert [len(e.streams["frames"]) for e in a.episodes] == [len(e.streams["frames"]) for e in b.episodes]
    assert {"frames", "audio", "gripper"} <= set(b.episodes[0].streams)


# ---- HDF5 -------------------------------------------------------------------------------------


def robomimic_file(path: Path) -> Path:
    import h5py

    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for i, label in enumerate(["safe", "DIS", "safe"]):
            demo = data.create_group(f"demo_{i}")
            n = 8 + i
            demo.attrs["num_samples"] = n
            demo.attrs["label"] = label
            demo.attrs["onset"] = 0.2 if label != "safe" else np.nan
            demo.create_dataset("actions", data=rng.normal(size=(n, 7)))
            obs = demo.create_group("obs")
            obs.create_dataset("agentview_image", data=rng.integers(0, 255, (n, 3, 12, 16), dtype=np.uint8))
            obs.create_dataset("robot0_gripper_qpos", data=rng.normal(size=(n, 2)))
            obs.create_dataset("ft", data=rng.normal(size=(n, 6)))
            obs.create_dataset("mic", data=rng.uniform(-0.5, 0.5, 800 * n).astype(np.float32))
    return path


MAP = """\
episodes: data/*
rate: 20
streams:
  frames: {key: obs/agentview_image}
  gripper: {key: obs/robot0_gripper_qpos, columns: [left, right]}
  wrench: {key: obs/ft}
  audio: {key: obs/mic, sample_rate: 16000}
  action: {key: actions}
labels: {attribute: label, onset_attribute: onset}
"""


def test_hdf5_robomimic_import(fw, tmp_path):
    h5 = robomimic_file(tmp_path / "demo.hdf5")
    (tmp_path / "map.yaml").write_text(MAP)
    code, out, err = fw("data", "import", "hdf5", h5, "--map", tmp_path / "map.yaml", "--out", tmp_path / "ds")
    assert code == 0, err
    assert fw("data", "check", tmp_path / "ds")[0] == 0
    data = open_dataset(tmp_path / "ds")
    assert [(e.id, e.label, e.onset) for e in data.episodes] == [
        ("demo_0", "safe", None),
        ("demo_1", "DIS", 0.2),
        ("demo_2", "safe", None),
    ]
    e = data.episodes[1]
    assert len(e.streams["frames"]) == 9 and np.asarray(e.streams["frames"].data[0]).shape == (12, 16, 3)
    assert np.allclose(e.streams["frames"].times, np.arange(9) / 20)
    assert e.streams["gripper"].columns == ["left", "right"] and e.streams["wrench"].columns[0] == "Fx"
    assert e.streams["action"].data.shape == (9, 7) and e.streams["audio"].rate == 16000
    import h5py

    with h5py.File(h5) as f:
        assert np.allclose(e.streams["gripper"].data, f["data/demo_1/obs/robot0_gripper_qpos"][()])


def test_hdf5_mistakes_are_one_line(fw, tmp_path):
    h5 = robomimic_file(tmp_path / "demo.hdf5")
    out = write_dataset(tmp_path / "out", n=2)
    before = snapshot(out)
    cases = [
        (MAP.replace("streams:", "stream:"), "stream: unknown field"),  # and "streams: field required"
        (MAP.replace("key: obs/ft", "kye: obs/ft"), "streams.wrench.kye: unknown field (got 'obs/ft'); allowed: key,"),
        (MAP.replace("rate: 20\n", ""), "exactly one of 'rate'"),
        (MAP.replace("obs/ft", "obs/force"), "no array obs/force"),
        (MAP.replace("data/*", "nothing/*"), "no group matches"),
        (MAP.replace("labels: {attribute: label, onset_attribute: onset}", "labels: {attribute: mood}"), "no label"),
        ("streams: [", "not valid YAML"),
    ]
    for text, phrase in cases:
        (tmp_path / "map.yaml").write_text(text)
        refused(
            fw,
            "data",
            "import",
            "hdf5",
            h5,
            "--map",
            tmp_path / "map.yaml",
            "--out",
            out,
            phrase=phrase,
            mistakes=2 if "unknown field" in phrase else 1,
        )  # the misspelt key, and the one then missing
    (tmp_path / "map.yaml").write_text(MAP)
    (tmp_path / "bad.h5").write_bytes(b"\x89HDF\r\n\x1a\n garbage")
    refused(
        fw,
        "data",
        "import",
        "hdf5",
        tmp_path / "bad.h5",
        "--map",
        tmp_path / "map.yaml",
        "--out",
        out,
        phrase="not a readable HDF5 file",
    )
    assert snapshot(out) == before


# ---- looking at episodes of any data set plugin -------------------------------------------------


def test_show_and_info_work_on_dataset_plugins(fw, tmp_path):
    code, out, err = fw("data", "info", "uci-robot-failures", "--param", f"root={UCI}", "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["episodes"] == 88 and info["classes"]["normal"] == 21 and "wrench" in info["modalities"]
    code, out, err = fw("data", "show", ROOT / "studies" / "uci_base.yaml", "lp1-003", "--out", tmp_path / "uci.png")
    assert code == 0, err
    from PIL import Image

    with Image.open(tmp_path / "uci.png") as img:
        assert img.size[0] > 800 and img.size[1] > 250
    refused(
        fw, "data", "show", "uci-robot-failures", "lp1-999", "--param", f"root={UCI}", phrase="no episode 'lp1-999'"
    )
    refused(fw, "data", "info", "uci-robot-failures", "--param", "problems=[lp9]", phrase="unknown problem")
    refused(fw, "data", "info", "no-such-source", phrase="neither a data set folder")


def test_show_rerun_writes_a_recording(fw, tmp_path):
    pytest.importorskip("rerun")  # in the test extra; optional for users (`.[rerun]`, a 186 MB wheel)
    src = robot_set(tmp_path / "ds", n=1)
    code, out, err = fw("data", "show", src, "run0", "--rerun", "--out", tmp_path / "run0.rrd")
    assert code == 0, err
    assert (tmp_path / "run0.rrd").stat().st_size > 1000
    from rerun.chunk import RrdReader

    paths = {str(chunk.entity_path) for chunk in RrdReader(tmp_path / "run0.rrd").stream()}
    assert {"/frames", "/gripper/width", "/wrench/Fx", "/audio/rms", "/symbols"} <= paths, paths


def test_exporter_and_importers_conform():
    registry = load_registry()
    assert_conforms(registry, "exporter", "lerobot")
    for name in ("lerobot", "hdf5", "files"):
        assert_conforms(registry, "importer", name)


THIRD_PARTY = '''
"""A third party's own format: numeric streams of each episode in one .npz."""
from pathlib import Path
import numpy as np
from fw.framework.contract import hookimpl
from fw.framework.episodes import Episode, Stream

class NpzExporter:
    """Numeric streams, one .npz per episode."""
    def __init__(self, config): pass
    def add_arguments(self, parser): parser.add_argument("--stream", default="gripper")
    def export(self, data, out, args):
        Path(out).mkdir(parents=True)
        for e in data.episodes:
            s = e.streams[args.stream]
            np.savez(Path(out) / f"{e.id}.npz", t=s.times, x=np.asarray(s.data), label=e.label)
        return [f"only the {args.stream} stream"]

class NpzImporter:
    """Episodes from .npz files of t, x, label."""
    safe_class = "safe"
    def __init__(self, config): pass
    def add_arguments(self, parser): parser.add_argument("files", nargs="+", type=Path)
    def episodes(self, args):
        for f in args.files:
            z = np.load(f)
            yield Episode(f.stem, str(z["label"]), {"gripper": Stream("gripper", z["t"], z["x"], columns=["a", "b"])})

@hookimpl
def fw_register(registry):
    registry.add("exporter", "npz", NpzExporter)
    registry.add("importer", "npz", NpzImporter)
'''


def test_a_third_party_adds_a_format_the_same_way(tmp_path):
    from conftest import fw_subprocess, install_fake_distribution

    pkg = tmp_path / "src" / "fw_npz"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(THIRD_PARTY)
    site = install_fake_distribution(tmp_path / "site", "fw-npz", {"npz": "fw_npz"}, pkg)
    env = {"PYTHONPATH": str(site)}
    src = write_dataset(tmp_path / "ds", n=2, frames=False)
    result = fw_subprocess("data", "export", "npz", src, "--out", tmp_path / "npz", env=env)
    assert result.returncode == 0 and "note: only the gripper stream" in result.stderr, result.stderr
    result = fw_subprocess(
        "data", "import", "npz", *sorted((tmp_path / "npz").glob("*.npz")), "--out", tmp_path / "back", env=env
    )
    assert result.returncode == 0, result.stderr
    assert [e.label for e in open_dataset(tmp_path / "back").episodes] == [e.label for e in open_dataset(src).episodes]
    result = fw_subprocess("plugins", "--check", "npz", env=env)
    assert result.returncode == 0 and "0 fail" in result.stdout.splitlines()[-1], result.stdout
