"""fw for notebooks and scripts: the same runs as the command line, results as pandas DataFrames.

    import fw
    r = fw.run("studies/uci_lp1_gru.yaml", set=["protocol.seeds=3"], quiet=True)
    r.metrics       # one row per split and level: precision, recall, F-score, accuracy, timings
    r.summary       # mean and std over splits of every headline score
    r.predictions   # one row per test episode: split, seed, episode, true, predicted, p_<class> ...
    r.steps         # one row per step where the head labels steps (else empty)
    r.run_id        # the MLflow run

``fw.validate``, ``fw.tune``, ``fw.compare`` and ``fw.ablate`` work the same way. This package is the
``fw`` import name itself (pyproject maps it to this folder); the framework is ``fw.framework``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fw.framework.errors import FwError
from fw.framework.provenance import fw_version

if TYPE_CHECKING:  # pandas is imported where a DataFrame is made: every `fw` command imports this package
    import pandas as pd

__version__ = fw_version()
__all__ = [
    "run",
    "validate",
    "tune",
    "compare",
    "ablate",
    "Result",
    "Comparison",
    "TuneResult",
    "FwError",
    "__version__",
]


@dataclass
class Result:
    """One run of a study."""

    run_id: str
    metrics: pd.DataFrame
    summary: pd.DataFrame
    predictions: pd.DataFrame
    steps: pd.DataFrame
    classes: list[str]
    resolved: dict[str, Any] = field(repr=False)

    @property
    def f1(self) -> float:
        """The headline: case-level weighted F-score, mean over splits."""
        return float(self.summary.query("level == 'case' and metric == 'f1_weighted'")["mean"].iloc[0])


@dataclass
class Comparison:
    """A comparison study (or an ablation): the table and each row's result."""

    run_id: str
    table: pd.DataFrame
    rows: dict[str, Result]
    best: str


@dataclass
class TuneResult:
    run_id: str
    trials: pd.DataFrame
    best_params: dict[str, Any]
    best_value: float
    best_file: Path


def _console(quiet: bool):
    from rich.console import Console

    return Console(quiet=quiet)


def _expect(name: str, value: Any, types: tuple[type, ...], what: str) -> None:
    """A caller's argument of the wrong type: one line saying what to pass (an ArgumentError is a TypeError too)."""
    from fw.framework.errors import ArgumentError, shown

    if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
        raise ArgumentError(f"{name}= takes {what}; got {type(value).__name__} {shown(value, 60)}")


def _strings(name: str, value: Any, example: str, optional: bool = True) -> list[str]:
    """A list of strings (a single string is refused: it would be read letter by letter)."""
    from fw.framework.errors import ArgumentError, shown

    if value is None and optional:
        return []
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, (list, tuple))
        or not all(isinstance(v, str) for v in value)
    ):
        raise ArgumentError(
            f"{name}= takes a list of strings, e.g. {name}={example}; got {type(value).__name__} {shown(value, 60)}"
        )
    return list(value)


def _load(study: Any, set: list[str] | None):
    from fw.framework.study import Study
    from fw.framework.studyfile import load_study

    overrides = _strings("set", set, "['train.lr=3e-4', 'protocol.seeds=3']")
    if isinstance(study, Study):
        if overrides:
            raise FwError("set= applies to a study file; pass the path, or change the Study object")
        return study
    if isinstance(study, dict):
        from fw.framework.errors import ArgumentError

        raise ArgumentError(
            "a study is a study file's path (str or pathlib.Path) or a Study; for a mapping, "
            "pass fw.framework.studyfile.study_from_dict(mapping)"
        )
    _expect("study", study, (str, Path), "a study file's path (str or pathlib.Path) or a Study")
    if not str(study).strip():
        raise FwError("study= is empty; pass a study file's path")
    return load_study(study, overrides)


def _common(quiet: Any = False, tracking_uri: Any = None) -> None:
    _expect("quiet", quiet, (bool,), "True or False")
    _expect("tracking_uri", tracking_uri, (str, type(None)), "an MLflow tracking URI (str) or None")


def _result(r: Any) -> Result:
    import pandas as pd

    from fw.framework.metrics import SUMMARY_KEYS

    metric_rows = []
    for name, res in r.per_split.items():
        seed = next((p["seed"] for p in r.predictions if p["split"] == name), None)
        for level, scores in res.levels.items():
            metric_rows.append(
                {
                    "split": name,
                    "seed": seed,
                    "level": level,
                    **{k: scores[k] for k in SUMMARY_KEYS},
                    **{f"time_{k}": v for k, v in res.timing.items()},
                }
            )
    summary = [
        {"level": level, "metric": k, "mean": res[k]["mean"], "std": res[k]["std"]}
        for level, res in r.summary.items()
        for k in SUMMARY_KEYS
    ]
    return Result(
        r.run_id,
        pd.DataFrame(metric_rows),
        pd.DataFrame(summary),
        pd.DataFrame(r.predictions),
        pd.DataFrame(r.step_predictions),
        list(r.classes),
        r.resolved,
    )


def run(
    study: Any,
    set: list[str] | None = None,
    quiet: bool = False,
    tracking_uri: str | None = None,
    rows: list[str] | None = None,
    resume: bool = False,
    skip_bad: bool = False,
) -> Result | Comparison:
    """`fw run`: a study file (or a Study); a study with ``variants`` gives a Comparison."""
    from fw.framework import comparison, runner
    from fw.framework.comparereport import comparison_frame

    _common(quiet, tracking_uri)
    _expect("resume", resume, (bool,), "True or False")
    _expect("skip_bad", skip_bad, (bool,), "True or False")
    rows = _strings("rows", rows, "['lstm', 'gru']") or None
    s = _load(study, set)
    console = _console(quiet)
    if s.variants:
        c = comparison.run_variants(
            s, tracking_uri=tracking_uri, skip_bad=skip_bad, console=console, resume=resume, rows=rows
        )
        table_rows = {
            label: {
                "summary": r.summary,
                "timing": r.extras.get("timing", {}),
                "run_id": r.run_id,
                **({"test": c.tests[label]} if label in c.tests else {}),
            }
            for label, r in c.rows.items()
        }
        return Comparison(c.run_id, comparison_frame(table_rows), {k: _result(v) for k, v in c.rows.items()}, c.best)
    if rows:
        raise FwError(f"rows= picks rows of a study with variants; {s.name} has none")
    return _result(runner.run(s, tracking_uri=tracking_uri, skip_bad=skip_bad, console=console, resume=resume))


def ablate(
    study: Any,
    set: list[str] | None = None,
    quiet: bool = False,
    tracking_uri: str | None = None,
    attention: bool = True,
    rows: list[str] | None = None,
    max_rows: int = 64,
) -> Comparison:
    """`fw ablate`: every subset of the study's streams (and attention on and off) as one comparison; more than
    ``max_rows`` rows are refused (FwError) unless ``rows`` picks some."""
    from fw.framework.ablation import ablation_study

    _common(quiet, tracking_uri)
    _expect("attention", attention, (bool,), "True or False")
    if isinstance(max_rows, bool) or not isinstance(max_rows, int) or max_rows < 1:
        from fw.framework.errors import ArgumentError

        raise ArgumentError(f"fw.ablate: max_rows must be a whole number >= 1, got {max_rows!r}")
    result = run(
        ablation_study(_load(study, set), attention=attention, max_rows=None if rows else max_rows),
        quiet=quiet,
        tracking_uri=tracking_uri,
        rows=rows,
    )
    assert isinstance(result, Comparison)  # an ablation study has variants: one row per subset of streams
    return result


def validate(study: Any, set: list[str] | None = None) -> dict[str, Any]:
    """`fw validate --print`: the composition is checked (FwError if not) and the resolved study returned."""
    from fw.framework.compose import compose, resolved
    from fw.framework.preflight import check_before_work
    from fw.framework.studyfile import variant_studies
    from fw.framework.searchspace import check_space

    s = _load(study, set)
    plan = compose(s)  # what `fw validate` checks, in its order
    check_before_work(plan)
    check_space(s)
    for _, variant in variant_studies(s) if s.variants else []:
        check_before_work(compose(variant))
    return resolved(s, plan)


def tune(
    study: Any,
    set: list[str] | None = None,
    trials: int | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    tracking_uri: str | None = None,
    out: str | Path | None = None,
    quiet: bool = False,
) -> TuneResult:
    """`fw tune`: the Optuna search of the study's ``search:`` block; ``trials`` is Optuna's trials table."""
    import optuna
    from fw.framework import tuning

    _common(quiet, tracking_uri)
    _expect("trials", trials, (int, type(None)), "a whole number of trials (at least 1) or None")
    for name, value in (("storage", storage), ("study_name", study_name)):
        _expect(name, value, (str, type(None)), "a str or None")
    _expect("out", out, (str, Path, type(None)), "a folder (str or pathlib.Path) or None")
    s = _load(study, set)
    r = tuning.tune(
        s,
        trials=trials,
        storage=storage,
        study_name=study_name,
        tracking_uri=tracking_uri,
        out=Path(out) if out else None,
        console=_console(quiet),
    )
    frame = optuna.load_study(study_name=r.study_name, storage=storage or tuning.default_storage()).trials_dataframe()
    return TuneResult(r.parent_run, frame, r.best_params, r.best_value, r.best_file)


def compare(*names: str, tracking_uri: str | None = None, metric: str = "f1_weighted") -> pd.DataFrame:
    """`fw compare NAME ...`: rows of comparisons, trials of tunes or runs, differing parameters as columns."""
    from fw.framework.tracking import compare as _compare, resolve_uri

    if not names:
        raise FwError("fw.compare needs at least one study (MLflow experiment) name")
    wrong = [n for n in names if not isinstance(n, str)]  # (a None among the names is one too)
    if wrong:
        bad = wrong[0]
        from fw.framework.errors import ArgumentError, shown

        raise ArgumentError(
            f"fw.compare takes study (MLflow experiment) names as strings, e.g. "
            f"fw.compare('uci-lp1', 'saif'); got {type(bad).__name__} {shown(bad, 60)}"
        )
    _common(False, tracking_uri)
    _expect("metric", metric, (str,), "a metric name, e.g. 'f1_weighted'")
    frame, _ = _compare(resolve_uri(tracking_uri), list(names), metric)
    return frame
