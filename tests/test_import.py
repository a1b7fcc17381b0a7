"""Importers (ROS 1 and ROS 2 bags, video/GIF/WAV/CSV files) and `fw predict` on new episodes."""

from __future__ import annotations

import re
import json
import wave
from pathlib import Path

import numpy as np
import pytest
import yaml

from fw.framework.errors import EXIT_ERROR
from conftest import SHARED_DATA, write_dataset
from fw.framework.dataformat import open_dataset, read_episode
from fw.plugins.datasets.rosbag import AUDIO_MSGDEFS

GIF = SHARED_DATA / "fino-net-clips" / "put_in_s.gif"
T0 = 1_700_000_000_000_000_000  # ns: a bag recorded in 2023


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in AUDIO_MSGDEFS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def recording(rng):
    """What the robot recorded: (ns, value) per stream, on four asynchronous clocks."""
    frames = [
        (T0 + 100_000_000 * i + int(rng.integers(0, 5_000_000)), rng.integers(0, 255, (6, 8, 3), dtype=np.uint8))
        for i in range(5)
    ]
    audio = [(T0 + 50_000_000 + 64_000_000 * i, rng.integers(-3000, 3000, 1024, dtype=np.int16)) for i in range(6)]
    joints = [(T0 + 20_000_000 * i + 3_000_000, rng.normal(size=(2, 2))) for i in range(20)]
    wrench = [(T0 + 10_000_000 * i + 1_000_000, rng.normal(size=6)) for i in range(40)]
    return {"frames": frames, "audio": audio, "gripper": joints, "wrench": wrench}


def messages(store, rec):
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(ns):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="base")

    out = {
        "/camera/image_raw": (
            "sensor_msgs/msg/Image",
            [
                (
                    ns,
                    T["sensor_msgs/msg/Image"](
                        header=header(ns),
                        height=6,
                        width=8,
                        encoding="rgb8",
                        is_bigendian=0,
                        step=24,
                        data=img.reshape(-1),
                    ),
                )
                for ns, img in rec["frames"]
            ],
        )
    }
    out["/audio/audio"] = (
        "audio_common_msgs/msg/AudioData",
        [
            (ns, T["audio_common_msgs/msg/AudioData"](data=np.frombuffer(pcm.astype("<i2").tobytes(), np.uint8)))
            for ns, pcm in rec["audio"]
        ],
    )
    out["/joint_states"] = (
        "sensor_msgs/msg/JointState",
        [
            (
                ns,
                T["sensor_msgs/msg/JointState"](
                    header=header(ns), name=["finger_l", "finger_r"], position=v[0], velocity=np.zeros(2), effort=v[1]
                ),
            )
            for ns, v in rec["gripper"]
        ],
    )
    V3, W = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Wrench"]
    out["/ft"] = (
        "geometry_msgs/msg/WrenchStamped",
        [
            (
                ns,
                T["geometry_msgs/msg/WrenchStamped"](
                    header=header(ns), wrench=W(force=V3(x=v[0], y=v[1], z=v[2]), torque=V3(x=v[3], y=v[4], z=v[5]))
                ),
            )
            for ns, v in rec["wrench"]
        ],
    )
    out["/anomaly"] = ("std_msgs/msg/String", [(T0 + 300_000_000, T["std_msgs/msg/String"](data="DIS"))])
    return out


def write_bag(path: Path, ros: int, rec) -> Path:
    store = typestore()
    msgs = messages(store, rec)
    if ros == 1:
        from rosbags.rosbag1 import Writer

        with Writer(path) as w:
            for topic, (msgtype, items) in msgs.items():
                conn = w.add_connection(topic, msgtype, typestore=store)
                for ns, msg in items:
                    w.write(conn, ns, store.serialize_ros1(msg, msgtype))
    else:
        from rosbags.rosbag2 import Writer

        with Writer(path, version=9) as w:
            for topic, (msgtype, items) in msgs.items():
                conn = w.add_connection(topic, msgtype, typestore=store)
                for ns, msg in items:
                    w.write(conn, ns, store.serialize_cdr(msg, msgtype))
    return path


MAP = {
    "streams": {
        "frames": {"topic": "/camera/image_raw"},
        "audio": {"topic": "/audio/audio", "sample_rate": 16000},
        "gripper": {"topic": "/joint_states", "fields": ["position", "effort"]},
        "wrench": {"topic": "/ft"},
    },
    "labels": {"topic": "/anomaly"},
    "safe_class": "safe",
}


def write_map(tmp_path, **changes) -> Path:
    doc = json.loads(json.dumps(MAP))
    for key, value in changes.items():
        doc[key] = value
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("ros", [1, 2], ids=["ros1-bag", "ros2-bag"])
def test_rosbag_streams_round_trip_exactly(fw, tmp_path, ros):
    rec = recording(np.random.default_rng(ros))
    bag = write_bag(tmp_path / ("run01.bag" if ros == 1 else "run01"), ros, rec)
    code, out, err = fw("data", "import", "rosbag", bag, "--out", tmp_path / "ds", "--map", write_map(tmp_path))
    assert code == 0, err
    code, _, err = fw("data", "check", tmp_path / "ds")
    assert code == 0, err
    ep = read_episode(tmp_path / "ds" / "episodes" / "run01", lazy=False)
    t0 = min(ns for items in rec.values() for ns, _ in items)
    assert ep.label == "DIS" and ep.onset == pytest.approx((T0 + 300_000_000 - t0) / 1e9)
    frames = ep.streams["frames"]
    np.testing.assert_array_equal(frames.times, [(ns - t0) / 1e9 for ns, _ in rec["frames"]])
    for got, (_, want) in zip(frames.data, rec["frames"]):
        np.testing.assert_array_equal(got, want)
    audio = ep.streams["audio"]
    assert audio.rate == 16000 and audio.times[0] == pytest.approx((rec["audio"][0][0] - t0) / 1e9)
    pcm = np.concatenate([p for _, p in rec["audio"]])
    np.testing.assert_array_equal(np.round(audio.data * 32767).astype(np.int16), pcm)
    grip = ep.streams["gripper"]
    assert grip.columns == ["finger_l.position", "finger_l.effort", "finger_r.position", "finger_r.effort"]
    np.testing.assert_array_equal(grip.times, [(ns - t0) / 1e9 for ns, _ in rec["gripper"]])
    np.testing.assert_array_equal(grip.data, [[v[0, 0], v[1, 0], v[0, 1], v[1, 1]] for _, v in rec["gripper"]])
    wrench = ep.streams["wrench"]
    np.testing.assert_array_equal(wrench.data, [v for _, v in rec["wrench"]])
    np.testing.assert_array_equal(wrench.times, [(ns - t0) / 1e9 for ns, _ in rec["wrench"]])


def test_a_second_sensor_of_a_kind_imports_as_that_kind(fw, tmp_path):
    """KIND.QUALIFIER names a second camera or microphone: its topic types, storage and reading are its kind's."""
    rec = recording(np.random.default_rng(0))
    bag = write_bag(tmp_path / "run01.bag", 1, rec)
    streams = {
        "frames.left": {"topic": "/camera/image_raw"},
        "audio.mic2": {"topic": "/audio/audio", "sample_rate": 16000},
    }
    code, out, err = fw(
        "data", "import", "rosbag", bag, "--out", tmp_path / "ds", "--map", write_map(tmp_path, streams=streams)
    )
    assert code == 0, err
    ep = read_episode(tmp_path / "ds" / "episodes" / "run01", lazy=False)
    assert set(ep.streams) == {"frames.left", "audio.mic2"}
    assert ep.streams["audio.mic2"].modality == "audio.mic2" and ep.streams["audio.mic2"].rate == 16000
    for got, (_, want) in zip(ep.streams["frames.left"].data, rec["frames"]):
        np.testing.assert_array_equal(got, want)
    code, out, err = fw(
        "data",
        "import",
        "rosbag",
        bag,
        "--out",
        tmp_path / "ds2",
        "--map",
        write_map(tmp_path, streams={"frames.left": {"topic": "/ft"}}),
    )
    assert code != 0 and "'frames.left' needs one of" in err and "Traceback" not in err


def test_labels_from_an_annotations_csv(fw, tmp_path):
    rec = recording(np.random.default_rng(0))
    bags = [write_bag(tmp_path / f"run{i}.bag", 1, rec) for i in (1, 2)]
    (tmp_path / "ann.csv").write_text("bag,label,onset\nrun1.bag,safe,\nrun2,LOC,0.25\n")
    code, _, err = fw(
        "data",
        "import",
        "rosbag",
        *bags,
        "--out",
        tmp_path / "ds",
        "--map",
        write_map(tmp_path, labels={"csv": "ann.csv"}),
    )
    assert code == 0, err
    data = open_dataset(tmp_path / "ds")
    assert {e.id: (e.label, e.onset) for e in data.episodes} == {"run1": ("safe", None), "run2": ("LOC", 0.25)}
    assert data.safe_class == "safe" and sorted(data.classes) == ["LOC", "safe"]


@pytest.mark.parametrize(
    "case, expected",
    [
        ("missing-topic", "no topic /nope (for 'frames'); the bag has: "),
        ("wrong-type", "topic /ft is geometry_msgs/msg/WrenchStamped, but 'frames' needs one of"),
        ("unknown-annotation", "an annotation for 'run9', which is not among the bags given"),
        ("onset-not-a-number", "ann.csv line 2: onset 'soon' is not a number of seconds"),
        ("undecodable-image", "image 0 on /camera/image_raw cannot be decoded"),
    ],
)
def test_import_errors_are_named_and_leave_nothing_behind(fw, tmp_path, case, expected):
    rec = recording(np.random.default_rng(0))
    if case == "undecodable-image":
        rec["frames"] = [(ns, img[:, :4]) for ns, img in rec["frames"]]  # data shorter than height * step
        msgs_bag = tmp_path / "run1.bag"
        store = typestore()
        from rosbags.rosbag1 import Writer

        msgs = messages(store, recording(np.random.default_rng(0)))
        T = store.types
        with Writer(msgs_bag) as w:
            for topic, (msgtype, items) in msgs.items():
                conn = w.add_connection(topic, msgtype, typestore=store)
                for ns, msg in items:
                    if msgtype.endswith("Image"):
                        msg = T["sensor_msgs/msg/Image"](
                            header=msg.header,
                            height=6,
                            width=8,
                            encoding="rgb8",
                            is_bigendian=0,
                            step=24,
                            data=msg.data[:10],
                        )
                    w.write(conn, ns, store.serialize_ros1(msg, msgtype))
        bags = [msgs_bag]
    else:
        bags = [write_bag(tmp_path / "run1.bag", 1, rec)]
    good = write_bag(tmp_path / "run0.bag", 1, recording(np.random.default_rng(5)))
    changes = {}
    if case == "missing-topic":
        changes["streams"] = {**MAP["streams"], "frames": {"topic": "/nope"}}
    if case == "wrong-type":
        changes["streams"] = {**MAP["streams"], "frames": {"topic": "/ft"}}
    if case == "unknown-annotation":
        (tmp_path / "ann.csv").write_text("bag,label,onset\nrun9,LOC,1.0\n")
        changes["labels"] = {"csv": "ann.csv"}
    if (
        case == "onset-not-a-number"
    ):  # the rosbag importer's own copy of the CSV reading let this through as a traceback
        (tmp_path / "ann.csv").write_text("bag,label,onset\nrun1,LOC,soon\n")
        changes["labels"] = {"csv": "ann.csv"}
    code, _, err = fw(
        "data", "import", "rosbag", good, *bags, "--out", tmp_path / "ds", "--map", write_map(tmp_path, **changes)
    )
    assert code == EXIT_ERROR and "Traceback" not in err
    assert expected in " ".join(err.split())
    assert not (tmp_path / "ds").exists()  # the good bag's episode was removed again


def test_the_real_gif_imports_as_an_episode(fw, tmp_path):
    code, out, err = fw("data", "import", "files", "--out", tmp_path / "ds", GIF, "--label", "safe")
    assert code == 0, err
    ep = read_episode(tmp_path / "ds" / "episodes" / "put_in_s", lazy=False)
    frames = ep.streams["frames"]
    assert len(frames) == 39 and frames.data[0].shape == (224, 224, 3)
    np.testing.assert_allclose(np.diff(frames.times), 0.1)
    assert fw("data", "check", tmp_path / "ds")[0] == 0


def test_files_video_wav_and_csv_with_a_labels_csv(fw, tmp_path):
    import av

    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        with av.open(str(tmp_path / f"{name}.mp4"), "w") as out:
            stream = out.add_stream("mpeg4", rate=10)
            stream.width, stream.height, stream.pix_fmt = 32, 32, "yuv420p"
            for _ in range(8):
                frame = av.VideoFrame.from_ndarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8), format="rgb24")
                out.mux(stream.encode(frame))
            out.mux(stream.encode())
        with wave.open(str(tmp_path / f"{name}.wav"), "wb") as w:
            w.setnchannels(1), w.setsampwidth(2), w.setframerate(16000)
            w.writeframes(rng.integers(-1000, 1000, 8000, dtype=np.int16).tobytes())
        (tmp_path / f"{name}_gripper.csv").write_text("time,opening,force\n0.0,0.08,0\n0.5,0.04,20\n1.0,0.04,21\n")
    (tmp_path / "labels.csv").write_text(
        "id,label,onset,frames,audio,gripper\na,safe,,a.mp4,a.wav,a_gripper.csv\nb,DIS,0.4,b.mp4,b.wav,b_gripper.csv\n"
    )
    code, _, err = fw("data", "import", "files", "--out", tmp_path / "ds", "--labels", tmp_path / "labels.csv")
    assert code == 0, err
    data = open_dataset(tmp_path / "ds")
    assert not data.problems
    b = [e for e in data.episodes if e.id == "b"][0]
    assert b.label == "DIS" and b.onset == 0.4
    assert len(b.streams["frames"]) == 8 and np.allclose(np.diff(b.streams["frames"].times), 0.1)
    assert b.streams["audio"].rate == 16000 and len(b.streams["audio"]) == 8000
    assert b.streams["gripper"].columns == ["opening", "force"]


def test_a_labels_csv_naming_a_missing_file_imports_nothing(fw, tmp_path):
    (tmp_path / "ok.csv").write_text("t,x\n0,1\n1,2\n")
    (tmp_path / "labels.csv").write_text("id,label,wrench\none,safe,ok.csv\ntwo,LOC,gone.csv\n")
    code, _, err = fw("data", "import", "files", "--out", tmp_path / "ds", "--labels", tmp_path / "labels.csv")
    assert code == EXIT_ERROR and "labels.csv line 3" in err and "gone.csv: no such file" in err
    assert not (tmp_path / "ds").exists()


def test_a_bad_gif_is_named(fw, tmp_path):
    (tmp_path / "broken.gif").write_bytes(b"GIF89a not really")
    code, _, err = fw("data", "import", "files", "--out", tmp_path / "ds", tmp_path / "broken.gif")
    assert code == EXIT_ERROR and "broken.gif: cannot decode the GIF" in err


def frames_study(tmp_path, data: Path) -> Path:
    path = tmp_path / "frames.yaml"
    path.write_text(f"""
name: frames-steps
data: {{source: episodes, params: {{path: {data}}}}}
streams:
  camera: {{modality: frames, encoders: [{{frame-pixels: {{size: 8}}}}, standardize]}}
head: {{lstm: {{hidden: 16, layers: 1}}}}
decision: majority-vote
train: {{epochs: 3, progress: false, val_fraction: 0}}
protocol: {{seeds: 1, test_size: 0.34, groups: "off"}}
""")
    return path


def test_fw_predict_labels_the_real_clip_with_a_saved_model(fw, tmp_path):
    from fw.framework.runner import run
    from fw.framework.studyfile import load_study

    train = write_dataset(tmp_path / "train", n=9)
    result = run(load_study(frames_study(tmp_path, train)), console=None)
    assert fw("data", "import", "files", "--out", tmp_path / "new", GIF)[0] == 0
    # by run id (the best split's model, from MLflow) ...
    code, out, err = fw("predict", result.run_id, tmp_path / "new" / "episodes" / "put_in_s")
    assert code == 0, err
    flat = " ".join(out.split())
    assert flat.startswith("put_in_s: ") and "steps: 0.00-" in flat
    # the clip's frames are not the training set's 16 x 16: the prediction says so, and what to do
    assert "note: stream 'frames': its frames are" in flat and "the model was trained on 16 x 16 px frames" in flat
    assert "train on recordings of this camera" in flat
    # ... and as JSON, from the model folder itself, over a whole data set
    model = Path(result.artifact_uri.removeprefix("file://")).parent.parent
    folders = list(model.glob("*/artifacts/model"))
    code, out, err = fw("predict", folders[0], tmp_path / "new", "--json")
    assert code == 0, err
    (row,) = json.loads(out)
    assert row["class"] in ("safe", "LOC", "DIS") and set(row["probabilities"]) == {"safe", "LOC", "DIS"}
    assert sum(s["steps"] for s in row["steps"]) == 39 and pytest.approx(sum(row["probabilities"].values())) == 1


def test_predict_refuses_episodes_without_the_models_stream(fw, tmp_path):
    from fw.framework.runner import run
    from fw.framework.studyfile import load_study

    result = run(load_study(frames_study(tmp_path, write_dataset(tmp_path / "train", n=9))), console=None)
    (tmp_path / "w.csv").write_text("t,x\n0,1\n1,2\n")
    assert fw("data", "import", "files", "--out", tmp_path / "new", tmp_path / "w.csv")[0] == 0
    code, _, err = fw("predict", result.run_id, tmp_path / "new")
    assert code == EXIT_ERROR and "reads the frames stream(s), which some episodes lack" in err


def test_saved_models_load_without_pickles(tmp_path):
    import torch
    from fw.framework.runner import run
    from fw.framework.studyfile import load_study

    result = run(load_study(frames_study(tmp_path, write_dataset(tmp_path / "train", n=9))), console=None)
    model = next(Path(result.artifact_uri.removeprefix("file://")).parent.parent.glob("*/artifacts/model"))
    torch.load(model / "model.pt", weights_only=True)
    np.load(model / "encoders.npz", allow_pickle=False)
    json.loads((model / "pipeline.json").read_text())


@pytest.mark.parametrize(
    "text, says",
    [
        ("episode,onset\na,1\n", "needs a header line with a 'label' column"),
        ("episode,label,onset\na,LOC,-1\n", "x.csv line 2: onset '-1' must be a finite number of seconds >= 0"),
        ("episode,label,onset\na,LOC,inf\n", "x.csv line 2: onset 'inf' must be a finite number"),
        ("episode,label,onset\na,,1\n", "x.csv line 2: no label"),
    ],
)
def test_the_one_labels_csv_reader_refuses_in_one_line(tmp_path, text, says):
    from fw.framework.errors import DataError
    from fw.framework.importing import read_labels

    (tmp_path / "x.csv").write_text(text)
    with pytest.raises(DataError, match=re.escape(says)):
        read_labels(tmp_path / "x.csv", ("episode",))
    with pytest.raises(DataError, match="no such file"):
        read_labels(tmp_path / "gone.csv", ("episode",))


def test_the_labels_csv_reader_strips_cells_skips_blank_rows_and_takes_the_first_key_given(tmp_path):
    from fw.framework.importing import read_labels

    (tmp_path / "x.csv").write_text("bag , episode,label,onset\n,run2 , LOC ,0.5\n,,,\nrun1,,safe,\n")
    rows = read_labels(tmp_path / "x.csv", ("bag", "episode"))
    assert [(r.line, r.key, r.label, r.onset) for r in rows] == [(2, "run2", "LOC", 0.5), (4, "run1", "safe", None)]


def test_an_importer_whose_package_is_not_installed_says_how_to_add_it(monkeypatch):
    import importlib
    from fw.framework.errors import DataError
    from fw.framework.importing import needs

    real = importlib.import_module

    def without_h5py(name, *a, **k):
        if name.split(".")[0] == "h5py":
            raise ModuleNotFoundError("No module named 'h5py'")
        return real(name, *a, **k)

    monkeypatch.setattr(importlib, "import_module", without_h5py)
    with pytest.raises(
        DataError,
        match=re.escape("an HDF5 file needs the package 'h5py', which is not installed: pip install 'fw[import]'"),
    ):
        needs("h5py", "an HDF5 file")
    assert needs("json", "a test").dumps([]) == "[]"
