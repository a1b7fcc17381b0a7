"""`fw ablate`: a study's ablation as a comparison — every non-empty subset of its streams and, where the study
sets a component's ``attention``, attention on and off — the kind of table the thesis builds by hand (Tables 5.2
and 6.8), run on the same splits with a paired test of each row against the best."""

from __future__ import annotations

import itertools
from typing import Any

from .errors import FwError
from .study import Study
from .studyfile import study_from_dict


def attention_paths(doc: dict[str, Any]) -> list[str]:
    """The config paths of every ``attention`` the study sets (in a stream's chain or the head)."""
    out = []
    for sname, stream in doc.get("streams", {}).items():
        for i, enc in enumerate(stream.get("encoders", [])):
            if isinstance(enc, dict):
                ((name, params),) = enc.items()
                if isinstance(params, dict) and "attention" in params:
                    out.append(f"streams.{sname}.encoders[{i}].{name}.attention")
    head = doc.get("head")
    if isinstance(head, dict):
        ((name, params),) = head.items()
        if isinstance(params, dict) and "attention" in params:
            out.append(f"head.{name}.attention")
    return out


def _fusion_for(fusion: Any, kept: list[str], removed: list[str]) -> Any:
    """The fusion with any parameter naming a removed stream pointed at the kept ones."""
    if not isinstance(fusion, dict) or not removed:
        return fusion
    ((name, params),) = fusion.items()
    if not isinstance(params, dict):
        return fusion
    fixed = {}
    for k, v in params.items():
        if isinstance(v, str) and v in removed:
            continue  # back to the default (e.g. early-window's base: the first stream)
        if isinstance(v, list) and any(x in removed for x in v if isinstance(x, str)):
            v = [x for x in v if x not in removed]
        fixed[k] = v
    return {name: fixed}


MAX_ROWS = 64


def ablation_study(study: Study, attention: bool = True, max_rows: int | None = MAX_ROWS) -> Study:
    """A comparison study named ``<study>-ablation`` whose rows are the subsets of streams (largest first), each
    with attention on and off where the study sets attention on a component of the streams it keeps. More than
    ``max_rows`` rows are refused before any is planned in full (None: no bound; ``--rows`` picks some)."""
    doc = study.to_dict()
    doc.pop("variants", None)
    doc.pop("search", None)
    streams = list(doc["streams"])
    paths = attention_paths(doc) if attention else []
    if max_rows is not None:
        least = 2 ** len(streams) - 1  # every subset once; attention on and off doubles some
        most = least * (2 if paths else 1)
        if least > max_rows:
            raise FwError(
                f"fw ablate would run {least if least == most else f'{least} to {most}'} rows (every subset "
                f"of {len(streams)} streams{', attention on and off' if paths else ''}), more than "
                f"--max-rows {max_rows}: pick rows with --rows TEXT, or raise --max-rows"
            )
    variants: dict[str, dict[str, Any]] = {}
    for size in range(len(streams), 0, -1):
        for kept in itertools.combinations(streams, size):
            removed = [s for s in streams if s not in kept]
            overrides: dict[str, Any] = {f"streams.{s}": None for s in removed}
            if removed and doc.get("fusion") is not None:
                overrides["fusion"] = _fusion_for(doc["fusion"], list(kept), removed)
            if size == 1 and (doc.get("train") or {}).get("stream_loss"):
                overrides["train.stream_loss"] = 0.0  # one stream: its head is its only classifier
            label = " + ".join(kept)
            mine = [p for p in paths if not p.startswith("streams.") or p.split(".")[1] in kept]
            if not mine:
                variants[label] = overrides
                continue
            for on in (True, False):
                variants[f"{label}, attention {'on' if on else 'off'}"] = {**overrides, **{p: on for p in mine}}
    if len(variants) < 2:
        raise FwError(f"{study.name} has one stream and no attention to switch: there is nothing to ablate")
    if max_rows is not None and len(variants) > max_rows:
        raise FwError(
            f"fw ablate would run {len(variants)} rows (every subset of {len(streams)} streams, attention on "
            f"and off), more than --max-rows {max_rows}: pick rows with --rows TEXT, or raise --max-rows"
        )
    doc["name"] = f"{study.name}-ablation"
    doc["variants"] = variants
    return study_from_dict(doc, study.file)  # the --set of the command line is in doc already, under the rows
