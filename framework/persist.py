"""A trained pipeline on disk: ``pipeline.json`` (the resolved study, classes, seed, encoder states),
``encoders.npz`` (fit encoders' arrays, no pickles), and ``model.pt`` (a state dict) or the fit head's files;
``unknown.npz`` + ``unknown.json`` when it scores unknown anomalies (framework/openset.py).

The one owner of persistence: it reads and restores a pipeline through :class:`Persisted`, the parts a saved
pipeline is made of, and never imports the pipeline module."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Protocol, TypeVar

import numpy as np

from .contract import Features, Fusion, optional
from .errors import DataError

if TYPE_CHECKING:
    from .compose import Plan


class Persisted(Protocol):
    """What is saved of a fitted pipeline and restored into a fresh one (``fw.framework.pipeline.Pipeline``)."""

    plan: Plan
    classes: list[str]
    safe_class: str
    seed: int
    fit_encoders: dict[str, list[Any]]  # per stream, its fit encoders in chain order (each has state/load_state)
    fusion: Any  # the fusion instance, or None
    head: Any  # the head instance (a fit head saves and loads itself)
    model: Any  # the trained torch model (neural pipelines), else None
    input_dims: dict[str, tuple[int, str]]  # per model input: (feature dimension, "sequence" or "vector")
    detector: Any  # the unknown-anomaly scores and thresholds (framework/openset.py), or None
    detection: Any  # the study's detect: fitted and calibrated (framework/detection.py), or None

    def build_model(self, feats: dict[str, list[Features]]) -> Any:
        """A fresh torch model over features of these dimensions (its weights are then loaded)."""
        ...


P = TypeVar("P", bound=Persisted)


def _put(key: str, state: dict[str, Any], states: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """A component's state under ``key``: its JSON values in ``states``, its arrays in ``arrays`` as ``key.name``."""
    states[key] = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    arrays.update({f"{key}.{k}": v for k, v in state.items() if isinstance(v, np.ndarray)})


def _got(key: str, states: dict[str, Any], arrays: Any) -> dict[str, Any]:
    """What ``_put`` stored under ``key``."""
    state = dict(states.get(key, {}))
    state.update({k[len(key) + 1 :]: arrays[k] for k in arrays.files if k.startswith(key + ".")})
    return state


def save_pipeline(pipe: Persisted, folder: str | Path) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    states: dict[str, Any] = {}
    for name, encoders in pipe.fit_encoders.items():
        for i, enc in enumerate(encoders):
            _put(f"{name}.{i}", enc.state(), states, arrays)
    state = optional(pipe.fusion, "state", Fusion)() if pipe.fusion is not None else {}
    if state:  # a fusion that learnt from the train split (late-stack's classifiers)
        _put("@fusion", state, states, arrays)
    np.savez(folder / "encoders.npz", **arrays)
    doc = {
        "study": pipe.plan.study.to_dict(),
        "classes": pipe.classes,
        "safe_class": pipe.safe_class,
        "seed": pipe.seed,
        "encoder_states": states,
    }
    if pipe.plan.neural:
        import torch
        from .model import Ensemble

        doc["input_dims"] = pipe.input_dims
        if isinstance(pipe.model, Ensemble):  # for the reader; loading counts the members in model.pt
            doc["ensemble"] = {"members": len(pipe.model.members)}
        torch.save(pipe.model.state_dict(), folder / "model.pt")
    else:
        pipe.head.save(folder)
    if pipe.detector is not None:
        pipe.detector.save(folder)
    if pipe.detection is not None:
        save_detection(pipe.detection, folder)
    (folder / "pipeline.json").write_text(json.dumps(doc, indent=1))
    return folder


def load_pipeline(
    folder: str | Path, plan_for: Callable[[dict[str, Any]], Plan], make: Callable[[Plan, list[str], str, int], P]
) -> P:
    """The pipeline saved in ``folder``: ``make(plan, classes, safe_class, seed)`` gives a fresh one (the
    ``Pipeline`` class), ``plan_for`` the plan of the saved study; then every saved state is restored into it."""
    folder = Path(folder)
    doc = json.loads((folder / "pipeline.json").read_text())
    pipe = make(plan_for(doc["study"]), doc["classes"], doc["safe_class"], doc["seed"])
    with np.load(folder / "encoders.npz", allow_pickle=False) as arrays:
        for name, encoders in pipe.fit_encoders.items():
            for i, enc in enumerate(encoders):
                enc.load_state(_got(f"{name}.{i}", doc["encoder_states"], arrays))
        if (
            pipe.fusion is not None
            and pipe.plan.fusion is not None
            and pipe.plan.fusion.tags.get("learns")
            and "@fusion" not in doc["encoder_states"]
        ):
            raise DataError(
                f"{folder / 'pipeline.json'}: no state of the fusion '{pipe.plan.fusion.name}', which learns "
                f"from the train split (a damaged file?): train the model again with fw run"
            )
        if pipe.fusion is not None and "@fusion" in doc["encoder_states"]:
            optional(pipe.fusion, "load_state", Fusion)(_got("@fusion", doc["encoder_states"], arrays))
    if pipe.plan.neural:
        import torch

        shapes = {
            n: [Features(np.zeros((1, d) if k == "sequence" else d, np.float32), None, k)]
            for n, (d, k) in doc["input_dims"].items()
        }
        state = torch.load(folder / "model.pt", weights_only=True)
        pipe.model = pipe.build_model(shapes)
        # an ensemble: as many members as model.pt holds; sigmoid or softmax as the study's head decides
        count = len({k.split(".")[1] for k in state if k.startswith("members.")})
        if count:
            from .model import Ensemble

            multi = pipe.plan.multi_label
            pipe.model = Ensemble(
                [pipe.model, *(pipe.build_model(shapes) for _ in range(count - 1))],
                sigmoid=multi is not None and multi.mode == "sigmoid",
            )
        pipe.model.load_state_dict(state)
    else:
        pipe.head.load(folder)
    from .openset import UnknownDetector

    pipe.detector = UnknownDetector.load(folder)
    if pipe.plan.detect is not None:
        pipe.detection = load_detection(folder, pipe.plan.detect)
    return pipe


def save_detection(fitted: Any, folder: Path) -> None:
    """``detector.json`` (threshold, calibration, the detector's and its streams' encoders' JSON state) and
    ``detector.npz`` (their arrays)."""
    arrays: dict[str, np.ndarray] = {}
    states: dict[str, Any] = {}
    _put("@detector", fitted.detector.state(), states, arrays)
    for name, encoders in fitted.encoders.items():
        for i, enc in enumerate(encoders):
            _put(f"{name}.{i}", enc.state(), states, arrays)
    np.savez(folder / "detector.npz", **arrays)
    doc = {
        "detector": fitted.name,
        "reads": fitted.reads,
        "tick": fitted.tick,
        "threshold": fitted.threshold,
        "calibration": fitted.calibration,
        "dims": fitted.dims,
        "states": states,
    }
    (folder / "detector.json").write_text(json.dumps(doc, indent=1))


def load_detection(folder: Path, plan: Any) -> Any:
    from .detection import FittedDetection, row_width

    doc_path = folder / "detector.json"
    if not doc_path.is_file() or not (folder / "detector.npz").is_file():
        raise DataError(
            f"{folder}: the study has a detector but the model folder has no detector.json/detector.npz "
            "(a damaged or older model?): train the model again with fw run"
        )
    doc = json.loads(doc_path.read_text())
    damaged = f"{doc_path}: damaged ({{}}); train the model again with fw run"
    threshold, tick, dims = doc.get("threshold"), doc.get("tick"), doc.get("dims")
    if not isinstance(threshold, (int, float)) or isinstance(threshold, bool) or not np.isfinite(threshold):
        raise DataError(damaged.format(f"threshold {threshold!r} is not a finite number"))
    if not isinstance(tick, (int, float)) or isinstance(tick, bool) or not 1e-3 <= tick <= 10:
        raise DataError(damaged.format(f"tick {tick!r} is not a number of seconds from 0.001 to 10"))
    if doc.get("detector") != plan.detector.name:
        raise DataError(damaged.format(f"it names detector {doc.get('detector')!r}, the study '{plan.detector.name}'"))
    if (
        not isinstance(dims, dict)
        or set(dims) != set(plan.streams)
        or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in dims.values())
    ):
        raise DataError(
            damaged.format(
                f"its stream dimensions {dims!r} do not match the study's detector streams "
                f"({', '.join(sorted(plan.streams)) or 'none'})"
            )
        )
    detector = plan.detector.make()
    encoders = {n: [s.make() for s in p.fit] for n, p in plan.streams.items()}
    with np.load(folder / "detector.npz", allow_pickle=False) as arrays:
        detector.load_state(_got("@detector", doc["states"], arrays))
        for name, encs in encoders.items():
            for i, enc in enumerate(encs):
                enc.load_state(_got(f"{name}.{i}", doc["states"], arrays))
    fitted = FittedDetection(
        doc["detector"],
        detector,
        doc["reads"],
        float(doc["tick"]),
        float(doc["threshold"]),
        doc["calibration"],
        plan.streams,
        encoders,
        {k: int(v) for k, v in doc["dims"].items()},
    )
    if fitted.reads == "streams":  # the detector's state must take the feed's rows (a file of another model?)
        width = row_width(fitted.dims)
        try:
            fitted.detector.online().push(np.zeros(width))
        except Exception as exc:
            raise DataError(
                damaged.format(
                    f"its detector does not take the {width}-wide rows its streams give "
                    f"({type(exc).__name__}; detector.npz of another model?)"
                )
            ) from None
    return fitted
