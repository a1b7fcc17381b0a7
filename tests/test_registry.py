"""The plugin system: entry-point discovery, the registry's errors, `fw plugins`, third-party plugins."""

from __future__ import annotations

import pytest
from pydantic import BaseModel, ConfigDict

from conftest import ROOT, TESTS, fw_subprocess, install_fake_distribution
from fw.framework.errors import EXIT_ERROR, RegistryError
from fw.framework.registry import Registry, _ScopedRegistry, _first_sentence, load_registry


def test_builtins_come_through_entry_points():
    registry = load_registry()
    for kind, name in [
        ("head", "lstm"),
        ("head", "gru"),
        ("head", "rnn"),
        ("head", "mlp"),
        ("dataset", "uci-robot-failures"),
        ("dataset", "episodes"),
        ("fusion", "late-concat"),
    ]:
        assert registry.get(kind, name).source == "fw"


def test_unknown_name_lists_choices_and_suggests():
    with pytest.raises(RegistryError) as info:
        load_registry().get("head", "lstn")
    message = str(info.value)
    assert (
        "did you mean 'lstm'?" in message
        and "Choices: crf, extra-trees, gradient-boosting, gru, hmm, hydra, ipca-hmm, logreg, lstm, minirocket, mlp, multirocket, random-forest, rnn, transformer"
        in message
    )


class StrictConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TinyHead:
    """A neural head: it only builds its module."""

    def __init__(self, config):
        self.config = config

    def build(self, in_dim, n_classes, steps):
        raise NotImplementedError("never trained here")


def test_duplicate_name_names_both_sources():
    registry = Registry()
    tags = {"input": "vector", "trainer": "lightning"}
    _ScopedRegistry(registry, "pkg-one").add("head", "same", TinyHead, config=StrictConfig, tags=tags)
    with pytest.raises(RegistryError, match="head 'same' is registered twice: by 'pkg-one' and by 'pkg-two'"):
        _ScopedRegistry(registry, "pkg-two").add("head", "same", TinyHead, config=StrictConfig, tags=tags)


def test_bad_tags_are_refused_at_registration():
    with pytest.raises(RegistryError, match="output='matrix'"):
        _ScopedRegistry(Registry(), "pkg").add("encoder", "x", object, tags={"output": "matrix"})


def test_fw_plugins_prints_kind_name_source_and_defaults(fw):
    code, out, _ = fw("plugins")
    assert code == 0
    flat = " ".join(out.split())
    for word in ("dataset", "encoder", "fusion", "head", "lstm", "gru", "rnn", "mlp", "uci-robot-failures"):
        assert word in flat
    assert "hidden: int = 128" in flat and "dropout: float = 0.4" in flat and "path: str = (required)" in flat
    # a choice's field names its choices, an optional one its None
    assert "algorithm: lbfgs|arow = 'lbfgs'" in flat and "camera: head|workspace = 'head'" in flat
    assert "grid: int | None = None" in flat and "classes: list[str] = ['safe'," in flat  # brackets are not markup


def test_an_out_of_tree_plugin_is_listed_and_usable_from_a_study(tmp_path):
    site = install_fake_distribution(
        tmp_path / "site", "fw-extra-plugin", {"extra": "fw_extra_plugin"}, TESTS / "plugin_pkg" / "fw_extra_plugin"
    )
    env = {"PYTHONPATH": str(site)}
    listed = fw_subprocess("plugins", "--kind", "encoder", env=env)
    assert listed.returncode == 0, listed.stderr
    assert "extra-scale" in listed.stdout and "fw-extra-plugin" in listed.stdout
    study = tmp_path / "study.yaml"
    study.write_text(f"""
extends: {ROOT / "studies" / "uci_lp1_lstm.yaml"}
name: with-extra
streams:
  wrench: {{modality: wrench, encoders: [standardize, {{extra-scale: {{factor: 2.0}}}}, pool]}}
head: {{mlp: {{hidden: [16]}}}}
search: null
""")
    run = fw_subprocess("run", study, "--set", "protocol.seeds=1", "--set", "train.epochs=3", env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "f1_weighted" in run.stdout


def test_a_plugin_that_fails_to_import_is_named(tmp_path):
    pkg = tmp_path / "src" / "broken_fw_plugin"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("import no_such_module_anywhere\n")
    site = install_fake_distribution(tmp_path / "site", "broken-fw-plugin", {"broken": "broken_fw_plugin"}, pkg)
    result = fw_subprocess("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode == EXIT_ERROR
    assert "plugin 'broken' (broken_fw_plugin, from package 'broken-fw-plugin') failed to import" in result.stderr
    assert "No module named 'no_such_module_anywhere'" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_plugin_registering_a_taken_name_is_refused_naming_both(tmp_path):
    pkg = tmp_path / "src" / "dup_fw_plugin"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        "from fw.framework.contract import hookimpl\n"
        "@hookimpl\ndef fw_register(registry):\n    registry.add('head', 'lstm', object)\n"
    )
    site = install_fake_distribution(tmp_path / "site", "dup-fw-plugin", {"dup": "dup_fw_plugin"}, pkg)
    result = fw_subprocess("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode == EXIT_ERROR
    assert "head 'lstm' is registered twice" in result.stderr
    assert "'fw'" in result.stderr and "'dup-fw-plugin'" in result.stderr


def test_parameters_come_from_the_config_model():
    class Cfg(BaseModel):
        model_config = ConfigDict(extra="forbid")
        a: int = 3
        b: str

    registry = Registry()
    registry.add("head", "h", TinyHead, config=Cfg, tags={"trainer": "lightning"})
    rows = {n: d for n, _, d in registry.get("head", "h").parameters()}
    assert rows["a"] == 3 and repr(rows["b"]) == "(required)"


def test_a_command_that_trains_nothing_imports_no_torch():
    """`fw validate` reads the entry points and the study; the components' heavy modules stay unimported."""
    import subprocess
    import sys

    code = (
        "import sys\nfrom fw.framework.cli import main\n"
        "try:\n    main(['validate', sys.argv[1]])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(sorted(m for m in ('torch', 'lightning', 'mlflow', 'pybullet', 'librosa') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(ROOT / "studies" / "uci_lp1_gru.yaml")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_a_component_registered_by_import_path_says_what_its_factory_says():
    """The one-line descriptions `fw plugins` shows without importing a component are its factory's own."""
    lazy = [c for c in load_registry() if isinstance(c.target, str)]
    assert len(lazy) >= 20
    for c in lazy:
        assert c.doc == _first_sentence((c.factory.__doc__ or "").strip()), (c.kind, c.name)
