"""mkdocs hooks: the reference pages generated from the code (docs/gen_reference.py) join every build, and
mkdocstrings reads fw's sources in the layout they are imported as."""

from __future__ import annotations

import importlib.util
import shutil
import tempfile
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
_trees: list[Path] = []


def _generator():
    spec = importlib.util.spec_from_file_location("gen_reference", Path(__file__).with_name("gen_reference.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _import_layout() -> Path:
    """pyproject installs framework/api as `fw`, framework/ as `fw.framework` and plugins/ as `fw.plugins`; griffe
    (mkdocstrings) finds modules by their folders, so it is given a tree of links in that shape."""
    tree = Path(tempfile.mkdtemp(prefix="fw-docs-sources-"))  # one per build: builds side by side do not race
    _trees.append(tree)
    (tree / "fw").mkdir()
    for item in (ROOT / "framework" / "api").iterdir():
        (tree / "fw" / item.name).symlink_to(item)
    (tree / "fw" / "framework").symlink_to(ROOT / "framework", target_is_directory=True)
    (tree / "fw" / "plugins").symlink_to(ROOT / "plugins", target_is_directory=True)
    return tree


@event_priority(100)  # before mkdocstrings reads its handlers' options
def on_config(config):
    handler = config.plugins["mkdocstrings"].config["handlers"].setdefault("python", {})
    handler["paths"] = [str(_import_layout())]
    return config


def on_files(files, config):
    for path, text in _generator().pages().items():
        files.append(File.generated(config, path, content=text))
    return files


def on_post_build(config):
    while _trees:
        shutil.rmtree(_trees.pop(), ignore_errors=True)
