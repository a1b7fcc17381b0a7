"""Every boundary guarded (issue 37): what a component returns at run time, what a caller passes, what an importer
reads. Each case is one line and a nonzero exit, never a traceback."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import BaseModel, ConfigDict

from conftest import ROOT, write_dataset
from fw.framework.contract import Features
from fw.framework.errors import EXIT_ERROR, RegistryError
from fw.framework.registry import Registry, _ScopedRegistry, load_registry


def refused(fw, *args, phrase: str | tuple[str, ...] | None = None) -> str:
    code, out, err = fw(*args)
    assert code == EXIT_ERROR, (code, out, err)
    assert "Traceback" not in err and err.startswith("error:"), err
    assert len(err.strip().splitlines()) == 1, err
    flat = " ".join(err.split())
    for p in [phrase] if isinstance(phrase, str) else phrase or ():
        assert p in flat, err
    return flat


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


@pytest.fixture
def component(monkeypatch):
    """Adds a component to the process' registry for one test (checked by the contract as a plugin's would be)."""
    registry = load_registry()

    def add(kind: str, name: str, factory, tags: dict, config=Strict) -> None:
        scratch = Registry()
        _ScopedRegistry(scratch, "test-plugin").add(kind, name, factory, config=config, tags=tags)
        monkeypatch.setitem(registry.components, (kind, name), scratch.components[(kind, name)])

    return add


def study(tmp_path: Path, encoders: str, head: str = "logreg", extra: str = "") -> Path:
    data = tmp_path / "ds"
    if not data.exists():
        write_dataset(data, n=9, frames=False)
    path = tmp_path / "study.yaml"
    path.write_text(
        f"name: guard\ndata: {{source: episodes, params: {{path: {data}}}}}\n"
        f"streams: {{gripper: {{modality: gripper, encoders: {encoders}}}}}\n"
        f"head: {head}\nprotocol: {{seeds: 1, test_size: 0.34, groups: off}}\n"
        "train: {progress: false, epochs: 2, threads: 1, val_fraction: 0.0}\n" + extra
    )
    return path


# ---- components at run time ---------------------------------------------------------------------------


class _Rewrites:
    """A fit encoder that passes its input on after ``change`` (a plugin author's mistake)."""

    change = staticmethod(lambda f: f)

    def __init__(self, config):
        self.config = config

    def fit(self, inputs, episodes):
        return None

    def transform(self, item):
        return self.change(copy.copy(item) if isinstance(item, Features) else Features.from_stream(item))

    def state(self):
        return {}

    def load_state(self, state):
        return None


def _with_nan(f):
    v = np.array(f.values, dtype=np.float32, copy=True)
    v.flat[3] = np.nan
    f.values = v
    return f


def _one_row_short(f):
    f.values = f.values[:-1]
    return f


def _flat(f):
    f.values = f.values.reshape(-1)
    return f


def _vector(f):
    return Features.vector(f.values.mean(axis=0))


@pytest.mark.parametrize(
    "change, phrase",
    [
        (_with_nan, "gave 1 NaN or infinite value(s) (first in row 1)"),
        (_one_row_short, "gave 29 rows and 30 times; a sequence has one time per row"),
        (_flat, "gave values of shape (60,) for a sequence, which is T x D (2-D)"),
        (_vector, "gave a vector where a sequence is due"),
    ],
)
def test_run_refuses_what_a_plugin_encoder_returns_naming_it_stream_and_episode(
    fw, tmp_path, component, change, phrase
):
    component(
        "encoder",
        "bad-enc",
        type("BadEnc", (_Rewrites,), {"change": staticmethod(change)}),
        tags={"input": "sequence", "output": "same", "trainer": "fit"},
    )
    path = study(tmp_path, "[standardize, bad-enc, {pool: {stats: [mean]}}]")
    refused(fw, "run", path, phrase=("encoder 'bad-enc' (stream 'gripper', encoders[1])", phrase, "for episode 'ep0"))


def test_a_frozen_encoders_bad_output_never_reaches_the_feature_cache(fw, tmp_path, component):
    component(
        "encoder",
        "bad-frozen",
        type("BadFrozen", (_Rewrites,), {"change": staticmethod(_with_nan)}),
        tags={"input": "sequence", "output": "same", "trainer": "fit", "frozen": True},
    )
    path = study(tmp_path, "[bad-frozen, {pool: {stats: [mean]}}]")
    for _ in range(2):  # the second run computes it again (and refuses again) rather than reading a cached NaN
        refused(fw, "run", path, phrase="encoder 'bad-frozen'")
    assert not list((tmp_path / "cache").rglob("*.npz"))


class _NanFusion:
    """Concatenates the streams' vectors, with an inf in the first."""

    def __init__(self, config):
        self.config = config

    def combine(self, features):
        values = np.concatenate([f.values for f in features.values()]).astype(np.float32)
        values[0] = np.inf
        return Features.vector(values)


def test_run_refuses_a_fusion_that_gives_inf(fw, tmp_path, component):
    component("fusion", "inf-fusion", _NanFusion, tags={"input": "vector", "output": "vector", "trainer": "fit"})
    path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]", extra="fusion: inf-fusion\n")
    refused(
        fw, "run", path, phrase=("fusion 'inf-fusion' gave 1 NaN or infinite value(s) for episode", "streams gripper")
    )


class _NanHead:
    """A fit head whose probabilities are NaN."""

    def __init__(self, config):
        self.config = config

    def fit(self, X, y, y_steps):
        self.n = int(y.max()) + 1

    def predict_proba(self, X):
        return np.full((len(X), 3), np.nan)

    def save(self, folder):
        pass

    def load(self, folder):
        pass


def test_run_refuses_a_fit_head_with_nan_probabilities(fw, tmp_path, component):
    component("head", "nan-head", _NanHead, tags={"input": "vector", "steps": False, "trainer": "fit"})
    path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]", head="nan-head")
    refused(fw, "run", path, phrase="head 'nan-head' gave NaN or infinite probabilities for episode")


class _NanModule(torch.nn.Module):
    def __init__(self, in_dim):
        super().__init__()
        self.linear = torch.nn.Linear(in_dim, 4)
        self.out_dim = 4

    def forward(self, x, mask):
        return self.linear(x) * float("nan")


class _NanTrainable:
    """A trainable encoder whose module gives NaN: the features entering the model are finite, the loss is not."""

    def __init__(self, config):
        self.config = config

    def build(self, in_dim):
        return _NanModule(in_dim)


def test_a_nan_training_loss_stops_the_run_in_one_line(fw, tmp_path, component):
    component(
        "encoder", "nan-module", _NanTrainable, tags={"input": "sequence", "output": "sequence", "trainer": "lightning"}
    )
    path = study(tmp_path, "[standardize, nan-module]", head="{gru: {hidden: 4}}")
    refused(fw, "run", path, phrase="training diverged: the training loss of epoch 1 is nan")


class _Enc(_Rewrites):
    pass


def test_a_config_default_of_the_wrong_type_is_refused_at_registration():
    class WrongDefault(BaseModel):
        model_config = ConfigDict(extra="forbid")
        hidden: int = "many"

    with pytest.raises(RegistryError, match=r"WrongDefault.hidden defaults to 'many', which the field itself refuses"):
        _ScopedRegistry(Registry(), "pkg").add(
            "encoder", "x", _Enc, config=WrongDefault, tags={"input": "sequence", "output": "same", "trainer": "fit"}
        )

    class RightDefaults(BaseModel):  # a required field beside a good default is no problem
        model_config = ConfigDict(extra="forbid")
        path: str
        hidden: int = 3

    _ScopedRegistry(Registry(), "pkg").add(
        "encoder", "y", _Enc, config=RightDefaults, tags={"input": "sequence", "output": "same", "trainer": "fit"}
    )


# ---- callers ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call, phrase",
    [
        (lambda fw: fw.run(123), "study= takes a study file's path (str or pathlib.Path) or a Study; got int 123"),
        (
            lambda fw: fw.run(None),
            "study= takes a study file's path (str or pathlib.Path) or a Study; got NoneType None",
        ),
        (lambda fw: fw.run({"name": "x"}), "for a mapping, pass fw.framework.studyfile.study_from_dict(mapping)"),
        (lambda fw: fw.validate(UCI_STUDY, set="train.lr=1e-3"), "set= takes a list of strings, e.g. set=['train.lr"),
        (lambda fw: fw.run(UCI_STUDY, quiet="yes"), "quiet= takes True or False; got str 'yes'"),
        (lambda fw: fw.run(UCI_STUDY, rows="lstm"), "rows= takes a list of strings"),
        (lambda fw: fw.tune(UCI_STUDY, trials="3"), "trials= takes a whole number of trials"),
        (lambda fw: fw.compare("uci-lp1", 3), "fw.compare takes study (MLflow experiment) names as strings"),
    ],
    ids=["number", "none", "dict", "set-string", "quiet-string", "rows-string", "trials-string", "compare-number"],
)
def test_the_python_api_refuses_arguments_of_the_wrong_type_in_one_line(call, phrase):
    import fw

    with pytest.raises(fw.FwError) as info:
        call(fw)
    assert isinstance(info.value, TypeError)  # what Python code expects of a wrong type, too
    assert phrase in str(info.value) and "\n" not in str(info.value)


UCI_STUDY = str(Path(__file__).resolve().parents[1] / "studies" / "uci_lp1_lstm.yaml")  # it has a search: block


@pytest.mark.parametrize("trials", ["0", "-1"])
def test_fw_tune_refuses_a_trial_count_below_one_before_any_trial(fw, tmp_path, trials):
    refused(
        fw,
        "tune",
        UCI_STUDY,
        "--trials",
        trials,
        "--storage",
        f"sqlite:///{tmp_path / 'o.db'}",
        phrase=f"trials {trials}: give a whole number from 1 to 100000, or leave it out for the study's "
        "search.trials (20)",
    )
    assert not (tmp_path / "o.db").exists()
    import fw as api

    with pytest.raises(api.FwError, match="trials 0: give a whole number"):
        api.tune(UCI_STUDY, trials=0)


def test_fw_compare_refuses_a_metric_no_row_has_and_lists_the_metrics(fw, tmp_path):
    path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]")
    code, _, err = fw("run", path)
    assert code == 0, err
    code, out, err = fw("compare", "guard", "--metric", "f1_weighted")
    assert code == 0 and "best f1_weighted first" in " ".join(out.split()), err
    flat = refused(
        fw,
        "compare",
        "guard",
        "--metric",
        "no_such_metric",
        phrase="no row of guard has the metric 'no_such_metric' Metrics: ",
    )
    assert "f1_weighted" in flat
    assert "did you mean 'f1_weighted'?" in refused(fw, "compare", "guard", "--metric", "f1_weigted")


@pytest.mark.parametrize(
    "assignment, phrase",
    [
        ("train.lr=abc", "--set train.lr=abc: Input should be a valid number"),
        ("train={lrr: 1}", "--set train={lrr: 1}: train.lrr: unknown field"),
        ("head=lstn", "--set head=lstn: unknown head 'lstn'; did you mean 'lstm'?"),
        ("head.lstm.hidden=abc", "--set head.lstm.hidden=abc: Input should be a valid integer"),
        ("streams.wrench.encoders[0]=nosuch", "--set streams.wrench.encoders[0]=nosuch: unknown encoder 'nosuch'"),
    ],
)
def test_a_set_error_is_reported_as_the_sets(fw, assignment, phrase):
    refused(fw, "validate", UCI_STUDY, "--set", assignment, phrase=phrase)


def test_an_error_in_the_file_stays_the_files_beside_an_unrelated_set(fw, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {UCI_STUDY}\ntrain: {{lr: abc}}\n")
    flat = refused(fw, "validate", bad, "--set", "protocol.seeds=2", phrase=f"{bad}: train.lr: Input should be")
    assert "--set" not in flat


@pytest.mark.parametrize(
    "search, phrase",
    [
        (
            "{params: {head: {type: categorical, choices: [logreg, nosuch]}}}",
            "search.params.head: 'nosuch' does not make a valid study",
        ),
        (
            "{params: {train.lr: {type: float, low: 0.001, high: 0.01}}, metric: f1_wieghted}",
            "search.metric: not a metric a trial gives (got 'f1_wieghted'); allowed: precision_weighted",
        ),
        ("{params: {}, protocol: {seedz: 3}}", "search.protocol: the trials' protocol is not valid: protocol.seedz"),
    ],
)
def test_validate_and_run_refuse_the_same_search_blocks(fw, tmp_path, search, phrase):
    path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]", extra=f"search: {search}\n")
    said = refused(fw, "validate", path, phrase=phrase)
    assert (
        refused(fw, "run", path, phrase=phrase)
        == said.removesuffix(".")
        + " (fw run checks the search block as fw validate and fw tune do: fix it, or leave it out with --set search=null)"
    )
    import fw as api

    with pytest.raises(api.FwError, match="search"):
        api.validate(str(path))


# ---- importers and paths ------------------------------------------------------------------------------


def _lerobot(fw, tmp_path: Path, classes=("LOC", "safe", "DIS"), labels=("DIS", "safe", "LOC")) -> Path:
    """A small set exported to LeRobot (numeric streams only: no video to decode)."""
    from fw.framework.datawriter import DatasetWriter
    from fw.framework.episodes import Episode, Stream

    src = tmp_path / "src"
    with DatasetWriter(src, "toy", list(classes), "safe") as w:
        for i, label in enumerate(labels):
            t = np.arange(20) / 10.0
            w.add(
                Episode(
                    f"e{i}",
                    label,
                    {"gripper": Stream("gripper", t, np.stack([t, -t], 1), columns=["w", "f"])},
                    onset=None if label == "safe" else 0.5,
                )
            )
    code, _, err = fw("data", "export", "lerobot", src, "--out", tmp_path / "lr")
    assert code == 0, err
    return tmp_path / "lr"


def test_a_lerobot_export_and_import_keeps_the_order_of_the_classes(fw, tmp_path):
    from fw.framework.dataformat import open_dataset

    lr = _lerobot(fw, tmp_path)
    code, _, err = fw("data", "import", "lerobot", lr, "--out", tmp_path / "back")
    assert code == 0, err
    back = open_dataset(tmp_path / "back")
    assert back.classes == ["LOC", "safe", "DIS"]  # as exported, not as the episodes came (DIS, safe, LOC)
    assert [(e.id, e.label, e.onset) for e in back.episodes] == [
        ("e0", "DIS", 0.5),
        ("e1", "safe", None),
        ("e2", "LOC", 0.5),
    ]


@pytest.mark.parametrize(
    "data_path, phrase",
    [
        ("/etc/{chunk_index}{file_index}.parquet", "is an absolute path; it must be a path inside the dataset"),
        ("../other/data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", "resolves outside the dataset"),
        (
            "data/chunk-{chunk_index:03d}/nothing-{file_index:03d}.parquet",
            "data/chunk-000/nothing-000.parquet is missing",
        ),
    ],
)
def test_a_lerobot_data_path_stays_inside_the_dataset(fw, tmp_path, data_path, phrase):
    import json

    lr = _lerobot(fw, tmp_path)
    other = tmp_path / "other"  # another dataset's table, which the path would otherwise import
    import shutil

    shutil.copytree(lr, other)
    info = json.loads((lr / "meta" / "info.json").read_text())
    info["data_path"] = data_path
    (lr / "meta" / "info.json").write_text(json.dumps(info))
    refused(fw, "data", "import", "lerobot", lr, "--out", tmp_path / "x", phrase=phrase)
    assert not (tmp_path / "x").exists()


def _robomimic(path: Path, frames: np.ndarray) -> Path:
    import h5py

    with h5py.File(path, "w") as f:
        demo = f.create_group("data").create_group("demo_0")
        demo.attrs["label"] = "safe"
        demo.create_group("obs").create_dataset("image", data=frames)
    return path


@pytest.mark.parametrize(
    "frames, phrase",
    [
        (
            np.where(np.arange(4 * 8 * 8 * 3).reshape(4, 8, 8, 3) == 200, np.nan, 0.5).astype(np.float32),
            "1 pixel value(s) are NaN or infinite (first in frame 1); a frame would store them as black pixels",
        ),
        (np.zeros((0, 8, 8, 3), np.uint8), "holds no frames"),
    ],
)
def test_hdf5_frames_with_nan_or_none_are_refused(fw, tmp_path, frames, phrase):
    h5 = _robomimic(tmp_path / "d.hdf5", frames)
    (tmp_path / "map.yaml").write_text("rate: 10\nstreams: {frames: {key: obs/image}}\nlabels: {attribute: label}\n")
    refused(
        fw,
        "data",
        "import",
        "hdf5",
        h5,
        "--map",
        tmp_path / "map.yaml",
        "--out",
        tmp_path / "x",
        phrase=("d.hdf5:data/demo_0/obs/image", phrase),
    )
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("label", ["../escape", "a/b", "..", "a\\b"])
def test_a_label_that_is_a_path_is_refused_at_import(fw, tmp_path, label):
    from test_reliability import write_wav as write_wav_file

    write_wav_file(tmp_path / "a.wav")
    refused(
        fw,
        "data",
        "import",
        "files",
        "--out",
        tmp_path / "x",
        "--label",
        label,
        tmp_path / "a.wav",
        phrase="is not a class name",
    )
    assert not (tmp_path / "x").exists()


def test_a_tracking_experiment_with_a_path_is_refused_and_nothing_is_written_outside_the_store(fw, tmp_path):
    for name in ("../../escape", "a/b", ".."):
        path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]", extra=f"tracking: {{experiment: '{name}'}}\n")
        for command in ("validate", "run"):
            refused(fw, command, path, phrase=("tracking.experiment: not an experiment name", f"(got '{name}')"))
    assert not (tmp_path.parent / "escape").exists() and not list(tmp_path.rglob("mlruns"))
    from fw.framework.errors import FwError
    from fw.framework.tracking import Tracker

    with pytest.raises(FwError, match="MLflow experiment '../x': not an experiment name"):
        Tracker(f"sqlite:///{tmp_path / 'm.db'}", "../x")


def test_a_uci_file_that_is_not_utf8_is_one_line(fw, tmp_path):
    from conftest import UCI

    root = tmp_path / "uci"
    root.mkdir()
    (root / "lp1.data.txt").write_bytes((UCI / "lp1.data.txt").read_bytes()[:300] + b"\nnormal\xe9\n")
    refused(
        fw,
        "data",
        "info",
        "uci-robot-failures",
        "--param",
        f"root={root}",
        phrase=f"{root / 'lp1.data.txt'}: is not UTF-8 text (byte 307, line",
    )


def _set_with(tmp_path: Path, onset=None, safe_class=None) -> Path:
    import json

    data = write_dataset(tmp_path / "ds", n=3, frames=False)
    if onset is not None:
        doc_path = data / "episodes" / "ep001" / "episode.json"
        doc = json.loads(doc_path.read_text())
        doc["onset"] = onset
        doc_path.write_text(json.dumps(doc))
        from test_reliability import refresh_checksums

        refresh_checksums(data)
    if safe_class is not None:
        manifest = json.loads((data / "dataset.json").read_text())
        manifest["safe_class"] = safe_class
        (data / "dataset.json").write_text(json.dumps(manifest))
    return data


def test_data_check_refuses_an_onset_after_the_episodes_end(fw, tmp_path):
    data = _set_with(tmp_path, onset=1e9)
    code, out, err = fw("data", "check", data)
    assert code == 1 and "ep001" in out + err, (out, err)
    assert "onset 1e+09 s is after the episode's end (2.9 s" in " ".join((out + err).split())
    assert fw("data", "check", _set_with(tmp_path / "ok", onset=2.9))[0] == 0  # at the end: the last step


def test_data_check_refuses_a_safe_class_that_is_no_class(fw, tmp_path):
    data = _set_with(tmp_path, safe_class="normal")
    refused(fw, "data", "check", data, phrase="'safe_class' must be one of the classes (safe, LOC, DIS), not 'normal'")


def test_an_import_without_safe_episodes_still_has_the_safe_class(fw, tmp_path):
    from test_reliability import write_wav as write_wav_file
    from fw.framework.dataformat import open_dataset

    write_wav_file(tmp_path / "a.wav")
    code, _, err = fw("data", "import", "files", "--out", tmp_path / "x", "--label", "DIS", tmp_path / "a.wav")
    assert code == 0, err
    assert open_dataset(tmp_path / "x").classes == ["safe", "DIS"] and fw("data", "check", tmp_path / "x")[0] == 0


@pytest.mark.parametrize(
    "text, shown",
    [
        ("postgresql://fw:hunter2@db:5432/optuna", "postgresql://fw:***@db:5432/optuna"),
        (
            "cannot open mysql+pymysql://root:s3cr%40t@10.0.0.1/x: refused",
            "cannot open mysql+pymysql://root:***@10.0.0.1/x: refused",
        ),
        ("host=db user=fw password=hunter2 dbname=x", "host=db user=fw password=*** dbname=x"),
        ("sqlite:////tmp/a.db and http://user@host/", "sqlite:////tmp/a.db and http://user@host/"),
    ],
)
def test_no_message_shows_a_credential(text, shown):
    from fw.framework.errors import FwError, redact

    assert redact(text) == shown and str(FwError(text)) == shown


def test_a_storage_that_cannot_be_opened_is_named_without_its_password(fw, tmp_path):
    uci = Path(__file__).resolve().parent.parent / "studies" / "uci_lp1_lstm.yaml"
    code, out, err = fw("tune", uci, "--trials", "1", "--storage", "postgresql://fw:hunter2@127.0.0.1:1/optuna")
    assert code == EXIT_ERROR and "cannot open the Optuna storage postgresql://fw:***@127.0.0.1:1/optuna" in err
    assert "hunter2" not in out + err and "Traceback" not in err


def test_an_episodes_set_keeps_the_classes_asked_for_and_the_split_error_says_how(tmp_path, fw):
    import yaml

    root = write_dataset(tmp_path / "set", n=7, classes=("safe", "LOC", "DIS"), frames=False)  # 3 safe, 2 LOC, 2 DIS
    study = {
        "name": "keep-classes",
        "data": {"source": "episodes", "params": {"path": str(root)}},
        "streams": {"gripper": {"modality": "gripper", "encoders": ["standardize", {"pool": {}}]}},
        "head": "logreg",
        "protocol": {"split": "kfold", "folds": 3, "seeds": 1},
    }
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(study))
    code, _, err = fw("validate", path)
    assert code == EXIT_ERROR and "data.params.classes: the classes to keep" in err and "LOC (2)" in err
    from fw.framework.compose import compose
    from fw.framework.studyfile import load_study

    kept = (
        compose(load_study(path, ["data.params.classes=[safe, LOC]", "protocol.folds=2"])).dataset.make().open(tmp_path)
    )
    assert kept.classes == ["safe", "LOC"] and sorted(set(kept.labels)) == ["LOC", "safe"] and len(kept.episodes) == 5
    for bad, says in [
        ("[safe, LOC, NOPE]", "has no class 'NOPE' (its classes: safe, LOC, DIS)"),
        ("[LOC, DIS]", "must keep the safe class 'safe'"),
        ("[safe, safe]", "a class is named twice"),
    ]:
        code, _, err = fw("validate", path, "--set", f"data.params.classes={bad}")
        assert code == EXIT_ERROR and says in err and "Traceback" not in err, (bad, err)


def test_a_small_simulated_set_says_which_classes_the_default_split_would_refuse():
    from fw.plugins.datasets.sim import SimConfig, _too_few

    few = _too_few(SimConfig(episodes=14))  # Table 6.1's shares over 14 episodes
    assert few is not None and "14 episodes in table-6.1 shares give" in few and "OTA 1" in few
    assert _too_few(SimConfig(episodes=14, proportions="uniform")) is None
    assert _too_few(SimConfig(episodes=6, classes=["safe", "DIS"])) is None


def test_fw_ui_refuses_a_port_it_cannot_listen_on_and_a_file_that_is_no_optuna_storage(fw, tmp_path):
    import socket

    for port in ("0", "-1", "70000"):
        code, _, err = fw("ui", "--port", port)
        assert code == EXIT_ERROR and "give a port from 1 to 65535" in err, (port, err)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        code, _, err = fw("ui", "--port", str(taken.getsockname()[1]))
        assert code == EXIT_ERROR and "another server uses it: choose another with --port" in err
    code, _, err = fw("ui", "--optuna", str(tmp_path / "none.db"), "--port", "5999")
    assert code == EXIT_ERROR and "no Optuna storage at" in err and not (tmp_path / "none.db").exists()
    (tmp_path / "other.db").write_bytes(b"not a database at all, not even sqlite" * 10)
    code, _, err = fw("ui", "--optuna", str(tmp_path / "other.db"), "--port", "5999")
    assert code == EXIT_ERROR and "other.db" in err and "Traceback" not in err


def test_an_empty_rows_text_is_refused_and_a_folder_tracking_uri_says_what_to_give(fw):
    import fw as api
    from fw.framework.comparison import picked_rows
    from fw.framework.errors import FwError

    with pytest.raises(FwError, match="an empty text would pick every row"):
        picked_rows(["  "], ["a", "b"])
    with pytest.raises(FwError, match="a folder is MLflow's old file store; give sqlite:///PATH.db"):
        api.compare("x", tracking_uri="0")


def test_a_rows_text_that_picks_no_row_is_refused_naming_it_even_beside_texts_that_do():
    from fw.framework.comparison import picked_rows
    from fw.framework.errors import FwError

    labels = ["random forest (peer, 500 trees)", "extra trees on 15 pooled stats (fw)", "a, b\nc"]
    assert picked_rows(["FOREST", "extra trees"], labels) == labels[:2]
    with pytest.raises(FwError) as e:
        picked_rows(["forest", "extra tree (fw"], labels, "uci-lp1-methods")
    text = str(e.value)
    assert text.startswith("--rows: no row of uci-lp1-methods matches 'extra tree (fw' (") and "\n" not in text
    assert "rows: 'random forest (peer, 500 trees)', 'extra trees on 15 pooled stats (fw)', 'a, b\\nc'" in text
    assert picked_rows([" forest "], labels) == labels[:1]  # spaces around a text do not count
    assert picked_rows(["LSTM"], ["LSTM", "lstm"]) == ["LSTM"]  # a whole label in its own case picks it alone
    assert picked_rows(["Lstm"], ["LSTM", "lstm"]) == ["LSTM", "lstm"]
    with pytest.raises(FwError, match=r"matches 'nope', 'x{80}'\.\.\. \(500 chars\)"):
        picked_rows(["nope", "nope", "x" * 500], labels)  # each missed text once, a long one cut


def test_rows_given_twice_add_up_and_a_misspelt_row_is_refused_before_any_worker_starts(fw):
    from fw.framework.cli import parser

    for command in (["run", "s.yaml"], ["ablate", "s.yaml"], ["benchmark", "s.yaml"]):
        assert parser().parse_args([*command, "--rows", "NOPE", "--rows", "LSTM"]).rows == ["NOPE", "LSTM"]
    study = str(ROOT / "studies" / "uci_lp1_methods.yaml")
    code, out, err = fw("run", study, "--rows", "NOPE", "--rows", "logistic", "--final", "--workers", "2")
    assert code == 3 and err.startswith("error: --rows: no row of uci-lp1-methods matches 'NOPE'"), err
    assert "splits run on" not in out + err and len(err.strip().splitlines()) == 1


def test_a_study_given_after_rows_is_the_study_and_a_missing_one_says_where_to_put_it(capsys, tmp_path):
    from fw.framework.cli import main, parser, study_after_rows

    for command in ("run", "ablate", "benchmark"):
        for path in ("s.yaml", "S.YML"):
            args = parser().parse_args([command, "--rows", "LSTM", "GRU", path])
            study_after_rows(args)
            assert (args.study, args.rows) == (path, ["LSTM", "GRU"]) and "rows_parser" not in vars(args)
    one, two = tmp_path / "one.yaml", tmp_path / "two.yaml"
    one.write_text("name: one\n")
    two.write_text("name: two\n")
    args = parser().parse_args(["run", str(one), "--rows", "x.yaml"])  # no such file: a row's text
    study_after_rows(args)
    assert (args.study, args.rows) == (str(one), ["x.yaml"])
    for argv, says in (
        (["run", "--rows", "LSTM", "study"], "put the study and every option before --rows, or the study last"),
        (["run", "--rows", "LSTM", "--"], "the study last: --rows LSTM GRU study.yaml"),
        (["benchmark", "--rows", "LSTM"], "put the study and every option before --rows"),
        (["run", "--rows", "LSTM", str(one), "GRU"], f"{one} is among the --rows texts"),
        (["run", "--rows", "LSTM", str(one), str(two)], f"two studies given ({one} and {two})"),
        (["run", str(two), "--rows", "LSTM", str(one)], f"two studies given ({one} and {two})"),
        (["ablate", "--rows", "s.yml"], "--rows takes the texts of the rows to run"),
        (["run"], "the following arguments are required: study"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and says in err and "Traceback" not in err, err
    args = parser().parse_args(["benchmark", "--render"])
    study_after_rows(args)
    assert args.study is None  # the page alone needs no study


def test_reading_a_store_that_is_not_there_does_not_create_it(fw, tmp_path):
    code, _, err = fw("compare", "quickstart")
    assert code == 3 and f"no MLflow store at {tmp_path / 'mlflow.db'}" in err
    code, _, err = fw("predict", "no-such-run", str(tmp_path))
    assert code == 3 and "nor a run: there is no MLflow store at" in err
    assert not (tmp_path / "mlflow.db").exists()  # (MLflow would have made an empty one)


@pytest.mark.parametrize("command", ["run", "tune", "ui"])
def test_an_unreachable_database_store_fails_in_seconds_naming_it_without_its_password(fw, tmp_path, command):
    """MLflow retries a database it cannot connect to for about 100 s; a server that accepts the connection and
    never answers would wait on the TCP timeout. One connection with a short timeout says so at once."""
    import socket
    import time

    uci = Path(__file__).resolve().parent.parent / "studies" / "uci_lp1_lstm.yaml"
    with socket.socket() as silent:  # accepts connections (the kernel's backlog) and never says a word
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        port = silent.getsockname()[1]
        for uri in (f"postgresql://u:secret@127.0.0.1:{port}/db", "postgresql://u:secret@127.0.0.1:1/db"):
            args = {
                "run": ("run", uci, "--tracking-uri", uri),
                "tune": ("tune", uci, "--trials", "1", "--storage", uri),
                "ui": ("ui", "--tracking-uri", uri, "--port", "5999"),
            }[command]
            started = time.monotonic()
            flat = refused(fw, *args, phrase=("postgresql://u:***@127.0.0.1", "check that its database server runs"))
            assert time.monotonic() - started < 20 and "secret" not in flat, flat
            assert ("--storage" if command == "tune" else "--tracking-uri") in flat


@pytest.mark.parametrize("executor", ["ray:", "ray: ", "ray:  "])
def test_an_empty_ray_address_is_refused_instead_of_starting_a_local_cluster(executor):
    from fw.framework.errors import FwError
    from fw.framework.executor import make_executor

    with pytest.raises(FwError, match="no address after 'ray:'"):
        make_executor(None, executor)


# ---- found by the hostile pass (notes/guard-table.md) -----------------------------------------------------------


def _raises(f):
    raise ValueError("index 7 is out of range")


def _backwards(f):
    return Features(f.values, f.times[::-1].copy(), "sequence")


def _no_rows(f):
    return Features(f.values[:0], f.times[:0], "sequence")


@pytest.mark.parametrize(
    "change, phrase",
    [
        (_raises, "of the plugin 'test-plugin', failed on episode 'ep0"),
        (_backwards, "gave times that go back (row 1 at"),
        (_no_rows, "gave a sequence of no rows from 30"),
    ],
)
def test_a_plugin_encoder_that_raises_or_turns_its_clock_back_or_empties_the_stream_is_named(
    fw, tmp_path, component, change, phrase
):
    component(
        "encoder",
        "bad-enc",
        type("BadEnc", (_Rewrites,), {"change": staticmethod(change)}),
        tags={"input": "sequence", "output": "same", "trainer": "fit"},
    )
    path = study(tmp_path, "[standardize, bad-enc, {pool: {stats: [mean]}}]")
    flat = refused(fw, "run", path, phrase=("encoder 'bad-enc' (stream 'gripper', encoders[1])", phrase))
    if change is _raises:
        assert "ValueError: index 7 is out of range" in flat


@pytest.mark.parametrize(
    "answer, phrase",
    [
        (lambda n: np.tile([-1.0, 1.5, 0.5], (n, 1)), "gave probabilities outside [0, 1] (from -1 to 1.5)"),
        (lambda n: np.tile([0.5, 0.3, 0.4], (n, 1)), "gave probabilities that sum to 1.2, not 1"),
        (lambda n: np.full((n + 1, 3), 1 / 3), "answers for 4 episodes (one row each is due)"),
        (lambda n: None, "gave a NoneType for 4 episodes"),
    ],
)
def test_a_fit_heads_probabilities_must_be_one_row_per_episode_each_a_distribution(
    fw, tmp_path, component, answer, phrase
):
    component(
        "head",
        "odd-head",
        type("OddHead", (_NanHead,), {"predict_proba": lambda self, X: answer(len(X))}),
        tags={"input": "vector", "steps": False, "trainer": "fit"},
    )
    path = study(tmp_path, "[standardize, {pool: {stats: [mean]}}]", head="odd-head")
    refused(fw, "run", path, phrase=("head 'odd-head' ", phrase, "fix the head"))


class _WideModule(_NanModule):
    def forward(self, x, mask):
        return torch.cat([self.linear(x), x[..., :1]], dim=-1)  # one feature more than its out_dim says


def test_a_trainable_encoder_whose_module_gives_another_size_than_its_out_dim_is_named(fw, tmp_path, component):
    trainable = type("Wide", (_NanTrainable,), {"build": lambda self, in_dim: _WideModule(in_dim)})
    component("encoder", "wide", trainable, tags={"input": "sequence", "output": "sequence", "trainer": "lightning"})
    path = study(tmp_path, "[standardize, wide]", head="{gru: {hidden: 4}}")
    refused(fw, "run", path, phrase="encoder 'wide' (stream 'gripper') built a module whose output has 5 features")


def _saved_model(tmp_path: Path) -> tuple[Path, Path]:
    from fw.framework.compose import compose
    from fw.framework.dataformat import open_dataset
    from fw.framework.pipeline import Pipeline
    from fw.framework.studyfile import load_study

    plan = compose(load_study(study(tmp_path, "[standardize, {pool: {stats: [mean]}}]")))
    data = open_dataset(tmp_path / "ds")
    pipe = Pipeline(plan, data.classes, data.safe_class, seed=0)
    pipe.fit(data.episodes)
    return pipe.save(tmp_path / "model"), tmp_path / "ds" / "episodes" / data.episodes[0].id


def test_fw_monitor_out_that_is_a_file_says_so(fw, tmp_path):
    model, episode = _saved_model(tmp_path)
    (tmp_path / "log").write_text("mine")
    refused(
        fw, "monitor", model, "--source", "replay", episode, "--out", tmp_path / "log", phrase="is a file, not a folder"
    )
    assert (tmp_path / "log").read_text() == "mine"


def test_an_export_into_the_data_set_it_exports_is_refused(fw, tmp_path):
    root = write_dataset(tmp_path / "set", n=3, frames=False)
    refused(fw, "data", "export", "lerobot", root, "--out", root / "episodes" / "out", phrase="inside the data set")
    assert not (root / "episodes" / "out").exists() and fw("data", "check", root)[0] == 0


def test_an_onset_before_the_start_is_refused_by_check_and_never_written(fw, tmp_path):
    import hashlib
    import json

    from fw.framework.datawriter import DatasetWriter
    from fw.framework.errors import DataError
    from conftest import make_episode

    root = write_dataset(tmp_path / "set", n=3, frames=False)
    manifest = json.loads((root / "dataset.json").read_text())
    entry = next(e for e in manifest["episodes"] if e["label"] != "safe")
    doc_path = root / "episodes" / entry["id"] / "episode.json"
    doc = json.loads(doc_path.read_text())
    doc["onset"] = -3.0
    doc_path.write_text(json.dumps(doc))  # its checksum too: a set written so, not a file changed afterwards
    entry["files"]["episode.json"] = hashlib.sha256(doc_path.read_bytes()).hexdigest()
    (root / "dataset.json").write_text(json.dumps(manifest))
    code, out, _ = fw("data", "check", root)
    assert code == 1 and "onset -3 s is before the episode's start" in out
    episode = make_episode(0, "LOC", -1.0, np.random.default_rng(0), frames=False)
    with pytest.raises(DataError, match="onset -1.0 must be a finite number of seconds >= 0"):
        with DatasetWriter(tmp_path / "new", "x", ["safe", "LOC"], "safe") as writer:
            writer.add(episode)


@pytest.mark.parametrize(
    "args, phrase",
    [
        (["--episodes", "1000000000"], "episodes: Input should be less than or equal to 100000"),
        (["--seed", "-1"], "seed: Input should be greater than or equal to 0"),
    ],
)
def test_fw_data_simulate_refuses_an_absurd_count_and_a_negative_seed_at_once(fw, tmp_path, args, phrase):
    refused(fw, "data", "simulate", "--out", tmp_path / "sim", *args, phrase=phrase)
    assert not (tmp_path / "sim").exists()


def test_a_command_killed_while_it_creates_the_sqlite_store_leaves_no_half_made_store(tmp_path, monkeypatch):
    """MLflow creates its tables in many steps; killed among them, the store used to fail every later command
    ("table ... already exists"). The store is made whole beside its place, then moved in."""
    import mlflow.tracking

    from fw.framework.tracking import Tracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    real = mlflow.tracking.MlflowClient

    class KilledMidway(real):  # the tables are being made when the command is interrupted
        def search_experiments(self, *args, **kwargs):
            super().search_experiments(*args, **kwargs)
            raise KeyboardInterrupt

    monkeypatch.setattr(mlflow.tracking, "MlflowClient", KilledMidway)
    with pytest.raises(KeyboardInterrupt):
        Tracker(uri, "x")
    monkeypatch.setattr(mlflow.tracking, "MlflowClient", real)
    assert not (tmp_path / "mlflow.db").exists() and not list(tmp_path.glob(".mlflow.db.creating-*"))
    (tmp_path / ".mlflow.db.creating-1").write_bytes(b"half a store, left by kill -9")
    tracker = Tracker(uri, "x")
    assert tracker.experiment_id and not list(tmp_path.glob(".mlflow.db.creating-*"))


def test_replaying_an_episode_with_an_empty_stream_says_so(fw, tmp_path):
    model, episode = _saved_model(tmp_path)
    gripper = episode / "gripper.csv"
    gripper.write_text(gripper.read_text().splitlines()[0] + "\n")  # the header only
    refused(
        fw, "monitor", model, "--source", "replay", episode, "--out", tmp_path / "m", phrase="stream 'gripper' is empty"
    )


def test_two_imports_at_once_into_one_set_keep_both_episodes(fw, tmp_path, monkeypatch):
    """Both read the manifest, both wrote their episode, the last manifest written won: one episode was left in the
    folder but not in dataset.json. The set is one import's at a time."""
    import threading
    import time

    from fw.framework import datawriter
    from fw.framework.dataformat import open_dataset
    from fw.framework.importing import import_episodes
    from conftest import make_episode

    slow_add = datawriter.DatasetWriter.add

    def add(self, episode, extra=None):
        time.sleep(0.5)  # both imports are inside at once without the lock
        slow_add(self, episode, extra)

    monkeypatch.setattr(datawriter.DatasetWriter, "add", add)
    rng = np.random.default_rng(0)
    episodes = {name: make_episode(i, "LOC", 1.0, rng, frames=False) for i, name in enumerate(["a", "b"])}
    for name, episode in episodes.items():
        episode.id = episode.group = name
    threads = [
        threading.Thread(target=import_episodes, args=(tmp_path / "set", [episode], "safe", "test"))
        for episode in episodes.values()
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(e.id for e in open_dataset(tmp_path / "set").episodes) == ["a", "b"]
    assert fw("data", "check", tmp_path / "set")[0] == 0
