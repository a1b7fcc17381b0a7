"""The plugin contract of fw, in one module: the hooks, the component kinds, the tag vocabulary and
one interface per kind and trainer, each optional method with its default.

A plugin is a module that a distribution names under the entry-point group ``fw`` (in its
``pyproject.toml``: ``[project.entry-points.fw] name = "package.module"``) and that implements
:func:`fw_register` (and, if it wants commands of its own, :func:`fw_data_commands`). fw's own
built-in components are registered the very same way::

    from fw.framework.contract import Features, hookimpl

    @hookimpl
    def fw_register(registry):
        registry.add("head", "my-head", MyHead, config=MyHeadConfig,
                     tags={"input": "sequence", "steps": True, "trainer": "lightning"})

``registry.add(kind, name, factory, config=PydanticModel, tags={...})`` checks the component
against this contract at once (``fw.framework.registry.contract_problem``): the kind is known, the tags
are words of :data:`TAGS`, the factory defines the required methods of its kind's interface for its
``trainer`` (the interface's own body does not count) with the arguments the interface gives them, and
the config is strict (``extra="forbid"``, so a misspelt option is an error: derive it from :class:`Config`). The factory is called with
one validated config instance and returns the component; a factory that is a plain function is checked on
what it returns, when it is first built. A factory may also be given as an import path
(``"package.module:Class"``): its module is then imported only when the component is built or checked,
so that listing components or validating a study does not import what the component needs to run.

What flows between components is :class:`Features` (defined in ``features``, imported here): a sequence
(``values`` T x D on a clock, ``times`` T) or a vector (``values`` D). Torch modules that components build receive
padded batches: ``x`` B x T x D with a boolean ``mask`` B x T (True on real steps) for sequences,
``x`` B x D (mask None) for vectors.

The framework asks a component for an optional method through :func:`optional`: the
component's own method when it has one, else the interface's documented default below.
``fw.framework.testing.check_component`` is the conformance suite a plugin author runs.
"""

from __future__ import annotations

import argparse
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Protocol

import numpy as np
import pluggy
from pydantic import BaseModel, ConfigDict

from .episodes import Episode, EpisodeSet, Stream
from .features import FeatureKind as FeatureKind  # re-exported: what flows between components is part of the contract
from .features import Features as Features
from .features import features_problem as features_problem
from .features import probabilities_problem as probabilities_problem

if TYPE_CHECKING:
    from .registry import Registry

PROJECT = "fw"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


class Config(BaseModel):
    """The base of every component's config: strict (``extra="forbid"``), so a misspelt option is an error, not a
    default silently kept. ``class MyHeadConfig(Config): hidden: int = Field(64, ge=1)``."""

    model_config = ConfigDict(extra="forbid")


# ---- hooks ------------------------------------------------------------------------------------
class Registrar(Protocol):
    """What :func:`fw_register` receives: the registry's add-only view, which records the plugin as the source."""

    def add(
        self,
        kind: str,
        name: str,
        factory: Any,
        config: Any = ...,
        tags: dict[str, Any] | None = None,
        doc: str | None = None,
    ) -> None:
        """Register one component: ``factory`` (a class, a function, or an import path ``"module:Class"``) called
        with a validated ``config`` instance builds it; ``tags`` are words of :data:`TAGS`. The component is checked
        against its kind's interface at once (a class) or when first built (a function, an import path)."""


@hookspec
def fw_register(registry: Registrar) -> None:
    """Add components: ``registry.add(kind, name, factory, config=PydanticModel, tags={...})`` once each."""


@hookspec
def fw_data_commands(commands: "argparse._SubParsersAction", registry: "Registry") -> None:
    """Add subcommands to ``fw data`` (e.g. a simulator's ``fw data simulate``).

    ``sp = commands.add_parser(NAME, help=...)``; add its options; ``sp.set_defaults(func=f)``
    where ``f(args) -> int`` is the exit status. Raise an ``FwError`` for a mistake the user can fix.
    """


# ---- what flows between components: Features (features.py, imported above), and what Grad-CAM needs ----
@dataclass
class GradCam:
    """What Grad-CAM needs from a frame encoder (see :meth:`FitEncoder.gradcam`).

    ``frames(stream) -> (frames, times)``: the frames the encoder encodes, one per feature row;
    ``pixels(frames) -> N x 3 x S x S`` float32, what its network takes;
    ``to_rgb(pixels_of_one) -> S x S x 3`` in [0, 1], for the overlay;
    ``network``: images -> N x D (None when the CNN is trained inside the model);
    ``layer``: the convolution block whose activations Grad-CAM weighs.
    """

    frames: Callable[[Stream], tuple[list[np.ndarray], np.ndarray]]
    pixels: Callable[[list[np.ndarray]], np.ndarray]
    to_rgb: Callable[[np.ndarray], np.ndarray]
    layer: Any
    network: Any = None


# ---- interfaces: one per kind and trainer -------------------------------------------------------
class Interface:
    """Methods listed in ``required`` must exist, defined by the component (or a base of its own, not one of these
    interfaces), and take the arguments written here; every other public method here is optional, and the body is
    its default (what fw does when the component does not define it)."""

    required: tuple[str, ...] = ()
    # the config fields that bound the memory a run takes (a frame size, a frame rate, a layer's width): what fw's
    # out-of-memory hint tells the user to lower. Default: none.
    memory_params: tuple[str, ...] = ()

    @classmethod
    def tags_for(cls, config: Any) -> dict[str, Any]:
        """Tags that depend on the config (e.g. a CNN is ``frozen`` or trained). A factory registered by import path
        has them on its config class (the same classmethod), so they are known without importing it. Default: none."""
        return {}

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        """Parameters the conformance suite builds the component with: small, fast and offline.
        Default: the config's defaults."""
        return {}


class Dataset(Interface):
    """Kind ``dataset``: gives the episodes of a study (``data: {source: NAME, params: ...}``)."""

    required = ("open",)

    def open(self, base_dir: Path) -> EpisodeSet:
        """The episodes; ``base_dir`` is the study file's folder (for relative paths)."""
        raise NotImplementedError

    def preview(self, base_dir: Path) -> Any:
        """A ``fw.framework.episodes.DataPreview`` (labels, groups, modalities) known without reading the episodes,
        for ``fw validate``. Default: None (the data are checked when ``fw run`` opens them)."""
        return None


class Importer(Interface):
    """Kind ``importer``: ``fw data import NAME --out DIR ...`` turns a robot's recordings into episodes."""

    required = ("add_arguments", "episodes")
    safe_class: str = "safe"  # the class of episodes without anomaly, known once ``episodes`` has returned
    classes: tuple[str, ...] = ()  # the classes in the order the recordings declare them (a set fw exported), known
    # once ``episodes`` has returned; (): the labels in the order the episodes bring them

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Its command-line options (``--out`` is fw's)."""

    def episodes(self, args: argparse.Namespace) -> Iterable[Episode]:
        """Validate the arguments now; build each episode when the iterator reaches it."""
        raise NotImplementedError


class Exporter(Interface):
    """Kind ``exporter``: ``fw data export NAME DATA --out DIR`` writes a data set in another format."""

    required = ("add_arguments", "export")

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Its command-line options (the data set and ``--out`` are fw's)."""

    def export(self, data: EpisodeSet, out: Path, args: argparse.Namespace) -> list[str]:
        """Write ``data`` into the new folder ``out``, all or nothing; return notes on what was converted
        (resampled, left out)."""
        raise NotImplementedError


class Source(Interface):
    """Kind ``source``: one episode as it happens, for ``fw monitor`` (a replayed recording, a live simulation,
    a robot). Its config fields become ``fw monitor`` options."""

    required = ("open",)

    def open(self, hints: dict[str, Any]) -> Any:
        """A ``fw.framework.messages.LiveEpisode``: the messages in time order. ``hints`` says what the model
        reads (``modalities``) and may carry what it was trained on."""
        raise NotImplementedError


class _Encoder(Interface):
    def preflight(self) -> None:
        """Fail now, before any work, if the run would fail later (e.g. missing weights). Default: nothing."""

    def online(self) -> Any:
        """A stepper for ``fw monitor`` that takes each new piece of a stream once (see fw.framework.steppers).
        Default: None (fw transforms the whole prefix at every tick)."""
        return None

    def gradcam(self, module: Any = None) -> GradCam | None:
        """What Grad-CAM needs, for a frame CNN; ``module`` is the module this encoder built when it is
        trained with the model, else None. Default: None (nothing for Grad-CAM to look at)."""
        return None

    def parameter_count(self) -> int:
        """Parameters of a fixed network this encoder runs outside the trained model (Table 6.3: a frozen
        frame CNN); what it builds into the model is counted there. Default: 0."""
        return 0


class FitEncoder(_Encoder):
    """Kind ``encoder``, ``trainer: fit``: fitted on the train split, then a pure ``transform``.
    Runs before neural training; with tag ``frozen: True`` its output is cached on disk."""

    required = ("fit", "transform", "state", "load_state")

    def fit(self, inputs: list[Any], episodes: list[Episode]) -> None:
        """Learn from the train split (``inputs``: streams, or the previous encoder's Features)."""

    def transform(self, item: Any) -> Features:
        """One episode's stream (or Features) -> Features."""
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        """What ``fit`` learnt, as numpy arrays and JSON values (saved without pickles)."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what ``state`` returned."""

    def cache_token(self) -> str:
        """Extra identity of a frozen encoder's output in the feature cache (e.g. a digest of its weights).
        Default: '' (name and config identify it)."""
        return ""

    def score(self, episodes: list[Episode]) -> dict[str, float]:
        """Metrics about itself on test episodes (logged per split). Default: none."""
        return {}


class TrainableEncoder(_Encoder):
    """Kind ``encoder``, ``trainer: lightning``: builds a torch module trained with the whole model."""

    required = ("build",)

    def build(self, in_dim: int) -> Any:
        """A torch module with attribute ``out_dim``: (x, mask) -> B x T x out_dim, or B x out_dim for
        ``output: vector``. Modules may set ``last_attention`` (B x T) for the attention plots, and give
        ``online()`` -> a stepper for ``fw monitor`` (see fw.framework.steppers)."""
        raise NotImplementedError

    def prepare(self, stream: Stream) -> Features:
        """A raw stream as the module's input, when this encoder is first in its chain.
        Default: a numeric stream as it is (:meth:`Features.from_stream`)."""
        return Features.from_stream(stream)


class Fusion(Interface):
    """Kind ``fusion``, ``trainer: fit``: combines one episode's streams (numpy, before training). One that learns
    from the train split says so with tag ``learns: True`` and then defines ``fit``, ``state`` and ``load_state``."""

    required: tuple[str, ...] = ("combine",)

    def combine(self, features: dict[str, Features]) -> Features:
        raise NotImplementedError

    def check_streams(self, names: list[str]) -> None:
        """Called by ``fw validate`` with the study's stream names, in order: raise ``ValueError`` saying what to
        change when this fusion cannot fuse them (a role naming a missing stream). Default: any streams."""

    def bind(self, classes: list[str], safe_class: str) -> None:
        """Called once with the classes ``fit``'s ``y`` indexes (a fusion that learns from labels). Default: nothing."""

    def fit(
        self, features: dict[str, list[Features]], y: np.ndarray, groups: list[str] | None = None
    ) -> list[Features] | None:
        """Learn from the train split (tag ``learns: True``, ``trainer: fit`` only; ``features``: every stream's Features of its
        episodes, ``y``: their class indices, ``groups``: what must stay together in any fold — an episode's
        recording group, or the episode a prefix cut was cut from). Return the train episodes' fused Features where
        they must differ from ``combine`` of each (a stacking fusion's out-of-fold outputs), or None. Default:
        nothing to learn."""
        return None

    def state(self) -> dict[str, Any]:
        """What ``fit`` learnt, as numpy arrays and JSON values (saved with the pipeline, no pickles). Default: {}."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what ``state`` returned. Default: nothing."""

    def online(self) -> Any:
        """A stepper for ``fw monitor`` (see fw.framework.steppers). Default: None (fw fuses the whole prefix)."""
        return None

    def parameter_count(self) -> int:
        """After ``fit``: how many numbers it learnt (a stacking fusion's per-stream weights), counted with the
        pipeline's trained parameters. Default: 0."""
        return 0


class ModuleFusion(Fusion):
    """Kind ``fusion``, ``trainer: lightning``: ``combine`` for fixed features, ``build`` inside the model."""

    required: tuple[str, ...] = ("combine", "build")

    def build(self, in_dims: dict[str, int]) -> Any:
        """A torch module with ``out_dim``: dict of stream vectors B x D -> B x out_dim."""
        raise NotImplementedError


class FitHead(Interface):
    """Kind ``head``, ``trainer: fit``: a scikit-learn style classifier on fixed features."""

    required = ("fit", "predict_proba", "save", "load")

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        """``y``: episode class indices; ``y_steps``: per-step ones (for ``steps: True``)."""

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        """N x C episode class probabilities."""
        raise NotImplementedError

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        """Per-step class indices; required with tag ``steps: True``."""
        raise NotImplementedError

    def parameter_count(self) -> int:
        """After ``fit``: how many numbers the classifier learnt (weights, a tree's thresholds and leaf values, an
        HMM's probabilities), the pipeline's trained parameters as a network's are. Default: 0 (not counted)."""
        return 0

    def save(self, folder: Path) -> None:
        """Write the fitted model in a safe format (no pickles)."""

    def load(self, folder: Path) -> None:
        """Read what ``save`` wrote."""

    def bind(self, classes: list[str], safe_class: str) -> None:
        """Called with the data set's classes before ``fit``. Default: nothing."""

    def use_seed(self, seed: int) -> None:
        """Called with the split's seed before ``fit``, for a head that draws at random (a forest's bootstrap
        samples, random convolution kernels): the study's seed fixes the model as it fixes the split. Default:
        nothing."""

    def online(self) -> Any:
        """A stepper for ``fw monitor`` (see fw.framework.steppers). Default: None (fw labels the whole prefix)."""
        return None

    def logits(self, X: list[Features]) -> np.ndarray:
        """N x C scores before normalisation, for the energy unknown-anomaly score. Default: the log of
        ``predict_proba`` (then the energy is the same for every episode: define it for a useful energy score)."""
        return np.log(np.clip(np.asarray(self.predict_proba(X), dtype=np.float64), 1e-12, None))

    def embed(self, X: list[Features]) -> np.ndarray:
        """N x D: where the distance-based unknown-anomaly scores (Mahalanobis, kNN) measure. Default: the head's
        input, averaged over the steps of a sequence."""
        return np.stack([np.asarray(f.values, dtype=np.float64).reshape(-1, f.dim).mean(axis=0) for f in X])


class NeuralHead(Interface):
    """Kind ``head``, ``trainer: lightning``: builds the model's last torch module."""

    required = ("build",)

    def build(self, in_dim: int, n_classes: int, steps: bool) -> Any:
        """A torch module: (x, mask) -> logits B x T x C when ``steps`` else B x C."""
        raise NotImplementedError

    def embedding(self, module: Any, x: Any, mask: Any) -> Any:
        """The representation the module's last layer reads, B x D (one row per episode), where the distance-based
        unknown-anomaly scores (Mahalanobis, kNN) measure; ``module`` is what ``build`` returned, ``x``/``mask`` its
        input. Default: the head's input (the fused features), averaged over the valid steps of a sequence."""
        if x.ndim == 2:
            return x
        if mask is None:
            return x.mean(dim=1)
        m = mask.to(x.dtype)[:, :, None]
        return (x * m).sum(dim=1) / m.sum(dim=1).clamp(min=1)


class Stepper(Interface):
    """What an ``online()`` returns (of an encoder, a fusion, a fit head, or a torch module an encoder or head
    built): it takes each new piece of a stream once, for ``fw monitor`` (see fw.framework.steppers). Not a kind:
    steppers are not registered. The attributes below are optional, with these defaults."""

    required = ("push",)
    exact_rows: bool = (
        False  # the rows it gave never change later (else: the whole sequence is labelled again at the end)
    )
    lag_s: float = 0.0  # how far (s) its newest output lies behind its newest input (a window it waits for)
    background: bool = False  # its push is heavy (a CNN forward): fw runs it in a worker thread, off the decision tick

    def push(self, item: Any) -> Any:
        """The new input (a chunk of a stream, new Features or tensor rows) -> the new output rows, the current
        vector, or None (nothing yet)."""
        raise NotImplementedError

    def finish(self) -> Any:
        """What only the end of the stream releases (the rows a window still held back). Default: None."""
        return None


class Decision(Interface):
    """The study's ``decision``: per-step class indices of one episode -> its class (framework/decision.py)."""

    required = ("decide",)

    def decide(self, step_pred: np.ndarray, n_classes: int, safe: int | None) -> tuple[int, np.ndarray]:
        """(the episode's class index, the vote share of every class)."""
        raise NotImplementedError


class Detector(Interface):
    """Kind ``detector``, Algorithm 1's first stage: watches the episode tick by tick and says *that* something went
    wrong (the identifier then says what). fw feeds it one row per tick (``tick`` s apart): with tag ``input: streams``
    the streams it reads (the study's ``detect.streams``, by default each of the study's streams up to its first
    vector or trained encoder) after their fit encoders, each stream as the mean and the maximum of its rows in the
    tick (its last row held when none arrived); with ``input: probabilities`` the identifier's class probabilities.
    Tag ``fit_on``: ``safe`` (fitted on safe executions only) or ``all`` (every training episode, with its class and
    onset). Tag ``refit`` (default True) says whether its scores keep their scale when it is fitted again (see
    framework/detection.py). A score at or above the threshold is an alarm. The threshold is the detector's own where it gives one
    (:meth:`threshold`), else fw calibrates it on safe training episodes held out from the fit, for the false-alarm
    budget the study states (``detect.false_alarms``); threshold and calibration are saved with the model."""

    required = ("fit", "online", "state", "load_state")

    def bind(self, classes: list[str], safe_class: str) -> None:
        """Called with the data set's classes before ``fit`` (a detector on the identifier's probabilities needs
        the safe class). Default: nothing."""

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        """``X``: each training episode's rows (T x D, one per tick); ``y``: their class indices; ``onsets``: the
        index of the first tick at or after the true onset (None: safe, or not known)."""

    def online(self) -> Any:
        """A stepper whose ``push(row)`` takes one tick's row (D) and gives that tick's score (higher: more
        anomalous; nan: nothing to say yet), at a cost that does not grow with the episode."""
        raise NotImplementedError

    def scores(self, X: np.ndarray) -> np.ndarray:
        """The T scores of one episode's rows, as ``online()`` gives them tick by tick. Default: the stepper over
        the rows (define it where a whole-sequence computation is faster; it must equal the stepper's)."""
        stepper = self.online()
        return np.array([stepper.push(row) for row in np.asarray(X, dtype=np.float64)], dtype=np.float64)

    def threshold(self) -> float | None:
        """A threshold of the detector's own (a rule's fixed probability); None: fw calibrates one. Default: None."""
        return None

    def state(self) -> dict[str, Any]:
        """What ``fit`` learnt, as numpy arrays and JSON values (saved with the pipeline, no pickles)."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what ``state`` returned."""


# ---- kinds and tags ---------------------------------------------------------------------------------
REQUIRED = object()  # a tag a component of that kind must give


@dataclass(frozen=True)
class Kind:
    """One component kind: its interface per ``trainer`` tag (key None: the kind has no trainer), and the
    tags it understands with their defaults (:data:`REQUIRED`: the component must give it)."""

    name: str
    doc: str
    interfaces: dict[str | None, type[Interface]]
    tags: dict[str, Any]

    def interface(self, tags: dict[str, Any]) -> type[Interface]:
        return self.interfaces[tags.get("trainer") if "trainer" in self.tags else None]


# Adding a kind is one entry here (and its interface above); registry, CLI and checks follow.
KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind("dataset", "gives episodes", {None: Dataset}, {"modality": "any"}),
        Kind(
            "encoder",
            "turns a stream into features",
            {"fit": FitEncoder, "lightning": TrainableEncoder},
            {"trainer": REQUIRED, "modality": None, "input": None, "output": "sequence", "frozen": False},
        ),
        Kind(
            "fusion",
            "combines the encoded streams",
            {"fit": Fusion, "lightning": ModuleFusion},
            {"trainer": REQUIRED, "input": "sequence", "output": "sequence", "learns": False},
        ),
        Kind(
            "head",
            "the classifier",
            {"fit": FitHead, "lightning": NeuralHead},
            {"trainer": REQUIRED, "input": "sequence", "steps": False},
        ),
        Kind("importer", "imports recordings with `fw data import`", {None: Importer}, {}),
        Kind("exporter", "writes a data set in another format with `fw data export`", {None: Exporter}, {}),
        Kind("source", "gives one episode as it happens, for `fw monitor`", {None: Source}, {}),
        Kind(
            "detector",
            "watches the stream tick by tick and says that something went wrong (Algorithm 1)",
            {None: Detector},
            {"input": "streams", "fit_on": "safe", "refit": True},
        ),
    )
}

# The tag vocabulary: every tag a component may give, with the values it may take (None: any value).
TAGS: dict[str, tuple[tuple[Any, ...] | None, str]] = {
    "trainer": (
        ("fit", "lightning"),
        "fit: a scikit-learn style object fitted on the train split; "
        "lightning: builds a torch module trained end to end",
    ),
    "modality": (
        None,
        "encoders: the stream modalities accepted as raw input (a tuple, or 'any'); datasets: the modalities they give",
    ),
    "input": (
        ("raw", "sequence", "vector", "any", "streams", "probabilities"),
        "what it takes; an encoder with `modality` takes raw streams unless it says otherwise; a detector: "
        "streams (the encoded streams, a row per tick) or probabilities (the identifier's, each tick)",
    ),
    "output": (("sequence", "vector", "same"), "what it gives (same: as its input)"),
    "frozen": ((True, False), "a fit encoder whose output does not depend on the train split: cached on disk"),
    "steps": ((True, False), "a head that labels every step (for decision: majority-vote)"),
    "learns": ((True, False), "a fit fusion that learns from the train split (it defines fit, state and load_state)"),
    "fit_on": (("safe", "all"), "a detector fitted on safe executions only, or on every training episode"),
    "refit": (
        (True, False),
        "a detector whose scores keep their scale from one fit to the next (True: refitted on "
        "every fit episode after calibration) or not (False: the detector fitted without the "
        "first calibration fold runs, with the threshold of that fold's held-out episodes)",
    ),
    "cells": (
        ("keep",),
        "an encoder whose output keeps a frame CNN's grid cells in their layout (channels, cells "
        "fastest), so a later `cells: N` can still read them",
    ),
}


def resolved_tags(kind: str, tags: dict[str, Any]) -> dict[str, Any]:
    """The component's tags with its kind's defaults filled in."""
    spec = KINDS[kind]
    out = {k: v for k, v in spec.tags.items() if v is not REQUIRED and v is not None}
    if kind == "encoder":  # an encoder that names modalities reads raw streams
        out["input"] = "raw" if tags.get("modality") else "sequence"
    out.update(tags)
    return out


def required_methods(interface: type[Interface], tags: dict[str, Any]) -> list[str]:
    """The methods a component of ``interface`` with these tags must define."""
    required = list(interface.required)
    if interface is FitHead and tags.get("steps"):
        required.append("predict_steps")
    if interface is Fusion and tags.get("learns"):
        required += ["fit", "state", "load_state"]
    return required


def _own(cls: type, name: str) -> Any:
    """``name`` as ``cls`` or a base of its own defines it (an interface of this module defines nothing for it)."""
    for base in cls.__mro__:
        if base is object or (issubclass(base, Interface) and base.__module__ == __name__):
            continue
        if name in vars(base):
            return vars(base)[name]
    return None


def _arity_problem(cls: type, name: str, raw: Any, interface: type[Interface]) -> str | None:
    """Why ``cls.name`` cannot be called as ``interface.name`` is (with every positional argument it declares)."""
    wanted = [
        p
        for p in inspect.signature(getattr(interface, name)).parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    args = wanted if isinstance(inspect.getattr_static(interface, name), (classmethod, staticmethod)) else wanted[1:]
    try:
        signature = inspect.signature(getattr(cls, name))
    except (TypeError, ValueError):  # a builtin or extension type without a signature: nothing to check
        return None
    own_args = [None] * (len(args) + (0 if isinstance(raw, (classmethod, staticmethod)) else 1))
    try:
        signature.bind(*own_args)
    except TypeError:
        said = ", ".join(p.name for p in args)
        return f"has {name}{signature}, which cannot be called as {name}({said})"
    return None


def missing_methods(factory: Any, interface: type[Interface], tags: dict[str, Any]) -> list[str]:
    """Required methods of ``interface`` that ``factory`` (a class, or the class of what a function factory built)
    does not define itself: the interface's own body does not count."""
    cls = factory if isinstance(factory, type) else type(factory)
    return [
        m
        for m in required_methods(interface, tags)
        if not callable(_own(cls, m)) and not isinstance(_own(cls, m), (classmethod, staticmethod))
    ]


def method_problems(factory: Any, interface: type[Interface], tags: dict[str, Any]) -> list[str]:
    """What is wrong with ``factory``'s required methods (a class, or an instance a function factory built): each
    missing one by name, and each that cannot take the interface's arguments."""
    cls = factory if isinstance(factory, type) else type(factory)
    missing = missing_methods(cls, interface, tags)
    out = [f"lacks {', '.join(missing)}"] if missing else []
    for m in required_methods(interface, tags):
        if m not in missing:
            problem = _arity_problem(cls, m, _own(cls, m), interface)
            if problem:
                out.append(problem)
    return out


def optional(component: Any, name: str, interface: type[Interface] | None = None) -> Any:
    """The component's own optional method ``name`` (or attribute, e.g. a stepper's ``exact_rows``), or the
    documented default of ``interface`` (a method bound to the component, or the attribute's default value).
    Without ``interface``: the one interface that documents ``name``; a name several interfaces document (``fit``,
    ``online``, ``bind``, ``state``) needs the interface said."""
    own = getattr(component, name, None)
    if own is not None:
        return own
    if interface is None:
        interfaces = _DOCUMENTED.get(name, [])
        if len(interfaces) != 1:
            raise TypeError(
                f"optional({name!r}): "
                + (
                    f"documented by {', '.join(i.__name__ for i in interfaces)}; say which interface"
                    if interfaces
                    else "no interface has it"
                )
            )
        interface = interfaces[0]
    try:
        default = _DEFAULTS[(interface, name)]
    except KeyError:
        raise TypeError(f"{interface.__name__} has no optional {name!r}") from None
    if not callable(default) and not isinstance(default, (classmethod, staticmethod)):
        return default
    return default.__get__(component) if not isinstance(component, type) else default.__get__(None, component)


INTERFACES: tuple[type[Interface], ...] = (
    *dict.fromkeys(i for kind in KINDS.values() for i in kind.interfaces.values()),
    Stepper,
    Decision,
)


def _defaults() -> tuple[dict[tuple[type[Interface], str], Any], dict[str, list[type[Interface]]]]:
    """Each interface's optional methods and attributes with their defaults, keyed by (interface, name); and which
    interfaces document each name (as a default or as a required method)."""
    defaults: dict[tuple[type[Interface], str], Any] = {}
    documented: dict[str, list[type[Interface]]] = {}
    for interface in INTERFACES:
        for cls in interface.__mro__:
            for name, value in vars(cls).items():
                if name.startswith("_") or name == "required" or (interface, name) in defaults:
                    continue
                if name in interface.required:
                    documented.setdefault(name, []).append(interface)
                elif callable(getattr(interface, name, None)) or isinstance(value, (bool, int, float, str, tuple)):
                    defaults[(interface, name)] = value
                    documented.setdefault(name, []).append(interface)
    for name, interfaces in documented.items():
        documented[name] = list(dict.fromkeys(interfaces))
    # a default shared through a common base (Interface.tags_for, _Encoder.preflight) is one default: not ambiguous
    for name, interfaces in list(documented.items()):
        values = {id(defaults.get((i, name))) for i in interfaces}
        if len(values) == 1 and (interfaces[0], name) in defaults:
            documented[name] = interfaces[:1]
    return defaults, documented


_DEFAULTS, _DOCUMENTED = _defaults()
