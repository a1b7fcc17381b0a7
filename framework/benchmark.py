"""fw's benchmark: per difficulty level, *development* draws on which designs are chosen and *test* draws on which
they are reported (``studies/benchmark/benchmark.yaml``); the guard that keeps tuning and row exploration off the
test draws; ``fw benchmark``, which runs a study over a level's test draws and writes its leaderboard rows; and the
leaderboard page rendered from them."""

from __future__ import annotations

import datetime
import json
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import FwError, StudyError
from .study import Study

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = ROOT / "studies" / "benchmark" / "benchmark.yaml"
LEADERBOARD = ROOT / "docs" / "results" / "leaderboard.json"  # its page is leaderboard.md beside it
METHOD_KEYS = ("method", "study", "level", "data")  # a row of the leaderboard replaces the one with these the same


class Level(BaseModel):
    model_config = ConfigDict(extra="forbid")
    development: list[int] = Field(min_length=1, description="draws to choose designs on")
    test: list[int] = Field(min_length=1, description="draws to report on, never tuned or probed on")


class Benchmark(BaseModel):
    model_config = ConfigDict(extra="forbid")
    source: str = Field(description="the data source whose draws the benchmark fixes")
    level_param: str = Field(description="the source's parameter that chooses the level")
    default_level: str = Field(description="the level of a study that does not set level_param")
    levels: dict[str, Level]


def load_benchmark(path: Path = BENCHMARK) -> Benchmark:
    from .studyfile import parse_yaml, study_error

    try:
        bench = Benchmark.model_validate(parse_yaml(path.read_text()))
    except ValidationError as exc:
        raise study_error(path, exc) from None
    for name, level in bench.levels.items():
        both = sorted(set(level.development) & set(level.test))
        if both:
            raise StudyError(path, f"levels.{name}", f"draws {both} are both development and test draws")
    return bench


def level_of(study: Study, bench: Benchmark) -> str | None:
    """The benchmark level a study's data is at, or None when it reads another source."""
    if study.data.source != bench.source:
        return None
    return str(study.data.params.get(bench.level_param, bench.default_level))


def _seeds(study: Study) -> set[int]:
    """The draws a study's data reads: its protocol's draws, else its one set's seed (the source's default when
    unset), read by the data set's own config ("09101" and 9101.0 are draw 9101)."""
    if study.protocol.draws:
        return set(study.protocol.draws)
    seed = _seed_as_read(study.data.source, study.data.params)
    return set() if seed is None else {seed}


def _seed_as_read(source: str, params: dict[str, Any]) -> int | None:
    """The seed a data set of ``source`` reads from ``params``, coerced by its own config ("09101", 9101.0: 9101),
    its default when unset; None when it has no seed or refuses these parameters (it says so itself)."""
    from .registry import load_registry

    config = load_registry().get("dataset", source).config
    if "seed" not in config.model_fields:
        return None
    try:
        seed = getattr(config.model_validate(params), "seed", None)
    except ValidationError:
        return None
    return seed if isinstance(seed, int) else None


def _reads(study: Study, bench: Benchmark) -> tuple[str | None, set[int], str]:
    """The level and draws a study's data reads, and how it reads them: the benchmark's source directly, or a
    folder of fw's episode format that the simulator wrote (`fw data simulate --out`, or a copy of its cache),
    known by the parameters in its manifest. (None, ...) when the data is neither."""
    level = level_of(study, bench)
    if level is not None:
        return level, _seeds(study), ""
    if study.data.source != "episodes" or not isinstance(study.data.params.get("path"), str):
        return None, set(), ""
    from .dataformat import read_manifest

    folder = study.resolve_path(study.data.params["path"])  # (as the episodes source reads it)
    try:
        sim = read_manifest(folder).get("sim")
    except (FwError, OSError):
        return None, set(), ""  # (the data set says what is wrong with its folder itself)
    params = sim.get("params") if isinstance(sim, dict) else None
    seed = _seed_as_read(bench.source, {"seed": params.get("seed")}) if isinstance(params, dict) else None
    if params is None or seed is None:
        return None, set(), ""
    written = f" (its folder {folder} holds the simulated draw {seed})"
    return str(params.get(bench.level_param, bench.default_level)), {seed}, written


def _study_path(study: Study) -> str:
    """The study a row comes from: its file's path from the repository when it is in it, else the whole path."""
    if study.file is None:
        return study.name
    path = Path(study.file).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def refuse_test_draws(
    study: Study, command: str, bench: Benchmark | None = None, search: bool = False, rows: list[str] | None = None
) -> None:
    """``command`` (fw run, fw tune, fw ablate) would look at the draws its study reads: refuse it on a study whose
    data touches the benchmark's test draws of its level. What is checked is what the command runs: for `fw run`
    of a study with variants (``rows`` given, [] for every row) the rows it picks, else the study itself, and with
    ``search`` every configuration its search can draw. Only ``--final`` (the one final run) and ``fw benchmark``
    read them."""
    bench = bench or load_benchmark()
    searched = _searched(study, bench) if search else []
    runs: list[tuple[str, Study]] = [("", study)]
    every = 1  # the study's rows, picked or not
    if rows is not None and study.variants:
        from .comparison import picked_variants

        runs = [(f"row {label!r}", each) for label, each in picked_variants(study, rows)]
        every = len(study.variants)
    hits: list[tuple[str, list[int], str, str]] = []  # (label, test draws read, level, how the data names them)
    for label, each in [*runs, *searched]:
        level, seeds, written = _reads(each, bench)
        if level is None or level not in bench.levels:
            continue
        touched = sorted(seeds & set(bench.levels[level].test))
        if touched:
            hits.append((label, touched, level, written))
    if not hits:
        return
    label, touched, level, written = hits[0]
    if label.startswith("row "):  # (every row on a test draw of the first one's level is named, with their draws)
        same = [h for h in hits if h[0].startswith("row ") and h[2] == level]
        touched = sorted({d for h in same for d in h[1]})
        if len(same) > 1:
            label = "every row" if len(same) == every else "rows " + ", ".join(h[0][4:] for h in same)
    where = f" ({label})" if label else ""
    raise FwError(
        f"{command}: {study.name}{where} reads the benchmark's test draws {touched} of level {level}{written}, "
        f"which choose no design; work on its development draws {bench.levels[level].development}, "
        f"or pass --final for the one final run"
    )


def _searched(study: Study, bench: Benchmark) -> list[tuple[str, Study]]:
    """The configurations of a search that can reach other draws than its study's: its trials' protocol, and every
    value a search parameter of the data or the protocol can take that names a draw or a level (a seed range
    through its ends and the test draws inside it), each labelled by where it comes from."""
    if study.search is None:
        return []
    import itertools

    from .searchspace import _configured
    from .studyfile import study_from_dict

    tests = sorted({d for level in bench.levels.values() for d in level.test})
    reach: dict[str, list[Any]] = {}
    for path, dist in study.search.params.items():
        if path.split(".")[0] not in ("data", "protocol"):
            continue  # (a model's parameter reads no draw; a whole data or protocol block can)
        if dist.type == "categorical":
            reach[path] = list(dist.choices or [])
        elif dist.type in ("int", "float") and dist.low is not None and dist.high is not None:
            low, high = dist.low, dist.high  # (a float range names every draw inside it)
            step = dist.step if dist.type == "int" else None
            inside = [t for t in tests if low <= t <= high and (step is None or (t - low) % step == 0)]
            reach[path] = [low, high, *inside] if dist.type == "float" else [int(low), int(high), *inside]
    found: list[tuple[str, Study]] = []
    try:
        found.append(
            ("its search's protocol, search.protocol", study_from_dict(_configured(study, {}, True), study.file))
        )
    except FwError:
        pass  # (a protocol that makes no study: fw tune's own check of the space says so, naming search.protocol)
    for combo in itertools.islice(itertools.product(*reach.values()), 10_000) if reach else ():
        values = dict(zip(reach, combo, strict=True))
        try:
            each = study_from_dict(_configured(study, values, True), study.file)
        except FwError:
            continue  # (a value that makes no study: fw tune's own check of the space says so)
        said = ", ".join(f"{k}={v!r}" for k, v in values.items())
        found.append((f"its search can draw {said}", each))
    return found


def check_level(level: str, bench: Benchmark) -> None:
    if level not in bench.levels:
        raise FwError(f"fw benchmark: no level {level!r}; the benchmark's levels: {', '.join(bench.levels)}")


def _placing(level: str, draws: list[int], bench: Benchmark) -> dict[str, Any]:
    """The fields that put a study at ``level`` over ``draws``, with their values."""
    return {f"data.params.{bench.level_param}": level, "protocol.draws": list(draws)}


def overrides(level: str, draws: list[int], bench: Benchmark) -> list[str]:
    """The ``--set`` that put a study at ``level`` over ``draws`` (its protocol's splits made in each): the command
    line's, so that they have the last word in every row of a comparison too."""
    return [f"{key}={value}" for key, value in _placing(level, draws, bench).items()]


def giving_way(own: Study, given: set[str], level: str, draws: list[int], bench: Benchmark) -> list[str]:
    """What gives way to fw benchmark's level and draws: a ``--set`` of either (``given``, the paths set), or the
    study's own (``own``, the study before they are put) where it asks another, each as a note says it."""
    asked = own.model_dump(include={"data", "protocol"})
    out = []
    for key, value in _placing(level, draws, bench).items():
        mine: Any = asked
        for part in key.split("."):  # (the study's value at the field's path, None where it has none)
            mine = mine.get(part) if isinstance(mine, dict) else None
        if key in given or (mine is not None and mine != value):
            out.append(f"--set {key}" if key in given else f"the study's {key}: {mine}")
    return out


def check_placed(study: Study, level: str, draws: list[int], bench: Benchmark, rows: list[str] | None = None) -> None:
    """Refuse a study one of whose rows would not run at ``level`` over ``draws``: a row that removes the data's
    parameters or the protocol's draws (``data.params: null``) is not placed by the command line's --set, and its
    leaderboard row would name a level and draws it did not run on. With ``rows`` (--rows), only the rows it picks."""
    from .comparison import picked_variants

    for label, each in picked_variants(study, rows) if study.variants else [("", study)]:
        if each.data.params.get(bench.level_param) != level or list(each.protocol.draws or []) != list(draws):
            row = f" (row {label!r})" if label else ""
            raise FwError(
                f"fw benchmark: {study.name}{row} would not run at level {level} over its draws {draws}: it removes "
                f"data.params.{bench.level_param} or protocol.draws that fw benchmark sets; leave them in the row "
                "(set the row's other data parameters one by one)"
            )


def check_source(study: Study, bench: Benchmark) -> None:
    if study.data.source != bench.source:
        raise FwError(
            f"fw benchmark: the benchmark's draws are of {bench.source}; {study.name} reads {study.data.source}"
        )


def code_commit() -> str | None:
    """The commit fw's code is at (``+dirty`` when its code or studies have uncommitted changes; the leaderboard and
    other pages do not count)."""
    from .provenance import git_commit

    found = [git_commit(ROOT / part) for part in ("framework", "plugins", "studies")]
    if None in found:
        return None
    commits = [c for c in found if c is not None]
    dirty = any(c.endswith("+dirty") for c in commits)
    return commits[0].removesuffix("+dirty") + ("+dirty" if dirty else "")


def leaderboard_row(method: str, study: Study, level: str, result: Any, commit: str | None) -> dict[str, Any]:
    """One line of the leaderboard: the method's scores over a level's draws x splits."""
    from .compose import compose

    params = compose(study).dataset.config.model_dump(mode="json")
    summary, extras = result.summary, result.extras
    row: dict[str, Any] = {
        "method": method,
        "level": level,
        "study": _study_path(study),
        # the data source's own settings as its config gives them (fw names none of them), lists by their length
        "data": {
            k: (len(v) if isinstance(v, list) else v)
            for k, v in params.items()
            if isinstance(v, (str, int, float, bool, list)) and k not in ("seed", "workers")
        }
        | {"draws": list(study.protocol.draws or [])},
        "splits": len(result.per_split),
        "protocol": result.protocol,
    }
    for level_name, res in summary.items():
        row[level_name] = {
            "f1_weighted": res["f1_weighted"]["mean"],
            "std": res["f1_weighted"]["std"],
            "between_draws_std": extras.get("draws", {}).get(level_name, {}).get("between_draws", {}).get("std"),
            "per_class": {c: v["f1"]["mean"] for c, v in res["per_class"].items()},
        }
    online = extras.get("online", {})
    if online:
        row["online"] = {
            k: online[k]["mean"]
            for k in ("online_delay_median_s", "online_false_alarm_rate", "online_detection_rate")
            if k in online
        }
    row["parameters"] = {k: int(v["mean"]) for k, v in extras.get("parameters", {}).items()}
    row["time_s"] = {
        k: round(extras.get("timing", {})[k]["mean"], 2) for k in ("train_s", "test_s") if k in extras.get("timing", {})
    }
    row["commit"] = commit or "-"
    row["date"] = datetime.date.today().isoformat()
    return row


Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


class _Scores(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)
    f1_weighted: Fraction
    std: Fraction | None = None
    between_draws_std: Fraction | None = None
    per_class: dict[str, Fraction] = {}


class _Data(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)
    draws: list[int] = []


class _Row(BaseModel):
    """What the page reads of a leaderboard row (``leaderboard_row`` writes it): checked before it is rendered."""

    model_config = ConfigDict(extra="allow", strict=True)
    method: str = Field(min_length=1)
    level: str
    data: _Data
    splits: int | None = None
    case: _Scores
    state: _Scores | None = None
    online: dict[str, Annotated[float, Field(allow_inf_nan=False)] | None] | None = None
    parameters: dict[str, int] = {}
    time_s: dict[str, Annotated[float, Field(ge=0, allow_inf_nan=False)]] = {}
    commit: str | None = None
    draws_kind: Literal["development", "test"] | None = Field(
        None, description="'development': a figure on the development draws, shown beside its test row, not ranked"
    )


def read_rows(path: Path, levels: list[str] | None = None) -> list[dict[str, Any]]:
    """The rows of the leaderboard at ``path`` (none if there is no file yet), each checked as the page reads it;
    with ``levels``, each row's level is one of them. A bad file is one line that names its row and field."""
    if not path.is_file():
        if path.exists():
            raise FwError(f"{path} is not a leaderboard (a folder, not a JSON file)")
        return []
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise FwError(f"{path} is not a leaderboard (not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise FwError(f"{path} is not a leaderboard (not JSON: {exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise FwError(f"{path} is not a leaderboard (nested too deep to read)") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "method" in r for r in rows):
        raise FwError(f"{path} is not a leaderboard (a JSON list of rows, each with a method)")
    seen: dict[str, int] = {}
    for i, row in enumerate(rows, 1):
        try:
            _Row.model_validate(row)
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(part) for part in err["loc"])
            err["msg"] = re.sub(r" or instance of \w+", "", err["msg"])
            raise FwError(
                f"{path} is not a leaderboard: row {i} ({str(row.get('method'))[:60]!r}), {where}: {err['msg']}"
            ) from None
        if levels is not None and row["level"] not in levels:
            raise FwError(
                f"{path}: row {i} ({row['method'][:60]!r}) is at level {row['level']!r}, which the benchmark "
                f"has not (its levels: {', '.join(levels)})"
            )
        key = _slot(row)
        if key in seen:
            what = "development figure" if row.get("draws_kind") == "development" else "row"
            raise FwError(
                f"{path}: row {i} repeats row {seen[key]} ({row['method'][:60]!r} at {row['level']}, the same "
                f"{what} of the same set): remove one of them"
            )
        seen[key] = i
    return rows


def add_rows(path: Path, new: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The leaderboard at ``path`` with ``new`` in it (each replacing the row of the same method, level and data; a
    development figure, the figure of the same method, level and set on any development draws)."""
    from .locks import exclusive

    replaced = {_slot(r) for r in new}
    # one writer at a time (two fw benchmark ending together would each drop the other's rows), and the file
    # replaced whole (a command killed while writing leaves the board it had)
    with exclusive(path.with_name(path.name + ".fw-lock")):
        rows = [r for r in read_rows(path) if _slot(r) not in replaced] + new
        _write_whole(path, json.dumps(rows, indent=1) + "\n")
    return rows


def _write_whole(path: Path, text: str) -> None:
    partial = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        partial.write_text(text, encoding="utf-8")
        os.replace(partial, path)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise FwError(f"cannot write {path}: {exc.strerror or exc}") from None


def _pct(value: Any) -> str:
    return "-" if value is None else f"{100 * value:.2f}"


def render(rows: list[dict[str, Any]], bench: Benchmark, source: str = "docs/results/leaderboard.json") -> str:
    """The leaderboard page: a table per level, best case-level weighted F1 first, each method's figure on the
    development draws beside its test row."""
    lines = [
        "# Leaderboard",
        "",
        f"Generated by `fw benchmark --render` from `{source}` (do not edit by hand; `fw benchmark STUDY --level "
        "LEVEL` adds a study's rows). Each row is one method run over the level's **test draws** of "
        "`studies/benchmark/benchmark.yaml`, which no study, probe or tuning of fw chose a design on; ± is the std "
        "over draws x splits, *between draws* the std of the draws' means (both population std, over n and not n - "
        "1). F in %, weighted over classes; per-class F at case level (one label per episode). The data column gives "
        "the set of each draw (episodes, classes, frame size, interpreter, ...): rows on different sets do not "
        "compare, and a level's rows on several sets are in a table per set. *Development draws* gives the same "
        "method on the same set's development draws, where designs are chosen (`fw benchmark STUDY --level LEVEL "
        "--development`), where it was run: a development figure well above the test figure says that the design fits"
        " the draws it was chosen on more than the task. *Parameters*: trained counts the trained network's "
        "parameters, or what the fitted classifier and a stacking fusion learnt (weights, trees' thresholds and leaf "
        "values, an HMM's probabilities), not what fitted encoders (a PCA, the sound classifier) or an online "
        "detector learn; fixed the frozen networks' (a frame CNN). "
        "*not counted*: a row measured before fw counted fitted classifiers, or of one that does not count its own. "
        "*Online*: a row that detects online gives, beside its identifier's F on whole episodes (its case and "
        "state F), the share of anomalous test episodes its detector fired on at or after the anomaly's onset, the "
        "median delay from the onset to the alarm, and its false alarm rate (the share of safe episodes it fired "
        "on), each the mean over the splits: what a robot watching the stream gets is the detected share, not the "
        "case F.",
        "",
    ]
    development = {_beside(r): r for r in rows if r.get("draws_kind") == "development"}
    tested = {_beside(r) for r in rows if r.get("draws_kind") != "development"}
    for level in bench.levels:
        mine = sorted(
            (r for r in rows if r["level"] == level and r.get("draws_kind") != "development"),
            key=lambda r: -r["case"]["f1_weighted"],
        )
        lines += [f"## {level}", ""]
        if not mine:
            lines += ["No rows yet.", ""]
        sets: dict[str, list[dict[str, Any]]] = {}
        for r in mine:  # (rows on different sets do not compare: a table each, the set of most rows first)
            sets.setdefault(json.dumps(_set(r), sort_keys=True), []).append(r)
        named = [r["method"] for r in mine]
        for n, group in enumerate(sorted(sets.values(), key=len, reverse=True)):
            if len(sets) > 1:
                lines += [*([""] if n else []), f"### set {n + 1} of {len(sets)}: {_said(_set(group[0]))}", ""]
            lines += [
                "| method | case F | between draws | development draws: case F | state F | per class (case F) | "
                "online: detected, delay, false alarms | parameters (trained / fixed) | train / test s | data | commit |",
                "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            ]
            lines += [_line(r, development, named.count(r["method"]) > 1) for r in group]
        alone = [r for k, r in development.items() if r["level"] == level and k not in tested]
        if alone:  # (its test row not run yet, or run on another set)
            lines += [
                "",
                "Development figures without a test row of the same set: "
                + "; ".join(f"{_cell(r['method'])} {_development(r)}" for r in alone),
            ]
        lines.append("")
    return "\n".join(lines)


def _line(r: dict[str, Any], development: dict[str, dict[str, Any]], twice: bool) -> str:
    """A test row's line of its table (``twice``: its method's name is another study's too, so its study says
    which)."""
    case, state = r["case"], r.get("state")
    per_class = ", ".join(f"{_cell(c)} {_pct(v)}" for c, v in case.get("per_class", {}).items())
    online = r.get("online")
    delay = (online or {}).get("online_delay_median_s")
    on = (
        f"{_pct(online.get('online_detection_rate'))} %, {'-' if delay is None else f'{delay:.2f}'} s, "
        f"{_pct(online.get('online_false_alarm_rate'))} %"
        if online
        else "-"
    )
    p = r.get("parameters") or {}
    t = r.get("time_s") or {}
    data = (
        _said(_set(r)) + f", draws {', '.join(map(str, r['data'].get('draws', [])))}, {r.get('splits') or '-'} splits"
    )
    method = _cell(r["method"]) + (f" ({_cell(r.get('study'))})" if twice else "")
    return (
        f"| {method} | {_pct(case['f1_weighted'])} ± {_pct(case.get('std'))} | "
        f"{_pct(case.get('between_draws_std'))} | {_development(development.get(_beside(r)))} | "
        f"{_pct(state['f1_weighted']) + ' ± ' + _pct(state.get('std')) if state else '-'} | {per_class} | "
        f"{on} | {_trained(p.get('trained', '-'))} / {p.get('fixed', '-')} | {t.get('train_s', '-')} / "
        f"{t.get('test_s', '-')} | {data} | {str(r.get('commit') or '-')[:8]} |"
    )


def _trained(count: Any) -> str:
    """A row's trained parameters; 0 is what rows measured before fw counted fitted classifiers hold, or a row whose
    classifier does not count its own (every method here learns something): not a count."""
    return "not counted" if count == 0 else str(count)


def _development(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    case, draws = row["case"], ", ".join(map(str, row["data"].get("draws", [])))
    return f"{_pct(case['f1_weighted'])} ± {_pct(case.get('std'))} (draws {draws}; commit {str(row.get('commit') or '-')[:8]})"


def _cell(value: Any) -> str:
    """Text that keeps a markdown table's cell: no column bar, no line break."""
    return str(value).replace("|", "\\|").replace("\n", " ").replace("\r", " ")


def _beside(row: dict[str, Any]) -> str:
    """What pairs a test row with its development figure: the method, its study, the level and the set."""
    return json.dumps([row.get("method"), row.get("study"), row.get("level"), _set(row)], sort_keys=True)


def _said(data: dict[str, Any]) -> str:
    """A set's settings as a cell says them."""
    return ", ".join(f"{_cell(k)} {_cell(v)}" for k, v in data.items())


def _set(row: dict[str, Any]) -> dict[str, Any]:
    """The set a row's draws are of: its data, the draws apart."""
    return {k: v for k, v in (row.get("data") or {}).items() if k != "draws"}


def _slot(row: dict[str, Any]) -> str:
    """What one row of the leaderboard holds: a test row per method, study, level and data (draws included); a
    development figure per method, study, level and set."""
    if row.get("draws_kind") == "development":
        return "development " + _beside(row)
    return json.dumps([row.get(k) for k in METHOD_KEYS], sort_keys=True)


def board_path(given: str | None) -> Path:
    """The leaderboard's JSON file: the shipped one, or one that ``--leaderboard`` names (a .json file: its page is
    written beside it, as .md)."""
    if given is None:
        return LEADERBOARD
    path = Path(given)
    if not given.strip() or path.suffix.lower() != ".json":
        raise FwError(
            f"--leaderboard {given!r}: name the leaderboard's JSON file, ending in .json (its page is written "
            "beside it with .md)"
        )
    return path


def write_page(json_path: Path, bench: Benchmark) -> Path:
    page = json_path.with_suffix(".md")
    source = "docs/results/leaderboard.json" if json_path.resolve() == LEADERBOARD else str(json_path)
    text = render(read_rows(json_path, list(bench.levels)), bench, source)
    _write_whole(page, text)
    return page
