"""The plugin contract: the three mistakes a plugin author makes are refused at `fw plugins` with one line,
the conformance suite holds for every built-in and for the out-of-tree package, and it can fail."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import BaseModel, ConfigDict
from torch import nn

from conftest import TESTS, fw_subprocess, install_fake_distribution
from fw.framework.contract import optional
from fw.framework.errors import RegistryError
from fw.framework.registry import Registry, _ScopedRegistry, load_registry
from fw.framework.testing import assert_conforms, check_component

HEADER = "from pydantic import BaseModel, ConfigDict\nfrom fw.framework.contract import hookimpl\n"
MISTAKES = {
    "misspelt": (
        "@hookimpl\ndef fw_regster(registry):\n    pass\n",
        "plugin 'misspelt' (misspelt_pkg, from package 'misspelt-pkg') implements unknown hook 'fw_regster'; "
        "did you mean 'fw_register'? Hooks: fw_data_commands, fw_register",
    ),
    "notrainer": (
        "class Cfg(BaseModel):\n    model_config = ConfigDict(extra='forbid')\n"
        "class NoTrainerHead:\n    def __init__(self, config): self.config = config\n"
        "@hookimpl\ndef fw_register(registry):\n"
        "    registry.add('head', 'no-trainer-head', NoTrainerHead, config=Cfg, tags={'input': 'vector'})\n",
        "notrainer-pkg: head 'no-trainer-head' has no 'trainer' tag, which every head must give: "
        "tags={'trainer': 'fit'} (FitHead: fit, predict_proba, save, load) or "
        "tags={'trainer': 'lightning'} (NeuralHead: build)",
    ),
    "loose": (
        "class LooseCfg(BaseModel):\n    factor: float = 1.0\n"
        "class Loose:\n    def __init__(self, config): self.config = config\n"
        "    def fit(self, inputs, episodes): pass\n    def transform(self, item): return item\n"
        "    def state(self): return {}\n    def load_state(self, state): pass\n"
        "@hookimpl\ndef fw_register(registry):\n"
        "    registry.add('encoder', 'loose-enc', Loose, config=LooseCfg,\n"
        "                 tags={'input': 'sequence', 'output': 'same', 'trainer': 'fit'})\n",
        "loose-pkg: encoder 'loose-enc': its config LooseCfg is not strict, so a misspelt option would be "
        "ignored; derive it from fw.framework.contract.Config (or set model_config = "
        'ConfigDict(extra="forbid") on it)',
    ),
}


@pytest.mark.parametrize("mistake", list(MISTAKES))
def test_a_plugin_authors_mistake_is_refused_at_fw_plugins_in_one_line(tmp_path, mistake):
    body, message = MISTAKES[mistake]
    pkg = tmp_path / "src" / f"{mistake}_pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(HEADER + body)
    site = install_fake_distribution(tmp_path / "site", f"{mistake}-pkg", {mistake: f"{mistake}_pkg"}, pkg)
    result = fw_subprocess("plugins", env={"PYTHONPATH": str(site)})
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert " ".join(result.stderr.split()) == f"error: {message}"


class StrictConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")


def test_a_missing_method_is_refused_naming_the_interface():
    class HalfEncoder:
        def __init__(self, config): ...

        def fit(self, inputs, episodes): ...

    with pytest.raises(
        RegistryError,
        match="pkg: encoder 'half' \\(trainer: fit\\) lacks transform, state, load_state, "
        "required by the FitEncoder interface",
    ):
        _ScopedRegistry(Registry(), "pkg").add(
            "encoder", "half", HalfEncoder, config=StrictConfig, tags={"trainer": "fit"}
        )


def test_a_subclass_of_the_interface_must_define_the_required_methods_itself():
    from fw.framework.contract import FitEncoder

    class Half(FitEncoder):  # the interface's own transform (its documentation) does not count
        def __init__(self, config): ...

        def fit(self, inputs, episodes): ...

        def state(self):
            return {}

        def load_state(self, state): ...

    with pytest.raises(RegistryError, match="pkg: encoder 'half' \\(trainer: fit\\) lacks transform, required by"):
        _ScopedRegistry(Registry(), "pkg").add("encoder", "half", Half, config=StrictConfig, tags={"trainer": "fit"})

    class Whole(Half):
        def transform(self, item):
            return item

    _ScopedRegistry(Registry(), "pkg").add("encoder", "whole", Whole, config=StrictConfig, tags={"trainer": "fit"})


def test_a_required_method_that_cannot_take_the_interfaces_arguments_is_refused():
    class Head:
        def __init__(self, config): ...

        def build(self, in_dim):  # the interface calls build(in_dim, n_classes, steps)
            ...

    with pytest.raises(
        RegistryError,
        match=r"head 'h' \(trainer: lightning\) has build\(self, in_dim\), which "
        r"cannot be called as build\(in_dim, n_classes, steps\)",
    ):
        _ScopedRegistry(Registry(), "pkg").add("head", "h", Head, config=StrictConfig, tags={"trainer": "lightning"})


def test_a_function_factory_is_checked_on_what_it_builds():
    class Built:
        def fit(self, inputs, episodes): ...

    registry = Registry()
    _ScopedRegistry(registry, "pkg").add(
        "encoder", "made", lambda config: Built(), config=StrictConfig, tags={"trainer": "fit"}
    )
    with pytest.raises(
        RegistryError,
        match="pkg: encoder 'made': the factory .* built a Built, which lacks transform, state, load_state",
    ):
        registry.build("encoder", "made")


def test_an_import_path_factory_is_imported_and_checked_only_when_needed():
    registry = Registry()
    _ScopedRegistry(registry, "pkg").add(
        "encoder",
        "lazy",
        "fw.plugins.encoders.signal:Standardize",
        config=StrictConfig,
        tags={"trainer": "fit"},
        doc="standardised channels",
    )
    _ScopedRegistry(registry, "pkg").add(
        "encoder", "wrong", "fw.plugins.encoders.signal:Standardise", config=StrictConfig, tags={"trainer": "fit"}
    )
    assert registry.get("encoder", "lazy").doc == "standardised channels"
    assert registry.get("encoder", "lazy").factory.__name__ == "Standardize"
    with pytest.raises(
        RegistryError,
        match="pkg: encoder 'wrong': its factory fw.plugins.encoders.signal:Standardise "
        "failed to import: AttributeError",
    ):
        registry.build("encoder", "wrong")


def test_defaults_are_the_interfaces_own_and_a_name_several_document_needs_the_interface():
    from fw.framework.contract import FitHead, Fusion, Stepper

    class Bare:
        pass

    assert optional(Bare(), "fit", Fusion)({}, np.zeros(0)) is None  # a fusion that learns nothing
    with pytest.raises(TypeError, match="optional\\('fit'\\): documented by FitEncoder, Fusion"):
        optional(Bare(), "fit")
    with pytest.raises(TypeError, match="FitHead has no optional 'combine'"):
        optional(Bare(), "combine", FitHead)
    assert optional(Bare(), "finish", Stepper)() is None


def test_whether_a_fusion_learns_is_its_declared_tag():
    class Learner:
        def __init__(self, config): ...

        def combine(self, features): ...

    with pytest.raises(RegistryError, match="fusion 'stacked' \\(trainer: fit\\) lacks fit, state, load_state"):
        _ScopedRegistry(Registry(), "pkg").add(
            "fusion", "stacked", Learner, config=StrictConfig, tags={"trainer": "fit", "learns": True}
        )
    registry = Registry()
    _ScopedRegistry(registry, "pkg").add("fusion", "plain", Learner, config=StrictConfig, tags={"trainer": "fit"})
    assert registry.get("fusion", "plain").tags["learns"] is False
    assert load_registry().get("fusion", "late-stack").tags["learns"] is True


def test_a_misspelt_tag_is_refused_with_a_suggestion():
    with pytest.raises(RegistryError, match="unknown tag 'trainr'; did you mean 'trainer'"):
        _ScopedRegistry(Registry(), "pkg").add("head", "h", object, config=StrictConfig, tags={"trainr": "fit"})


def test_an_optional_method_falls_back_to_the_documented_default():
    class Bare:
        pass

    assert optional(Bare(), "cache_token")() == ""
    assert optional(Bare(), "score")([]) == {}
    assert optional(Bare, "tags_for")(None) == {}
    assert optional(Bare(), "gradcam")(None) is None
    # a stepper's optional attributes (online(): see Stepper) have values as defaults
    assert optional(Bare(), "exact_rows") is False and optional(Bare(), "lag_s") == 0.0
    assert optional(Bare(), "background") is False and optional(Bare(), "finish")() is None

    class Own:
        exact_rows, lag_s = True, 2.0

    assert optional(Own(), "exact_rows") is True and optional(Own(), "lag_s") == 2.0


COMPONENTS = [(c.kind, c.name) for c in load_registry()]


@pytest.mark.parametrize("kind, name", COMPONENTS, ids=[f"{k}-{n}" for k, n in COMPONENTS])
def test_every_built_in_passes_the_conformance_suite(kind, name):
    torch.set_num_threads(1)
    assert_conforms(load_registry(), kind, name)


class _LeakyModule(nn.Module):
    """Sums over every step, padded or not: what the mask check is there to catch."""

    def __init__(self, in_dim: int):
        super().__init__()
        self.out_dim = in_dim

    def forward(self, x, mask):
        return x.sum(dim=1)


class Leaky:
    """A trainable encoder that ignores its mask."""

    def __init__(self, config):
        self.config = config

    def build(self, in_dim):
        return _LeakyModule(in_dim)


class Listy:
    """A fit encoder that returns a bare array instead of Features."""

    def __init__(self, config):
        self.config = config

    def fit(self, inputs, episodes):
        pass

    def transform(self, item):
        return np.asarray(item.values)

    def state(self):
        return {}

    def load_state(self, state):
        pass


def test_the_suite_catches_a_module_that_reads_padded_steps_and_a_transform_without_features():
    registry = Registry()
    registry.add(
        "encoder",
        "leaky",
        Leaky,
        config=StrictConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
    )
    registry.add(
        "encoder",
        "listy",
        Listy,
        config=StrictConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit"},
    )
    failed = {c.what: c.detail for c in check_component(registry, "encoder", "leaky") if c.ok is False}
    assert failed == {
        "padded steps (mask False) do not change the output": "values on padded steps (mask False) changed the output"
    }
    failed = {c.what: c.detail for c in check_component(registry, "encoder", "listy") if c.ok is False}
    assert failed["fit/transform give Features of the kind its tags say"] == "transform gave a ndarray, not Features"
    with pytest.raises(AssertionError, match="FAIL encoder leaky: padded steps"):
        assert_conforms(registry, "encoder", "leaky")


class Nanny:
    """A fit encoder whose output holds a NaN (a log of a negative value, say)."""

    def __init__(self, config):
        self.config = config

    def fit(self, inputs, episodes):
        pass

    def transform(self, item):
        from fw.framework.contract import Features

        values = np.array(item.values, dtype=np.float64, copy=True)
        values.flat[0] = np.nan
        return Features(values, item.times) if values.ndim == 2 else Features.vector(values)

    def state(self):
        return {}

    def load_state(self, state):
        pass


def test_a_nan_in_an_encoders_output_fails_one_check_not_three_that_blame_other_things():
    registry = Registry()
    registry.add(
        "encoder",
        "nanny",
        Nanny,
        config=StrictConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit"},
    )
    failed = [c.detail for c in check_component(registry, "encoder", "nanny") if c.ok is False]
    assert len(failed) == 1 and "NaN or infinite value(s)" in failed[0]  # (NaN == NaN in the repeatability checks)


def test_fw_plugins_check_of_a_misspelt_name_says_so(fw):
    code, _, err = fw("plugins", "--check", "standardise")
    assert code == 3 and "no installed component is named 'standardise'; did you mean 'standardize'?" in err
    code, _, err = fw("plugins", "--check", "--kind", "head", "standardize")
    assert code == 3 and "'standardize' is an encoder, not a head (drop --kind, or --kind encoder)" in err
    code, _, err = fw("plugins", "--kind", "head", "lstn", "")
    assert code == 3 and "no head is named 'lstn'; did you mean 'lstm'?" in err and "a component name is empty" in err


def test_fw_plugins_lists_the_named_components_with_their_descriptions(fw):
    code, out, _ = fw("plugins", "extra-trees", "random-forest")
    assert code == 0 and "extra-trees" in out and "random-forest" in out and "logreg" not in out
    assert "ExtraTrees" in out or "extremely" in out.lower() or "extra trees" in out.lower()  # its description
    code, _, err = fw("plugins", "extra-tree")
    assert code == 3 and "no installed component is named 'extra-tree'; did you mean 'extra-trees'?" in err


def test_the_out_of_tree_encoder_head_and_fusion_pass_fw_plugins_check(tmp_path):
    site = install_fake_distribution(
        tmp_path / "site", "fw-extra-plugin", {"extra": "fw_extra_plugin"}, TESTS / "plugin_pkg" / "fw_extra_plugin"
    )
    result = fw_subprocess(
        "plugins", "--check", "extra-scale", "extra-centroid", "extra-gated-concat", env={"PYTHONPATH": str(site)}
    )
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert lines[-1] == "19 checks of 3 components: 19 hold, 0 fail, 0 skipped"
    assert (
        "ok   head extra-centroid: save/load into a fresh instance predicts alike (no pickles), counts its parameters alike"
        in lines
    )
    assert "ok   fusion extra-gated-concat: a state dict saves and loads into a freshly built module" in lines


def test_fw_plugins_check_fails_with_the_failing_line(tmp_path):
    pkg = tmp_path / "src" / "leaky_pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        "import torch\nfrom torch import nn\nfrom pydantic import BaseModel, ConfigDict\n"
        "from fw.framework.contract import hookimpl\n"
        "class Cfg(BaseModel):\n    model_config = ConfigDict(extra='forbid')\n"
        "class M(nn.Module):\n    def __init__(self, d):\n        super().__init__(); self.out_dim = d\n"
        "    def forward(self, x, mask): return x.sum(dim=1)\n"
        "class Leaky:\n    def __init__(self, config): pass\n    def build(self, in_dim): return M(in_dim)\n"
        "@hookimpl\ndef fw_register(registry):\n"
        "    registry.add('encoder', 'leaky', Leaky, config=Cfg, "
        "tags={'input': 'sequence', 'output': 'vector', 'trainer': 'lightning'})\n"
    )
    site = install_fake_distribution(tmp_path / "site", "leaky-pkg", {"leaky": "leaky_pkg"}, pkg)
    result = fw_subprocess("plugins", "--check", "leaky", env={"PYTHONPATH": str(site)})
    assert result.returncode == 1
    assert (
        "FAIL encoder leaky: padded steps (mask False) do not change the output (values on padded steps "
        "(mask False) changed the output)" in result.stdout
    )
    assert "Traceback" not in result.stdout + result.stderr


def test_the_contracts_config_base_is_strict_and_every_shipped_config_derives_from_it():
    from pydantic import ValidationError
    from fw.framework.contract import Config
    from fw.framework.registry import load_registry

    class Mine(Config):
        factor: float = 1.0

    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        Mine(factr=2.0)
    loose = sorted(f"{c.kind} {c.name}" for c in load_registry() if not issubclass(c.config, Config))
    assert not loose, loose
