"""`fw run` of a study with ``variants``: every row a run of its own on the same splits, under one comparison run,
ending with the table of all rows, a paired test of each against the best, and the comparison's pictures."""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from . import comparereport, report
from .compose import compose
from .errors import FwError
from .metrics import holm, mcnemar, paired_test
from .executor import Executor
from .runner import NullTracker, RunResult, advance, config_hash, finish, is_main_process, preflight, run_steps
from .study import Study
from .studyfile import override_notes, variant_studies
from .tracking import Tracker, resolve_uri


@dataclass
class ComparisonResult:
    study: Study
    rows: dict[str, RunResult]
    run_id: str | None = None
    best: str = ""
    tests: dict[str, dict[str, Any]] = field(default_factory=dict)  # row -> paired test against the best row
    episode_tests: dict[str, dict[str, Any]] = field(default_factory=dict)  # row -> the same over the test episodes


def _shown(text: str, limit: int = 80) -> str:
    """A --rows text or a label in a message: quoted (a label may hold commas or a line break), a long one cut."""
    return repr(text) if len(text) <= limit else repr(text[:limit]) + f"... ({len(text)} chars)"


def picked_rows(rows: list[str], labels: list[str], study: str = "the study") -> list[str]:
    """The labels ``--rows`` picks, in study order: a text equal to a whole label picks that row alone (`sp` is not
    `sv+sp`; the label's own case first, so rows `LSTM` and `lstm` can each be picked), any other text every row
    whose label contains it, in any case; spaces around a text do not count. A text that picks no row is refused,
    naming it and every row (quoted), so that a misspelt row is not silently left out."""
    blank = [r for r in rows if not r.strip()]
    if blank:
        raise FwError(
            f"--rows: the text {_shown(blank[0])} is blank, and an empty text would pick every row; give text "
            "that a row's label contains"
        )
    chosen: set[str] = set()
    missed: list[str] = []
    for text in (r.strip() for r in rows):
        exact = [label for label in labels if label == text] or [l for l in labels if l.lower() == text.lower()]
        hits = exact or [label for label in labels if text.lower() in label.lower()]
        if not hits and text not in missed:
            missed.append(text)
        chosen.update(hits)
    if missed:
        raise FwError(
            f"--rows: no row of {study} matches {', '.join(map(_shown, missed))} (a row is picked by a text its label "
            f"contains, in any case; several texts go after one --rows, each its own argument); rows: "
            f"{', '.join(map(_shown, labels))}"
        )
    return [label for label in labels if label in chosen]


def picked_variants(study: Study, rows: list[str] | None) -> list[tuple[str, Study]]:
    """Every row of a study with variants as its own study, or with ``rows`` (--rows) those it picks."""
    variants = variant_studies(study)
    if not rows:
        return variants
    picked = picked_rows(rows, [label for label, _ in variants], study.name)
    return [(label, each) for label, each in variants if label in picked]


def run_variants(
    study: Study,
    tracking_uri: str | None = None,
    skip_bad: bool = False,
    console: Console | None = None,
    resume: bool = False,
    rows: list[str] | None = None,
    verbosity: int = 0,
    experiment: str | None = None,
    kind: str = "comparison",
    executor: Executor | None = None,
) -> ComparisonResult:
    """Every row of ``variants`` as its own run (same protocol, same splits) under one comparison run, all in one
    MLflow experiment (comparison run -> row runs -> split runs), ending with the table of all rows (mean ± std,
    time per epoch, a paired test of each row against the best) and a bar chart."""
    console = console or Console()
    variants = picked_variants(study, rows)  # (never empty: picked_rows refuses a text that picks no row)
    for text in override_notes(study, [label for label, _ in variants] if rows else None):
        console.print(f"note: {text}", highlight=False, soft_wrap=True)
    for _, variant in variants:  # refuse a broken row before any work
        preflight(compose(variant))
    main = is_main_process()
    experiment = experiment or study.tracking.experiment or study.name
    tracker: Any = Tracker(resolve_uri(tracking_uri, study.tracking.uri), experiment) if main else NullTracker()
    results: dict[str, RunResult] = {}
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    tags = {"fw.kind": kind, "fw.study": study.name, "fw.config": config_hash(study)}
    with tracker.run(f"{study.name} {started}", tags=tags) as parent, tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "study.yaml").write_text(study.to_yaml())
        tracker.artifact(parent, Path(tmp) / "study.yaml")
        started_rows = []  # with an executor every row's splits are submitted before any row waits on its own
        for i, (label, variant) in enumerate(variants):
            console.rule(f"[b]{study.name}[/b] row {i + 1}/{len(variants)}: {label}")
            steps = run_steps(
                variant,
                tracking_uri=tracking_uri,
                skip_bad=skip_bad,
                console=console,
                parent_run=parent,
                resume=resume,
                tags={"fw.variant": label},
                name=label,
                experiment=experiment,
                verbosity=verbosity,
                executor=executor,
            )
            started_rows.append((i, label, steps, advance(steps)))
        for i, label, steps, result in started_rows:
            if result is None:
                console.rule(f"[b]{study.name}[/b] row {i + 1}/{len(variants)}: {label}, its splits")
            results[label] = result or finish(steps)
        level = "case"
        table_rows = {
            label: {
                "summary": r.summary,
                "timing": r.extras.get("timing", {}),
                "run_id": r.run_id,
                "parameters": r.extras.get("parameters", {}),
            }
            for label, r in results.items()
        }
        best, tests = significance(results, level)
        for label, test in tests.items():
            table_rows[label]["test"] = test
        by_episode = episode_significance(results, best)
        for label, test in by_episode.items():
            table_rows[label]["episode_test"] = test
        n = len(next(iter(results.values())).per_split) if results else 0
        tables = [
            comparereport.comparison_table(
                table_rows,
                f"{study.name}: {report.LEVEL_TITLE[lv]}, weighted scores, mean ± std over {n} splits (%)",
                lv,
            )
            for lv in ("state", "case")
            if all(lv in r.summary for r in results.values())
        ]
        classes = next(iter(results.values())).classes if results else []
        if all("state" in r.summary for r in results.values()) and results:
            tables.insert(
                0,
                comparereport.per_class_comparison(
                    table_rows, classes, f"{study.name}: state level (every step), mean ± std over {n} splits (%)"
                ),
            )
        if main:
            out = Path(tmp)
            comparereport.save_comparison(out, table_rows, level)
            comparereport.plot_comparison(
                table_rows, f"{study.name} ({level} level, mean ± std over {n} splits)", out / "comparison.png", level
            )
            for lv in ("case", "state"):
                if results and all(lv in r.summary for r in results.values()):
                    comparereport.plot_confusions(
                        table_rows,
                        classes,
                        f"{study.name}: mean normalised confusion ({lv} level)",
                        out / f"confusions_{lv}.png",
                        lv,
                    )
            curves = {
                label: [split.online["earliness"] for split in r.per_split.values() if split.online is not None]
                for label, r in results.items()
            }
            if results and all(curves.values()):
                from .online_eval import earliness_png

                earliness_png(
                    curves, f"{study.name}: earliness per row (mean ± std over {n} splits)", out / "earliness.png"
                )
                online_rows = {
                    label: {"summary": {"online": r.extras.get("online", {})}} for label, r in results.items()
                }
                if all(all(m in o["summary"]["online"] for m, _ in comparereport.ONLINE) for o in online_rows.values()):
                    comparereport.plot_comparison(
                        online_rows,
                        f"{study.name}: online, detect then identify (mean ± std over {n} splits)",
                        out / "online.png",
                        "online",
                        comparereport.ONLINE,
                    )
            for name in (
                "comparison.csv",
                "comparison.json",
                "comparison.png",
                "confusions_case.png",
                "confusions_state.png",
                "earliness.png",
                "online.png",
            ):
                if not (out / name).exists():
                    continue
                tracker.artifact(parent, out / name)
            tracker.table(parent, comparereport.comparison_frame(table_rows, level), "comparison_table.json")
            for label, test in tests.items():
                tracker.metrics(
                    table_rows[label]["run_id"],
                    {"vs_best_p": test["p"], "vs_best_effect": test["effect"], "vs_best_delta": test["delta"]},
                )
                tracker.tags(table_rows[label]["run_id"], {"fw.vs_best": test["verdict"]})
            for label, test in by_episode.items():
                tracker.metrics(table_rows[label]["run_id"], {"vs_best_episodes_p": test["p"]})
                tracker.tags(table_rows[label]["run_id"], {"fw.vs_best_episodes": test["verdict"]})
            tracker.tags(table_rows[best]["run_id"], {"fw.vs_best": "best"})
            tracker.metrics(parent, {"f1_weighted": table_rows[best]["summary"][level]["f1_weighted"]["mean"]})
            tracker.tags(parent, {"fw.best": best, "fw.protocol": next(iter(results.values())).protocol})
        artifact_uri = tracker.artifact_uri(parent)
    console.rule(f"[b]{study.name}[/b]: all rows")
    wide = Console(width=max(console.width, 160), file=console.file) if not console.quiet else console
    for table in tables:
        wide.print(table)
    for label, r in results.items():
        online = r.extras.get("online")
        if online:
            get = lambda k: online.get(k, {}).get("mean", float("nan"))
            curve = " ".join(
                f"{k[len('online_f1_at_') :]}:{v['mean'] * 100:.0f}"
                for k, v in online.items()
                if k.startswith("online_f1_at_")
            )
            console.print(
                f"online {label}: detected {get('online_detection_rate') * 100:.0f} %, delay median "
                f"{get('online_delay_median_s'):.2f} s (p90 {get('online_delay_p90_s'):.2f}), false alarms "
                f"{get('online_false_alarm_rate') * 100:.0f} % of safe episodes, AUROC "
                f"{get('online_auroc'):.3f}, identification F1 at detection "
                f"{get('online_identification_f1') * 100:.0f} %, right class at detection "
                f"{get('online_accuracy_at_detection') * 100:.0f} %, F1 after onset {curve}",
                highlight=False,
            )
    online_best, online_tests = online_significance(results)
    if online_tests:
        console.print(
            f"online, identification F1 at the detection (missed: safe), paired over the splits against the "
            f"best row '{online_best}': "
            + "; ".join(
                f"{label} {t['delta'] * 100:+.2f} (p = {t['p']:.3g}, {t['verdict']})"
                for label, t in online_tests.items()
            ),
            highlight=False,
            soft_wrap=True,
        )
        for label, t in online_tests.items():
            tracker.tags(results[label].run_id, {"fw.online_vs_best": t["verdict"]})
        tracker.tags(results[online_best].run_id, {"fw.online_vs_best": "best"})
    if results:
        console.print(f"protocol: {next(iter(results.values())).protocol}", highlight=False, soft_wrap=True)
    if tests:
        console.print(comparereport.significance_note(n, tests), soft_wrap=True)
    if by_episode:
        console.print(comparereport.episode_significance_note(best, by_episode), soft_wrap=True, highlight=False)
    console.print(
        f"MLflow comparison run {parent} in {tracker.uri}\nartifacts: {artifact_uri} (comparison.png)", soft_wrap=True
    )
    return ComparisonResult(study, results, parent, best, tests, by_episode)


def online_significance(
    results: dict[str, RunResult], metric: str = "online_identification_f1"
) -> tuple[str, dict[str, dict[str, Any]]]:
    """Rows with an online evaluation: the best row by ``metric`` (mean over splits) and the paired test of every
    other row's per-split values against it (Holm-corrected, as :func:`significance`)."""
    from .metrics import online_metrics

    values: dict[str, dict[str, float]] = {}
    for label, r in results.items():
        flat = {s: online_metrics(split.online) for s, split in r.per_split.items() if split.online}
        per = {s: m[metric] for s, m in flat.items() if metric in m}
        if per:
            values[label] = per
    if len(values) < 2:
        return "", {}
    best = max(values, key=lambda k: float(np.mean(list(values[k].values()))))
    tests = {}
    for label, per in values.items():
        if label == best:
            continue
        common = [s for s in per if s in values[best]]
        tests[label] = paired_test([per[s] for s in common], [values[best][s] for s in common])
    keep = holm({k: t["p"] for k, t in tests.items()})
    for label, t in tests.items():
        t["verdict"] = "differs" if keep[label] else "n.s."
    return best, tests


def episode_significance(results: dict[str, RunResult], best: str) -> dict[str, dict[str, Any]]:
    """Where the splits test every episode once (k folds of one seed), the paired test over the test episodes of each
    row against the best row (:func:`metrics.mcnemar`, Holm-corrected): n episodes say more than n / folds splits.
    Empty where an episode is tested more than once (repeated holdout: its pairs are not independent) or the rows
    were not tested on the same episodes."""
    if best not in results or len(results) < 2:
        return {}

    def right(r: RunResult) -> dict[str, bool] | None:
        rows = [p for p in r.predictions if "episode" in p]
        marks = {str(p["episode"]): p["true"] == p["predicted"] for p in rows}
        return marks if rows and len(marks) == len(rows) else None

    ref = right(results[best])
    if ref is None:
        return {}
    tests = {}
    for label, r in results.items():
        if label == best:
            continue
        mine = right(r)
        if mine is None or set(mine) != set(ref):
            return {}
        order = sorted(ref)
        tests[label] = mcnemar([mine[e] for e in order], [ref[e] for e in order])
    keep = holm({k: t["p"] for k, t in tests.items()})
    for label, t in tests.items():
        t["verdict"] = "differs" if keep[label] else "n.s."
    return tests


def significance(results: dict[str, RunResult], level: str = "case") -> tuple[str, dict[str, dict[str, Any]]]:
    """The best row (highest mean weighted F-score) and, for every other row, the paired test of its per-split
    scores against the best row's over the same splits; ``verdict`` is ``differs`` when the difference holds
    after Holm's correction over the rows, else ``n.s.``."""
    if not results:
        return "", {}
    best = max(results, key=lambda k: results[k].summary[level]["f1_weighted"]["mean"])
    ref = results[best].per_split
    tests = {}
    for label, r in results.items():
        if label == best:
            continue
        common = [s for s in r.per_split if s in ref]
        tests[label] = paired_test(
            [r.per_split[s].levels[level]["f1_weighted"] for s in common],
            [ref[s].levels[level]["f1_weighted"] for s in common],
        )
    keep = holm({k: t["p"] for k, t in tests.items()})
    for label, t in tests.items():
        t["verdict"] = "differs" if keep[label] else "n.s."
    return best, tests
