"""`fw predict`: a model saved by `fw run` labels new episodes."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .compose import compose
from .episodes import Episode, Stream
from .dataformat import EPISODE_FILE, MANIFEST, check_episode_folder, open_dataset, read_episode
from .errors import DataError, FwError, cut
from .decision import onset_of
from .pipeline import Pipeline
from .studyfile import study_from_dict
from .tracking import model_of_run


def load_model(ref: str, tracking_uri: str, tmp: Path) -> Pipeline:
    """A model folder (pipeline.json, ...), a split folder holding model/, or an MLflow run id."""
    path = Path(ref)
    folder = (
        path
        if (path / "pipeline.json").is_file()
        else path / "model"
        if (path / "model" / "pipeline.json").is_file()
        else None
    )
    if folder is None:
        if path.exists():
            raise FwError(f"{path} holds no saved model (no pipeline.json)")
        folder = model_of_run(ref, tracking_uri, tmp)
    damaged = _damaged_file(folder)
    if damaged:
        raise FwError(damaged)
    try:
        pipe = Pipeline.load(folder, lambda doc: compose(study_from_dict(doc)))
        pipe.trained_columns = _trained_columns(folder)
        pipe.trained_frame_sizes = _trained_frame_sizes(folder)
        return pipe
    except FwError as exc:
        raise FwError(f"{folder / 'pipeline.json'}: the saved study is refused: {cut(str(exc), 300)}") from None
    except Exception as exc:  # a tampered or foreign file that passed the checks above
        raise FwError(
            f"{folder}: a file of the model does not fit the saved study ({type(exc).__name__}); "
            "save the model again with fw run"
        ) from None


def _trained_columns(folder: Path) -> dict[str, list[str]]:
    """modality -> the table columns the model was trained on (models saved before fw kept them: none known)."""
    path = folder / "streams.json"
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return {v["modality"]: [str(c) for c in v["columns"]] for v in doc.values() if v.get("columns")}
    except (ValueError, TypeError, KeyError, AttributeError):
        raise FwError(f"{path} is not the JSON that fw run writes; save the model again with fw run") from None


def _trained_frame_sizes(folder: Path) -> dict[str, tuple[int, int]]:
    """modality -> the height and width of the frames the model was trained on (where fw run recorded them)."""
    path = folder / "streams.json"
    if not path.is_file():
        return {}
    doc = json.loads(path.read_text(encoding="utf-8"))  # _trained_columns has refused a file that is not JSON
    return {
        v["modality"]: (int(v["frame_size"][0]), int(v["frame_size"][1]))
        for v in doc.values()
        if isinstance(v, dict) and isinstance(v.get("frame_size"), list) and len(v["frame_size"]) == 2
    }


def frame_notes(trained: dict[str, tuple[int, int]], episode: Episode) -> list[str]:
    """What to know before trusting a prediction on frames unlike the training set's: one line per stream whose
    frames have another size (another camera, another renderer: a simulated set's model on a real clip)."""
    notes = []
    for key, stream in episode.streams.items():
        want = trained.get(stream.modality)
        if want is None or not len(stream.data):
            continue
        have = tuple(int(n) for n in np.asarray(stream.data[0]).shape[:2])
        if have != want:
            notes.append(
                f"stream '{key}': its frames are {have[0]} x {have[1]} px, the model was trained on "
                f"{want[0]} x {want[1]} px frames: a camera unlike the training set's makes the answer "
                "unreliable; train on recordings of this camera (fw data import, then fw run)"
            )
    return notes


def check_columns(pipe: Pipeline, episodes: list[Episode]) -> None:
    """Match every table stream's columns by name to the ones the model was trained on: reorder them when only
    their order differs, leave extra ones out, refuse when one is missing."""
    trained = getattr(pipe, "trained_columns", {}) or {}
    for ep in episodes:
        for key, stream in list(ep.streams.items()):
            want = trained.get(stream.modality)
            if not want or stream.columns is None:
                continue
            have = list(stream.columns)
            if have == want:
                continue
            missing = [c for c in want if c not in have]
            if missing:
                raise DataError(
                    f"episode '{ep.id}': stream '{key}' lacks the column(s) {cut(', '.join(missing), 80)} "
                    f"that the model was trained on (it has {cut(', '.join(have), 80)})"
                )
            order = [have.index(c) for c in want]
            ep.streams[key] = Stream(
                stream.modality, stream.times, np.asarray(stream.data)[:, order], columns=list(want)
            )


def _damaged_file(folder: Path) -> str | None:
    """One line naming the first file of a model folder that fw did not write, or None. Never loads a pickle
    (numpy with allow_pickle=False, torch with weights_only=True), and never suggests loading one."""
    doc_path = folder / "pipeline.json"
    try:
        doc = json.loads(doc_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return f"{doc_path} is not the JSON that fw run writes; save the model again with fw run"
    need = {"study": dict, "classes": list, "safe_class": str, "seed": int, "encoder_states": dict}
    if (
        not isinstance(doc, dict)
        or any(not isinstance(doc.get(k), t) for k, t in need.items())
        or not all(isinstance(c, str) for c in doc["classes"])
        or not doc["classes"]
    ):
        return f"{doc_path} lacks the fields fw run writes (study, classes, safe_class, seed, encoder_states)"
    try:
        with np.load(folder / "encoders.npz", allow_pickle=False) as arrays:
            for key in arrays.files:
                arrays[key]
    except Exception:
        return f"{folder / 'encoders.npz'} is not an array file that fw run writes (or it holds objects)"
    model = folder / "model.pt"
    if model.exists():
        import torch

        try:
            state = torch.load(model, map_location="cpu", weights_only=True)
        except Exception:
            return f"{model} is not a state dict of tensors that fw run writes; save the model again with fw run"
        if not isinstance(state, dict):
            return f"{model} is not a state dict of tensors that fw run writes"
    return None


def episodes_at(paths: list[str]) -> list[Episode]:
    """Episode folders (with episode.json) or whole data sets (with dataset.json)."""
    out: list[Episode] = []
    for p in map(Path, paths):
        if (p / EPISODE_FILE).is_file():
            problem = check_episode_folder(p)
            if problem:
                raise DataError(f"{p} is a bad episode: {problem}")
            out.append(read_episode(p))
        elif (p / MANIFEST).is_file():
            data = open_dataset(p)
            if data.problems:
                raise DataError(f"{p} has bad episodes; see `fw data check {p}`:", data.problems)
            out.extend(data.episodes)
        else:
            raise DataError(
                f"{p} is neither an episode folder (episode.json) nor a data set (dataset.json): fw predict reads fw's "
                "episode format (`fw data import` writes recordings in it); a data source's own episodes (a study's "
                "data: block, such as the UCI files) are predicted by `fw run`, which writes every test episode's "
                "prediction (predictions.csv)"
            )
    return out


def segments(times: np.ndarray, labels: list[str]) -> list[dict[str, Any]]:
    """Runs of equal step labels: [{label, start, end, steps}]."""
    out: list[dict[str, Any]] = []
    for t, label in zip(times, labels):
        if out and out[-1]["label"] == label:
            out[-1]["end"], out[-1]["steps"] = float(t), out[-1]["steps"] + 1
        else:
            out.append({"label": label, "start": float(t), "end": float(t), "steps": 1})
    return out


def predict(model: str, paths: list[str], tracking_uri: str) -> list[dict[str, Any]]:
    with tempfile.TemporaryDirectory() as tmp:
        pipe = load_model(model, tracking_uri, Path(tmp))
    episodes = episodes_at(paths)
    missing = {m for m in (s.modality for s in pipe.plan.streams.values()) if any(m not in e.streams for e in episodes)}
    if missing:
        raise DataError(f"the model reads the {', '.join(sorted(missing))} stream(s), which some episodes lack")
    seen: dict[str, int] = {}
    for ep in episodes:
        seen[ep.id] = seen.get(ep.id, 0) + 1
    twice = sorted(e for e, n in seen.items() if n > 1)
    if twice:
        raise DataError(f"episode id(s) given more than once: {cut(', '.join(twice), 120)}")
    check_columns(pipe, episodes)
    results = []
    for ep, p in zip(episodes, pipe.predict(episodes)):
        if not np.all(np.isfinite(np.asarray(p.probs, dtype=np.float64))):
            raise DataError(
                f"episode '{ep.id}': the model gives no finite probabilities for it (its values are "
                "beyond what the model saw in training?); check it with fw data check"
            )
        row: dict[str, Any] = {
            "episode": ep.id,
            "class": pipe.classes[p.pred],
            "probabilities": {c: float(v) for c, v in zip(pipe.classes, p.probs)},
        }
        if p.unknown is not None:  # a model that scores unknown anomalies: above its training-split threshold
            from .openset import UNKNOWN

            d = pipe.detector
            value = p.unknown[d.chosen]
            row["unknown"] = {
                "score": d.chosen,
                "value": value,
                "threshold": d.thresholds[d.chosen],
                "scores": p.unknown,
            }
            if value > d.thresholds[d.chosen]:
                row["known_class"], row["class"] = row["class"], UNKNOWN
        if ep.label in pipe.index:
            row["true"] = ep.label
        notes = frame_notes(getattr(pipe, "trained_frame_sizes", {}) or {}, ep)
        if notes:
            row["notes"] = notes
        if p.step_pred is not None:
            labels = [pipe.classes[i] for i in p.step_pred]
            row["steps"] = segments(p.step_times, labels)
            if p.pred != pipe.index.get(pipe.safe_class):  # per-step heads say when the anomaly started
                row["onset"] = onset_of(p.step_times, p.step_pred, p.pred)
        results.append(row)
    return results
