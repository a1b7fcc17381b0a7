"""The one pipeline interface: fit on the train split, predict episodes (and steps) on the test split.

Fit encoders run first on each stream (frozen ones through the feature cache); a numpy fusion then
joins the streams; the rest — trainable encoders, a module fusion and a neural head — is one torch
model trained by Lightning (``epochs.py``, ``training.py``). A fit head (scikit-learn style) replaces the neural
part. The decision (majority vote) is ``decision.py``; save/load is ``persist.py``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

from .cache import FeatureCache, chain_token
from .compose import Plan
from .contract import Features, FitEncoder, FitHead, Fusion, features_problem, optional, probabilities_problem
from .decision import Prediction, decide_set, decision_for, predictions
from .episodes import Episode, Stream
from .errors import ComponentError, DataError, FwError, cut, first_line
from .persist import load_pipeline, save_pipeline

EpochCallback = Callable[[int, dict[str, float]], None]


@contextmanager
def blamed(step: Any, component: str, doing: str) -> Iterator[None]:
    """An exception a third-party plugin's component raises, as one line naming the component, what it was doing and
    its package; fw's own components keep their traceback (a bug of fw, to report)."""
    try:
        yield
    except (FwError, MemoryError):
        raise
    except Exception as exc:
        source = getattr(getattr(step, "component", None), "source", "fw")
        if source == "fw" or "allocate memory" in str(exc):  # torch's out-of-memory: the CLI says what to shrink
            raise
        line = first_line(exc)
        raise ComponentError(
            f"{component}, of the plugin '{source}', failed {doing}: {type(exc).__name__}"
            f"{': ' + cut(line, 200) if line else ''}; fix the plugin (or report it to its authors), or "
            "remove it from the study"
        ) from exc


if TYPE_CHECKING:  # epochs imports torch: only where a model trains
    from .epochs import TrainingLines

__all__ = ["Pipeline", "Prediction"]


def fold_groups(episodes: list[Episode], always: bool = False) -> list[str] | None:
    """What must stay on one side of any split inside the train split: an episode's recording group, else the episode
    a prefix cut came from (``train.prefixes``: ``ID@t``), else the episode itself. None (no groups: stratified
    splits) when no episode has a group and none is a cut, unless ``always``."""
    cuts = any("@" in e.id for e in episodes)
    if not always and not cuts and not all(e.group for e in episodes):
        return None
    return [e.group or e.id.rsplit("@", 1)[0] for e in episodes]


class Pipeline:
    """A plan made concrete for one seed."""

    def __init__(
        self,
        plan: Plan,
        classes: list[str],
        safe_class: str,
        seed: int = 0,
        fingerprint: str | None = None,
        cache: FeatureCache | None = None,
    ):
        self.plan = plan
        self.fingerprint = fingerprint
        self.cache = cache if cache is not None else (FeatureCache() if fingerprint else None)
        self.classes, self.safe_class, self.seed = list(classes), safe_class, seed
        self.index = {c: i for i, c in enumerate(self.classes)}
        self.fit_encoders = {n: [s.make() for s in p.fit] for n, p in plan.streams.items()}
        self.fusion = plan.fusion.make() if plan.fusion else None
        if self.fusion is not None and plan.fusion_side == "fit":
            optional(self.fusion, "bind", Fusion)(self.classes, safe_class)
        self.head = plan.head.make()
        if plan.head.trainer == "fit":
            optional(self.head, "bind", FitHead)(self.classes, safe_class)
            optional(self.head, "use_seed", FitHead)(seed)
        self._preparers: dict[str, Any] = {}
        self.timing: dict[str, float] = {}  # seconds: feature extraction, training (per epoch), last predict
        self.model: Any = None
        self.input_dims: dict[str, tuple[int, str]] = {}  # set by build_model
        self.history: list[dict[str, float]] = []
        self.world_size = 1  # processes that trained the model (DDP)
        self.notes: dict[str, Any] = {}  # how training went, logged with the split (e.g. how epochs were chosen)
        self.detector: Any = None  # the unknown-anomaly scores and thresholds (framework/openset.py), when asked for
        self.detection: Any = None  # the study's detect: fitted and calibrated (framework/detection.py)

    # ---- features ----------------------------------------------------------------------
    def _stream_inputs(self, episodes: list[Episode], name: str) -> list[Any]:
        modality = self.plan.streams[name].modality
        out = []
        for ep in episodes:
            stream = ep.streams.get(modality)
            if stream is None:
                raise DataError(f"episode '{ep.id}' has no '{modality}' stream (it has {', '.join(ep.streams)})")
            out.append(stream)
        return out

    def _frozen_prefix(self, name: str, episodes: list[Episode]) -> tuple[list[Any], int]:
        """The stream's inputs after its leading frozen encoders, from the feature cache where it has them."""
        steps = self.plan.streams[name].fit
        encoders = self.fit_encoders[name]
        n = 0
        while n < len(steps) and steps[n].tags.get("frozen"):
            n += 1
        items: list[Any] = self._stream_inputs(episodes, name)
        if n == 0:
            return items, 0
        chain = [chain_token(s.name, s.config, e) for s, e in zip(steps[:n], encoders[:n])]
        modality = self.plan.streams[name].modality
        use_cache = self.cache is not None and self.fingerprint is not None
        out = []
        for ep, item in zip(episodes, items):
            key = self.cache.key(self.fingerprint, ep.id, modality, chain) if use_cache else ""
            feats = self.cache.get(key) if use_cache else None
            if feats is None:
                for i, enc in enumerate(encoders[:n]):
                    item = self._transform(enc, name, i, ep, item)
                feats = item
                if use_cache:  # checked first: a bad output never reaches the cache
                    self.cache.put(key, feats)
            out.append(feats)
        return out, n

    def features(self, episodes: list[Episode], fit: bool = False) -> dict[str, list[Features]]:
        """Run every fit encoder (fitting it first when ``fit``) and a numpy fusion; frozen ones through the cache."""
        per_stream: dict[str, list[Features]] = {}
        for name, encoders in self.fit_encoders.items():
            items, done = self._frozen_prefix(name, episodes)
            for i, enc in enumerate(encoders[done:], done):
                if fit:
                    step = self.plan.streams[name].fit[i]
                    with blamed(step, f"encoder '{step.name}' (stream '{name}', encoders[{i}])", "fitting"):
                        enc.fit(items, episodes)
                items = [self._transform(enc, name, i, ep, x) for x, ep in zip(items, episodes)]
            per_stream[name] = [
                x if isinstance(x, Features) else self._raw_features(name, x, ep) for x, ep in zip(items, episodes)
            ]
        if self.fusion is not None and self.plan.fusion_side == "fit":
            fused = None
            if fit:  # a fusion that learns (late-stack's classifiers) is training: timed as such in fit()
                start = time.perf_counter()
                # a group stays in one fold: the episode's recording group, else the episode a prefix cut came from
                groups = fold_groups(episodes, always=True)
                fused = optional(self.fusion, "fit", Fusion)(
                    per_stream, np.array([self.index[e.label] for e in episodes]), groups
                )
                self.timing["fusion_fit_s"] = time.perf_counter() - start
            if fused is None:
                fused = []
                for i, ep in enumerate(episodes):
                    with blamed(self.plan.fusion, f"fusion '{self.plan.fusion.name}'", f"on episode '{ep.id}'"):
                        fused.append(self.fusion.combine({n: per_stream[n][i] for n in per_stream}))
            elif len(fused) != len(episodes):
                raise DataError(
                    f"fusion '{self.plan.fusion.name}': fit gave {len(fused)} fused episodes for {len(episodes)}"
                )
            expected = self.plan.fusion.tags.get("output", "sequence")
            for out, ep in zip(fused, episodes):
                problem = features_problem(out, expected)
                if problem:
                    raise ComponentError(
                        f"fusion '{self.plan.fusion.name}' {problem} for episode '{ep.id}' "
                        f"(streams {', '.join(per_stream)}); fix the fusion"
                    )
            return {"fused": list(fused)}
        return per_stream

    def component_scores(self, episodes: list[Episode]) -> dict[str, float]:
        """What fit encoders say about themselves on these episodes (e.g. the sound classifier's accuracy)."""
        out = {}
        for name, encoders in self.fit_encoders.items():
            for step, enc in zip(self.plan.streams[name].fit, encoders):
                scores = optional(enc, "score")(episodes)
                out.update({f"{name}.{step.name}.{k}": float(v) for k, v in scores.items()})
        return out

    def _head_answer(self, answer: Any, episodes: list[Episode], X: list[Features]) -> list[Any]:
        """A fit head's answer for these episodes (predict_proba's N x C, or predict_steps' labels of each step) as
        one array of probabilities per episode, once it has one per episode (and one label per step, a class)."""
        head, n = f"head '{self.plan.head.name}'", len(self.classes)
        try:
            rows = list(answer)
        except TypeError:
            raise ComponentError(
                f"{head} gave a {type(answer).__name__} for {len(episodes)} episodes; fix the head"
            ) from None
        if len(rows) != len(episodes):
            raise ComponentError(
                f"{head} gave {len(rows)} answers for {len(episodes)} episodes (one row each is due); fix the head"
            )
        if not self.plan.steps:
            return rows  # each checked by probabilities_problem
        out = []
        for labels, f, ep in zip(rows, X, episodes):
            labels = np.asarray(labels)
            if labels.ndim != 1 or len(labels) != len(f.times) or labels.dtype.kind not in "iu":
                raise ComponentError(
                    f"{head} gave step labels of shape {labels.shape} ({labels.dtype}) for episode '{ep.id}', "
                    f"whose features have {len(f.times)} steps: one class index per step is due; fix the head"
                )
            if len(labels) and (labels.min() < 0 or labels.max() >= n):
                raise ComponentError(
                    f"{head} gave step label {int(labels.max() if labels.max() >= n else labels.min())} for "
                    f"episode '{ep.id}'; the classes are 0 to {n - 1}; fix the head"
                )
            out.append(np.eye(n)[labels])
        return out

    def _transform(self, enc: Any, name: str, index: int, episode: Episode, item: Any) -> Any:
        """The ``index``-th fit encoder of stream ``name`` on ``item`` of ``episode``, its output checked."""
        step = self.plan.streams[name].fit[index]
        with blamed(step, f"encoder '{step.name}' (stream '{name}', encoders[{index}])", f"on episode '{episode.id}'"):
            out = enc.transform(item)
        if isinstance(out, Features) and out.kind == "sequence" and np.ndim(out.values) == 2 and not len(out.values):
            given = item.values if isinstance(item, Features) else getattr(item, "times", None)
            if given is not None and len(given):
                raise ComponentError(
                    f"encoder '{step.name}' (stream '{name}', encoders[{index}]) gave a sequence of no rows from "
                    f"{len(given)} for episode '{episode.id}'; fix the encoder or remove it from the chain"
                )
        return self._checked(out, name, index, episode)

    def _checked(self, out: Any, name: str, index: int, episode: Episode) -> Any:
        """``out``, the ``index``-th encoder's output of stream ``name`` for ``episode``, once it is Features of the
        kind the plan expects with one time per row and finite values; else one line naming all three."""
        stream = self.plan.streams[name]
        problem = features_problem(out, stream.outputs[index])
        if problem:
            raise ComponentError(
                f"encoder '{stream.fit[index].name}' (stream '{name}', encoders[{index}]) {problem} "
                f"for episode '{episode.id}'; fix the encoder or remove it from the chain"
            )
        return out

    def _raw_features(self, name: str, stream: Stream, episode: Episode | None = None) -> Features:
        """A raw stream entering the neural part: numeric streams as they are; others through the first trainable
        encoder's ``prepare`` (e.g. a CNN trained end to end gets its resized, normalised pixels)."""
        neural = self.plan.streams[name].neural
        if not neural:
            return Features.from_stream(stream)
        if name not in self._preparers:
            self._preparers[name] = neural[0].make()
        out = optional(self._preparers[name], "prepare")(stream)
        problem = features_problem(out)
        if problem:
            of = f" for episode '{episode.id}'" if episode is not None else ""
            raise ComponentError(f"encoder '{neural[0].name}' (stream '{name}') prepare {problem}{of}; fix its prepare")
        return out

    def _targets(
        self, episodes: list[Episode], feats: dict[str, list[Features]]
    ) -> tuple[np.ndarray, list[np.ndarray] | None]:
        y = np.array([self.index[e.label] for e in episodes])
        if not self.plan.steps:
            return y, None
        (only,) = feats.values()
        steps = [
            np.array([self.index[l] for l in ep.step_labels(f.times, self.safe_class)]) for ep, f in zip(episodes, only)
        ]
        return y, steps

    # ---- fit / predict -----------------------------------------------------------------
    def with_prefixes(self, train: list[Episode]) -> list[Episode]:
        """The training episodes, ``train.prefixes`` random prefixes of each (seeded), each labelled with what had
        happened by its end (an anomaly episode cut before its onset is a safe one), and each anomalous episode cut
        ``train.onset_prefixes`` seconds after its onset (labelled with its class; a cut past its end is left out)."""
        k, after = self.plan.train.prefixes, self.plan.train.onset_prefixes
        if not k and not after:
            return train
        rng = np.random.default_rng([self.seed, 17])
        out = list(train)
        longest: float | None = None  # the most an anomalous episode goes on after its onset
        for ep in train:
            start = min(float(s.times[0]) for s in ep.streams.values() if len(s.times))
            end = start + ep.duration
            for until in np.sort(rng.uniform(start, end, k)) if k else ():
                cut = ep.prefix(float(until))
                if ep.label != self.safe_class and (ep.onset is None or until < ep.onset):
                    cut.label = self.safe_class if ep.onset is not None else ep.label
                out.append(cut)
            if after and ep.label != self.safe_class and ep.onset is not None:
                out.extend(ep.prefix(ep.onset + d) for d in sorted(set(after)) if ep.onset + d < end)
                longest = max(longest or 0.0, end - ep.onset)
        if after and longest is None:
            raise FwError(
                "train.onset_prefixes: no anomalous training episode has an onset (this data set gives none), "
                "so there is nothing to cut after one; leave train.onset_prefixes out, or use train.prefixes"
            )
        beyond = [d for d in after if longest is not None and d >= longest]
        if beyond:
            raise FwError(
                f"train.onset_prefixes: {beyond[0]:g} s is past the end of every anomalous training episode "
                f"(the longest goes on {longest:.2f} s after its onset): no cut there; give seconds below that"
            )
        return out

    def fit(
        self, train: list[Episode], epoch_callbacks: list[EpochCallback] = (), lines: TrainingLines | None = None
    ) -> "Pipeline":
        """``lines``: where each phase (features, inner folds, training) says it started and ended."""
        if self.plan.detect is not None:  # on the recorded episodes (not train.prefixes' cuts)
            from .detection import fit_detection

            start = time.perf_counter()
            self.detection = fit_detection(
                self.plan.detect, self.classes, self.safe_class, train, self.seed, self.detect_tick, lines
            )
            self.timing["detector_fit_s"] = time.perf_counter() - start
            if lines:
                lines.phase(
                    f"detector '{self.detection.name}' fitted, threshold {self.detection.threshold:.4g} "
                    f"({self.detection.calibration.get('method')}) in {self.timing['detector_fit_s']:.1f} s"
                )
        start = time.perf_counter()
        train = self.with_prefixes(train)
        feats = self.features(train, fit=True)
        y, y_steps = self._targets(train, feats)
        fusion_s = self.timing.pop("fusion_fit_s", 0.0)
        self.timing["features_s"] = time.perf_counter() - start - fusion_s
        if lines:
            lines.phase(f"features of {len(train)} train episodes in {self.timing['features_s']:.1f} s")
        start = time.perf_counter() - fusion_s
        if self.plan.neural:
            self._fit_neural(train, feats, y, y_steps, list(epoch_callbacks), lines)
        else:
            (X,) = feats.values()
            with blamed(self.plan.head, f"head '{self.plan.head.name}'", "fitting"):
                self.head.fit(X, y, y_steps)
        self.timing["train_s"] = time.perf_counter() - start
        if self.plan.unknown_score is not None:
            from .openset import UnknownDetector

            # every training episode (train.prefixes' cuts included) informs the class means, neighbours, thresholds
            self.detector = UnknownDetector(*self.plan.unknown_score).fit(*self.logits_embeddings(feats), y)
        epochs = [r["epoch_seconds"] for r in self.history if "epoch_seconds" in r]
        self.timing["train_epoch_s"] = float(np.mean(epochs)) if epochs else self.timing["train_s"]
        return self

    @property
    def detect_tick(self) -> float:
        """Seconds between the detector's rows: ``detect.tick``, else ``evaluate.online.tick``, else 0.1."""
        return self.plan.detect_tick

    def parameters(self) -> dict[str, int]:
        """How many parameters the pipeline has (Table 6.3): in fixed networks its encoders run (a frozen CNN) and
        trained: the model's, or a fitted classifier's and a stacking fusion's learnt numbers."""
        fixed = sum(
            int(optional(enc, "parameter_count", FitEncoder)()) for encs in self.fit_encoders.values() for enc in encs
        )
        trained = int(sum(p.numel() for p in self.model.parameters())) if self.model is not None else 0
        if not self.plan.neural:
            trained += int(optional(self.head, "parameter_count", FitHead)())
        if self.fusion is not None and self.plan.fusion_side == "fit":
            trained += int(optional(self.fusion, "parameter_count", Fusion)())
        return {"fixed": fixed, "trained": trained}

    def predict(self, episodes: list[Episode]) -> list[Prediction]:
        start = time.perf_counter()
        out = self._predict(episodes)
        self.timing["test_s"] = time.perf_counter() - start
        return out

    def _predict(self, episodes: list[Episode]) -> list[Prediction]:
        feats = self.features(episodes)
        y, y_steps = (
            self._targets(episodes, feats)
            if all(e.label in self.index for e in episodes)
            else (np.full(len(episodes), -1), None)
        )
        multi = self.plan.multi_label
        sigmoid = self.plan.neural and multi is not None and multi.mode == "sigmoid"
        if self.plan.neural:
            from .model import predict_model

            probs = predict_model(self.model, feats, self.plan.steps, sigmoid=sigmoid)
        else:
            (X,) = feats.values()
            with blamed(self.plan.head, f"head '{self.plan.head.name}'", "predicting"):
                answer = self.head.predict_steps(X) if self.plan.steps else self.head.predict_proba(X)
            probs = self._head_answer(answer, episodes, X)
        for p, ep in zip(probs, episodes):
            problem = probabilities_problem(p, len(self.classes), self.plan.steps, sums_to_one=not sigmoid)
            if problem:
                raise ComponentError(
                    f"head '{self.plan.head.name}' {problem} for episode '{ep.id}'; fix the head"
                    + (" (or the encoders before it: the model's input was checked finite)" if self.plan.neural else "")
                )
        if not self.plan.neural:  # a fit head's rows as arrays (a list of lists is an answer too)
            probs = [np.asarray(p, dtype=np.float64) for p in probs]
        decision = decision_for(self.plan.decision) if self.plan.steps else None
        safe = self.index.get(self.safe_class) if self.plan.vote == "anomalies" else None
        times = [f.times for f in next(iter(feats.values()))] if self.plan.steps else None
        out = predictions([e.id for e in episodes], y, y_steps, probs, times, decision, safe)
        if self.plan.multi_label is not None:
            for p in out:
                p.labels = decide_set(np.asarray(p.probs), self.plan.multi_label.cut, self.index.get(self.safe_class))
        if self.detector is not None and episodes:
            scores = self.detector.scores(*self.logits_embeddings(feats))
            for i, p in enumerate(out):
                p.unknown = {k: float(v[i]) for k, v in scores.items()}
        return out

    def logits_embeddings(self, feats: dict[str, list[Features]]) -> tuple[np.ndarray, np.ndarray]:
        """N x C logits and N x D embeddings in the head's feature space (for the unknown-anomaly scores)."""
        if self.plan.neural:
            from .model import model_outputs

            return model_outputs(self.model, feats, self.plan.steps, optional(self.head, "embedding"))
        (X,) = feats.values()
        return np.asarray(optional(self.head, "logits")(X), dtype=np.float64), np.asarray(
            optional(self.head, "embed")(X), dtype=np.float64
        )

    # ---- neural part -------------------------------------------------------------------
    def build_model(self, feats: dict[str, list[Features]]) -> Any:
        """The torch model over these features' dimensions: trainable encoders, module fusion, head."""
        from .model import ComposedModel

        self.input_dims = {n: (f[0].dim, f[0].kind) for n, f in feats.items()}
        dims = {n: d for n, (d, _) in self.input_dims.items()}
        kinds = {n: k for n, (_, k) in self.input_dims.items()}
        neural = {} if "fused" in feats else {n: [s.make() for s in p.neural] for n, p in self.plan.streams.items()}
        fusion = self.fusion if self.plan.fusion_side == "lightning" else None
        return ComposedModel(
            dims,
            kinds,
            neural,
            fusion,
            self.head,
            len(self.classes),
            self.plan.steps,
            stream_heads=self.plan.train.stream_loss > 0,
            names={n: [s.name for s in p.neural] for n, p in self.plan.streams.items()},
        )

    def label_sets(self, episodes: list[Episode]) -> np.ndarray:
        """N x C: 1 for every class an episode is labelled with (several for simultaneous anomalies)."""
        out = np.zeros((len(episodes), len(self.classes)), dtype=np.float32)
        for i, ep in enumerate(episodes):
            for c in ep.label_set:
                if c in self.index:
                    out[i, self.index[c]] = 1.0
        return out

    def _fit_neural(
        self,
        episodes: list[Episode],
        feats: dict[str, list[Features]],
        y: np.ndarray,
        y_steps: list[np.ndarray] | None,
        callbacks: list[EpochCallback],
        lines: TrainingLines | None = None,
    ) -> None:
        from .epochs import fit_model
        from .training import TrainSettings

        groups = fold_groups(episodes)
        multi = self.plan.multi_label
        targets: list[Any] = y_steps if y_steps is not None else list(y)
        if multi is not None:  # sigmoid: the indicator rows; scores: the same rows as soft targets summing to 1
            sets = self.label_sets(episodes)
            targets = list(sets if multi.mode == "sigmoid" else sets / sets.sum(axis=1, keepdims=True).clip(min=1))
        run = TrainSettings(
            lambda: self.build_model(feats),
            self.plan.train,
            self.seed,
            feats,
            targets,
            multi_label=multi.mode if multi else None,
        )
        self.model, self.history, self.world_size, self.notes = fit_model(
            run, y, groups, len(self.classes), callbacks, lines
        )

    # ---- save / load (persist.py) --------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        """A model folder: pipeline.json, fit-encoder states (npz, no pickles), model.pt (a state dict) or the fit head."""
        return save_pipeline(self, folder)

    @staticmethod
    def load(folder: str | Path, plan_for: Callable[[dict[str, Any]], Plan]) -> "Pipeline":
        return load_pipeline(folder, plan_for, Pipeline)
