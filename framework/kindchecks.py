"""The conformance checks of the kinds that are not a stage of the identification pipeline (encoder, fusion,
head): datasets, sources, importers, exporters and detectors. ``testing``'s suite runs them for a component of these
kinds (each kind's checks are a method ``_<kind>`` the suite inherits), with the helpers every check uses.
"""

from __future__ import annotations

import argparse
import itertools
from abc import ABC, abstractmethod
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .contract import Detector, optional
from .episodes import EpisodeSet
from .examples import CLASSES, SAFE
from .registry import Component


class _Failed(Exception):
    """A check that does not hold; its message says what was found."""


def _expect(condition: bool, message: str) -> None:
    if not condition:
        raise _Failed(message)


def _through_disk(state: Any) -> dict[str, Any]:
    """A component's ``state()`` as fw saves and reloads it: JSON values through JSON (no pickles), arrays through an
    npz file read without pickles."""
    _expect(isinstance(state, dict), "state() must return a dict")
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    values = json.loads(json.dumps({k: v for k, v in state.items() if k not in arrays}))  # JSON values only
    with tempfile.TemporaryDirectory() as tmp:
        np.savez(Path(tmp) / "s.npz", **arrays)  # type: ignore[arg-type]  # numpy's stub: a key could be allow_pickle
        with np.load(Path(tmp) / "s.npz", allow_pickle=False) as z:
            return values | {k: z[k] for k in z.files}


class KindChecks(ABC):
    """The checks of datasets, sources, importers, exporters and detectors, for the suite of one component: it gives
    the component (``c``), builds it (``make``), says its tags and the folder holding ``example/``."""

    c: Component
    folder: Path

    @abstractmethod
    def make(self) -> Any:
        """The component, built from its example parameters."""

    @property
    @abstractmethod
    def tags(self) -> dict[str, Any]:
        """The component's tags, with its kind's defaults."""

    # ---- datasets and importers
    def _dataset(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        def opens() -> str:
            if True:
                data = self.make().open(self.folder)
                again = self.make().open(self.folder)
                _expect(isinstance(data, EpisodeSet), f"open gave a {type(data).__name__}, not an EpisodeSet")
                _expect(len(data.episodes) > 0, "open gave no episodes")
                _expect(data.safe_class in data.classes, f"safe class '{data.safe_class}' is not one of {data.classes}")
                bad = [e.id for e in data.episodes if e.label not in data.classes]
                _expect(not bad, f"episode {bad[:1]} has a label outside the classes {data.classes}")
                wanted = self.tags.get("modality")
                if isinstance(wanted, tuple):
                    lacking = [(e.id, m) for e in data.episodes for m in wanted if m not in e.streams]
                    _expect(
                        not lacking,
                        "episode '{}' has no '{}' stream, which its tags promise".format(
                            *(lacking[0] if lacking else ("", ""))
                        ),
                    )
                for e in data.episodes:
                    for s in e.streams.values():
                        _expect(
                            bool(np.all(np.diff(np.asarray(s.times)) > 0)),
                            f"episode '{e.id}': '{s.modality}' times do not increase",
                        )
                _expect(
                    [e.id for e in data.episodes] == [e.id for e in again.episodes], "two opens gave other episodes"
                )
                return f"{len(data.episodes)} episode(s) of {len(data.classes)} classes"

        yield "open gives episodes of its classes and modalities, the same each time", opens

    def _source(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        def messages() -> str:
            live = self.make().open({"modalities": None})
            try:
                got = list(itertools.islice(live.messages, 200))
            finally:
                live.close()
            _expect(len(got) > 0, "the episode gave no messages")
            times = [m.t for m in got]
            _expect(all(b >= a for a, b in zip(times, times[1:])), "messages do not come in time order")
            return f"{len(got)} messages of {', '.join(sorted({m.modality for m in got}))}"

        yield "open gives an episode's messages in time order", messages

    def _importer(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        def arguments() -> str:
            parser = argparse.ArgumentParser()
            before = len(parser._actions)
            self.make().add_arguments(parser)
            _expect(len(parser._actions) > before, "add_arguments added no option")
            return f"{len(parser._actions) - before} option(s)"

        yield "add_arguments adds its options", arguments

    def _exporter(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        def exports() -> str:
            from .dataformat import open_dataset

            parser = argparse.ArgumentParser()
            exporter = self.make()
            exporter.add_arguments(parser)
            out = self.folder / f"exported-{self.c.name}"
            shutil.rmtree(out, ignore_errors=True)
            exporter.export(open_dataset(self.folder / "example"), out, parser.parse_args([]))
            files = [p for p in out.rglob("*") if p.is_file()] if out.is_dir() else []
            _expect(bool(files), "export of the example data set wrote no files")
            return f"{len(files)} file(s) for the example data set"

        yield "exports the example data set into a new folder", exports

    # ---- detectors
    def _detector_data(self) -> tuple[list[np.ndarray], np.ndarray, list[int | None]]:
        """Toy executions, one row per tick: a smooth path with noise; the anomalous ones leave it at their onset
        (rows for ``input: streams``), or the identifier's probabilities turning to the anomaly (``probabilities``)."""
        rng = np.random.default_rng(3)
        X, y, onsets = [], [], []
        for i in range(12):
            n = 40 + i % 3
            t = np.linspace(0, 1, n)[:, None]
            anomalous = i % 3 == 2
            onset = 25 if anomalous else None
            if self.tags.get("input") == "probabilities":
                p = np.tile([0.9, 0.1], (n, 1))
                if anomalous:
                    p[onset:] = [0.05, 0.95]
                rows = p
            else:
                rows = np.hstack([np.sin(3 * t), np.cos(2 * t), t]) + rng.normal(0, 0.05, (n, 3))
                if anomalous:
                    rows[onset:, 0] += 3.0
            X.append(rows)
            y.append(1 if anomalous else 0)
            onsets.append(onset)
        return X, np.array(y), onsets

    def _detector(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        X, y, onsets = self._detector_data()
        fit_idx = [i for i in range(len(X)) if i < 8]

        def fitted() -> Any:
            det = self.make()
            optional(det, "bind", Detector)(CLASSES, SAFE)
            det.fit([X[i] for i in fit_idx], y[fit_idx], [onsets[i] for i in fit_idx])
            return det

        def online_scores(det: Any, rows: np.ndarray) -> np.ndarray:
            stepper = det.online()
            return np.array([float(stepper.push(r)) for r in rows])

        def stepwise() -> str:
            det = fitted()
            for rows in X[8:]:
                s = online_scores(det, rows)
                _expect(s.shape == (len(rows),), f"the stepper gave {s.shape} scores for {len(rows)} ticks")
                whole = np.asarray(optional(det, "scores")(rows), dtype=np.float64)
                _expect(
                    whole.shape == s.shape and bool(np.allclose(whole, s, atol=1e-5, equal_nan=True)),
                    "scores(X) differs from the stepper's scores tick by tick",
                )
            return f"{len(X) - 8} episodes"

        def higher_when_anomalous() -> str:
            det = fitted()
            safe = [np.nanmax(online_scores(det, X[i])) for i in range(8, 12) if y[i] == 0]
            bad = [np.nanmax(online_scores(det, X[i])) for i in range(8, 12) if y[i] == 1]
            _expect(
                min(bad) > max(safe),
                f"an anomalous episode's highest score ({min(bad):.3g}) is not above every "
                f"safe one's ({max(safe):.3g}): higher scores must mean more anomalous",
            )
            return f"{min(bad):.3g} > {max(safe):.3g}"

        def state() -> None:
            det = fitted()
            fresh = self.make()
            optional(fresh, "bind", Detector)(CLASSES, SAFE)
            fresh.load_state(_through_disk(det.state()))
            _expect(
                bool(np.allclose(online_scores(det, X[9]), online_scores(fresh, X[9]), atol=1e-6, equal_nan=True)),
                "a fresh instance given state() scores otherwise",
            )

        def seeded() -> None:
            _expect(
                bool(np.allclose(online_scores(fitted(), X[10]), online_scores(fitted(), X[10]), equal_nan=True)),
                "the same data fitted another detector",
            )

        yield "the stepper gives one score per tick, as scores(X) does", stepwise
        yield "an anomalous execution scores higher than safe ones", higher_when_anomalous
        yield "state/load_state into a fresh instance scores alike (no pickles)", state
        yield "the same data fits the same detector", seeded
