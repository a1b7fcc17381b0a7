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
__all__ = ["run", "validate", "tune", "compare", "ablate", "Result", "Comparison", "TuneResult", "FwError",
           "__version__"]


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


def _load(study: Any, set: list[str] | None):
    from fw.framework.study import Study
    from fw.framework.studyfile import load_study
    if isinstance(study, Study):
        if set:
            raise FwError("set= applies to a study file; pass the path, or change the Study object")
        return study
    return load_study(study, list(set or []))


def _result(r: Any) -> Result:
    import pandas as pd

    from fw.framework.metrics import SUMMARY_KEYS, levels
    metric_rows = []
    for name, res in r.per_split.items():
        seed = next((p["seed"] for p in r.predictions if p["split"] == name), None)
        for level, scores in levels(res).items():
            metric_rows.append({"split": name, "seed": seed, "level": level, **{k: scores[k] for k in SUMMARY_KEYS},
                                **{f"time_{k}": v for k, v in res.get("timing", {}).items()}})
    summary = [{"level": level, "metric": k, "mean": res[k]["mean"], "std": res[k]["std"]}
               for level, res in r.summary.items() for k in SUMMARY_KEYS]
    return Result(r.run_id, pd.DataFrame(metric_rows), pd.DataFrame(summary), pd.DataFrame(r.predictions),
                  pd.DataFrame(r.step_predictions), list(r.classes), r.resolved)


def run(study: Any, set: list[str] | None = None, quiet: bool = False, tracking_uri: str | None = None,
        rows: list[str] | None = None, resume: bool = False, skip_bad: bool = False) -> Result | Comparison:
    """`fw run`: a study file (or a Study); a study with ``variants`` gives a Comparison."""
    from fw.framework import comparison, runner
    from fw.framework.report import comparison_frame
    s = _load(study, set)
    console = _console(quiet)
    if s.variants:
        c = comparison.run_variants(s, tracking_uri=tracking_uri, skip_bad=skip_bad, console=console, resume=resume,
                                    rows=rows)
        table_rows = {label: {"summary": r.summary, "timing": r.extras.get("timing", {}), "run_id": r.run_id,
                              **({"test": c.tests[label]} if label in c.tests else {})} for label, r in c.rows.items()}
        return Comparison(c.run_id, comparison_frame(table_rows), {k: _result(v) for k, v in c.rows.items()}, c.best)
    if rows:
        raise FwError(f"rows= picks rows of a study with variants; {s.name} has none")
    return _result(runner.run(s, tracking_uri=tracking_uri, skip_bad=skip_bad, console=console, resume=resume))


def ablate(study: Any, set: list[str] | None = None, quiet: bool = False, tracking_uri: str | None = None,
           attention: bool = True, rows: list[str] | None = None) -> Comparison:
    """`fw ablate`: every subset of the study's streams (and attention on and off) as one comparison."""
    from fw.framework.ablation import ablation_study
    return run(ablation_study(_load(study, set), attention=attention), quiet=quiet, tracking_uri=tracking_uri,
               rows=rows)


def validate(study: Any, set: list[str] | None = None) -> dict[str, Any]:
    """`fw validate --print`: the composition is checked (FwError if not) and the resolved study returned."""
    from fw.framework.compose import compose, resolved
    from fw.framework.studyfile import variant_studies
    s = _load(study, set)
    plan = compose(s)
    for _, variant in variant_studies(s) if s.variants else []:
        compose(variant)
    return resolved(s, plan)


def tune(study: Any, set: list[str] | None = None, trials: int | None = None, storage: str | None = None,
         study_name: str | None = None, tracking_uri: str | None = None, out: str | Path | None = None,
         quiet: bool = False) -> TuneResult:
    """`fw tune`: the Optuna search of the study's ``search:`` block; ``trials`` is Optuna's trials table."""
    import optuna
    from fw.framework import tuning
    s = _load(study, set)
    r = tuning.tune(s, trials=trials, storage=storage, study_name=study_name, tracking_uri=tracking_uri,
                    out=Path(out) if out else None, console=_console(quiet))
    frame = optuna.load_study(study_name=r.study_name, storage=storage or tuning.default_storage()).trials_dataframe()
    return TuneResult(r.parent_run, frame, r.best_params, r.best_value, r.best_file)


def compare(*names: str, tracking_uri: str | None = None, metric: str = "f1_weighted") -> pd.DataFrame:
    """`fw compare NAME ...`: rows of comparisons, trials of tunes or runs, differing parameters as columns."""
    from fw.framework.tracking import compare as _compare, resolve_uri
    if not names:
        raise FwError("fw.compare needs at least one study (MLflow experiment) name")
    frame, _ = _compare(resolve_uri(tracking_uri), list(names), metric)
    return frame
