"""Study -> plan: every component resolved, configured and checked to fit together before any work."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ValidationError

from .contract import optional
from .episodes import kind_of, storage_of
from .errors import CompositionError, RegistryError, StudyError
from .registry import Component, Registry, load_registry
from .study import ComponentRef, Study
from .studyfile import attributed, input_problems, study_error


@dataclass
class Step:
    """One configured component of the plan; ``make()`` gives a fresh instance (one per seed)."""

    component: Component
    config: BaseModel

    @property
    def name(self) -> str:
        return self.component.name

    @property
    def tags(self) -> dict[str, Any]:
        """The component's tags; ``tags_for(config)`` may set some per config (e.g. frozen or not)."""
        return {**self.component.tags, **self.component.tags_for(self.config)}

    @property
    def trainer(self) -> str:
        return self.tags.get("trainer", "fit")

    def make(self) -> Any:
        return self.component.make(self.config)


@dataclass
class StreamPlan:
    name: str
    modality: str
    fit: list[Step] = field(default_factory=list)
    neural: list[Step] = field(default_factory=list)
    output: str = "sequence"
    grid_cells: int | None = None  # the frame CNN's grid cells the chain's output still holds in their layout
    outputs: list[str] = field(default_factory=list)  # what the chain gives after each of its steps


@dataclass
class DetectPlan:
    """The detector of Algorithm 1, its streams (fit encoders only, each giving a sequence) and its settings."""

    detector: Step
    streams: dict[str, StreamPlan]
    spec: Any  # the study's DetectSpec

    @property
    def reads(self) -> str:
        """``streams`` (a row of the encoded streams per tick) or ``probabilities`` (the identifier's)."""
        return self.detector.tags.get("input", "streams")


@dataclass
class Plan:
    study: Study
    dataset: Step
    streams: dict[str, StreamPlan]
    fusion: Step | None
    fusion_side: str | None  # "fit" (numpy, before training) or "lightning" (a module) or None
    head: Step
    steps: bool  # the head labels every step (decision: majority-vote)
    detect: DetectPlan | None = None

    @property
    def neural(self) -> bool:
        return self.head.trainer == "lightning"

    # What a pipeline needs of the study, read here: the pipeline reads its plan only, never the study's schema.
    @property
    def train(self) -> Any:
        """The study's ``train:`` settings (TrainSpec)."""
        return self.study.train

    @property
    def decision(self) -> str:
        return self.study.decision

    @property
    def vote(self) -> str:
        return self.study.vote

    @property
    def multi_label(self) -> Any:
        """The study's ``multi_label:`` (None: one class per episode)."""
        return self.study.multi_label

    @property
    def unknown_score(self) -> tuple[str, float] | None:
        """The open-set score and quantile the protocol asks for (``protocol.unknown``/``unknown_score``), or None."""
        protocol = self.study.protocol
        if not (protocol.unknown or protocol.unknown_score):
            return None
        return protocol.unknown_score or "msp", protocol.unknown_quantile

    @property
    def detect_tick(self) -> float:
        """Seconds between the detector's rows: ``detect.tick``, else ``evaluate.online.tick``, else 0.1."""
        study = self.study
        if study.detect is not None and study.detect.tick is not None:
            return float(study.detect.tick)
        online = study.evaluate.online if study.evaluate is not None else None
        return float(online.tick) if online is not None else 0.1


def _resolve(
    registry: Registry, study: Study, kind: str, ref: ComponentRef, where: str, params_where: str | None = None
) -> Step:
    try:
        component = registry.get(kind, ref.name)
    except RegistryError as exc:
        raise attributed(StudyError(study.file, where, str(exc)), study._overrides) from None
    try:
        input_problems(ref.params, component.config, study.file, params_where or f"{where}.{ref.name}")
        try:
            config = component.config.model_validate(ref.params)
        except ValidationError as exc:
            raise study_error(
                study.file, exc, prefix=params_where or f"{where}.{ref.name}", model=component.config
            ) from None
    except StudyError as exc:  # a parameter a --set wrote is that --set's problem
        raise attributed(exc, study._overrides) from None
    return Step(component, config)


def _refuse(study: Study, where: str, why: str) -> CompositionError:
    return CompositionError(f"{study.file or study.name}: {where}: {why}")


def _check_cells(study: Study, where: str, step: Step, grid_cells: int | None) -> int | None:
    """A component that reads a step as the cells of a frame CNN's grid (``cells: N``) needs the N = g x g cells of
    a CNN's ``grid: g`` before it, with only layout-keeping encoders (tag ``cells: keep``) between; returns the cells
    the next component gets."""
    grid = getattr(step.config, "grid", None)
    if grid:
        return int(grid) ** 2
    cells = getattr(step.config, "cells", None)
    if cells:
        if grid_cells is None:
            raise _refuse(
                study,
                where,
                f"cells: {cells} reads each step as the cells of a frame CNN's grid, but no "
                "encoder before it gives grid cells in their layout (put a CNN with grid: g "
                "first, with only standardize or delta between) or drop cells",
            )
        if cells != grid_cells:
            raise _refuse(
                study,
                where,
                f"cells: {cells}, but the frame CNN before it gives {grid_cells} grid cells "
                f"(grid: {round(grid_cells**0.5)}); set cells: {grid_cells}",
            )
        return None  # the cells are read here: what comes out has their layout no more
    return grid_cells if step.tags.get("cells") == "keep" else None


def _stream_plan(registry: Registry, study: Study, sname: str, spec: Any, where: str) -> StreamPlan:
    """One stream's chain resolved and checked link by link."""
    plan = StreamPlan(sname, spec.modality)
    current = "raw"
    if not spec.encoders and storage_of(spec.modality) != "table":
        raise _refuse(
            study,
            where,
            f"a '{spec.modality}' stream is not numeric and needs at least one encoder "
            f"(see `fw plugins` for encoders that accept {spec.modality})",
        )
    if not spec.encoders:
        current = "sequence"
    grid_cells: int | None = None  # the cells of a frame CNN's grid, while the chain keeps their layout
    for i, ref in enumerate(spec.encoders):
        step = _resolve(registry, study, "encoder", ref, f"{where}.encoders[{i}]")
        grid_cells = _check_cells(study, f"{where}.encoders[{i}].{ref.name}", step, grid_cells)
        tags = step.tags
        accepts = tags.get("modality")
        takes = tags.get("input", "raw" if accepts else "sequence")
        if current == "raw":
            ok_modality = accepts == "any" or (accepts and kind_of(spec.modality) in accepts)
            # an encoder that names the modalities it reads takes only those; one that names none, any table
            ok_numeric = not accepts and takes in ("sequence", "any", "raw") and storage_of(spec.modality) == "table"
            if not (ok_modality or ok_numeric):
                wants = f"{', '.join(accepts)} streams" if accepts and accepts != "any" else "numeric features"
                raise _refuse(
                    study,
                    f"{where}.encoders[{i}]",
                    f"encoder '{ref.name}' takes {wants}, but stream '{sname}' is a "
                    f"'{spec.modality}' stream; choose an encoder for {spec.modality}",
                )
        elif takes not in (current, "any"):
            what = "the stream itself (put it first in the chain)" if takes == "raw" else f"{takes} input"
            raise _refuse(
                study,
                f"{where}.encoders[{i}]",
                f"encoder '{ref.name}' takes {what}, but the encoder before it gives a {current}",
            )
        if step.trainer == "fit" and plan.neural:
            raise _refuse(
                study,
                f"{where}.encoders[{i}]",
                f"encoder '{ref.name}' computes fixed features and cannot follow the trainable "
                f"'{plan.neural[-1].name}'; put fit encoders first in the chain",
            )
        (plan.fit if step.trainer == "fit" else plan.neural).append(step)
        output = tags.get("output", "sequence")
        current = "sequence" if current == "raw" and output == "same" else (current if output == "same" else output)
        plan.outputs.append(current)
    plan.output = current
    plan.grid_cells = grid_cells
    return plan


def compose(study: Study, registry: Registry | None = None) -> Plan:
    registry = registry or load_registry()
    dataset = _resolve(
        registry,
        study,
        "dataset",
        ComponentRef(name=study.data.source, params=study.data.params),
        "data.source",
        params_where="data.params",
    )

    streams = {
        sname: _stream_plan(registry, study, sname, spec, f"streams.{sname}") for sname, spec in study.streams.items()
    }

    fusion = None
    fusion_side = None
    outputs = {n: p.output for n, p in streams.items()}
    if study.fusion is None:
        if len(streams) > 1:
            raise _refuse(
                study,
                "fusion",
                f"{len(streams)} streams ({', '.join(streams)}) need a fusion; "
                f"choices: {', '.join(registry.names('fusion'))}",
            )
        head_input = next(iter(outputs.values()))
    else:
        fusion = _resolve(registry, study, "fusion", study.fusion, "fusion")
        try:
            optional(fusion.make(), "check_streams")(list(streams))
        except (ValueError, CompositionError) as exc:
            raise _refuse(study, "fusion", str(exc)) from None
        takes = fusion.tags.get("input", "sequence")
        for n, kind in outputs.items():
            if kind != takes:
                hint = ""
                if takes == "vector":  # a fusion of fixed features pools with `pool`; one inside the model, an lstm
                    hint = (
                        " (end its chain with an encoder that pools it into one vector: pool)"
                        if fusion.tags.get("trainer") == "fit"
                        else " (end its chain with a sequence model such as lstm to pool it)"
                    )
                raise _refuse(study, "fusion", f"'{fusion.name}' fuses {takes}s, but stream '{n}' gives a {kind}{hint}")
        any_neural = any(p.neural for p in streams.values())
        # Fixed features are fused with numpy before training; trainable chains need the fusion's module.
        fusion_side = "lightning" if any_neural else "fit"
        if any_neural and fusion.tags.get("trainer") != "lightning":
            names = [s.name for p in streams.values() for s in p.neural]
            raise _refuse(
                study,
                "fusion",
                f"'{fusion.name}' fuses fixed features before training, but the chains "
                f"end with trainable encoders ({', '.join(names)})",
            )
        head_input = fusion.tags.get("output", "sequence")

    head = _resolve(registry, study, "head", study.head, "head")
    _check_cells(
        study,
        f"head.{head.name}",
        head,
        next(iter(streams.values())).grid_cells if fusion is None and len(streams) == 1 else None,
    )
    htags = head.tags
    if htags.get("input", "sequence") != head_input and htags.get("input") != "any":
        raise _refuse(study, "head", _head_mismatch(study, head, head_input, fusion, streams))
    steps = study.decision == "majority-vote"
    if steps and not htags.get("steps"):
        raise _refuse(
            study,
            "decision",
            f"majority-vote needs a head that labels every step; '{head.name}' gives one "
            "label per episode: use decision: episode",
        )
    if steps and head_input != "sequence":
        raise _refuse(
            study, "decision", "majority-vote needs per-step labels, but the head gets one vector per episode"
        )
    if head.trainer == "fit":
        neural = [s.name for p in streams.values() for s in p.neural]
        if neural:
            raise _refuse(
                study,
                "head",
                f"head '{head.name}' is fitted on fixed features, but the chains hold trainable "
                f"encoders ({', '.join(neural)}); use a neural head or fit encoders",
            )
    if study.train.early_stopping.final == "ensemble" and head.trainer != "lightning":
        raise _refuse(
            study,
            "train.early_stopping.final",
            f"an ensemble of the inner folds' models needs a neural "
            f"head; '{head.name}' is fitted once, without epochs: use "
            "final: refit",
        )
    if study.train.stream_loss > 0 and (
        fusion_side != "lightning"
        or len(streams) < 2
        or head.trainer != "lightning"
        or any(p.output != "vector" or not p.neural for p in streams.values())
    ):
        raise _refuse(
            study,
            "train.stream_loss",
            "a classifier per stream needs two or more streams, each ending in a "
            "trainable encoder that gives a vector, fused inside the model "
            "(late-concat) before a neural head: set it to 0 for this "
            "composition",
        )
    if study.multi_label is not None and (head.trainer != "lightning" or steps):
        raise _refuse(
            study,
            "multi_label",
            f"a set of classes per episode is decided from a neural head's episode "
            f"scores; '{head.name}' is {'fitted' if head.trainer != 'lightning' else ''}"
            f"{' with ' if head.trainer != 'lightning' and steps else ''}"
            f"{'decision: majority-vote' if steps else ''}: use a neural head with "
            "decision: episode",
        )
    return Plan(study, dataset, streams, fusion, fusion_side, head, steps, _detect_plan(registry, study, streams))


def _head_mismatch(study: Study, head: Step, given: str, fusion: Step | None, streams: dict[str, StreamPlan]) -> str:
    """Why the head cannot read what reaches it, naming what gives it (the fusion, or the one stream's chain and the
    encoder that turned it into a vector) and what to change."""
    takes = head.tags.get("input")
    if fusion is not None:
        return f"head '{head.name}' takes {takes}s, but the fusion '{fusion.name}' gives a {given}" + (
            " (a per-step head needs sequence features: use early-window fusion)" if head.tags.get("steps") else ""
        )
    ((sname, plan),) = streams.items()
    chain = [r.name for r in study.streams[sname].encoders]
    text = f"head '{head.name}' takes {takes}s, but stream '{sname}' gives a {given}"
    if chain:
        text += f" (its encoders: [{', '.join(chain)}])"
    pooled = (
        next(
            (
                chain[i]
                for i, kind in enumerate(plan.outputs)
                if kind == given and (i == 0 or plan.outputs[i - 1] != given)
            ),
            None,
        )
        if given == "vector"
        else None
    )
    if pooled is not None:
        return text + (
            f"; '{pooled}' pools the sequence into one vector: take it out of streams.{sname}.encoders, "
            f"or use a head that takes vectors (mlp)"
        )
    if takes == "vector" and given == "sequence":
        return text + f"; end streams.{sname}.encoders with an encoder that pools it into one vector (pool)"
    if head.tags.get("steps"):
        return text + " (a per-step head needs sequence features: use early-window fusion or a sequence encoder)"
    return text


def _detect_plan(registry: Registry, study: Study, streams: dict[str, StreamPlan]) -> DetectPlan | None:
    """The study's ``detect:``: the detector resolved, and the streams it reads (its own, or the study's streams up to
    their first vector or trained encoder), each a chain of fit encoders that gives a sequence."""
    spec = study.detect
    if spec is None:
        return None
    detector = _resolve(registry, study, "detector", spec.detector, "detect.detector")
    if detector.tags.get("input") == "probabilities":
        given = sorted({"streams", "false_alarms", "folds"} & spec.model_fields_set)
        if given:
            raise _refuse(
                study,
                f"detect.{given[0]}",
                f"detector '{detector.name}' reads the identifier's "
                "probabilities with a threshold of its own: "
                f"{', '.join(given)} do not apply; leave them out",
            )
        return DetectPlan(detector, {}, spec)
    if spec.streams:
        own = {n: _stream_plan(registry, study, n, s, f"detect.streams.{n}") for n, s in spec.streams.items()}
        for name, p in own.items():
            if p.neural or p.output != "sequence":
                raise _refuse(
                    study,
                    f"detect.streams.{name}",
                    "a detector reads a row per tick: give the stream fit "
                    "encoders that keep a sequence (no pool, no trained "
                    "encoder)",
                )
        return DetectPlan(detector, own, spec)
    read: dict[str, StreamPlan] = {}
    for name, p in streams.items():
        n = 0
        while n < len(p.fit) and p.outputs[n] == "sequence":
            n += 1
        if (n == 0 and storage_of(p.modality) != "table") or storage_of(p.modality) == "images":
            # a stream whose first encoder pools or trains gives nothing per tick; a frame CNN would run on the
            # decision tick (not off it, as the identifier's): frames need streams of the detector's own
            continue
        read[name] = StreamPlan(name, p.modality, fit=p.fit[:n], outputs=p.outputs[:n])
    if not read:
        raise _refuse(
            study,
            "detect",
            f"detector '{detector.name}' reads the streams tick by tick, but no stream of the "
            "study gives a sequence before it is pooled or trained: give it streams of its "
            "own (detect: {detector: ..., streams: {...}})",
        )
    return DetectPlan(detector, read, spec)


def resolved(study: Study, plan: Plan | None = None) -> dict[str, Any]:
    """The study with every default written out: each field of the study and each parameter of each component
    (what the run used, down to the last default). Loading it back gives the same study."""
    plan = plan or compose(study)

    def ref(step: Step) -> dict[str, Any]:
        return {step.name: step.config.model_dump(mode="json")}

    out = study.model_dump(mode="json")
    out["data"]["params"] = plan.dataset.config.model_dump(mode="json")
    out["streams"] = {
        n: {"modality": p.modality, "encoders": [ref(s) for s in (*p.fit, *p.neural)]} for n, p in plan.streams.items()
    }
    out["head"] = ref(plan.head)
    if plan.fusion is not None:
        out["fusion"] = ref(plan.fusion)
    if plan.detect is not None:
        out["detect"]["detector"] = ref(plan.detect.detector)
        out["detect"]["streams"] = {
            n: {"modality": p.modality, "encoders": [ref(s) for s in p.fit]} for n, p in plan.detect.streams.items()
        }
    for key in ("fusion", "detect", "search", "variants"):  # absent, not a default
        if out.get(key) is None:
            out.pop(key, None)
    return out
