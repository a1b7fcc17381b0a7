"""The conformance suite: does a component keep the contract of ``fw.framework.contract``?

Run by ``fw plugins --check`` over every installed component, by fw's own tests over every built-in,
and by plugin authors in theirs::

    from fw.framework.registry import load_registry
    from fw.framework.testing import assert_conforms

    def test_my_head_keeps_the_contract():
        assert_conforms(load_registry(), "head", "my-head")

Each component is built from its ``example_params()`` (small, fast, offline; ``None`` when it cannot
be built without the user's data) and fed small synthetic episodes (:func:`example_episodes`: two
classes, every modality, episodes of different lengths). What is checked, by kind and trainer:

- every component: it fits its interface (:func:`fw.framework.registry.contract_problem`), its
  config refuses an unknown option, it builds from its example parameters;
- fit encoders: ``fit``/``transform`` give Features of the kind its tags say (T x D with T times, or D),
  ``state()`` is arrays and JSON only and a fresh instance given it transforms alike, the same seed gives
  the same features; frozen ones give the same features whatever the train split;
- trainable encoders, neural heads, module fusions: the module gives B x T x D or B x D (an encoder's or a
  fusion's module has ``out_dim``, D; a head's gives the classes, C),
  padded steps (mask False) do not change the output, a state dict loads into a freshly built module and
  gives the same output, the same seed builds the same module;
- fusions: ``combine`` gives Features of the kind its tags say, twice the same; one that learns (``fit``) is
  fitted first, gives one fused Features per train episode, and a fresh instance given its ``state()`` combines
  alike;
- fit heads: ``predict_proba`` gives N x C probabilities, ``predict_steps`` (steps heads) a valid class per
  step, ``save``/``load`` into a fresh instance predicts alike, the same seed fits the same model;
- datasets: ``open(base_dir)`` gives episodes of its classes with the modalities it names, the same each
  time; ``base_dir`` holds ``example/``, the example episodes on disk (:func:`write_example_dataset`);
- sources: ``open`` gives an episode whose (first 200) messages come in time order;
- importers: ``add_arguments`` adds its options;
- exporters: ``export`` writes the example data set into a new folder.

In ``example_params()`` the string ``"{example}"`` stands for the folder of the example data set.
"""

from __future__ import annotations

import random
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from pydantic import ValidationError

from .contract import Features, FitHead, Fusion, features_problem, method_problems, optional
from .episodes import Episode
from .examples import CLASSES, SAFE, example_episodes, write_example_dataset
from .registry import Component, Registry, contract_problem
from .kindchecks import KindChecks, _expect, _Failed, _through_disk


@dataclass
class Check:
    kind: str
    name: str
    what: str
    ok: bool | None  # None: skipped (and why is in ``detail``)
    detail: str = ""

    def line(self) -> str:
        mark = {True: "ok  ", False: "FAIL", None: "skip"}[self.ok]
        return f"{mark} {self.kind} {self.name}: {self.what}" + (f" ({self.detail})" if self.detail else "")


def seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    try:
        import torch

        torch.manual_seed(seed)
    except ImportError:
        pass


def _count(value: Any) -> bool:
    """A parameter count: a whole number >= 0 (not a bool)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0


def _sequences(n: int = 6, dim: int = 5, seed: int = 0) -> list[Features]:
    rng = np.random.default_rng(seed)
    return [
        Features(rng.normal(i % 2, 1, (12 + 3 * i, dim)).astype(np.float32), np.arange(12 + 3 * i) * 0.1, "sequence")
        for i in range(n)
    ]


def _vectors(n: int = 6, dim: int = 8, seed: int = 0) -> list[Features]:
    rng = np.random.default_rng(seed)
    return [Features.vector(rng.normal(i % 2, 1, dim)) for i in range(n)]


def _features(kind: str, n: int = 6, dim: int = 5) -> list[Features]:
    return _vectors(n, dim) if kind == "vector" else _sequences(n, dim)


# ---- the checks ------------------------------------------------------------------------------------
class _Suite(KindChecks):
    """The checks of one component; ``run`` yields one Check per check."""

    def __init__(self, registry: Registry, component: Component, params: dict[str, Any] | None):
        self.registry, self.c = registry, component
        self.params = params if params is not None else optional(component.factory, "example_params")()
        self.folder = Path(".")  # during run(): a temporary folder holding example/, the example data set

    def _with_example(self, params: Any) -> Any:
        """String parameters "{example}" name the example data set."""
        if isinstance(params, dict):
            return {k: self._with_example(v) for k, v in params.items()}
        if isinstance(params, list):
            return [self._with_example(v) for v in params]
        return str(self.folder / "example") if params == "{example}" else params

    def make(self) -> Any:
        return self.registry.build(self.c.kind, self.c.name, self.params)

    @property
    def config(self) -> Any:
        return self.c.config.model_validate(self.params)

    @property
    def tags(self) -> dict[str, Any]:
        return {**self.c.tags, **self.c.tags_for(self.config)}

    def behaviour(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        """The checks of its kind and trainer: a method ``_<kind>_<trainer>`` (or ``_<kind>``) per kind."""
        kind, trainer = self.c.kind, self.tags.get("trainer")
        yield from getattr(self, f"_{kind}_{trainer}" if trainer else f"_{kind}", lambda: iter(()))()

    def _one(self, what: str, fn: Callable[[], str | None]) -> Check:
        try:
            return Check(self.c.kind, self.c.name, what, True, fn() or "")
        except _Failed as exc:
            return Check(self.c.kind, self.c.name, what, False, str(exc))
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(map(str, first["loc"]))
            return Check(
                self.c.kind, self.c.name, what, False, f"config {where}: {first['msg']}; give it example_params()"
            )
        except Exception as exc:  # the component raised: that is what the author needs to see
            return Check(self.c.kind, self.c.name, what, False, f"{type(exc).__name__}: {exc}".splitlines()[0])

    def run(self) -> Iterator[Check]:
        with tempfile.TemporaryDirectory() as tmp:
            self.folder = Path(tmp)
            write_example_dataset(self.folder / "example")
            self.params = self._with_example(self.params)
            yield from self._run()

    def _run(self) -> Iterator[Check]:
        yield self._one("fits its interface (required methods, tags, strict config)", self.fits)
        yield self._one("its config refuses an unknown option", self.strict)
        if self.params is None:
            yield Check(
                self.c.kind,
                self.c.name,
                "behaviour",
                None,
                "example_params() is None: it cannot be built without the user's data",
            )
            return
        built = self._one("builds from its example parameters", self.builds)
        yield built
        if not built.ok:
            return
        checks = iter(())
        try:
            checks = self.behaviour()
            for what, fn in checks:
                yield self._one(what, fn)
        except Exception as exc:  # preparing the checks' inputs failed inside the component
            yield Check(
                self.c.kind,
                self.c.name,
                "prepares the checks' inputs",
                False,
                f"{type(exc).__name__}: {exc}".splitlines()[0],
            )

    # ---- every kind
    def fits(self) -> None:
        declared = {k: v for k, v in self.c.tags.items()}
        problem = contract_problem(self.c.kind, self.c.name, self.c.factory, self.c.config, declared)
        _expect(problem is None, problem or "")

    def strict(self) -> None:
        try:
            self.c.config.model_validate({**(self.params or {}), "no_such_option": 1})
        except ValidationError:
            return
        raise _Failed(
            "an unknown option 'no_such_option' was accepted; set model_config = ConfigDict(extra=\"forbid\")"
        )

    def builds(self) -> str:
        instance = self.make()
        interface = self.registry_kind().interface(self.tags)
        problems = method_problems(instance, interface, self.tags)
        _expect(not problems, f"the built object {'; '.join(problems)}")
        return type(instance).__name__

    def registry_kind(self):
        from .contract import KINDS

        return KINDS[self.c.kind]

    # ---- encoders
    def _encoder_inputs(self, episodes: list[Episode]) -> tuple[list[Any], str]:
        """What this encoder reads in a chain, and its kind ('raw' for streams)."""
        tags = self.tags
        takes = tags.get("input", "sequence")
        modality = tags.get("modality")
        if takes == "raw" or (modality and takes != "vector" and takes != "sequence"):
            name = "gripper" if modality in (None, "any") else modality[0]
            return [e.streams[name] for e in episodes], "raw"
        kind = "vector" if takes == "vector" else "sequence"
        return _features(kind, len(episodes)), kind

    def _expected_kind(self, given: str) -> str:
        out = self.tags.get("output", "sequence")
        return ("sequence" if given == "raw" else given) if out == "same" else out

    def _encoder_fit(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        episodes = example_episodes(4)
        inputs, given = self._encoder_inputs(episodes)
        expected = self._expected_kind(given)
        first: dict[str, Any] = {}

        def fitted(seed: int = 0, on: slice = slice(None), again: bool = False) -> tuple[Any, list[Features]]:
            """The encoder fitted on ``on`` and its features of every episode (the first full fit is kept)."""
            if seed == 0 and on == slice(None) and not again and "fit" in first:
                return first["fit"]
            seed_all(seed)
            enc = self.make()
            enc.fit(inputs[on], episodes[on])
            out = enc, [enc.transform(x) for x in inputs]
            if seed == 0 and on == slice(None) and not again:
                first["fit"] = out
            return out

        def shapes() -> str:
            _, outs = fitted()
            for f in outs:  # what `fw run` checks of every output (contract.features_problem)
                problem = features_problem(f, expected)
                _expect(problem is None, f"transform {problem}")
            dims = {f.dim for f in outs}
            _expect(len(dims) == 1, f"episodes got different widths {sorted(dims)}")
            return f"{expected}, D = {dims.pop()}"

        def state() -> None:
            enc, outs = fitted()
            fresh = self.make()
            fresh.load_state(_through_disk(enc.state()))
            for a, x in zip(outs, inputs):
                b = fresh.transform(x)
                _expect(
                    np.allclose(a.values, b.values, atol=1e-5, equal_nan=True),
                    "a fresh instance given state() transforms otherwise",
                )

        def seeded() -> None:
            _, a = fitted()
            _, b = fitted(again=True)
            _expect(
                all(np.array_equal(x.values, y.values, equal_nan=True) for x, y in zip(a, b)),
                "the same seed gave other features",
            )

        yield "fit/transform give Features of the kind its tags say", shapes
        yield "state() is arrays and JSON only; a fresh instance given it transforms alike", state
        yield "the same seed gives the same features", seeded
        if self.tags.get("frozen"):

            def frozen() -> None:
                _, a = fitted()
                _, b = fitted(on=slice(0, 2))
                _expect(
                    all(np.allclose(x.values, y.values, equal_nan=True) for x, y in zip(a, b)),
                    "tagged frozen, but its features depend on the train split",
                )

            yield "frozen: its features do not depend on the train split", frozen

    def _module_checks(
        self,
        build: Callable[[], Any],
        batch: Callable[[], tuple[Any, Any]],
        expect_shape: tuple,
        forward: Callable[[Any, Any, Any], Any],
        sequence_out: bool,
    ) -> Iterator[tuple[str, Callable]]:
        import torch

        def out_of(module: Any, x: Any, mask: Any) -> Any:
            module.eval()
            with torch.no_grad():
                return forward(module, x, mask)

        def shape() -> str:
            seed_all(0)
            module = build()
            if "D" in expect_shape:  # an encoder's or fusion's module: what follows it is built on its out_dim
                _expect(isinstance(getattr(module, "out_dim", None), int), "the module needs an int attribute out_dim")
            x, mask = batch()
            y = out_of(module, x, mask)
            want = tuple(module.out_dim if d == "D" else d for d in expect_shape)
            _expect(tuple(y.shape) == want, f"the module gave shape {tuple(y.shape)}, expected {want}")
            _expect(bool(torch.isfinite(y).all()), "the module gave NaN or inf")
            return "x".join(map(str, want))

        def masked() -> None:
            x, mask = batch()
            seed_all(0)
            module = build()
            noisy = x.clone()
            noisy[~mask] = 1e3 * torch.randn_like(noisy[~mask])
            a, b = out_of(module, x, mask), out_of(module, noisy, mask)
            if sequence_out:
                a, b = a[mask], b[mask]
            _expect(torch.allclose(a, b, atol=1e-4), "values on padded steps (mask False) changed the output")
            return None

        def round_trip() -> None:
            seed_all(0)
            module = build()
            x, mask = batch()
            with tempfile.TemporaryDirectory() as tmp:
                torch.save(module.state_dict(), Path(tmp) / "m.pt")
                seed_all(1)
                fresh = build()
                fresh.load_state_dict(torch.load(Path(tmp) / "m.pt", weights_only=True))
            _expect(
                torch.allclose(out_of(module, x, mask), out_of(fresh, x, mask), atol=1e-5),
                "a freshly built module given the state dict gives another output",
            )

        def seeded() -> None:
            x, mask = batch()
            seed_all(5)
            a = out_of(build(), x, mask)
            seed_all(5)
            b = out_of(build(), x, mask)
            _expect(torch.equal(a, b), "the same seed built another module")

        yield f"the module gives {'x'.join(map(str, expect_shape))}", shape
        if batch()[1] is not None:  # sequences come padded to the longest of the batch
            yield "padded steps (mask False) do not change the output", masked
        yield "a state dict saves and loads into a freshly built module", round_trip
        yield "the same seed builds the same module", seeded

    def _batch(self, feats: list[Features]) -> tuple[Any, Any]:
        from .batches import collate

        x, mask = collate([({"s": f}, 0) for f in feats[:3]])["inputs"]["s"]
        return x, mask

    def _encoder_lightning(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        episodes = example_episodes(3)
        inputs, given = self._encoder_inputs(episodes)
        enc = self.make()
        feats = [optional(enc, "prepare")(x) for x in inputs] if given == "raw" else inputs
        kind = self._expected_kind("sequence" if given == "raw" else given)
        in_dim = feats[0].dim
        longest = max(len(f.values) for f in feats)
        shape = (3, longest, "D") if kind == "sequence" else (3, "D")
        yield from self._module_checks(
            lambda: self.make().build(in_dim),
            lambda: self._batch(feats),
            shape,
            lambda m, x, mask: m(x, mask),
            kind == "sequence",
        )

    # ---- fusions
    def _fusion_inputs(self) -> dict[str, list[Features]]:
        kind = self.tags.get("input", "sequence")
        return {"vision": _features(kind, 4, 5), "audio": _features(kind, 4, 3)}

    def _combine_check(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        streams = self._fusion_inputs()
        expected = self.tags.get("output", "sequence")
        y = np.array([i % 2 for i in range(4)])
        learns = bool(self.tags.get("learns"))  # a fusion that learns from the train split

        def made() -> Any:
            fusion = self.make()
            if learns:
                optional(fusion, "bind", Fusion)(CLASSES, SAFE)
                fusion.fit(streams, y, [str(i) for i in range(len(y))])
            return fusion

        def combines() -> str:
            fusion = made()
            outs = [fusion.combine({n: f[i] for n, f in streams.items()}) for i in range(4)]
            again = [made().combine({n: f[i] for n, f in streams.items()}) for i in range(4)]
            for f in outs:
                problem = features_problem(f, expected)
                _expect(problem is None, f"combine {problem}")
            _expect(
                all(np.array_equal(a.values, b.values, equal_nan=True) for a, b in zip(outs, again)),
                "combine is not repeatable",
            )
            return f"D = {outs[0].dim}"

        yield "combine gives Features of the kind its tags say, the same each time", combines
        if not learns:
            return

        def fits() -> str:
            fused = self.make()
            optional(fused, "bind", Fusion)(CLASSES, SAFE)
            out = fused.fit(streams, y, [str(i) for i in range(len(y))])
            if out is None:
                return "fit gives None: the train episodes are combined"
            _expect(len(out) == len(y), f"fit gave {len(out)} fused train episodes for {len(y)}")
            dims = {f.dim for f in out}
            _expect(
                all(isinstance(f, Features) and f.kind == expected for f in out),
                f"fit gave other than {expected} Features",
            )
            _expect(
                dims == {made().combine({n: f[0] for n, f in streams.items()}).dim},
                f"fit gave width {sorted(dims)}, combine another",
            )
            return f"{len(out)} train episodes"

        def state() -> None:
            fusion = made()
            fresh = self.make()
            optional(fresh, "bind", Fusion)(CLASSES, SAFE)
            optional(fresh, "load_state", Fusion)(_through_disk(optional(fusion, "state", Fusion)()))
            for i in range(4):
                one = {n: f[i] for n, f in streams.items()}
                _expect(
                    np.allclose(fusion.combine(one).values, fresh.combine(one).values, atol=1e-6, equal_nan=True),
                    "a fresh instance given state() combines otherwise",
                )
            fitted, restored = (optional(f, "parameter_count", Fusion)() for f in (fusion, fresh))
            _expect(
                _count(fitted) and fitted == restored,
                f"parameter_count() gave {fitted!r} fitted and {restored!r} restored: a whole number >= 0, the "
                "same after load_state",
            )

        yield "fit gives one fused Features of the same width per train episode (or None)", fits
        yield "state() is arrays and JSON only; a fresh instance given it combines alike", state

    def _fusion_fit(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        yield from self._combine_check()

    def _fusion_lightning(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        yield from self._combine_check()
        import torch

        dims = {"vision": 5, "audio": 3}
        batch = lambda: ({n: torch.randn(3, d) for n, d in dims.items()}, None)  # noqa: E731
        yield from self._module_checks(lambda: self.make().build(dims), batch, (3, "D"), lambda m, x, _: m(x), False)

    # ---- heads
    def _head_data(self) -> tuple[list[Features], np.ndarray, list[np.ndarray] | None]:
        kind = self.tags.get("input", "sequence")
        X = _features(kind if kind != "any" else "sequence", 8, 4)
        y = np.array([i % 2 for i in range(len(X))])
        steps = None
        if self.tags.get("steps"):
            steps = [np.where(np.arange(len(f.values)) >= len(f.values) // 2, y[i], 0) for i, f in enumerate(X)]
        return X, y, steps

    def _head_fit(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        X, y, y_steps = self._head_data()
        n_classes = len(CLASSES)

        def fitted(seed: int = 0) -> Any:
            seed_all(seed)
            head = self.make()
            optional(head, "bind", FitHead)(CLASSES, SAFE)
            optional(head, "use_seed", FitHead)(seed)
            head.fit(X, y, y_steps)
            return head

        def probabilities() -> str:
            p = np.asarray(fitted().predict_proba(X))
            _expect(
                p.shape == (len(X), n_classes), f"predict_proba gave shape {p.shape}, expected {(len(X), n_classes)}"
            )
            _expect(
                bool(np.all(p >= -1e-6)) and np.allclose(p.sum(axis=1), 1, atol=1e-4),
                "predict_proba rows are not probabilities (>= 0, summing to 1)",
            )
            return f"{p.shape[0]}x{p.shape[1]}"

        def round_trip() -> None:
            head = fitted()
            with tempfile.TemporaryDirectory() as tmp:
                head.save(Path(tmp))
                fresh = self.make()
                optional(fresh, "bind", FitHead)(CLASSES, SAFE)
                fresh.load(Path(tmp))
                _expect(
                    np.allclose(head.predict_proba(X), fresh.predict_proba(X), atol=1e-6),
                    "a fresh instance loaded from save() predicts otherwise",
                )
                if self.tags.get("steps"):
                    _expect(
                        all(np.array_equal(a, b) for a, b in zip(head.predict_steps(X), fresh.predict_steps(X))),
                        "a fresh instance loaded from save() labels the steps otherwise",
                    )
                pickles = [p.name for p in Path(tmp).rglob("*") if p.suffix in (".pkl", ".pickle", ".joblib")]
                _expect(not pickles, f"save() wrote pickles ({pickles[0] if pickles else ''})")
                fitted_n, loaded, unfitted = (
                    optional(h, "parameter_count", FitHead)() for h in (head, fresh, self.make())
                )
                _expect(
                    _count(fitted_n) and fitted_n == loaded and _count(unfitted) and unfitted == 0,
                    f"parameter_count() gave {fitted_n!r} fitted, {loaded!r} loaded and {unfitted!r} before fit: a "
                    "whole number >= 0, the same after load, 0 before fit",
                )

        def seeded() -> None:
            _expect(
                np.array_equal(fitted(4).predict_proba(X), fitted(4).predict_proba(X)),
                "the same seed fitted another model",
            )

        yield "predict_proba gives N x C probabilities", probabilities
        if self.tags.get("steps"):

            def steps() -> None:
                out = fitted().predict_steps(X)
                _expect(len(out) == len(X), f"predict_steps gave {len(out)} sequences for {len(X)} episodes")
                for f, s in zip(X, out):
                    s = np.asarray(s)
                    _expect(
                        s.shape == (len(f.values),), f"predict_steps gave shape {s.shape} for {len(f.values)} steps"
                    )
                    _expect(bool(np.all((s >= 0) & (s < n_classes))), "predict_steps gave a class index out of range")

            yield "predict_steps gives a class per step", steps
        yield "save/load into a fresh instance predicts alike (no pickles), counts its parameters alike", round_trip
        yield "the same seed fits the same model", seeded

    def _head_lightning(self) -> Iterator[tuple[str, Callable[[], str | None]]]:
        X, _, _ = self._head_data()
        steps = bool(self.tags.get("steps"))
        sequence = X[0].kind == "sequence"
        longest = max(len(f.values) for f in X[:3])
        shape = (3, longest, len(CLASSES)) if steps else (3, len(CLASSES))
        yield from self._module_checks(
            lambda: self.make().build(X[0].dim, len(CLASSES), steps),
            lambda: self._batch(X),
            shape,
            lambda m, x, mask: m(x, mask),
            steps and sequence,
        )


def check_component(registry: Registry, kind: str, name: str, params: dict[str, Any] | None = None) -> list[Check]:
    """Every check of one component (built from ``params``, default its ``example_params()``)."""
    return list(_Suite(registry, registry.get(kind, name), params).run())


def check_all(registry: Registry, kinds: list[str] | None = None, names: list[str] | None = None) -> Iterator[Check]:
    for component in registry:
        if (kinds and component.kind not in kinds) or (names and component.name not in names):
            continue
        yield from _Suite(registry, component, None).run()


def assert_conforms(registry: Registry, kind: str, name: str, params: dict[str, Any] | None = None) -> None:
    """For a plugin's own tests: fails with every check that does not hold."""
    failed = [c.line() for c in check_component(registry, kind, name, params) if c.ok is False]
    assert not failed, "\n".join(failed)
