"""`fw data import rosbag`: ROS 1 (.bag) and ROS 2 (folder with .db3 or .mcap) bags, one episode per bag,
read with the pure-Python ``rosbags`` package (no ROS installation).

The map file names the topic of each stream and where labels come from::

    streams:
      frames:  {topic: /camera/color/image_raw}          # sensor_msgs/Image or CompressedImage
      audio:   {topic: /audio/audio, sample_rate: 16000} # audio_common_msgs/AudioData (16-bit PCM bytes)
      gripper: {topic: /joint_states, joints: [finger_left, finger_right], fields: [position, effort]}
      wrench:  {topic: /ft_sensor/wrench}                # geometry_msgs/WrenchStamped
    labels:
      csv: annotations.csv        # columns bag,label,onset (onset: seconds from the bag's start)
      # or  topic: /anomaly       # std_msgs/String: its data is the label, its time the onset
      default: safe               # the label of a bag the annotations do not name (else an error)
    safe_class: safe
    time: header                  # header stamps where a message has one, else the bag's receive time

Every stream keeps its own message timestamps, as seconds from the bag's first mapped message.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np
from pydantic import Field

from fw.framework.episodes import Episode, Stream, kind_of
from fw.framework.errors import DataError
from fw.framework.contract import Config, hookimpl
from fw.framework.importing import episode_id, load_map as load_yaml_map, needs, read_labels, relative

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}
AUDIO_TYPES = {"audio_common_msgs/msg/AudioData", "audio_common_msgs/msg/AudioDataStamped"}
JOINT_TYPES = {"sensor_msgs/msg/JointState"}
WRENCH_TYPES = {"geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"}
LABEL_TYPES = {"std_msgs/msg/String"}
# audio_common's messages are not in the standard type stores; ROS 1 bags carry their definitions, ROS 2 bags may not
AUDIO_MSGDEFS = {
    "audio_common_msgs/msg/AudioData": "uint8[] data\n",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
}


class _Strict(Config):
    pass


class TopicMap(_Strict):
    topic: str
    modality: str | None = None
    sample_rate: int | None = Field(None, gt=0, description="audio: samples per second")
    channels: int = Field(1, ge=1)
    joints: list[str] | None = Field(None, description="JointState: the joints to keep (default all)")
    fields: list[Literal["position", "velocity", "effort"]] = Field(default_factory=lambda: ["position", "effort"])


class LabelMap(_Strict):
    csv: str | None = None
    topic: str | None = None
    default: str | None = None


class BagMap(_Strict):
    streams: dict[str, TopicMap] = Field(min_length=1)
    labels: LabelMap = Field(default_factory=LabelMap)
    safe_class: str = "safe"
    time: Literal["header", "receive"] = "header"
    types: dict[str, str] = Field(default_factory=dict, description="extra message definitions: type name -> msg text")


def load_map(path: Path) -> BagMap:
    return load_yaml_map(path, BagMap)


def _typestore(extra: dict[str, str]):
    typesys = needs("rosbags.typesys", "a ROS bag")
    Stores, get_types_from_msg, get_typestore = typesys.Stores, typesys.get_types_from_msg, typesys.get_typestore
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in {**AUDIO_MSGDEFS, **extra}.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _stamp(msg: Any, receive_ns: int, use_header: bool) -> int:
    header = getattr(msg, "header", None)
    if use_header and header is not None:
        ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
        if ns > 0:
            return ns
    return int(receive_ns)


def decode_image(msg: Any, msgtype: str) -> np.ndarray:
    if msgtype.endswith("CompressedImage"):
        from PIL import Image

        with Image.open(io.BytesIO(bytes(msg.data))) as img:
            return np.asarray(img.convert("RGB"))
    enc = msg.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}.get(enc)
    if channels is None:
        raise ValueError(f"image encoding '{msg.encoding}' is not supported (rgb8, bgr8, rgba8, bgra8, mono8)")
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size != msg.step * msg.height:
        raise ValueError(f"{data.size} bytes for a {msg.width}x{msg.height} image with step {msg.step}")
    img = data.reshape(msg.height, msg.step)[:, : msg.width * channels].reshape(msg.height, msg.width, channels)
    if enc.startswith("bgr"):
        img = img[..., [2, 1, 0]]
    elif channels == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


class RosbagImporter:
    """ROS 1 and ROS 2 bags (rosbags): frames, audio, gripper joints and wrench per topic, one episode per bag."""

    def __init__(self, config=None):
        self.config = config
        self.safe_class = "safe"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("bags", nargs="+", type=Path, help="ROS 1 .bag files or ROS 2 bag folders")
        parser.add_argument("--map", required=True, type=Path, help="YAML map of topics to streams and of labels")

    def episodes(self, args: argparse.Namespace) -> Iterator[Episode]:
        bag_map = load_map(args.map)
        self.safe_class = bag_map.safe_class
        annotations = self._annotations(bag_map, args.map.parent, args.bags)
        store = _typestore(bag_map.types)
        return (self._episode(bag, bag_map, store, annotations) for bag in args.bags)

    def _annotations(self, bag_map: BagMap, base: Path, bags: list[Path]) -> dict[str, tuple[str, float | None]]:
        if not bag_map.labels.csv:
            return {}
        path = Path(bag_map.labels.csv)
        path = path if path.is_absolute() else base / path
        names = {b.name: b for b in bags} | {b.stem: b for b in bags}
        out: dict[str, tuple[str, float | None]] = {}
        for row in read_labels(path, ("bag", "episode")):
            if row.key not in names:
                raise DataError(
                    f"{path.name} line {row.line}: an annotation for '{row.key}', which is not among the "
                    f"bags given ({', '.join(sorted(b.name for b in bags))})"
                )
            out[names[row.key].name] = (row.label, row.onset)
        return out

    def _episode(self, bag: Path, bag_map: BagMap, store: Any, annotations: dict) -> Episode:
        AnyReader = needs("rosbags.highlevel", "a ROS bag").AnyReader
        if not bag.exists():
            raise DataError(f"{bag}: no such bag")
        try:
            reader = AnyReader([bag], default_typestore=store)
            reader.open()
        except Exception as exc:
            raise DataError(f"{bag}: cannot open the bag: {exc}") from None
        try:
            return self._read(bag, reader, bag_map, annotations)
        finally:
            reader.close()

    def _read(self, bag: Path, reader: Any, bag_map: BagMap, annotations: dict) -> Episode:
        topics = {c.topic: c for c in reader.connections}
        use_header = bag_map.time == "header"
        wanted: dict[str, tuple[str, TopicMap, set[str]]] = {}
        for key, spec in bag_map.streams.items():
            modality = spec.modality or key
            kind = kind_of(modality)  # frames.left: a second camera
            allowed = (
                IMAGE_TYPES
                if kind == "frames"
                else AUDIO_TYPES
                if kind == "audio"
                else JOINT_TYPES
                if kind == "gripper"
                else WRENCH_TYPES
                if kind == "wrench"
                else IMAGE_TYPES | JOINT_TYPES | WRENCH_TYPES
            )
            conn = topics.get(spec.topic)
            if conn is None:
                raise DataError(
                    f"{bag.name}: no topic {spec.topic} (for '{key}'); the bag has: "
                    + ", ".join(f"{t} [{c.msgtype}]" for t, c in sorted(topics.items()))
                )
            if conn.msgtype not in allowed:
                raise DataError(
                    f"{bag.name}: topic {spec.topic} is {conn.msgtype}, but '{key}' needs one of "
                    + ", ".join(sorted(allowed))
                )
            if kind == "audio" and not spec.sample_rate:
                raise DataError(f"map: streams.{key}.sample_rate is required for audio (AudioData has no rate)")
            wanted[spec.topic] = (modality, spec, allowed)
        collected: dict[str, list[tuple[int, Any]]] = {t: [] for t in wanted}
        label_msgs: list[tuple[int, str]] = []
        label_topic = bag_map.labels.topic
        if label_topic and label_topic not in topics:
            raise DataError(f"{bag.name}: no label topic {label_topic}; the bag has: {', '.join(sorted(topics))}")
        conns = [topics[t] for t in wanted] + ([topics[label_topic]] if label_topic else [])
        for index, (conn, receive_ns, raw) in enumerate(reader.messages(connections=conns)):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise DataError(f"{bag.name}: message {index} on {conn.topic} cannot be decoded: {exc}") from None
            if conn.topic == label_topic:
                label_msgs.append((_stamp(msg, receive_ns, use_header), str(msg.data)))
            else:
                collected[conn.topic].append((_stamp(msg, receive_ns, use_header), msg))
        empty = [t for t, msgs in collected.items() if not msgs]
        if empty:
            raise DataError(f"{bag.name}: no messages on {', '.join(empty)}")
        t0 = min(min(ns for ns, _ in msgs) for msgs in collected.values())
        streams: dict[str, Stream] = {}
        for topic, msgs in collected.items():
            modality, spec, _ = wanted[topic]
            msgs.sort(key=lambda m: m[0])
            streams[modality] = self._stream(bag, modality, spec, topics[topic].msgtype, msgs, t0)
        label, onset = self._label(bag, bag_map, annotations, label_msgs, t0)
        meta = {
            "bag": bag.name,
            "start_ns": int(t0),
            "topics": {m: s.topic for m, s in ((w[0], w[1]) for w in wanted.values())},
        }
        return Episode(episode_id(bag.stem if bag.suffix else bag.name), label, streams, onset=onset, meta=meta)

    def _stream(
        self, bag: Path, modality: str, spec: TopicMap, msgtype: str, msgs: list[tuple[int, Any]], t0: int
    ) -> Stream:
        times = relative([ns for ns, _ in msgs], t0)
        if msgtype in IMAGE_TYPES:
            frames = []
            for i, (_, msg) in enumerate(msgs):
                try:
                    frames.append(decode_image(msg, msgtype))
                except Exception as exc:
                    raise DataError(f"{bag.name}: image {i} on {spec.topic} cannot be decoded: {exc}") from None
            return Stream(modality, times, frames)
        if msgtype in AUDIO_TYPES:
            chunks = [np.frombuffer(bytes(m.audio.data if hasattr(m, "audio") else m.data), "<i2") for _, m in msgs]
            pcm = np.concatenate(chunks).astype(np.float32) / 32767.0
            pcm = pcm.reshape(-1, spec.channels).mean(axis=1)
            return Stream.audio(pcm, spec.sample_rate, start=float(times[0]), modality=modality)
        if msgtype in JOINT_TYPES:
            names = list(msgs[0][1].name)
            joints = spec.joints or names
            missing = [j for j in joints if j not in names]
            if missing:
                raise DataError(
                    f"{bag.name}: {spec.topic} has no joint {', '.join(missing)}; it has {', '.join(names)}"
                )
            rows = []
            for _, m in msgs:
                index = {n: i for i, n in enumerate(m.name)}
                rows.append(
                    [
                        float(getattr(m, f)[index[j]]) if len(getattr(m, f)) else np.nan
                        for j in joints
                        for f in spec.fields
                    ]
                )
            return Stream(modality, times, np.array(rows), columns=[f"{j}.{f}" for j in joints for f in spec.fields])
        rows = []
        for _, m in msgs:
            w = m.wrench if hasattr(m, "wrench") else m
            rows.append([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])
        return Stream(modality, times, np.array(rows), columns=["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"])

    def _label(
        self, bag: Path, bag_map: BagMap, annotations: dict, label_msgs: list[tuple[int, str]], t0: int
    ) -> tuple[str, float | None]:
        if bag.name in annotations:
            return annotations[bag.name]
        if label_msgs:
            ns, label = min(label_msgs)
            return label, float(relative([ns], t0)[0])
        if bag_map.labels.default is not None:
            return bag_map.labels.default, None
        source = (
            f"annotations {bag_map.labels.csv}"
            if bag_map.labels.csv
            else f"label topic {bag_map.labels.topic}"
            if bag_map.labels.topic
            else "the map (labels: csv, topic or default)"
        )
        raise DataError(f"{bag.name}: no label in {source}; add one or set labels.default")


class RosbagSourceConfig(_Strict):
    path: str = Field(description="a ROS 1 .bag file or a ROS 2 bag folder")
    map: str = Field(description="the importer's YAML map of topics to streams (labels optional here)")
    audio_chunk_s: float = Field(0.05, gt=0, le=1.0, description="audio arrives in chunks of this length (s)")


class _Unlabelled(RosbagImporter):
    def _label(
        self, bag: Path, bag_map: BagMap, annotations: dict, label_msgs: list[tuple[int, str]], t0: int
    ) -> tuple[str, float | None]:
        try:
            return super()._label(bag, bag_map, annotations, label_msgs, t0)
        except DataError:  # a bag to watch need not say what happened in it
            return None, None  # type: ignore[return-value]  # unlabelled: a live episode's label is None


class RosbagSource:
    """A bag's mapped topics as sensor messages in time order, decoded by the rosbag importer's code."""

    def __init__(self, config: RosbagSourceConfig):
        self.config = config

    @classmethod
    def example_params(cls) -> None:
        return None  # it replays the user's bag

    def open(self, hints: dict[str, Any]) -> Any:
        from fw.framework.messages import LiveEpisode, episode_messages

        map_path, bag = Path(self.config.map).expanduser(), Path(self.config.path).expanduser()
        bag_map = load_map(map_path)
        reader = _Unlabelled()
        episode = reader._episode(
            bag, bag_map, _typestore(bag_map.types), reader._annotations(bag_map, map_path.parent, [bag])
        )
        wanted = hints.get("modalities")
        missing = [m for m in wanted or [] if m not in episode.streams]
        if missing:
            raise DataError(
                f"{bag.name}: the map gives no {', '.join(missing)} stream, which the model reads "
                f"(it maps {', '.join(episode.streams)})"
            )
        return LiveEpisode(
            episode.id,
            episode_messages(episode, wanted, self.config.audio_chunk_s),
            label=episode.label,
            onset=episode.onset,
            meta={"source": "rosbag", "bag": bag.name},
        )


@hookimpl
def fw_register(registry):
    registry.add("importer", "rosbag", RosbagImporter)
    registry.add("source", "rosbag", RosbagSource, config=RosbagSourceConfig)
