"""A study's ``search:`` space checked before any trial runs (for `fw validate`, `fw run` and `fw tune` alike), and
one trial's study: the search's configuration applied, and the trials' cheaper protocol."""

from __future__ import annotations

import copy
from typing import Any

from .errors import CompositionError, StudyError
from .study import Study
from .studyfile import study_from_dict
from .studypaths import set_path


def _configured(study: Study, values: dict[str, Any], cheap: bool) -> dict[str, Any]:
    raw = copy.deepcopy(study.to_dict())
    for path, value in values.items():
        set_path(raw, path, value)
    if cheap and study.search and study.search.protocol:
        raw["protocol"] = {**raw.get("protocol", {}), **study.search.protocol}
    if cheap:  # a trial is one configuration, not a search (and its run need not check the space again)
        raw.pop("search", None)
    if cheap:  # a trial is judged by its score: no pictures, no noise curves, no models (metrics and predictions
        # are logged; the best trial's confusion matrices are drawn at the end, and its models come from
        # `fw run <study>-best.yaml` with the full protocol)
        raw["explain"] = {"episodes": 0}
        raw["robustness"] = {"pixel_dropout": []}
        raw["tracking"] = {**raw.get("tracking", {}), "plots": False, "save_models": False}
    return raw


def check_space(study: Study) -> int:
    """Every choice and both bounds of every search parameter (with its ``when`` values) make a study that
    composes, so a bad value stops the search before any trial rather than in the trial that draws it. Returns how
    many configurations were checked."""
    from .compose import compose
    from .metrics import LEVELS, SUMMARY_KEYS

    if study.search is None:
        return 0
    levels = [lv for lv in LEVELS if lv == "case" or study.decision == "majority-vote"]  # state: per-step heads
    metrics = [*SUMMARY_KEYS, *(f"{lv}_{k}" for lv in levels for k in SUMMARY_KEYS)]
    if study.search.metric not in metrics:
        raise StudyError(
            study.file,
            "search.metric",
            "not a metric a trial gives"
            + (" (state_ metrics need decision: majority-vote)" if study.search.metric.startswith("state_") else ""),
            study.search.metric,
            metrics,
        )
    try:  # the trials' cheaper protocol (search.protocol) alone, before any parameter
        compose(study_from_dict(_configured(study, {}, cheap=True), study.file))
    except (StudyError, CompositionError) as exc:
        said = "; ".join(line.removeprefix(f"{study.file}: ") for line in str(exc).splitlines())
        raise StudyError(study.file, "search.protocol", f"the trials' protocol is not valid: {said}") from None
    checked = 0
    for path, dist in study.search.params.items():
        values: list[Any] = (dist.choices or []) if dist.type == "categorical" else [dist.low, dist.high]
        for value in values:
            if dist.type == "int":
                value = int(value)
            try:
                compose(study_from_dict(_configured(study, {**(dist.when or {}), path: value}, cheap=True), study.file))
            except StudyError as exc:
                said = "; ".join(line.removeprefix(f"{study.file}: ") for line in str(exc).splitlines())
                raise StudyError(
                    study.file, f"search.params.{path}", f"{value!r} does not make a valid study: {said}"
                ) from None
            except CompositionError as exc:
                raise StudyError(study.file, f"search.params.{path}", f"{value!r} does not compose: {exc}") from None
            checked += 1
    return checked
