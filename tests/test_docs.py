"""The documentation cannot drift from the code: its plugin examples keep the contract, its commands parse with
fw's own parser, its imports resolve, the studies it names exist, and the generated reference covers every
command, study field and component."""

from __future__ import annotations

import copy
import importlib
import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from fw.framework import registry as registry_module
from fw.framework.cli import parser
from fw.framework.registry import Registry, _ScopedRegistry, load_registry
from fw.framework.testing import check_component

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
EXAMPLES = sorted((DOCS / "examples").glob("*.py"))
PAGES = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
FENCE = re.compile(r"^([ \t]*)```(\w*)[^\n]*\n(.*?)^\1```[ \t]*$", re.M | re.S)


def _module(path: Path):
    spec = importlib.util.spec_from_file_location(f"fw_docs_example_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _registered(path: Path) -> Registry:
    registry = Registry()
    _module(path).fw_register(registry=_ScopedRegistry(registry, f"docs/examples/{path.name}"))
    return registry


def test_there_is_an_example_of_every_kind_the_how_to_guides_teach():
    kinds = {c.kind for path in EXAMPLES for c in _registered(path)}
    assert {"encoder", "head", "fusion", "source", "detector"} <= kinds


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_each_example_component_passes_the_conformance_suite(path):
    registry = _registered(path)
    for component in registry:
        checks = check_component(registry, component.kind, component.name)
        failed = [c.line() for c in checks if c.ok is False]
        assert not failed, "\n".join(failed)
        assert any(c.ok for c in checks), f"no check ran for {component.kind} {component.name}"


def test_each_example_is_included_by_a_how_to_page():
    included = {m for page in DOCS.glob("how-to/*.md") for m in re.findall(r'--8<-- "([^"]+)"', page.read_text())}
    assert {p.name for p in EXAMPLES} <= included


def _blocks(text: str) -> list[tuple[str, str]]:
    return [(lang, body) for _, lang, body in FENCE.findall(text)]


def _fw_commands(text: str) -> list[str]:
    """Every `fw ...` command line of the page's shell blocks (and `$ fw ...` of its plain blocks)."""
    commands = []
    for lang, body in _blocks(text):
        if lang not in ("bash", "sh", "console", ""):
            continue
        body = re.sub(r"\\\n\s*", " ", body)  # continued lines
        for line in body.splitlines():
            line = line.strip()
            if lang in ("", "console"):
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)  # '#' starts a comment
            lexer.whitespace_split = True
            words: list[str] = []
            for word in [*lexer, "&&"]:
                if word in ("&&", "||", "|", ";", ">", ">>", "2>&1"):
                    if words and re.fullmatch(r"(\S*/)?fw", words[0]):
                        commands.append(shlex.join(["fw", *words[1:]]))
                    words = [] if word != ">" else ["(redirect)"]
                else:
                    words.append(word)
    return commands


def _extended_registry() -> Registry:
    """The installed components and the examples' (the guides show `fw monitor --source my-gripper-csv`)."""
    extended = Registry(components=copy.copy(load_registry().components))
    for path in EXAMPLES:
        _module(path).fw_register(registry=_ScopedRegistry(extended, f"docs/examples/{path.name}"))
    return extended


DOC_COMMANDS = sorted(
    {(page.relative_to(ROOT).as_posix(), c) for page in PAGES for c in _fw_commands(page.read_text())}
)


def test_the_docs_show_commands():
    assert len(DOC_COMMANDS) > 50


@pytest.mark.parametrize("page,command", DOC_COMMANDS)
def test_every_command_in_the_docs_parses_with_fws_own_parser(page, command, monkeypatch, capsys):
    monkeypatch.setattr(registry_module, "_REGISTRY", _extended_registry())
    argv = shlex.split(command)[1:]
    try:
        parser(argv).parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 0, f"{page}: `{command}` does not parse: {capsys.readouterr().err.strip()}"


def test_every_fw_import_in_the_docs_resolves():
    bad = []
    for page in PAGES:
        for lang, body in _blocks(page.read_text()):
            for module, names in re.findall(r"^\s*from\s+(fw(?:\.\w+)*)\s+import\s+([\w, ]+)", body, re.M):
                imported = importlib.import_module(module)
                bad += [
                    f"{page.name}: from {module} import {n}"
                    for n in map(str.strip, names.split(","))
                    if n and not hasattr(imported, n) and importlib.util.find_spec(f"{module}.{n}") is None
                ]
            for module in re.findall(r"^\s*import\s+(fw(?:\.\w+)*)", body, re.M):
                importlib.import_module(module)
    assert not bad, "\n".join(bad)


def test_every_study_the_docs_name_exists():
    named = {m for page in PAGES for m in re.findall(r"\bstudies/([\w.-]+\.yaml)", page.read_text())}
    assert named and not sorted(n for n in named if not (ROOT / "studies" / n).is_file())


def test_every_example_file_the_docs_name_exists():
    named = {m for page in PAGES for m in re.findall(r"\bdocs/examples/([\w.-]+)", page.read_text())}
    assert not sorted(n for n in named if not (DOCS / "examples" / n).is_file())


def _generated() -> dict[str, str]:
    return _module(DOCS / "gen_reference.py").pages()


def test_the_generated_reference_covers_every_command_study_field_and_component():
    pages = _generated()
    cli, study, plugins = pages["reference/cli.md"], pages["reference/study.md"], pages["reference/plugins.md"]
    top = parser(["data"])
    commands = [a for a in top._actions if a.__class__.__name__ == "_SubParsersAction"][0].choices
    for name, sub in commands.items():
        assert f"`fw {name}`" in cli, name
        for action in sub._actions:
            for flag in action.option_strings if action.dest != "help" else []:
                assert f"`{flag}" in cli or f", {flag}" in cli, f"fw {name} {flag}"
    from fw.framework.study import Study

    for field in Study.model_fields:
        assert f"| `{field}` |" in study, field
    assert "| `early_stopping` |" in study and "| `patience` |" in study  # nested models too
    for component in load_registry():
        assert f"### {component.name} {{ #{component.kind}-{component.name} }}" in plugins, component.name


def test_every_relative_link_of_the_readme_exists():
    links = re.findall(r"\]\(((?!https?://|#)[^)#]+)", (ROOT / "README.md").read_text())
    assert links and not sorted(link for link in links if not (ROOT / link).exists())


def test_every_study_field_and_component_option_has_a_description():
    """The generated reference gives each field's description: a new field without one is caught here."""
    import typing

    from pydantic import BaseModel

    from fw.framework.study import Study

    def models(annotation):
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [annotation]
        return [m for arg in typing.get_args(annotation) for m in models(arg)]

    bare, seen, queue = [], set(), [Study]
    while queue:
        model = queue.pop()
        if model in seen:
            continue
        seen.add(model)
        bare += [f"{model.__name__}.{n}" for n, info in model.model_fields.items() if not info.description]
        queue += [m for info in model.model_fields.values() for m in models(info.annotation)]
    bare += [
        f"{c.kind} {c.name}: {n}"
        for c in load_registry()
        for n, info in c.config.model_fields.items()
        if not info.description
    ]
    assert not bare, "fields without a description (Field(..., description=...)):\n" + "\n".join(bare)


def test_the_python_blocks_call_fw_functions_that_exist_with_arguments_they_take():
    import ast
    import inspect

    import fw

    calls = 0
    for page in PAGES:
        for lang, body in _blocks(page.read_text()):
            if lang != "python":
                continue
            for node in ast.walk(ast.parse(body)):
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, ast.Name)
                    and node.func.value.id == "fw"
                ):
                    function = getattr(fw, node.func.attr, None)
                    assert callable(function), f"{page.name}: fw.{node.func.attr} does not exist"
                    inspect.signature(function).bind(*node.args, **{k.arg: None for k in node.keywords if k.arg})
                    calls += 1
    assert calls >= 5


def test_the_own_data_tutorials_study_validates_on_an_imported_set(tmp_path, monkeypatch):
    import yaml

    import fw
    from fw.framework.examples import write_example_dataset

    text = (DOCS / "tutorials" / "own-data.md").read_text()
    study = next(body for lang, body in _blocks(text) if lang == "yaml" and "my-robot" in body)
    write_example_dataset(tmp_path / "my-data")
    (tmp_path / "my_study.yaml").write_text(study)
    monkeypatch.chdir(tmp_path)
    resolved = fw.validate("my_study.yaml", set=["protocol.folds=2"])
    assert resolved["data"]["source"] == "episodes" and set(resolved["streams"]) >= {"vision", "audio", "gripper"}
    assert yaml.safe_load(study)["name"] == resolved["name"]


@pytest.mark.slow
def test_the_first_hours_own_set_runs_at_a_tiny_size(tmp_path, monkeypatch):
    """The first hour's "simulate a set of your own" block, executed: 6 episodes of 3 classes at 32 px instead of 28, and
    `fw run` checked by `fw validate` (the training is what the smoke tests run)."""
    from fw.framework.cli import main

    text = (DOCS / "tutorials" / "first-hour.md").read_text()
    block = next(body for lang, body in _blocks(text) if lang == "bash" and "fw data simulate --out sim28" in body)
    tiny = {
        "--episodes 28": "--episodes 6 --classes safe LOC DIS",
        "--image-size 64": "--image-size 32",
        "--workers 2": "--workers 1",
        "protocol.folds=4": "protocol.folds=2",
    }
    for big, small in tiny.items():
        block = block.replace(big, small)
    commands = _fw_commands("```bash\n" + block + "```\n")
    assert [c.split()[1] for c in commands] == ["data", "data", "data", "run"]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FW_STUDY_PATH", str(ROOT / "studies"))
    for command in commands:
        argv = shlex.split(command)[1:]
        if argv[0] == "run":
            argv = ["validate", str(ROOT / argv[1]), *argv[2:]]
        assert main(argv) == 0, command
    assert (tmp_path / "ep00003.png").is_file()


def test_every_rows_text_in_the_docs_picks_a_row_of_its_study():
    from fw.framework.comparison import picked_rows
    from fw.framework.errors import FwError
    from fw.framework.studyfile import load_study

    missed = []
    for page, command in DOC_COMMANDS:
        argv = shlex.split(command)[1:]
        if argv[0] != "run" or "--rows" not in argv:
            continue
        args = parser(argv).parse_args(argv)
        if not (ROOT / args.study).is_file():  # a study the page writes itself (its own test validates it)
            continue
        labels = list(load_study(ROOT / args.study).variants or {})
        try:
            picked_rows(args.rows, labels)
        except FwError as e:
            missed.append(f"{page}: {args.study}: {e}")
    assert not missed, "\n".join(missed)


def test_the_comparison_how_tos_study_validates(tmp_path, monkeypatch):
    import fw

    text = (DOCS / "how-to" / "compare.md").read_text()
    study = next(body for lang, body in _blocks(text) if lang == "yaml" and "variants:" in body)
    (tmp_path / "my_methods.yaml").write_text(study)
    monkeypatch.chdir(tmp_path)
    assert set(fw.validate("my_methods.yaml")["variants"]) == {
        "LSTM",
        "GRU",
        "logistic regression on pooled statistics",
    }


def test_framework_imports_go_one_way_and_a_cycle_would_be_caught(tmp_path):
    gen = _module(DOCS / "gen_reference.py")
    graph = gen.framework_imports()
    assert {"runner", "pipeline", "contract", "api"} <= set(graph) and "errors" in graph["runner"]
    assert gen.import_cycles(graph) == [], "framework/ has an import cycle: see docs/reference/modules.md"
    (tmp_path / "a.py").write_text("from .b import x\n")
    (tmp_path / "b.py").write_text("def f():\n    from fw.framework.a import y\n")
    (tmp_path / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import z\n")
    small = gen.framework_imports(tmp_path)
    assert small == {"a": {"b"}, "b": {"a"}, "c": set()}  # a function's import counts, an annotation's does not
    assert gen.import_cycles(small) == [["a", "b"]]
    page = _generated()["reference/modules.md"]
    assert "## Layer 0" in page and "| `runner` |" in page and "Import cycles" not in page


def test_the_readmes_plugin_block_registers_two_heads_that_pass_the_conformance_suite(tmp_path):
    blocks = [body for lang, body in _blocks((ROOT / "README.md").read_text()) if lang == "python"]
    (plugin,) = [b for b in blocks if "def fw_register" in b]
    (tmp_path / "readme_components.py").write_text(plugin)
    registry = _registered(tmp_path / "readme_components.py")
    assert {(c.kind, c.name, c.tags["trainer"]) for c in registry} == {
        ("head", "my-centroid", "fit"),
        ("head", "my-mean-linear", "lightning"),
    }
    for component in registry:
        checks = check_component(registry, component.kind, component.name)
        failed = [c.line() for c in checks if c.ok is False]
        assert not failed, "\n".join(failed)
        assert sum(bool(c.ok) for c in checks) >= 3, [c.line() for c in checks]
