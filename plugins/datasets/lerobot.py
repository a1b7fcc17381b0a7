"""LeRobot datasets (the v3 layout) in and out: `fw data import lerobot` and `fw data export lerobot`.

The v3 layout, read and written here with pyarrow and PyAV (no ``lerobot`` package needed)::

    meta/info.json                            fps, features (dtype, shape, names), paths, totals
    meta/tasks.parquet                        task strings (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, tasks, where its rows and videos are
    meta/stats.json                           min/max/mean/std per feature
    data/chunk-CCC/file-FFF.parquet           one row per frame: timestamp, frame_index, episode_index, index,
                                              task_index, observation.state, action, ...
    videos/<camera key>/chunk-CCC/file-FFF.mp4  the camera frames; an episode spans [from_timestamp, to_timestamp)

Import: the camera (``--camera``, default the first video feature) becomes the ``frames`` stream, an audio
track in its video file the ``audio`` stream, each ``--extra-camera KEY`` (or ``all``) a further camera stream
``frames.NAME`` (NAME the key's last part: ``observation.images.wrist`` -> ``frames.wrist``; a set fw exported
brings back its cameras by itself), and every numeric feature a table stream: ``observation.state``
-> ``state``, ``observation.X`` -> ``X``, ``action`` -> ``action`` (``--stream KEY=MODALITY`` renames, e.g.
``--stream observation.state=gripper``). The label comes from ``--labels CSV`` (episode_index,label,onset),
``--label-column COL`` (a per-frame column; the first frame that is not the safe class is the onset),
``--label-from-task`` (the task string), ``--label L``; a set fw exported carries its labels and onsets.

Export: all on the camera clock at ``fps`` (the frames' rate): frames -> ``observation.images.camera``
(H.264), a further camera ``frames.NAME`` -> ``observation.images.NAME`` (its frame nearest each tick), audio ->
an AAC track of the camera's video, each numeric stream -> ``observation.<modality>`` (resampled
onto the camera clock), the per-frame class -> ``annotation.label`` (its index into ``info.json``'s
``fw.classes``); every conversion that loses something is told as a note.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import shutil
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from fw.framework.contract import hookimpl
from fw.framework.dataformat import inside
from fw.framework.episodes import Episode, EpisodeSet, Stream, camera_streams, closest, kind_of, storage_of
from fw.framework.errors import DataError
from fw.framework.importing import episode_id, needs, read_labels

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CAMERA_KEY = "observation.images.camera"
LABEL_KEY = "annotation.label"
INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
AUDIO_RATE = 16000


def _pa():
    return needs("pyarrow", "a LeRobot data set"), needs("pyarrow.parquet", "a LeRobot data set")


def _av():
    return needs("av", "a LeRobot data set's videos")


def _read_parquet(path: Path, root: Path):
    _, pq = _pa()
    if not path.is_file():
        raise DataError(f"{root.name}: {path.relative_to(root)} is missing")
    try:
        return pq.read_table(path)
    except Exception as exc:
        raise DataError(
            f"{root.name}: {path.relative_to(root)} is not a readable parquet file ({str(exc).splitlines()[0][:120]})"
        ) from None


# ---- reading ---------------------------------------------------------------------------------


def read_info(root: Path) -> dict[str, Any]:
    if not root.is_dir():
        raise DataError(f"{root}: no such folder")
    path = root / "meta" / "info.json"
    if not path.is_file():
        old = " (it looks like a LeRobot v1 set)" if (root / "meta_data").is_dir() else ""
        raise DataError(f"{root} is not a LeRobot dataset: it has no meta/info.json{old}")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise DataError(f"{path}: has no 'features' mapping; not a LeRobot info.json")
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3"):
        raise DataError(
            f"{root}: LeRobot codebase_version {version}; fw reads the v3 layout. Convert it with "
            "LeRobot's `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30`"
        )
    fps = info.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0:
        raise DataError(f"{path}: 'fps' must be a positive number, got {fps!r}")
    for key, ft in info["features"].items():
        if not isinstance(ft, dict) or "dtype" not in ft or "shape" not in ft:
            raise DataError(f"{path}: feature '{key}' needs a 'dtype' and a 'shape'")
    for name, fields in (
        ("data_path", ("chunk_index", "file_index")),
        ("video_path", ("video_key", "chunk_index", "file_index")),
    ):
        pattern = info.get(name)
        if pattern is None:
            continue
        try:
            probe = str(pattern).format(**{f: "x" if f == "video_key" else 0 for f in fields})
        except (KeyError, IndexError, AttributeError, ValueError):
            probe = None
        if not isinstance(pattern, str) or probe is None or "{" in probe:
            raise DataError(
                f"{path}: '{name}' {str(pattern)[:80]!r} is not a path pattern of "
                f"{', '.join('{' + f + '}' for f in fields)}"
            )
    return info


def _names(ft: dict[str, Any], key: str, width: int) -> list[str]:
    names = ft.get("names")
    if isinstance(names, dict):  # v2-style {"motors": [...]}
        names = next((v for v in names.values() if isinstance(v, list)), None)
    if isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names):
        return list(names)
    return [f"{key.split('.')[-1]}{i}" for i in range(width)]


def _episode_rows(root: Path) -> list[dict[str, Any]]:
    paths = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not paths:
        raise DataError(f"{root.name}: no episodes table (meta/episodes/chunk-*/file-*.parquet)")
    rows: list[dict[str, Any]] = []
    for path in paths:
        rows.extend(_read_parquet(path, root).to_pylist())
    for need in ("episode_index", "length"):
        if rows and need not in rows[0]:
            raise DataError(f"{root.name}: the episodes table has no '{need}' column")
    return sorted(rows, key=lambda r: r["episode_index"])


def _tasks(root: Path) -> dict[int, str]:
    path = root / "meta" / "tasks.parquet"
    if not path.is_file():
        return {}
    table = _read_parquet(path, root).to_pandas()
    if "task_index" not in table.columns:
        raise DataError(f"{root.name}: meta/tasks.parquet has no 'task_index' column")
    names = table["task"] if "task" in table.columns else table.index
    return {int(i): str(t) for t, i in zip(names, table["task_index"])}


def decode_video(
    path: Path, start: float, end: float, fps: float, audio: bool
) -> tuple[list[np.ndarray], np.ndarray, tuple[np.ndarray, int] | None]:
    """RGB frames with presentation time in [start, end) (times relative to start), and the audio track's
    samples over the same span (mono, with its rate) when ``audio`` and the file has one."""
    av = _av()
    half = 0.5 / fps
    frames, times = [], []
    sound = None
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise DataError(f"{path.name}: has no video stream")
            for frame in container.decode(video=0):
                t = float(frame.time) if frame.time is not None else len(times) / fps
                if t < start - half:
                    continue
                if t >= end - half:
                    break
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(t - start)
        if audio:
            with av.open(str(path)) as container:
                if container.streams.audio:
                    stream = container.streams.audio[0]
                    rate = int(stream.rate)
                    chunks, first = [], None
                    for frame in container.decode(audio=0):
                        if frame.time is None:
                            continue
                        x = frame.to_ndarray().astype(np.float32)
                        if x.ndim == 2 and frame.format.is_planar:
                            x = x.mean(axis=0)
                        elif x.ndim == 2:
                            x = x.reshape(-1, len(frame.layout.channels)).mean(axis=1)
                        if first is None:
                            first = float(frame.time)
                        chunks.append(x.reshape(-1))
                    if chunks:
                        x = np.concatenate(chunks)
                        lo = max(0, int(round((start - first) * rate)))
                        hi = max(lo, int(round((end - first) * rate)))
                        sound = (x[lo:hi], rate)
    except DataError:
        raise
    except Exception as exc:
        why = str(exc).split(":")[0] if "Errno" in str(exc) else str(exc).splitlines()[0][:120]
        raise DataError(f"{path}: cannot decode the video ({why}); the file is damaged or cut") from None
    return frames, np.asarray(times, dtype=np.float64), sound


class LeRobotImporter:
    """LeRobot datasets (v3: meta/info.json, parquet tables, mp4 videos): a camera, audio, state, action."""

    def __init__(self, config=None):
        self.config = config
        self.safe_class = "safe"
        self.classes: tuple[str, ...] = ()

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("root", type=Path, help="the LeRobot dataset folder (with meta/info.json)")
        parser.add_argument("--camera", help="the video feature that becomes the frames stream (default: the first)")
        parser.add_argument(
            "--extra-camera",
            action="append",
            default=[],
            metavar="KEY",
            help="a further video feature, imported as the stream frames.NAME (NAME: the key's last "
            "part); repeat it, or give 'all' for every other camera",
        )
        parser.add_argument(
            "--stream",
            action="append",
            default=[],
            metavar="KEY=MODALITY",
            help="a numeric feature as the stream MODALITY, e.g. observation.state=gripper",
        )
        parser.add_argument("--episodes", help="episode indices to import, e.g. 0,3,5-9 (default: all)")
        labels = parser.add_mutually_exclusive_group()
        labels.add_argument("--labels", type=Path, help="CSV with columns episode_index,label,onset")
        labels.add_argument("--label-column", help="a per-frame column whose values are the classes")
        labels.add_argument("--label-from-task", action="store_true", help="the episode's task string is its label")
        labels.add_argument("--label", help="one label for every episode")
        parser.add_argument("--safe-class", help="the class of episodes without anomaly (default: safe)")
        parser.add_argument(
            "--audio-rate",
            type=int,
            default=AUDIO_RATE,
            metavar="HZ",
            help=f"resample audio to this rate (default {AUDIO_RATE}; 0 keeps the file's)",
        )

    def episodes(self, args: argparse.Namespace) -> Iterator[Episode]:
        root = Path(args.root)
        info = read_info(root)
        fwinfo = info.get("fw") if isinstance(info.get("fw"), dict) else {}
        self.safe_class = args.safe_class or fwinfo.get("safe_class") or "safe"
        features = info["features"]
        videos = [k for k, ft in features.items() if ft["dtype"] == "video"]
        images = [k for k, ft in features.items() if ft["dtype"] == "image"]
        if args.camera and args.camera not in videos + images:
            raise DataError(
                f"--camera {args.camera}: not a video feature of {root.name} "
                f"(it has {', '.join(videos + images) or 'none'})"
            )
        camera = args.camera or (videos + images or [None])[0]
        notes = []
        own = _own_cameras(fwinfo, videos + images, root.name, notes)
        extra = _extra_cameras(args.extra_camera, videos + images, camera, own, root.name)
        main = own.get(camera, "frames") if camera and not args.camera else "frames"
        for key in [camera, *extra] if camera else []:
            if features[key]["dtype"] == "video":
                _videos_inside(root, info, key)
        renames = {}
        for item in args.stream:
            key, _, modality = item.partition("=")
            if not modality or key not in features:
                raise DataError(
                    f"--stream {item}: write KEY=MODALITY with KEY one of the numeric features "
                    f"({', '.join(self._numeric(features))})"
                )
            renames[key] = modality
        rows = _episode_rows(root)
        wanted = _selection(args.episodes, [r["episode_index"] for r in rows])
        rows = [r for r in rows if r["episode_index"] in wanted]
        annotations = _annotations(args.labels, {r["episode_index"] for r in rows}) if args.labels else {}
        if args.label_column and args.label_column not in features:
            raise DataError(
                f"--label-column {args.label_column}: {root.name} has no such feature "
                f"(it has {', '.join(k for k in features if k not in videos)})"
            )
        label_column = args.label_column or (
            fwinfo.get("label_feature") if not (args.labels or args.label_from_task or args.label) else None
        )
        declared = fwinfo.get("classes")
        if (
            not (args.labels or args.label_from_task or args.label or args.label_column)
            and isinstance(declared, list)
            and all(isinstance(c, str) for c in declared)
        ):
            self.classes = tuple(declared)  # a set fw exported keeps its classes in their order
        if args.audio_rate < 0 or 0 < args.audio_rate < 1000:
            raise DataError(f"--audio-rate {args.audio_rate}: give at least 1000 Hz, or 0 to keep the file's rate")
        left = [v for v in videos + images if v != camera and v not in extra]
        if left:
            notes.append(
                f"{root.name}: camera {camera} imported as frames; {', '.join(left)} left out (import them "
                "as further cameras with --extra-camera KEY or --extra-camera all)"
            )
        if not (args.labels or label_column or args.label_from_task or args.label or "fw/label" in rows[0]):
            notes.append(
                f"{root.name}: no labels given, every episode is 'unlabeled' (use --label-column, "
                "--label-from-task, --labels CSV or --label)"
            )
        context = dict(
            root=root,
            info=info,
            camera=camera,
            main=main,
            extra=extra,
            renames=renames,
            tasks=_tasks(root),
            label_column=label_column,
            annotations=annotations,
            args=args,
            fwinfo=fwinfo,
            notes=notes,
            tables={},
        )
        return (self._episode(row, context) for row in rows)

    @staticmethod
    def _numeric(features: dict[str, Any]) -> list[str]:
        return [
            k
            for k, ft in features.items()
            if k not in INDEX_KEYS and ft["dtype"] not in ("video", "image", "string") and len(ft["shape"]) == 1
        ]

    def _rows_of(self, c: dict[str, Any], row: dict[str, Any]):
        root, info = c["root"], c["info"]
        chunk, file = row.get("data/chunk_index"), row.get("data/file_index")
        if chunk is None or file is None:
            raise DataError(f"{root.name}: episode {row['episode_index']} has no data/chunk_index, data/file_index")
        rel = str(info.get("data_path") or DATA_PATH).format(chunk_index=chunk, file_index=file)
        if rel not in c["tables"]:
            c["tables"].clear()  # one data file at a time in memory
            path = inside(
                root, rel, f"{root.name}: info.json's data_path for episode {row['episode_index']}", "the dataset"
            )
            c["tables"][rel] = _read_parquet(path, root)
        table = c["tables"][rel]
        if "episode_index" not in table.column_names:
            raise DataError(f"{root.name}: {rel} has no episode_index column")
        pc = needs("pyarrow.compute", "a LeRobot data set")
        part = table.filter(pc.equal(table["episode_index"], row["episode_index"]))
        if "frame_index" in part.column_names:
            part = part.sort_by("frame_index")
        if part.num_rows != row["length"]:
            raise DataError(
                f"{root.name}: episode {row['episode_index']} has {part.num_rows} rows in {rel}, its "
                f"length is {row['length']}"
            )
        return part

    def _episode(self, row: dict[str, Any], c: dict[str, Any]) -> Episode:
        root, info, args = c["root"], c["info"], c["args"]
        index = int(row["episode_index"])
        fps = float(info["fps"])
        part = self._rows_of(c, row)
        if part.num_rows == 0:
            raise DataError(f"{root.name}: episode {index} has no frames")
        times = (
            np.asarray(part["timestamp"].to_numpy(), dtype=np.float64)
            if "timestamp" in part.column_names
            else np.arange(part.num_rows) / fps
        )
        offset = float(row.get("fw/time_offset") or 0.0)
        streams: dict[str, Stream] = {}
        for key in self._numeric(info["features"]):
            if key not in part.column_names or key == c["label_column"]:
                continue
            values = np.asarray(part[key].to_pylist(), dtype=np.float64).reshape(part.num_rows, -1)
            modality = c["renames"].get(key) or (
                "state"
                if key == "observation.state"
                else key.split(".", 1)[1]
                if key.startswith("observation.")
                else key
            )
            modality = episode_id(modality).replace("-", "_").replace(".", "_")
            if modality in streams:
                raise DataError(f"{root.name}: two features become the stream '{modality}'; rename one with --stream")
            if storage_of(modality) != "table":
                raise DataError(f"{root.name}: feature {key} cannot be the '{modality}' stream (not numeric storage)")
            streams[modality] = Stream(
                modality, times + offset, values, columns=_names(info["features"][key], key, values.shape[1])
            )
        camera = c["camera"]
        sound = None
        if camera:
            streams[c["main"]], sound = _camera(root, info, row, part, camera, c["main"], times, offset, audio=True)
        for key, modality in c["extra"].items():
            streams[modality] = _camera(root, info, row, part, key, modality, times, offset, audio=False)[0]
        if sound is not None and len(sound[0]):
            samples, rate = sound
            target = args.audio_rate or rate
            if target != rate:
                import librosa

                samples = librosa.resample(samples, orig_sr=rate, target_sr=target).astype(np.float32)
                if index == int(row["episode_index"]) and f"audio{rate}" not in c:
                    c[f"audio{rate}"] = True
                    c["notes"].append(f"{root.name}: audio resampled from {rate} Hz to {target} Hz")
            streams["audio"] = Stream.audio(np.clip(samples, -1, 1), target, start=offset)
        if not streams:
            raise DataError(f"{root.name}: episode {index} has no camera and no numeric feature to import")
        label, onset = self._label(row, part, times + offset, c)
        tasks = [
            c["tasks"].get(int(t))
            for t in (part["task_index"].to_pylist()[:1] if "task_index" in part.column_names else [])
        ]
        meta = {"lerobot": {"root": str(root), "episode_index": index}}
        if tasks and tasks[0]:
            meta["task"] = tasks[0]
        if c["notes"]:
            meta["import_notes"], c["notes"] = list(c["notes"]), []
        eid = row.get("fw/id") or f"episode_{index:06d}"
        return Episode(episode_id(str(eid)), label, streams, onset=onset, group=row.get("fw/group"), meta=meta)

    def _label(self, row: dict[str, Any], part, times: np.ndarray, c: dict[str, Any]) -> tuple[str, float | None]:
        args, index, safe = c["args"], int(row["episode_index"]), self.safe_class
        if args.labels:
            return c["annotations"][index]
        if args.label:
            return args.label, None
        if args.label_from_task:
            indices = part["task_index"].to_pylist() if "task_index" in part.column_names else []
            task = c["tasks"].get(int(indices[0])) if indices else None
            if not task:
                raise DataError(f"{c['root'].name}: episode {index} has no task string for --label-from-task")
            return task, None
        column = c["label_column"]
        if args.label_column or (column and "fw/label" not in row):  # fw's own export: its exact label and onset
            classes = c["fwinfo"].get("classes") or []
            values = [v[0] if isinstance(v, list) else v for v in part[column].to_pylist()]
            labels = [
                classes[int(v)]
                if classes and isinstance(v, (int, float)) and 0 <= int(v) < len(classes)
                else str(int(v) if isinstance(v, float) and float(v).is_integer() else v)
                for v in values
            ]
            anomalies = [(t, lab) for t, lab in zip(times, labels) if lab != safe]
            if not anomalies:
                return safe, None
            return anomalies[0][1], float(anomalies[0][0])
        if "fw/label" in row and row["fw/label"] is not None:
            onset = row.get("fw/onset")
            return str(row["fw/label"]), None if onset is None or math.isnan(onset) else float(onset)
        return "unlabeled", None


def _own_cameras(fwinfo: dict[str, Any], cameras: list[str], name: str, notes: list[str]) -> dict[str, str]:
    """The stream names a set fw exported gives its cameras (info.json's fw.cameras: video key -> frames.NAME);
    entries that are not that are left out with a note, two keys under one name are refused."""
    from fw.framework.episodes import modality_problem

    given = fwinfo.get("cameras")
    if given is None:
        return {}
    if not isinstance(given, dict):
        notes.append(f"{name}: info.json's fw.cameras is not a mapping of video keys to frames.NAME streams; ignored")
        return {}
    own: dict[str, str] = {}
    for key, modality in given.items():
        if (
            key not in cameras
            or not isinstance(modality, str)
            or not modality.startswith("frames.")
            or modality_problem(modality)
        ):
            notes.append(
                f"{name}: info.json's fw.cameras entry {key}: {modality!r} is not a video feature and a "
                "frames.NAME stream; ignored"
            )
            continue
        if modality in own.values():
            raise DataError(
                f"{name}: info.json's fw.cameras gives {next(k for k, v in own.items() if v == modality)} "
                f"and {key} the one stream {modality}; give each camera its own name there"
            )
        own[key] = modality
    return own


def _extra_cameras(
    asked: list[str], cameras: list[str], camera: str | None, own: dict[str, str], name: str
) -> dict[str, str]:
    """The further cameras to import: video key -> stream name (``frames.NAME``). ``asked`` from --extra-camera
    (keys, and/or 'all'); without it the cameras the set's fw.cameras names (``own``)."""
    if not asked:
        return {k: v for k, v in own.items() if k != camera}
    for key in asked:
        if key == "all":
            continue
        if key not in cameras:
            raise DataError(
                f"--extra-camera {key}: not a video feature of {name} (it has {', '.join(cameras) or 'none'})"
            )
        if key == camera:
            raise DataError(f"--extra-camera {key}: it is the camera imported as frames already; give another one")
    keys = [k for k in cameras if k != camera] if "all" in asked else list(dict.fromkeys(asked))
    out: dict[str, str] = {}
    for key in keys:
        modality = (
            own.get(key)
            or "frames." + (re.sub(r"[^A-Za-z0-9_]+", "_", key.rsplit(".", 1)[-1]).strip("_") or "camera")[:50]
        )
        if modality in out.values():
            raise DataError(
                f"--extra-camera: {key} and {next(k for k, v in out.items() if v == modality)} both "
                f"become the stream {modality}; import one of them"
            )
        out[key] = modality
    return out


def _videos_inside(root: Path, info: dict[str, Any], key: str) -> None:
    """Refuse a video feature whose files the path pattern puts outside the dataset (a key with ``../``): its
    chunk and file indices are whole numbers, so the pattern at 0, 0 tells where every one of its files is."""
    pattern = str(info.get("video_path") or VIDEO_PATH)
    inside(
        root,
        pattern.format(video_key=key, chunk_index=0, file_index=0),
        f"{root.name}: the videos of {key} (a video feature's key and video_path)",
        "the dataset",
    )


def _camera(
    root: Path,
    info: dict[str, Any],
    row: dict[str, Any],
    part,
    key: str,
    modality: str,
    times: np.ndarray,
    offset: float,
    audio: bool,
) -> tuple[Stream, tuple[np.ndarray, int] | None]:
    """One camera's frames of an episode as the stream ``modality`` (its times from the data table's ``times``,
    or the video's, shifted by ``offset``) and, with ``audio``, the sound track of its video (None if it has none)."""
    index, fps = int(row["episode_index"]), float(info["fps"])
    if info["features"][key]["dtype"] == "image":  # frames stored in the parquet rows
        frames = [_image(v, root, key, index) for v in part[key].to_pylist()]
        sizes = _sizes(frames)
        if sizes:
            raise DataError(
                f"{root.name}: the {key} images of episode {index} have {sizes}; a camera's frames have one size"
            )
        return Stream(modality, times + offset, frames), None
    pattern = str(info.get("video_path") or VIDEO_PATH)
    where = {}
    for field in ("chunk_index", "file_index"):
        value = row.get(f"videos/{key}/{field}")
        if not isinstance(value, (int, np.integer)) or value < 0:
            raise DataError(
                f"{root.name}: meta/episodes gives episode {index} no videos/{key}/{field} (it has "
                f"{value!r}); the episodes table says where each camera's video of an episode is"
            )
        where[field] = int(value)
    rel = pattern.format(video_key=key, **where)
    path = inside(root, rel, f"{root.name}: video of {key} for episode {index}", "the dataset")
    if not path.is_file():
        raise DataError(f"{root.name}: video {rel} of episode {index} is missing")
    start = float(row.get(f"videos/{key}/from_timestamp") or 0.0)
    end = float(row.get(f"videos/{key}/to_timestamp") or (start + part.num_rows / fps))
    try:
        frames, ftimes, sound = decode_video(path, start, end, fps, audio=audio)
    except DataError as exc:
        raise DataError(f"{root.name}: {rel}: {str(exc).split(': ', 1)[-1]}") from None
    if len(frames) != part.num_rows:
        raise DataError(
            f"{root.name}: {rel} has {len(frames)} frames for episode {index}, its data table {part.num_rows} rows"
        )
    return Stream(modality, ftimes + offset, frames), sound


def _sizes(frames: list[np.ndarray]) -> str | None:
    """None when every frame has one size, else the sizes said in words (``2 sizes (16 x 16, 20 x 20)``)."""
    sizes = sorted({f.shape[:2] for f in frames})
    return f"{len(sizes)} sizes ({', '.join(f'{w} x {h}' for h, w in sizes[:3])})" if len(sizes) > 1 else None


def _image(value: Any, root: Path, key: str, index: int) -> np.ndarray:
    """One frame of an ``image`` feature: a struct of PNG/JPEG ``bytes`` (or a ``path`` inside the dataset)."""
    from PIL import Image

    try:
        if isinstance(value, dict) and value.get("bytes"):
            source: Any = io.BytesIO(value["bytes"])
        elif isinstance(value, dict) and value.get("path"):
            source = inside(root, value["path"], f"{root.name}: a frame of {key} in episode {index}", "the dataset")
        else:
            raise ValueError("neither bytes nor a path")
        with Image.open(source) as img:
            return np.asarray(img.convert("RGB"))
    except DataError:
        raise
    except Exception as exc:
        raise DataError(f"{root.name}: a frame of {key} in episode {index} cannot be decoded ({exc})") from None


def _selection(text: str | None, available: list[int]) -> set[int]:
    if not text:
        return set(available)
    chosen: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            chosen.update(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise DataError(f"--episodes {text}: write indices and ranges, e.g. 0,3,5-9") from None
    missing = sorted(chosen - set(available))
    if missing:
        raise DataError(
            f"--episodes: no episode {missing[0]} (the set has {len(available)}: {min(available)}..{max(available)})"
        )
    return chosen


def _annotations(path: Path, indices: set[int]) -> dict[int, tuple[str, float | None]]:
    out: dict[int, tuple[str, float | None]] = {}
    for row in read_labels(path, ("episode_index", "episode")):
        try:
            out[int(row.key)] = (row.label, row.onset)
        except ValueError:
            raise DataError(f"{path.name} line {row.line}: episode_index {row.key!r} is not a number") from None
    missing = sorted(indices - set(out))
    if missing:
        raise DataError(f"{path.name}: no label for episode {missing[0]} (columns episode_index,label,onset)")
    return out


# ---- writing ---------------------------------------------------------------------------------


def _uniform(times: np.ndarray, fps: float) -> bool:
    return len(times) < 2 or bool(np.max(np.abs(np.diff(times) - 1.0 / fps)) < 0.25 / fps)


def _encode_video(path: Path, frames: list[np.ndarray], fps: int, audio: tuple[np.ndarray, int] | None) -> None:
    av = _av()
    h, w = frames[0].shape[:2]
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w", format="mp4") as container:
        video = container.add_stream("libx264", rate=fps)
        video.width, video.height = w - w % 2, h - h % 2
        video.pix_fmt = "yuv420p"
        video.options = {"crf": "18", "g": "2", "preset": "veryfast"}
        video.codec_context.time_base = Fraction(1, fps)
        sound = None
        if audio is not None:
            sound = container.add_stream("aac", rate=audio[1])
            sound.layout = "mono"
        for i, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(
                np.ascontiguousarray(np.asarray(img, dtype=np.uint8)[: video.height, : video.width, :3]), format="rgb24"
            )
            frame.pts = i
            frame.time_base = Fraction(1, fps)
            for packet in video.encode(frame):
                container.mux(packet)
        for packet in video.encode():
            container.mux(packet)
        if sound is not None:
            samples, rate = audio
            frame = av.AudioFrame.from_ndarray(
                np.asarray(samples, dtype=np.float32).reshape(1, -1), format="fltp", layout="mono"
            )
            frame.sample_rate, frame.pts, frame.time_base = rate, 0, Fraction(1, rate)
            for packet in sound.encode(frame):
                container.mux(packet)
            for packet in sound.encode():
                container.mux(packet)


def _video_info(frames: list[np.ndarray], fps: int, audio: tuple[np.ndarray, int] | None) -> dict[str, Any]:
    h, w = frames[0].shape[:2]
    info = {
        "video.height": h - h % 2,
        "video.width": w - w % 2,
        "video.codec": "h264",
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": 3,
        "has_audio": audio is not None,
    }
    if audio is not None:
        info.update(
            {"audio.channels": 1, "audio.codec": "aac", "audio.sample_rate": audio[1], "audio.channel_layout": "mono"}
        )
    return info


class _Stats:
    """Running min/max/sum/sum of squares per feature, for meta/stats.json."""

    def __init__(self):
        self.acc: dict[str, list[np.ndarray]] = {}

    def add(self, key: str, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        got = [
            values.min(axis=0),
            values.max(axis=0),
            values.sum(axis=0),
            (values**2).sum(axis=0),
            np.array(len(values)),
        ]
        if key not in self.acc:
            self.acc[key] = got
        else:
            a = self.acc[key]
            self.acc[key] = [
                np.minimum(a[0], got[0]),
                np.maximum(a[1], got[1]),
                a[2] + got[2],
                a[3] + got[3],
                a[4] + got[4],
            ]

    def doc(self, image_keys: set[str]) -> dict[str, Any]:
        out = {}
        for key, (lo, hi, s, sq, n) in self.acc.items():
            mean = s / n
            std = np.sqrt(np.maximum(sq / n - mean**2, 0))
            shape = (
                (lambda v: np.asarray(v).reshape(3, 1, 1).tolist())
                if key in image_keys
                else (lambda v: np.atleast_1d(v).tolist())
            )
            out[key] = {"min": shape(lo), "max": shape(hi), "mean": shape(mean), "std": shape(std), "count": [int(n)]}
        return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _video_keys(names: list[str]) -> dict[str, str]:
    """The LeRobot video feature of each frames stream: ``frames`` -> observation.images.camera, ``frames.NAME`` ->
    observation.images.NAME (one that would take the camera's key gets a suffix)."""
    out: dict[str, str] = {}
    for name in names:
        key = CAMERA_KEY if name == "frames" else f"observation.images.{name.split('.', 1)[1]}"
        while key in out.values():
            key += "_2"
        out[name] = key
    return out


def export_lerobot(
    data: EpisodeSet, out: Path, fps: float | None = None, task: str | None = None, robot_type: str | None = None
) -> list[str]:
    """Write ``data`` as a LeRobot v3 dataset at ``out`` (a new or empty folder; written beside it and moved in
    at the end, so a failure leaves ``out`` as it was). Returns the notes on what was converted."""
    pa, pq = _pa()
    import pandas as pd

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f"{out} exists and is not an empty folder; choose a new folder for the LeRobot dataset")
    if not data.episodes:
        raise DataError(f"{data.name}: no episodes to export")
    notes: list[str] = []
    first = data.episodes[0]
    clock = next(iter(camera_streams(first.streams)), None) or next(  # the main camera, else the first by name
        (n for n, s in first.streams.items() if storage_of(s.modality) == "table"), None
    )
    if clock is None:
        raise DataError(f"{data.name}: episode '{first.id}' has neither frames nor a numeric stream to put on a clock")
    if fps is None:
        rate = first.streams[clock].nominal_rate or 10.0
        fps = int(round(rate))
        if abs(rate - fps) > 0.01 * rate:
            notes.append(f"the {clock} stream runs at {rate:.3g} Hz; LeRobot wants a whole fps: exported at {fps}")
    fps = int(fps)
    if fps <= 0:
        raise DataError(f"--fps {fps}: give a positive whole number of frames per second")
    tables = sorted({n for e in data.episodes for n, s in e.streams.items() if storage_of(s.modality) == "table"})
    cameras = _video_keys(camera_streams(n for e in data.episodes for n in e.streams))
    cameras_audio = clock if clock in cameras else None  # the audio rides in the clock camera's video
    if not cameras and any("audio" in e.streams for e in data.episodes):
        notes.append("not exported: audio (LeRobot keeps sound in a camera's video, and this set has no camera)")
    skipped = sorted(
        {
            f"{n} ({storage_of(s.modality)})"
            for e in data.episodes
            for n, s in e.streams.items()
            if storage_of(s.modality) == "records"
        }
    )
    if skipped:
        notes.append(f"not exported (LeRobot has no type for them): {', '.join(skipped)}")
    classes = list(dict.fromkeys([*data.classes, data.safe_class]))
    for stale in out.parent.glob(f".{out.name}.tmp-*"):  # left by an export that was killed
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        features: dict[str, Any] = {}
        task_index: dict[str, int] = {}
        episodes_meta: list[dict[str, Any]] = []
        stats = _Stats()
        total = 0
        columns_of: dict[str, list[str]] = {}
        resampled: set[str] = set()
        for index, ep in enumerate(data.episodes):
            if clock not in ep.streams:
                raise DataError(f"episode '{ep.id}' has no '{clock}' stream, which the first episode's clock is")
            ref = ep.streams[clock]
            ref_times = np.asarray(ref.times, dtype=np.float64)
            t0 = float(ref_times[0])
            if kind_of(clock) == "frames" and _uniform(ref_times - t0, fps):
                picks = np.arange(len(ref_times))
            else:
                n = int(round((ref_times[-1] - t0) * fps)) + 1
                grid = t0 + np.arange(n) / fps
                picks = closest(grid, ref_times)
                notes.append(
                    f"the {clock} rows are not evenly spaced at {fps} fps: the nearest row to each tick is "
                    "exported (some rows may repeat or drop)"
                )
            n = len(picks)
            grid = t0 + np.arange(n) / fps
            chunk, file = index // CHUNKS_SIZE, index % CHUNKS_SIZE
            text = task or ep.meta.get("task") or data.name
            task_index.setdefault(str(text), len(task_index))
            cols: dict[str, Any] = {
                "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
                "frame_index": pa.array(np.arange(n, dtype=np.int64)),
                "episode_index": pa.array(np.full(n, index, dtype=np.int64)),
                "index": pa.array(np.arange(total, total + n, dtype=np.int64)),
                "task_index": pa.array(np.full(n, task_index[str(text)], dtype=np.int64)),
            }
            for name in tables:
                if name not in ep.streams:
                    raise DataError(
                        f"episode '{ep.id}' has no '{name}' stream; every episode of a LeRobot set has "
                        "the same features"
                    )
                s = ep.streams[name]
                values = np.asarray(s.data, dtype=np.float64).reshape(len(s.times), -1)
                st = np.asarray(s.times, dtype=np.float64)
                columns = s.columns or [f"{name}{i}" for i in range(values.shape[1])]
                if columns_of.setdefault(name, columns) != columns:
                    raise DataError(
                        f"episode '{ep.id}': stream '{name}' has the columns {columns}, the first "
                        f"episode {columns_of[name]}"
                    )
                if name != clock and name not in resampled:
                    resampled.add(name)
                    notes.append(f"stream '{name}' resampled onto the {fps} fps {clock} clock (linear)")
                on_grid = (
                    np.stack([np.interp(grid, st, values[:, j]) for j in range(values.shape[1])], axis=1)
                    if name != clock
                    else values[picks]
                )
                key = f"observation.{name}"
                features[key] = {"dtype": "float32", "shape": [values.shape[1]], "names": columns}
                cols[key] = pa.FixedSizeListArray.from_arrays(
                    pa.array(on_grid.astype(np.float32).reshape(-1)), values.shape[1]
                )
                stats.add(key, on_grid)
            steps = ep.step_labels(grid, data.safe_class)
            cols[LABEL_KEY] = pa.array(np.array([classes.index(s) for s in steps], dtype=np.int64))
            row: dict[str, Any] = {
                "episode_index": index,
                "tasks": [str(text)],
                "length": n,
                "data/chunk_index": chunk,
                "data/file_index": file,
                "dataset_from_index": total,
                "dataset_to_index": total + n,
                "fw/id": ep.id,
                "fw/label": ep.label,
                "fw/onset": float("nan") if ep.onset is None else float(ep.onset),
                "fw/time_offset": t0,
                "fw/group": ep.group,
            }
            for name, key in cameras.items():
                if name not in ep.streams:
                    raise DataError(
                        f"episode '{ep.id}' has no '{name}' stream; every episode of a LeRobot set has "
                        "the same features"
                    )
                s = ep.streams[name]
                if name == clock:
                    mine = picks
                else:  # a further camera: its frame nearest each tick of the clock
                    st = np.asarray(s.times, dtype=np.float64)
                    if not len(st):
                        raise DataError(f"episode '{ep.id}': stream '{name}' has no frames")
                    mine = closest(grid, st)
                    if not np.allclose(st[mine], grid, atol=0.5 / fps):
                        notes.append(
                            f"stream '{name}' is not on the {fps} fps {clock} clock: its frame nearest each "
                            "tick is exported"
                        )
                    if grid[0] < st[0] - 0.5 / fps or grid[-1] > st[-1] + 0.5 / fps:
                        notes.append(
                            f"stream '{name}' starts later or ends earlier than the {clock} clock: the ticks "
                            "before its first frame or after its last repeat that frame"
                        )
                frames = [np.asarray(s.data[int(i)]) for i in mine]
                sizes = _sizes(frames)
                if sizes:
                    raise DataError(f"episode '{ep.id}': the {name} frames have {sizes}; a LeRobot video has one")
                audio = None
                if name == cameras_audio and "audio" in ep.streams:
                    a = ep.streams["audio"]
                    rate = int(a.rate or AUDIO_RATE)
                    samples = np.asarray(a.data, dtype=np.float32)
                    lead = int(round((float(a.times[0]) - t0) * rate))  # the microphone's own start on the camera clock
                    samples = np.concatenate([np.zeros(max(lead, 0), np.float32), samples[max(-lead, 0) :]])
                    audio = (samples[: int(round(n / fps * rate))], rate)
                    if index == 0:
                        notes.append(
                            f"audio exported as an AAC track of {key}'s video (lossy), aligned to the camera clock"
                        )
                if frames[0].shape[0] % 2 or frames[0].shape[1] % 2:
                    if index == 0:
                        notes.append("odd frame size: the last row/column is cut for H.264")
                rel = VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
                _encode_video(tmp / rel, frames, fps, audio)
                info = _video_info(frames, fps, audio)
                shape = [info["video.height"], info["video.width"], 3]
                if key in features and features[key]["shape"] != shape:
                    raise DataError(
                        f"episode '{ep.id}': {name} of {frames[0].shape[1]} x {frames[0].shape[0]} "
                        f"pixels, the episodes before {features[key]['shape'][1]} x "
                        f"{features[key]['shape'][0]}; a LeRobot feature has one shape"
                    )
                features[key] = {
                    "dtype": "video",
                    "shape": shape,
                    "names": ["height", "width", "channels"],
                    "info": info,
                }
                row.update(
                    {
                        f"videos/{key}/chunk_index": chunk,
                        f"videos/{key}/file_index": file,
                        f"videos/{key}/from_timestamp": 0.0,
                        f"videos/{key}/to_timestamp": n / fps,
                    }
                )
                stats.add(key, np.stack([f[..., :3].reshape(-1, 3).mean(axis=0) / 255.0 for f in frames]))
            path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.table(cols), path)
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
            episodes_meta.append(row)
            total += n
        features.update(
            {
                "timestamp": {"dtype": "float32", "shape": [1], "names": None},
                "frame_index": {"dtype": "int64", "shape": [1], "names": None},
                "episode_index": {"dtype": "int64", "shape": [1], "names": None},
                "index": {"dtype": "int64", "shape": [1], "names": None},
                "task_index": {"dtype": "int64", "shape": [1], "names": None},
                LABEL_KEY: {"dtype": "int64", "shape": [1], "names": None},
            }
        )
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": len(episodes_meta),
            "total_frames": total,
            "total_tasks": len(task_index),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{len(episodes_meta)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if cameras else None,
            "features": features,
            "fw": {
                "classes": classes,
                "safe_class": data.safe_class,
                "label_feature": LABEL_KEY,
                "source": data.name,
                "cameras": {k: n for n, k in cameras.items() if n != "frames"},
            },
        }
        (tmp / "meta").mkdir(exist_ok=True)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats.doc(set(cameras.values())), indent=4))
        pd.DataFrame(
            {"task_index": list(task_index.values())}, index=pd.Index(list(task_index), name="task")
        ).to_parquet(tmp / "meta" / "tasks.parquet")
        path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episodes_meta), path)
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return list(dict.fromkeys(notes))


class LeRobotExporter:
    """LeRobot datasets (v3): frames as H.264 video with an AAC audio track, numeric streams and labels as parquet."""

    def __init__(self, config=None):
        self.config = config

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument(
            "--fps", type=int, help="frames per second of the LeRobot clock (default: the frames' rate)"
        )
        parser.add_argument(
            "--task", help="the task string of every episode (default: the episode's task, else the data set's name)"
        )
        parser.add_argument("--robot-type", help="info.json's robot_type")

    def export(self, data: EpisodeSet, out: Path, args: argparse.Namespace) -> list[str]:
        return export_lerobot(data, out, fps=args.fps, task=args.task, robot_type=args.robot_type)


@hookimpl
def fw_register(registry):
    registry.add("importer", "lerobot", LeRobotImporter)
    registry.add("exporter", "lerobot", LeRobotExporter)
