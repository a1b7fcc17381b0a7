"""Study files: safe YAML loading, ``extends:``, ``--set`` overrides, variants, and pydantic's errors as lines
that name the file, the field path and the allowed values.

Paths: in ``data.params``, a string that starts with ``./``, ``../`` or ``~`` is a path
relative to the file that writes it (or to the working folder for ``--set``), so a study
may extend a base from another folder. Other relative paths are relative to the study run.
"""

from __future__ import annotations

import copy
import math
import os
import re
import types
import typing
from pathlib import Path
from typing import Any, Iterator, Literal

import yaml
from pydantic import BaseModel, ValidationError

from .errors import StudyError, cut, shown
from .studypaths import _drop_path, _removed, _segments, set_path
from .study import Study

MAX_STUDY_BYTES = 1 << 20  # a study file is a page of settings, not data
MAX_NODES = 20_000  # values a study may hold once every alias is expanded
MAX_DEPTH = 40  # mappings and lists inside each other


class _YamlLimit(yaml.YAMLError):
    """A YAML document beyond fw's bounds (alias bomb, recursive alias, deep nesting, duplicate key)."""

    def __init__(self, problem: str, mark: Any = None):
        self.problem, self.problem_mark = problem, mark
        super().__init__(problem)


class BoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses what would hang or silently mislead: aliases whose expansion grows
    past :data:`MAX_NODES` values (an "alias bomb"), an alias inside the very node it names, nesting deeper
    than :data:`MAX_DEPTH`, and a key written twice in one mapping (YAML would keep the last silently)."""

    def __init__(self, stream: Any):
        super().__init__(stream)
        self._sizes: dict[str, int] = {}  # anchor -> values in its node, aliases expanded
        self._open: set[str] = set()  # anchors whose node is being composed: an alias to one is recursive
        self._depth = 0
        self._total = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            if event.anchor in self._open:
                raise _YamlLimit(
                    f"the alias *{event.anchor[:40]} is inside the node it names (a recursive alias)", event.start_mark
                )
            self._grow(self._sizes.get(event.anchor, 1), event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise _YamlLimit(f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
        anchor, start = event.anchor, self._total
        self._grow(1, event.start_mark)
        if anchor is not None:
            self._open.add(anchor)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
            self._open.discard(anchor)
        if anchor is not None:
            self._sizes[anchor] = self._total - start
        return node

    def _grow(self, n: int, mark: Any) -> None:
        self._total += n
        if self._total > MAX_NODES:
            raise _YamlLimit(
                f"expands to more than {MAX_NODES} values (aliases that repeat aliases, an "
                '"alias bomb"?); write the values out or use fewer aliases',
                mark,
            )

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    if key in seen:
                        raise _YamlLimit(
                            f"the key {shown(key, 60)} is written twice in one mapping (first at line "
                            f"{seen[key].line + 1}); keep one",
                            key_node.start_mark,
                        )
                    seen[key] = key_node.start_mark
                except TypeError:
                    pass  # an unhashable key: SafeLoader itself says so
        return super().construct_mapping(node, deep)


def parse_yaml(text: str) -> Any:
    """YAML text as Python values, within fw's bounds (see :class:`BoundedLoader`)."""
    loader = BoundedLoader(text)
    try:
        return loader.get_single_data()
    except RecursionError:
        raise _YamlLimit(f"nested too deeply (more than {MAX_DEPTH} levels)") from None
    finally:
        loader.dispose()


def yaml_problem(exc: yaml.YAMLError) -> str:
    """What is wrong with a YAML text, in one line: 'is not valid YAML at line L, column C: problem'."""
    mark = getattr(exc, "problem_mark", None)
    at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    problem = str(getattr(exc, "problem", None) or exc)
    return f"is not valid YAML{at}: {problem[:200]}"


def _read_yaml(path: Path, where: str) -> dict[str, Any]:
    if not path.is_file():
        what = (
            "is a folder, not a study file"
            if path.is_dir()
            else "is not a regular file (a device or a pipe)"
            if path.exists()
            else "does not exist"
        )
        raise StudyError(where or None, "", f"study file {shown(str(path))} {what}")
    size = path.stat().st_size
    if size > MAX_STUDY_BYTES:
        raise StudyError(path, "", f"is {size} bytes; a study file holds at most {MAX_STUDY_BYTES} (is it a study?)")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise StudyError(path, "", f"is not UTF-8 text (byte {exc.start}, line {line}); save it as UTF-8") from None
    try:
        raw = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise StudyError(path, "", yaml_problem(exc)) from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise StudyError(
            path, "", "a study file must be a mapping of fields (name, data, streams, ...)", type(raw).__name__
        )
    return raw


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Mappings merge key by key; anything else (lists included) is replaced. ``null`` deletes."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if value is None and key in out:
            del out[key]
        elif isinstance(value, dict) and isinstance(out.get(key), dict) and not _is_component(value, out[key]):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _is_component(new: dict[str, Any], old: dict[str, Any]) -> bool:
    """A mapping naming another component replaces rather than merges: a one-key ``{name: params}``
    with another name, or a ``data`` block with another ``source`` (its params belong to the old one)."""
    if "source" in new and new["source"] != old.get("source"):
        return True
    return (
        len(new) == 1
        and len(old) == 1
        and next(iter(new)) != next(iter(old))
        and all(isinstance(v, (dict, type(None))) for v in (*new.values(), *old.values()))
    )


def _anchor(value: Any, base: Path) -> Any:
    if isinstance(value, str) and value.startswith(("./", "../", "~")):
        return str((base / Path(value).expanduser()).resolve())
    if isinstance(value, list):
        return [_anchor(v, base) for v in value]
    return value


def _anchor_written_at(value: Any, below_data: list[str | int], base: Path) -> Any:
    """``value`` written at ``data.<below_data>`` (``data``, ``data.params`` or ``data.params.KEY``) with the relative
    paths of the ``data.params`` it holds anchored at ``base``."""
    if not below_data:
        params = value.get("params") if isinstance(value, dict) else None
        return (
            {**value, "params": {k: _anchor(v, base) for k, v in params.items()}} if isinstance(params, dict) else value
        )
    if below_data[0] != "params":
        return value
    if len(below_data) == 1:
        return {k: _anchor(v, base) for k, v in value.items()} if isinstance(value, dict) else value
    return _anchor(value, base)


def _anchor_paths(raw: dict[str, Any], base: Path) -> None:
    """Make the relative paths in ``data.params`` absolute, relative to ``base`` (see the module doc)."""
    data = raw.get("data")
    params = data.get("params") if isinstance(data, dict) else None
    if isinstance(params, dict):
        for key, value in params.items():
            params[key] = _anchor(value, base)


def load_raw(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The study mapping with every ``extends:`` applied (base first, this file's fields over it)."""
    path = Path(path).resolve()
    if path in _chain:
        raise StudyError(path, "extends", "extends itself through " + " -> ".join(p.name for p in (*_chain, path)))
    raw = _read_yaml(path, str(_chain[-1]) if _chain else "")
    _anchor_paths(raw, path.parent)
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    if not isinstance(parent, str):
        raise StudyError(path, "extends", "must be the path of one other study file", parent)
    base = load_raw(find_base(parent, path), (*_chain, path))
    return deep_merge(base, raw)


def study_search_path(here: Path) -> list[Path]:
    """Where ``extends:`` looks: beside the file, then FW_STUDY_PATH, then fw's own studies/ folder."""
    extra = [Path(p) for p in os.environ.get("FW_STUDY_PATH", "").split(os.pathsep) if p]
    return [here.parent, *extra, Path(__file__).resolve().parents[1] / "studies"]


def find_base(name: str, here: Path) -> Path:
    candidate = Path(name).expanduser()
    if candidate.is_absolute():
        return candidate
    folders = study_search_path(here)
    for folder in folders:
        if (folder / candidate).is_file():
            return folder / candidate
    raise StudyError(here, "extends", f"no study file '{name}' in " + ", ".join(str(f) for f in folders))


def apply_override(raw: dict[str, Any], assignment: str) -> None:
    """Apply ``a.b.c=value`` (value parsed as YAML) in place; lists are indexed by number."""
    if "=" not in assignment:
        raise StudyError(None, assignment, "an override is written path=value, e.g. train.lr=3e-4")
    dotted, text = assignment.split("=", 1)
    dotted = dotted.strip()
    try:
        value = parse_yaml(text)
    except _YamlLimit as exc:
        raise StudyError(None, dotted, f"the value is not accepted: {exc.problem}") from None
    except yaml.YAMLError:
        value = text
    if value is None and dotted and text.strip() not in ("null", "Null", "NULL", "~"):
        # nothing, or only a YAML comment ('#'): read as null, which removes the field; say so rather than do it
        raise StudyError(
            None,
            dotted,
            "no value"
            + (
                f" (YAML reads '#' as the start of a comment: quote it, {dotted}='{text.strip()}')"
                if "#" in text
                else ""
            )
            + f"; give one, or {dotted}=null to remove the field (its default then applies)",
        )
    segments = _segments(dotted)
    if segments[:1] == ["data"]:  # relative paths of data.params given on the command line: the working folder's
        value = _anchor_written_at(value, segments[1:], Path.cwd())
    set_path(raw, dotted, value)
    if value is None:  # `path=null` removes the field, as `null` does in `extends` and in a variant (e.g. a stream)
        _drop_path(raw, segments)


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if part == "[key]":  # pydantic's mark of a mapping's key (the key itself is the part before it)
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def first_problem(exc: ValidationError) -> str:
    """The first pydantic error as one line: ``field.path: message`` (for a flag or parameter, not a study file)."""
    where, msg, _, _ = validation_problems(exc)[0]
    return f"{where}: {msg}" if where else msg


def validation_problems(exc: ValidationError) -> list[tuple[str, str, Any, str | None]]:
    """(field path, message, bad value, allowed) of every pydantic error."""
    rows = []
    for err in exc.errors(include_url=False):
        loc = tuple(p for p in err["loc"] if p not in ("function-after[_complete()]",))
        allowed = None
        ctx = err.get("ctx") or {}
        if "expected" in ctx:
            allowed = str(ctx["expected"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        if err["type"] == "missing":
            msg = "field required"
        value = err.get("input") if err["type"] not in ("missing",) else None
        if isinstance(value, dict) and err["type"] != "extra_forbidden":
            value = None
        rows.append((_loc(loc), msg.removeprefix("Value error, "), value, allowed))
    return rows


def _model_at(model: type[BaseModel], path: str) -> type[BaseModel]:
    """The model that holds the last field of ``path`` (``streams.wrench.kye`` -> the model of a stream's entry):
    an unknown field is reported with the fields allowed where it was written."""
    parts = [p for p in re.split(r"[.\[\]]+", path) if p][:-1]
    current, i = model, 0
    while i < len(parts):
        field = current.model_fields.get(parts[i])
        if field is None:
            break
        ann = field.annotation
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            current, i = ann, i + 1
        elif (
            typing.get_origin(ann) in (dict, list)
            and args
            and isinstance(args[-1], type)
            and issubclass(args[-1], BaseModel)
        ):
            current, i = args[-1], i + 2  # the key or index of the entry
        elif len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], BaseModel):  # Model | None
            current, i = args[0], i + 1
        else:
            break
    return current


def study_error(
    file: Path | str | None, exc: ValidationError, prefix: str = "", model: type[BaseModel] | None = None
) -> StudyError:
    problems = validation_problems(exc)
    lines = []
    for path, msg, value, allowed in problems:
        full = ".".join(p for p in (prefix, path) if p).replace(".[", "[")
        if allowed is None and msg == "unknown field" and model is not None:
            allowed = ", ".join(_model_at(model, path).model_fields)
        if allowed and allowed in msg:  # pydantic's "Input should be 'a' or 'b'" already says it
            allowed = None
        lines.append(StudyError(file, full, msg, value, allowed))
    return _several(file, lines)


def _several(file: Path | str | None, parts: list[StudyError]) -> StudyError:
    """One error of several problems, a line each."""
    err = StudyError(file, "", "")
    err.args = ("\n".join(map(str, parts)),)
    err.parts = parts
    return err


def _override_at(path: str, overrides: tuple[str, ...] | list[str]) -> str | None:
    """The last ``--set`` that wrote ``path``, a field above it or a field below it (``*`` matching any key)."""
    here = _segments(path)
    if not here:
        return None
    for assignment in reversed(overrides):
        written = _segments(_target(assignment))
        if written and all(w == "*" or w == h for w, h in zip(written, here)):
            return assignment
    return None


def attributed(exc: StudyError, overrides: tuple[str, ...] | list[str]) -> StudyError:
    """``exc`` with each problem at a path a ``--set`` wrote said to be that ``--set``'s (the file never said it)."""
    if not overrides:
        return exc
    parts, moved = [], False
    for part in exc.parts:
        assignment = _override_at(part.path, overrides)
        if assignment is None or part.path.startswith("--set "):
            parts.append(part)
            continue
        moved = True
        same = _segments(part.path) == _segments(_target(assignment))
        parts.append(
            StudyError(
                part.file,
                f"--set {cut(assignment, 80)}" + ("" if same else f": {part.path}"),
                part.problem,
                part.value,
                part.allowed,
            )
        )
    if not moved:
        return exc
    return parts[0] if len(parts) == 1 else _several(exc.file, parts)


def load_study(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Study:
    """Read, extend, override and validate a study file (components are checked by compose)."""
    path = Path(path)
    raw = load_raw(path)
    for assignment in overrides:
        try:
            apply_override(raw, assignment)
        except StudyError as exc:
            raise StudyError(path, f"--set {assignment}", exc.problem) from None
    try:
        study = study_from_dict(raw, path)
    except StudyError as exc:
        raise attributed(exc, overrides) from None
    study._overrides = tuple(overrides)
    return study


def study_from_dict(raw: dict[str, Any], file: str | Path | None = None, prefix: str = "") -> Study:
    input_problems(raw, Study, file, prefix)
    try:
        study = Study.model_validate(raw)
    except ValidationError as exc:
        raise study_error(file, exc, prefix=prefix, model=Study) from None
    study._file = Path(file).resolve() if file else None
    tracking_problems(study, prefix)
    return study


# ---- what pydantic lets through but a study must not say -----------------------------------


def _walk(value: Any, path: str, depth: int = 0) -> Iterator[tuple[str, Any]]:
    yield path, value
    if depth > MAX_DEPTH:
        return
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _walk(v, f"{path}.{k}" if path else str(k), depth + 1)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _walk(v, f"{path}[{i}]", depth + 1)


def _wants(annotation: Any, kind: type) -> bool:
    """Whether a field's type takes ``kind`` (int, float) but not bool."""
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is Literal:
        return False
    if args and typing.get_origin(annotation) in (typing.Union, types.UnionType, typing.Annotated):
        return bool not in args and any(_wants(a, kind) for a in args)
    return annotation is kind or (kind is float and annotation is int)


def _models(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """('one'|'dict'|'list', model) when a field holds pydantic models."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "one", annotation
    if origin in (typing.Union, types.UnionType):
        for a in args:
            found = _models(a)
            if found:
                return found
    if origin is dict and len(args) == 2 and isinstance(args[1], type) and issubclass(args[1], BaseModel):
        return "dict", args[1]
    if origin is list and args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
        return "list", args[0]
    return None


def bool_problems(model: type[BaseModel], data: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Booleans given where a number is meant (YAML reads ``yes``/``no``/``on``/``off`` as booleans, and
    pydantic would take them as 1 and 0): ``seeds: yes`` must not run one seed."""
    if not isinstance(data, dict):
        return []
    out = []
    for name, info in model.model_fields.items():
        if name not in data:
            continue
        value, where = data[name], f"{prefix}.{name}" if prefix else name
        if isinstance(value, bool) and (_wants(info.annotation, int) or _wants(info.annotation, float)):
            out.append(
                (
                    where,
                    f"a number is meant here, not the boolean {str(value).lower()} (YAML reads yes/no/"
                    "on/off as booleans)",
                )
            )
        found = _models(info.annotation)
        if found:
            how, sub = found
            if how == "one":
                out += bool_problems(sub, value, where)
            elif how == "dict" and isinstance(value, dict):
                for k, v in value.items():
                    out += bool_problems(sub, v, f"{where}.{k}")
            elif how == "list" and isinstance(value, list):
                for i, v in enumerate(value):
                    out += bool_problems(sub, v, f"{where}[{i}]")
    return out


def non_finite_problems(raw: Any, prefix: str = "") -> list[tuple[str, str]]:
    """NaN and infinities anywhere in a study: no setting of fw means "infinitely much"."""
    return [
        (path, f"must be a finite number (got {value})")
        for path, value in _walk(raw, prefix)
        if isinstance(value, float) and not math.isfinite(value)
    ]


def _unencodable(text: Any) -> bool:
    if not isinstance(text, str):
        return False
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def text_problems(raw: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Text that is no Unicode (lone surrogates such as YAML's "\\ud800"): nothing downstream can store it."""
    out = []
    for path, value in _walk(raw, prefix):
        keys = list(value) if isinstance(value, dict) else []
        if _unencodable(value) or any(_unencodable(k) for k in keys):
            out.append(
                (
                    path.encode("utf-8", "replace").decode(),
                    "holds text that is not valid Unicode (a lone surrogate escape such as \\ud800)",
                )
            )
    return out


def input_problems(raw: dict[str, Any], model: type[BaseModel], file: str | Path | None, prefix: str = "") -> None:
    """Refuse non-finite numbers, booleans-for-numbers and non-Unicode text in ``raw`` (a study or a component's
    parameters)."""
    problems = text_problems(raw, prefix) or (non_finite_problems(raw, prefix) + bool_problems(model, raw, prefix))
    if problems:
        err = _several(file, [StudyError(file, path, why) for path, why in problems[:10]])
        if len(problems) > 10:
            err.args = (f"{err}\n... and {len(problems) - 10} more",)
        raise err


# MLflow's rules for parameter names and values (mirrored here: a study breaking them is refused before any work)
MLFLOW_KEY = re.compile(r"[/\w.\- :]*")
MLFLOW_KEY_LENGTH, MLFLOW_VALUE_LENGTH, MLFLOW_TAG_LENGTH = 250, 6000, 5000


def mlflow_key(path: str) -> str:
    """A flattened study path as the MLflow parameter it becomes (no brackets: ``encoders[2]`` -> ``encoders.2``)."""
    return path.replace("[", ".").replace("]", "")


def tracking_problems(study: "Study", prefix: str = "") -> None:
    """Parameter names and values MLflow would refuse, found now instead of after the first split."""
    import posixpath

    file = study.file
    doc = study.to_dict()
    doc.pop("variants", None)  # each row is checked as a study of its own; the rows are no parameters
    for key, value in flatten(doc).items():
        name = mlflow_key(key)
        where = f"{prefix}.{key}" if prefix else key
        if len(name) > MLFLOW_KEY_LENGTH:
            raise StudyError(
                file,
                cut(where, 80),
                f"the path is {len(name)} characters; MLflow takes parameter "
                f"names of at most {MLFLOW_KEY_LENGTH}: use shorter names",
            )
        if not MLFLOW_KEY.fullmatch(name) or posixpath.normpath(name) != name:
            raise StudyError(
                file,
                cut(where, 80),
                "MLflow takes parameter names of letters, digits, _ - . / : "
                "and spaces only (and no '..' or '//'): rename this key",
            )
        text = str(value)
        if len(text) > MLFLOW_VALUE_LENGTH:
            raise StudyError(
                file,
                cut(where, 80),
                f"the value is {len(text)} characters; MLflow keeps at most "
                f"{MLFLOW_VALUE_LENGTH}: put long data in a file and name it",
            )
    for label in study.variants or {}:
        if len(str(label)) > 200:
            raise StudyError(
                file, "variants", f"a row label is {len(str(label))} characters; at most 200", shown(label, 60)
            )


def _drop_nones(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_nones(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_nones(v) for v in value]
    return value


def _target(assignment: str) -> str:
    """The field path a ``--set PATH=VALUE`` assigns."""
    return assignment.split("=", 1)[0].strip()


def _in_search(target: str) -> bool:
    """Whether a field path lies in the ``search`` block (the base's: no row has one)."""
    return re.split(r"[.\[]", target, maxsplit=1)[0] == "search"


def variant_studies(study: Study) -> list[tuple[str, Study]]:
    """Every row of a study's ``variants`` as a study of its own (named ``<study>/<label>``)."""
    base = study.to_dict()
    base.pop("variants", None)
    base.pop("search", None)
    out = []
    for label, overrides in (study.variants or {}).items():
        raw = copy.deepcopy(base)
        slug = re.sub(r"[^A-Za-z0-9_.\-]+", "-", label).strip("-") or "row"
        raw["name"] = f"{study.name}.{slug}"
        for dotted, value in (overrides or {}).items():
            try:
                set_path(raw, dotted, copy.deepcopy(value))
            except StudyError as exc:
                raise StudyError(study.file, f"variants.{label}.{dotted}", exc.problem) from None
        for assignment in study._overrides:  # the command line has the last word in every row...
            target = _target(assignment)
            if _removed(raw, target):
                continue  # ...except in the parts a row removes (e.g. a stream it switches off)
            if _in_search(target):
                continue  # ...and the search block, which is the base's (a row has none)
            try:
                apply_override(raw, assignment)
            except StudyError as exc:
                raise StudyError(study.file, f"variants.{label}: --set {assignment}", exc.problem) from None
        raw = _drop_nones(raw)  # `path: null` in a variant removes that field (e.g. a stream)
        variant = study_from_dict(raw, study.file, prefix=f"variants.{label}")
        if variant.protocol != study.protocol:
            raise StudyError(
                study.file,
                f"variants.{label}.protocol",
                "a row cannot change the protocol: every row "
                "runs on the same splits, which the paired test pairs; give that protocol a study of its own",
            )
        out.append((label, variant))
    return out


def override_notes(study: Study, rows: list[str] | None = None) -> list[str]:
    """One line per ``--set`` that replaces, in some rows, a setting those rows make themselves (the command line
    has the last word in every row, so the rows no longer differ there as their labels say); with ``rows`` (the
    labels ``--rows`` picked), only in those rows."""
    out = []
    for assignment in study._overrides:
        target = _target(assignment)
        if _in_search(target):
            continue  # never applied to a row (variant_studies)
        hit = [
            label
            for label, overrides in (study.variants or {}).items()
            if (rows is None or label in rows) and any(_override_at(k, [assignment]) for k in overrides or {})
        ]
        if hit:
            shown_rows = ", ".join(f"'{cut(label, 50)}'" for label in hit[:3]) + (" ..." if len(hit) > 3 else "")
            out.append(
                f"--set {cut(target, 60)} replaces what {len(hit)} row(s) set there themselves ({shown_rows}): "
                "those rows now run with the command line's value; to compare rows that differ there, leave "
                "that --set out"
            )
    return out


def flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'a': {'b': 1}, 'l': [x, y]}`` -> ``{'a.b': 1, 'l.0': x, 'l.1': y}``."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, name + "."))
        elif isinstance(value, list) and value and any(isinstance(v, (dict, list)) for v in value):
            out.update(flatten({str(i): v for i, v in enumerate(value)}, name + "."))
        else:
            out[name] = value
    return out
