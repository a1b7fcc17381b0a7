"""`fw data import files`: episodes from a video or animated GIF, a WAV and CSV files.

Audio files are anything soundfile reads (WAV of integers or floats, FLAC, OGG, AIFF, ...), folded to
mono and resampled to ``--audio-rate`` (16 kHz, what fw's audio encoders use), each with a note.

One episode from files on the command line::

    fw data import files --out DIR [--id ID] [--label L] [--onset S] clip.gif audio.wav gripper.csv

Many episodes from a labels CSV (paths relative to it; empty cells are allowed)::

    id,label,onset,frames,audio,gripper,wrench
    run01,safe,,run01.mp4,run01.wav,run01_gripper.csv,
    run02,DIS,3.2,run02.mp4,run02.wav,run02_gripper.csv,

A numeric CSV has a header; its time column is ``t``, ``time`` or ``timestamp`` (seconds;
absolute clocks are shifted to start at 0), the other columns are its channels. Its
modality is its column name in the labels CSV, or the file name (``gripper.csv``,
``wrench_left.csv``), or ``--csv MODALITY=FILE``.
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from fw.framework.dataformat import read_text
from fw.framework.episodes import Episode, Stream
from fw.framework.errors import DataError
from fw.framework.contract import hookimpl
from fw.framework.importing import episode_id, needs, onset_seconds, read_labels

VIDEO = {".gif", ".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v"}
AUDIO = {".wav"}
TIME_COLUMNS = ("t", "time", "timestamp", "stamp")
MEDIA_COLUMNS = ("frames", "video", "audio")


def read_frames(path: Path) -> Stream:
    """Frames with their timestamps: GIF frame durations, or a video's presentation times."""
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    if path.suffix.lower() == ".gif":
        from PIL import Image, ImageSequence

        try:
            with Image.open(path) as img:
                frames, times, t = [], [], 0.0
                for frame in ImageSequence.Iterator(img):
                    frames.append(np.asarray(frame.convert("RGB")))
                    times.append(t)
                    t += (frame.info.get("duration") or 100) / 1000.0
        except Exception as exc:
            raise DataError(f"{path}: cannot decode the GIF: {exc}") from None
        return Stream("frames", np.array(times), frames)
    av = needs("av", f"{path}: reading a video file")
    try:
        with av.open(str(path)) as container:
            frames, times = [], []
            for frame in container.decode(video=0):
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(float(frame.time) if frame.time is not None else len(times) / 30.0)
    except Exception as exc:
        raise DataError(f"{path}: cannot decode the video: {exc}") from None
    if not frames:
        raise DataError(f"{path}: the video has no frames")
    t = np.array(times)
    return Stream("frames", t - t[0], frames)


def _audio_suffixes() -> set[str]:
    try:
        import soundfile
    except ImportError:  # pragma: no cover - soundfile comes with librosa, a dependency
        return {".wav"}
    return {f".{fmt.lower()}" for fmt in soundfile.available_formats()} | {".wav", ".aif", ".aiff", ".oga", ".opus"}


AUDIO = _audio_suffixes()
AUDIO_RATE = 16000  # what fw's audio encoders (mfcc, sound-classes) and the simulator use


def read_audio(path: Path, rate: int | None = AUDIO_RATE, notes: list[str] | None = None) -> Stream:
    """Any file soundfile reads (WAV of 8/16/24/32-bit integers or floats, FLAC, OGG, AIFF, ...) as one mono
    stream at ``rate`` (None: the file's own rate). Folding channels and resampling are told in ``notes``."""
    import soundfile

    if not path.is_file():
        raise DataError(f"{path}: no such file")
    try:
        samples, file_rate = soundfile.read(str(path), dtype="float32", always_2d=True)
    except Exception as exc:  # soundfile raises LibsndfileError, RuntimeError or TypeError for bad files
        raise DataError(
            f"{path}: not a readable audio file: {str(exc).strip().splitlines()[-1] if str(exc).strip() else exc}"
        ) from None
    if not len(samples):
        raise DataError(f"{path}: the audio file has no samples")
    if samples.shape[1] > 1:
        samples = samples.mean(axis=1, keepdims=True)
        if notes is not None:
            notes.append(f"{path.name}: {soundfile.info(str(path)).channels} channels folded to mono (their mean)")
    mono = samples[:, 0]
    if not np.all(np.isfinite(mono)):
        raise DataError(f"{path}: the audio has NaN or infinite samples")
    if rate and int(file_rate) != int(rate):
        import librosa

        mono = librosa.resample(mono, orig_sr=int(file_rate), target_sr=int(rate)).astype(np.float32)
        if notes is not None:
            notes.append(f"{path.name}: resampled from {int(file_rate)} Hz to {int(rate)} Hz")
        file_rate = rate
    peak = float(np.max(np.abs(mono)))
    if peak > 1.0:  # float files may exceed full scale; fw stores 16-bit PCM
        mono = mono / peak
        if notes is not None:
            notes.append(f"{path.name}: float samples up to {peak:.3g} scaled into [-1, 1]")
    return Stream.audio(mono, int(file_rate))


def read_csv(path: Path, modality: str) -> Stream:
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    with io.StringIO(read_text(path), newline="") as f:
        rows = [r for r in csv.reader(f) if r]
    if len(rows) < 2:
        raise DataError(f"{path}: needs a header row and at least one row of values")
    header = [h.strip() for h in rows[0]]
    lower = [h.lower() for h in header]
    tcol = next((lower.index(c) for c in TIME_COLUMNS if c in lower), None)
    if tcol is None:
        raise DataError(f"{path}: no time column; name one of {', '.join(TIME_COLUMNS)}")
    try:
        values = np.array([[float(v) for v in r] for r in rows[1:]], dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: a value is not a number ({exc})") from None
    times = values[:, tcol]
    times = times - times[0] if times[0] > 1e6 else times  # an absolute clock (epoch seconds) starts at 0
    channels = [i for i in range(len(header)) if i != tcol]
    return Stream(modality, times, values[:, channels], columns=[header[i] for i in channels])


def modality_of(path: Path) -> str:
    stem = path.stem.lower()
    for known in ("gripper", "wrench", "symbols"):
        if stem == known or stem.startswith(known + "_") or stem.endswith("_" + known):
            return known
    return episode_id(path.stem).replace("-", "_")


def build(
    files: list[Path],
    csv_modalities: dict[str, Path],
    eid: str,
    label: str,
    onset: float | None,
    audio_rate: int | None = AUDIO_RATE,
) -> Episode:
    streams: dict[str, Stream] = {}
    notes: list[str] = []

    def put(stream: Stream, source: Path) -> None:
        if stream.modality in streams:
            raise DataError(f"episode '{eid}': two files give the '{stream.modality}' stream (the second is {source})")
        streams[stream.modality] = stream

    for path in files:
        suffix = path.suffix.lower()
        if suffix in VIDEO:
            put(read_frames(path), path)
        elif suffix in AUDIO:
            put(read_audio(path, audio_rate, notes), path)
        elif suffix == ".csv":
            put(read_csv(path, modality_of(path)), path)
        else:
            raise DataError(
                f"{path}: unknown kind of file; give a video or GIF ({', '.join(sorted(VIDEO))}), "
                "an audio file (.wav, .flac, .ogg, .aiff, ...) or a .csv"
            )
    for modality, path in csv_modalities.items():
        put(read_csv(path, modality), path)
    if not streams:
        raise DataError(f"episode '{eid}' has no files")
    meta: dict = {"imported_from": [str(p) for p in files]}
    if notes:
        meta["import_notes"] = notes
    return Episode(eid, label, streams, onset=onset, meta=meta)


class FilesImporter:
    """Episodes from video/GIF, WAV and CSV files, one from the command line or many from a labels CSV."""

    def __init__(self, config=None):
        self.config = config
        self.safe_class = "safe"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("files", nargs="*", type=Path, help="video or GIF, WAV and CSV files of one episode")
        parser.add_argument("--labels", type=Path, help="CSV with columns id,label,onset and one column per modality")
        parser.add_argument("--id", help="episode id (default: the first file's name)")
        parser.add_argument("--label", default="unlabeled", help="episode label (default: unlabeled)")
        parser.add_argument("--onset", help="anomaly onset in seconds from the episode start")
        parser.add_argument("--safe-class", default="safe", help="the class of episodes without anomaly")
        parser.add_argument(
            "--csv",
            action="append",
            default=[],
            metavar="MODALITY=FILE",
            help="a numeric CSV as the stream of MODALITY",
        )
        parser.add_argument(
            "--audio-rate",
            type=int,
            default=AUDIO_RATE,
            metavar="HZ",
            help=f"resample audio to this rate, the one the study's audio encoders use "
            f"(default {AUDIO_RATE}; 0 keeps each file's rate)",
        )

    def episodes(self, args: argparse.Namespace) -> Iterator[Episode]:
        self.safe_class = args.safe_class
        if args.audio_rate < 0 or 0 < args.audio_rate < 1000:
            raise DataError(f"--audio-rate {args.audio_rate}: give a rate of at least 1000 Hz, or 0 to keep the file's")
        return self._episodes(args)

    def _episodes(self, args: argparse.Namespace) -> Iterator[Episode]:
        if args.labels:
            if args.files:
                raise DataError("give either files of one episode or --labels, not both")
            yield from self._from_labels(args.labels, args.audio_rate or None)
            return
        if not args.files and not args.csv:
            raise DataError("nothing to import: give the files of an episode, or --labels LABELS.csv")
        extra = {}
        for item in args.csv:
            modality, _, file = item.partition("=")
            if not file:
                raise DataError(f"--csv {item}: write MODALITY=FILE, e.g. --csv gripper=grip.csv")
            extra[modality] = Path(file)
        first = (args.files or list(extra.values()))[0]
        yield build(
            list(args.files),
            extra,
            episode_id(args.id or first.stem),
            args.label,
            onset_seconds(args.onset, "--onset"),
            args.audio_rate or None,
        )

    def _from_labels(self, labels: Path, audio_rate: int | None) -> Iterable[Episode]:
        rows = read_labels(labels, ("id", "episode"), need_label=False)
        base = labels.parent
        for row in rows:
            files = [base / row.cells[c] for c in MEDIA_COLUMNS if row.cells.get(c)]
            csvs = {
                c: base / v
                for c, v in row.cells.items()
                if v and c not in (*MEDIA_COLUMNS, "id", "episode", "label", "onset")
            }
            eid = row.key or (files[0].stem if files else f"row{row.line}")
            try:
                yield build(files, csvs, episode_id(eid), row.label or "unlabeled", row.onset, audio_rate)
            except DataError as exc:
                raise DataError(f"{labels.name} line {row.line}: {exc}") from None


@hookimpl
def fw_register(registry):
    registry.add("importer", "files", FilesImporter)
