"""The on-disk episode format: its lazy reader and checks (its writer is ``datawriter``).

On disk, a data set is a folder::

    dataset.json                 manifest: classes, safe class, modalities, episodes with per-file sha256
    episodes/<id>/episode.json   label, onset, group, meta, and one entry per stream
    episodes/<id>/frames/000000.png ...  + frames.csv (column t: one timestamp per frame)
    episodes/<id>/audio.wav      16-bit PCM mono; its start time and rate in episode.json
    episodes/<id>/<modality>.csv numeric streams (gripper, wrench, ...): column t, then one column per channel
    episodes/<id>/symbols.jsonl  one JSON object per line with its own "t"
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
import wave
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .episodes import DataPreview, Episode, EpisodeSet, LazyStream, Stream, modality_problem, storage_of
from .errors import DataError, cut, shown

FORMAT = "fw-episodes"
FORMAT_VERSION = 1
MANIFEST = "dataset.json"
EPISODE_FILE = "episode.json"
MAX_IMAGE_PIXELS = 4096 * 4096  # a frame beyond this is refused (a decompression bomb, or not a camera frame)
ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,199}")  # an episode id is one folder name, never a path
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\- ]{0,99}")  # a class name (it becomes part of MLflow metric names)


class FrameSequence(Sequence[np.ndarray]):
    """Frames read from PNG files one at a time (never all in memory unless asked)."""

    def __init__(self, paths: list[Path]):
        self.paths = paths

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index):  # one method for Sequence's int and slice overloads
        if isinstance(index, slice):
            return FrameSequence(self.paths[index])
        from PIL import Image

        with Image.open(self.paths[index]) as img:
            _bounded(img, self.paths[index])
            return np.asarray(img.convert("RGB"))

    def __iter__(self) -> Iterator[np.ndarray]:
        return (self[i] for i in range(len(self)))


def _bounded(img: Any, path: Path) -> None:
    width, height = img.size
    if width * height > MAX_IMAGE_PIXELS:
        raise DataError(
            f"{path.name}: image of {width} x {height} pixels is beyond the limit of {MAX_IMAGE_PIXELS} "
            "pixels; resize the frames"
        )


def preview_dataset(root: str | Path) -> DataPreview:
    """The preview of an on-disk data set, from its manifest alone."""
    root = Path(root)
    manifest = read_manifest(root)
    episodes = manifest["episodes"]
    groups = [e.get("group") for e in episodes]
    return DataPreview(
        str(root),
        [e["label"] for e in episodes],
        None if any(g is None for g in groups) else [str(g) for g in groups],
        set(manifest.get("modalities", [])),
        manifest.get("safe_class"),
    )


# ---- checksums (of the files the writer writes and the checks verify) ----------------------


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---- reading -----------------------------------------------------------------------------


def _read_times_csv(path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or rows[0][:1] != ["t"]:
        raise DataError(f"{path.name}: the first column must be 't'")
    width = len(rows[0])
    for i, r in enumerate(rows[1:], start=2):
        if r and len(r) != width:
            raise DataError(f"{path.name} line {i}: {len(r)} values under {width} column names")
    try:
        body = np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=np.float64).reshape(-1, width)
    except ValueError as exc:
        raise DataError(f"{path.name}: a value is not a number ({cut(str(exc), 80)})") from None
    return body[:, 0], body[:, 1:], rows[0][1:]


def _read_wav(path: Path) -> tuple[np.ndarray, int]:
    with wave.open(str(path), "rb") as w:
        if w.getsampwidth() != 2:
            raise DataError(f"{path.name}: only 16-bit PCM WAV is supported")
        rate, n, ch = w.getframerate(), w.getnframes(), w.getnchannels()
        raw = w.readframes(n)
    if len(raw) < n * ch * 2:
        raise DataError(
            f"{path.name}: audio is shorter than its header says ({len(raw) // (2 * ch)} of {n} frames; "
            "the file was cut)"
        )
    if rate <= 0:
        raise DataError(f"{path.name}: sample rate {rate} in the header")
    pcm = np.frombuffer(raw, dtype="<i2").astype(np.float32) / 32767.0
    return pcm.reshape(-1, ch).mean(axis=1), rate


def read_text(path: Path) -> str:
    """A text file a user gives (a UCI file, a CSV of labels) as UTF-8 (a leading byte-order mark dropped), or one
    line saying where it is not."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise DataError(f"{path}: is not UTF-8 text (byte {exc.start}, line {line}); save it as UTF-8") from None


def inside(base: Path, rel: Any, what: str, folder: str = "the episode folder") -> Path:
    """``base / rel``, refused unless ``rel`` is a relative path that (symlinks followed) stays inside ``base``: the
    one check of every path a data set, an importer's input or a study names inside a folder it belongs to."""
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        raise DataError(f"{what}: {shown(rel, 60)} is not a file name")
    if Path(rel).is_absolute() or rel.startswith(("~", "\\")):
        raise DataError(f"{what}: {cut(rel, 60)} is an absolute path; it must be a path inside {folder}")
    path = base / rel
    try:
        resolved, root = path.resolve(), base.resolve()
    except (OSError, RuntimeError):
        raise DataError(f"{what}: {cut(rel, 60)} cannot be resolved (a symlink loop?)") from None
    if not resolved.is_relative_to(root):
        raise DataError(f"{what}: {cut(rel, 60)} resolves outside {folder}; copy the file in")
    return path


def read_stream(folder: Path, entry: dict[str, Any]) -> Stream:
    if not isinstance(entry, dict) or not isinstance(entry.get("modality"), str):
        raise DataError(f"a stream entry of {EPISODE_FILE} is not a mapping with a 'modality'")
    modality = entry["modality"]  # a modality name, checked by read_episode_doc
    kind = entry.get("storage", storage_of(modality))
    if kind != storage_of(modality):
        raise DataError(
            f"stream '{modality}' says storage {shown(kind, 30)}, but a '{modality}' stream is stored as "
            f"{storage_of(modality)}"
        )
    if kind == "images":
        times, _, _ = _read_times_csv(inside(folder, entry.get("times"), f"stream '{modality}' times"))
        paths = sorted(inside(folder, entry.get("dir"), f"stream '{modality}' dir").glob("*.png"))
        for p in paths:
            inside(folder, p.relative_to(folder).as_posix(), f"stream '{modality}'")
        if len(paths) != len(times):
            raise DataError(f"{modality}: {len(paths)} frames but {len(times)} timestamps")
        return Stream(modality, times, FrameSequence(paths))
    if kind == "wav":
        samples, rate = _read_wav(inside(folder, entry.get("file"), f"stream '{modality}' file"))
        start = entry.get("start", 0.0)
        if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start):
            raise DataError(f"stream '{modality}': start must be a finite number of seconds, got {shown(start, 40)}")
        return Stream.audio(samples, rate, start, modality)
    if kind == "records":
        path = inside(folder, entry.get("file"), f"stream '{modality}' file")
        records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if not all(isinstance(r, dict) and isinstance(r.get("t"), (int, float)) for r in records):
            raise DataError(f"{path.name}: every line must be a JSON object with a number 't'")
        times = np.array([r.pop("t") for r in records], dtype=np.float64)
        return Stream(modality, times, records)
    if kind != "table":
        raise DataError(f"stream '{modality}': unknown storage {shown(kind, 40)} (images, wav, records, table)")
    times, values, columns = _read_times_csv(inside(folder, entry.get("file"), f"stream '{modality}' file"))
    return Stream(modality, times, values, columns=columns)


def read_episode_doc(folder: Path) -> dict[str, Any]:
    """``episode.json`` of an episode folder, its keys and types checked."""
    path = folder / EPISODE_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{folder}: {EPISODE_FILE} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({cut(str(exc), 80)})") from None
    if not isinstance(doc, dict):
        raise DataError(f"{path}: must be a JSON object")
    for key, types, need in (
        ("id", str, True),
        ("label", str, True),
        ("streams", dict, True),
        ("onset", (int, float), False),
        ("group", str, False),
        ("meta", dict, False),
    ):
        value = doc.get(key)
        if value is None:
            if need:
                raise DataError(f"{path}: the key '{key}' is missing")
            continue
        if isinstance(value, bool) or not isinstance(value, types):
            raise DataError(f"{path}: '{key}' has the wrong type ({type(value).__name__})")
    if not ID.fullmatch(doc["id"]):
        raise DataError(f"{path}: id {shown(doc['id'], 60)} is not a folder name (letters, digits, _ . -)")
    for name, entry in doc["streams"].items():
        if not isinstance(entry, dict) or not isinstance(entry.get("modality"), str):
            raise DataError(f"{path}: stream {shown(name, 40)} must be an object with a text 'modality'")
        problem = modality_problem(entry["modality"])
        if problem:
            raise DataError(f"{path}: stream {shown(name, 40)}: {problem}")
    onset = doc.get("onset")
    if onset is not None and not math.isfinite(onset):
        raise DataError(f"{path}: onset must be a finite number of seconds, got {onset}")
    if onset is not None and onset < 0:  # what fw data import refuses too: an onset is a time within the recording
        raise DataError(f"{path}: onset {onset:g} s is before the episode's start; give seconds from its start, >= 0")
    return doc


def read_episode(folder: Path, lazy: bool = True) -> Episode:
    doc = read_episode_doc(folder)
    streams: dict[str, Stream] = {}

    def load(entry: dict[str, Any]) -> Stream:
        try:
            return read_stream(folder, entry)
        except DataError:
            raise
        except Exception as exc:  # unreadable files surface as a data error naming the episode
            raise DataError(
                f"episode '{doc['id']}': stream '{entry['modality']}' cannot be read "
                f"({type(exc).__name__}: {exc}); run `fw data check` on the data set"
            ) from None

    for name, entry in doc["streams"].items():
        if not isinstance(entry, dict) or not isinstance(entry.get("modality"), str):
            raise DataError(f"{folder / EPISODE_FILE}: stream '{cut(name, 40)}' has no 'modality'")
        loader = lambda e=entry: load(e)
        streams[name] = LazyStream(entry["modality"], loader) if lazy else loader()
    labels = doc.get("labels")
    if labels is not None and (
        not isinstance(labels, list) or not all(isinstance(c, str) for c in labels) or doc["label"] not in labels
    ):
        raise DataError(f"{folder / EPISODE_FILE}: 'labels' must be a list of class names that holds 'label'")
    return Episode(doc["id"], doc["label"], streams, doc.get("onset"), doc.get("group"), doc.get("meta", {}), labels)


_JSON_KIND = {list: "list", str: "string", int: "number", float: "number", bool: "boolean", type(None): "null"}


def read_manifest(root: str | Path) -> dict[str, Any]:
    root = Path(root)
    path = root / MANIFEST
    if not root.exists():
        raise DataError(
            f"{root} does not exist; give the folder of an fw data set (a relative path in a study is read from the study file's folder)"
        )
    if not root.is_dir():
        raise DataError(f"{root} is not a folder")
    if not path.is_file():
        raise DataError(
            f"{root} is not an fw data set: it has no {MANIFEST}. "
            "Write one with `fw data simulate`, `fw data import` or fw.framework.datawriter.DatasetWriter"
        )
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid JSON: {cut(str(exc), 100)}") from None
    if not isinstance(manifest, dict):
        raise DataError(
            f"{path} is not an fw episode manifest: it holds a JSON {_JSON_KIND.get(type(manifest), 'value')}, not an object"
        )
    if manifest.get("format") != FORMAT:
        got = manifest.get("format")
        raise DataError(f"{path} is not an fw episode manifest (format {shown(got, 40)}, expected {FORMAT!r})")
    check_manifest(path, manifest)
    return manifest


def check_manifest(path: Path, manifest: dict[str, Any]) -> None:
    """Keys and types of a manifest: a hand-edited one must fail here, not deep inside a run."""

    def wrong(key: str, what: str) -> DataError:
        return DataError(f"{path}: '{key}' must be {what}; fix the manifest (or write it again with fw data import)")

    classes = manifest.get("classes")
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
        raise wrong("classes", "a non-empty list of class names")
    bad = [c for c in classes if not NAME.fullmatch(c)]
    if bad:
        raise wrong("classes", f"names of letters, digits, _ . - and spaces (not {shown(bad[0], 40)})")
    if len(set(classes)) != len(classes):
        raise wrong("classes", "a list without repeats")
    if not isinstance(manifest.get("safe_class"), str) or not NAME.fullmatch(manifest["safe_class"]):
        raise wrong("safe_class", "a class name")
    if manifest["safe_class"] not in classes:  # it labels every step before an onset: it must be a class
        raise wrong(
            "safe_class", f"one of the classes ({cut(', '.join(classes), 80)}), not {shown(manifest['safe_class'], 40)}"
        )
    modalities = manifest.get("modalities", [])
    if not isinstance(modalities, list) or not all(isinstance(m, str) for m in modalities):
        raise wrong("modalities", "a list of modality names")
    episodes = manifest.get("episodes")
    if not isinstance(episodes, list):
        raise wrong("episodes", "a list of episode entries")
    for i, e in enumerate(episodes):
        if not isinstance(e, dict) or not isinstance(e.get("id"), str) or not isinstance(e.get("label"), str):
            raise wrong(f"episodes[{i}]", "an object with a text 'id' and 'label'")
        files = e.get("files", {})
        if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
            raise wrong(f"episodes[{i}].files", "an object of file name -> sha256")
        if e.get("group") is not None and not isinstance(e["group"], (str, int)):
            raise wrong(f"episodes[{i}].group", "a text or null")


def fingerprint_of(manifest: dict[str, Any]) -> str:
    """A digest of the data set's content (its per-file checksums and labels), not of when it was written."""
    h = hashlib.sha256()
    for e in manifest["episodes"]:
        h.update(json.dumps([e["id"], e["label"], e.get("files", {})], sort_keys=True).encode())
    return h.hexdigest()[:16]


def open_dataset(root: str | Path, check: bool = True) -> EpisodeSet:
    """The data set at ``root`` with lazy episodes; ``problems`` lists the bad ones when ``check``."""
    root = Path(root)
    manifest = read_manifest(root)
    problems = check_dataset(root, manifest) if check else []
    bad = {ep for ep, _ in problems}
    episodes = [read_episode(root / "episodes" / e["id"]) for e in manifest["episodes"] if e["id"] not in bad]
    return EpisodeSet(
        manifest.get("name", root.name),
        manifest["classes"],
        manifest["safe_class"],
        episodes,
        fingerprint_of(manifest),
        problems,
        root,
    )


# ---- checking ----------------------------------------------------------------------------


def _check_stream(folder: Path, name: str, entry: dict[str, Any], ends: list[float] | None = None) -> str | None:
    """Why a stream of an episode folder is bad, or None; ``ends`` gathers each good stream's last time."""
    if not isinstance(entry, dict):
        return f"stream '{cut(name, 40)}' is not a mapping in {EPISODE_FILE}"
    kind = entry.get("storage", storage_of(entry.get("modality", name)))
    try:
        if kind == "images":
            from PIL import Image

            for p in sorted(inside(folder, entry.get("dir"), f"stream '{name}' dir").glob("*.png")):
                try:
                    with Image.open(p) as img:
                        _bounded(img, p)
                        img.load()
                except DataError as exc:
                    return str(exc)
                except Exception as exc:
                    return f"unreadable image {entry['dir']}/{p.name}: {cut(str(exc), 100)}"
        elif kind == "wav":
            try:
                _read_wav(inside(folder, entry.get("file"), f"stream '{name}' file"))
            except (wave.Error, EOFError) as exc:
                return f"unreadable WAV {cut(entry.get('file'), 60)}: {cut(str(exc), 100)}"
        stream = read_stream(folder, entry)
    except FileNotFoundError as exc:
        return f"missing file for stream '{name}': {Path(exc.filename).name if exc.filename else exc}"
    except (DataError, ValueError, KeyError, TypeError, OSError, json.JSONDecodeError) as exc:
        return f"stream '{cut(name, 40)}' cannot be read: {cut(str(exc), 160)}"
    times = np.asarray(stream.times)
    if len(times) == 0:
        return f"stream '{name}' is empty"
    if not np.all(np.isfinite(times)):
        return f"stream '{name}' has NaN or infinite timestamps"
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        i = int(np.argmax(np.diff(times) <= 0))
        return f"stream '{name}' timestamps are not increasing (t[{i}]={times[i]:.6g}, t[{i + 1}]={times[i + 1]:.6g})"
    declared = entry.get("columns")
    if kind == "table" and declared is not None and list(declared) != list(stream.columns or []):
        return (
            f"stream '{name}': the CSV columns ({cut(', '.join(stream.columns or []), 80)}) are not the ones "
            f"{EPISODE_FILE} names ({cut(', '.join(map(str, declared)), 80)})"
        )
    if kind in ("table", "wav") and not np.all(np.isfinite(np.asarray(stream.data, dtype=np.float64))):
        return f"stream '{name}' has NaN values (or infinite ones)"
    if ends is not None:
        ends.append(float(times[-1]))
    return None


def _onset_problem(onset: Any, ends: list[float]) -> str | None:
    """An onset after every stream has ended: no step would carry the episode's class."""
    if onset is None or not ends or onset <= max(ends):
        return None
    return (
        f"onset {onset:.6g} s is after the episode's end ({max(ends):.6g} s on its streams' clock); an onset is "
        "the time the anomaly starts, within the recording"
    )


def _outside_links(folder: Path) -> str | None:
    """A file or symlink under ``folder`` that resolves outside it, or None."""
    root = folder.resolve()
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in (*dirnames, *filenames):
            path = Path(dirpath) / name
            if path.is_symlink():
                try:
                    target = path.resolve()
                except (OSError, RuntimeError):
                    return f"{path.relative_to(folder).as_posix()} is a symlink that cannot be resolved"
                if not target.is_relative_to(root):
                    return f"{path.relative_to(folder).as_posix()} is a symlink to outside the episode folder"
    return None


def check_episode(root: Path, entry: dict[str, Any], manifest: dict[str, Any]) -> str | None:
    """Why this manifest entry is a bad episode, or None."""
    eid = entry["id"]
    if not ID.fullmatch(eid):
        return "the id is not a folder name (letters, digits, _ . -; no '/' or '..'), so it could point outside the data set"
    episodes = root / "episodes"
    folder = episodes / eid
    if folder.is_symlink() or (folder.exists() and not folder.resolve().is_relative_to(episodes.resolve())):
        return "the episode folder is a symlink (to outside the data set); copy the episode in"
    if not folder.is_dir():
        return "episode folder is missing"
    try:
        doc = read_episode_doc(folder)
    except DataError as exc:
        return str(exc).replace(str(folder / EPISODE_FILE) + ": ", f"{EPISODE_FILE}: ").replace(str(folder) + ": ", "")
    if doc["id"] != eid:
        return f"{EPISODE_FILE} says id {shown(doc['id'], 60)}, the manifest '{eid}'"
    label = doc.get("label")
    if label not in manifest["classes"]:
        return f"unknown label {shown(label, 60)} (classes: {', '.join(manifest['classes'])})"
    if label != entry["label"]:
        return f"{EPISODE_FILE} says label '{label}', the manifest '{entry['label']}'"
    streams = doc.get("streams", {})
    present = {s.get("modality") for s in streams.values() if isinstance(s, dict)}
    for modality in manifest.get("modalities", []):
        if modality not in present:
            return f"missing stream '{modality}'"
    outside = _outside_links(folder)
    if outside:
        return outside
    for rel, digest in sorted(entry.get("files", {}).items()):
        try:
            path = inside(folder, rel, "files")
        except DataError as exc:
            return str(exc)
        if not path.is_file():
            return f"missing file {cut(rel, 80)}"
        if _sha256(path) != digest:
            return f"checksum mismatch in {cut(rel, 80)} (the file changed after the data set was written)"
    ends: list[float] = []
    for name, s in sorted(streams.items()):
        problem = _check_stream(folder, name, s, ends)
        if problem:
            return problem
    return _onset_problem(doc.get("onset"), ends)


def _other_columns(root: Path, eid: str, columns: dict[str, list[str]]) -> str | None:
    """A table stream whose columns (by name and order) differ from the other episodes' (one model reads them all)."""
    doc = read_episode_doc(root / "episodes" / eid)
    for name, entry in sorted(doc["streams"].items()):
        if entry.get("storage", storage_of(entry["modality"])) != "table" or entry.get("columns") is None:
            continue
        have, first = (
            [str(c) for c in entry["columns"]],
            columns.setdefault(entry["modality"], [str(c) for c in entry["columns"]]),
        )
        if have != first:
            return (
                f"stream '{name}' has the columns {cut(', '.join(have), 80)}, the other episodes "
                f"{cut(', '.join(first), 80)}"
            )
    return None


def check_episode_folder(folder: Path) -> str | None:
    """Why a lone episode folder (no manifest, as given to `fw predict`) is bad, or None."""
    folder = Path(folder)
    try:
        doc = read_episode_doc(folder)
    except DataError as exc:
        return str(exc)
    outside = _outside_links(folder)
    if outside:
        return outside
    ends: list[float] = []
    for name, s in sorted(doc["streams"].items()):
        problem = _check_stream(folder, name, s, ends)
        if problem:
            return problem
    return _onset_problem(doc.get("onset"), ends)


def check_dataset(root: str | Path, manifest: dict[str, Any] | None = None) -> list[tuple[str, str]]:
    """Every bad episode of the data set with its reason (an empty list when all are good)."""
    root = Path(root)
    manifest = manifest or read_manifest(root)
    problems = []
    columns: dict[str, list[str]] = {}  # modality -> the columns of its table in the first good episode
    listed: dict[str, int] = {}
    for entry in manifest["episodes"]:
        eid = entry["id"]
        listed[eid] = listed.get(eid, 0) + 1
        if listed[eid] == 2:  # an episode listed twice would sit in train and in test at once
            problems.append(
                (
                    cut(eid, 80),
                    f"listed {sum(e['id'] == eid for e in manifest['episodes'])} times in "
                    f"{MANIFEST}; each episode must be listed once",
                )
            )
        if listed[eid] > 1:
            continue
        why = check_episode(root, entry, manifest) or _other_columns(root, eid, columns)
        if why:
            problems.append((cut(eid, 80), why))
    episodes_dir = root / "episodes"
    if episodes_dir.is_dir():
        for folder in sorted(episodes_dir.iterdir()):
            if folder.is_dir() and not folder.name.startswith(".") and folder.name not in listed:
                problems.append((folder.name, f"not listed in {MANIFEST}"))
    return problems
