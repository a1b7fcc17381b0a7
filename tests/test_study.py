"""Study files: schema errors, extends, --set, and the broken files under tests/broken_studies."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, TESTS
from fw.framework.errors import EXIT_ERROR, StudyError
from fw.framework.studyfile import apply_override, deep_merge, load_study, override_notes, variant_studies

BROKEN = sorted(p for p in (TESTS / "broken_studies").glob("*.yaml") if p.name != "base.yaml")


def expectations(path: Path) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^# expect: (.*)$", path.read_text(), re.M)]


@pytest.mark.parametrize("path", BROKEN, ids=[p.stem for p in BROKEN])
def test_each_broken_study_is_refused_with_its_message(fw, path):
    expected = expectations(path)
    assert expected, f"{path.name} says nothing about its expected message"
    code, out, err = fw("validate", path)
    assert code == EXIT_ERROR, out
    assert "Traceback" not in err
    flat = " ".join(err.split())
    assert path.name in flat or "study file" in flat
    for phrase in expected:
        assert phrase in flat, f"{phrase!r} not in {flat!r}"


def test_every_ready_study_validates(fw):
    for path in sorted((ROOT / "studies").glob("*.yaml")):
        code, out, err = fw("validate", path)
        # validate runs the components' preflight as fw run does: pretrained weights this machine cannot get
        # (no torch cache, no network) are the one refusal that depends on the machine
        no_weights = code == EXIT_ERROR and "is not in the torch cache" in err and "Traceback" not in err
        assert code == 0 or no_weights, f"{path.name}: {err}"


def test_extends_merges_mappings_and_replaces_lists():
    base = {"train": {"lr": 1e-3, "epochs": 5}, "head": {"lstm": {"hidden": 8}}, "l": [1, 2]}
    child = {"train": {"lr": 1e-4}, "head": {"gru": {}}, "l": [3]}
    assert deep_merge(base, child) == {"train": {"lr": 1e-4, "epochs": 5}, "head": {"gru": {}}, "l": [3]}
    assert deep_merge(base, {"head": {"lstm": {"layers": 1}}})["head"] == {"lstm": {"hidden": 8, "layers": 1}}
    data = {"data": {"source": "sim-tabletop", "params": {"episodes": 70}}}
    assert deep_merge(data, {"data": {"source": "episodes", "params": {"path": "x"}}})["data"] == {
        "source": "episodes",
        "params": {"path": "x"},
    }
    assert deep_merge(data, {"data": {"params": {"seed": 1}}})["data"]["params"] == {"episodes": 70, "seed": 1}


def test_uci_studies_extend_one_base():
    lstm = load_study(ROOT / "studies" / "uci_lp1_lstm.yaml")
    gru = load_study(ROOT / "studies" / "uci_lp1_gru.yaml")
    assert lstm.data == gru.data and lstm.protocol == gru.protocol
    assert (lstm.head.name, gru.head.name) == ("lstm", "gru")


def test_set_overrides_any_field():
    study = load_study(
        ROOT / "studies" / "uci_lp1_lstm.yaml",
        [
            "train.lr=3e-4",
            "protocol.seeds=3",
            "head.lstm.hidden=32",
            "streams.wrench.encoders[0].standardize.eps=0.01",
            "data.params.problems=[lp4]",
        ],
    )
    assert study.train.lr == 3e-4 and study.protocol.seeds == 3 and study.head.params["hidden"] == 32
    assert study.streams["wrench"].encoders[0].params == {"eps": 0.01}
    assert study.data.params["problems"] == ["lp4"]


def test_a_set_that_replaces_what_rows_set_themselves_is_noted_and_one_that_does_not_is_not():
    path = ROOT / "studies" / "online_detect.yaml"
    study = load_study(path, ["detect.detector=hmm-monitor", "protocol.seeds=2", "train.onset_prefixes=[1]"])
    notes = override_notes(study)
    assert len(notes) == 2, notes
    assert notes[0].startswith("--set detect.detector replaces what 8 row(s) set there themselves")
    assert notes[1].startswith("--set train.onset_prefixes replaces what 5 row(s)")
    assert all(v.detect.detector.name == "hmm-monitor" for _, v in variant_studies(study))  # as the note says
    assert override_notes(load_study(path, ["protocol.seeds=2"])) == []
    # a field above a row's indexed path (rows set streams.vision.encoders[1]) is one too
    table = ROOT / "studies" / "table_6_9_transformer.yaml"
    (note,) = override_notes(load_study(table, ["streams.vision.encoders=[efficientnet-lite0, lstm]"]))
    assert note.startswith("--set streams.vision.encoders replaces what 4 row(s)")
    assert override_notes(load_study(table, ["streams.audio.encoders=[mfcc, mfcc-cnn]"])) == []
    # with --rows, only the rows picked count (the others do not run)
    hmm = [label for label in study.variants if label.startswith("HMM monitor")]
    assert len(hmm) == 2
    assert override_notes(study, hmm[:1])[0].startswith("--set detect.detector replaces what 1 row(s)")
    assert override_notes(study, []) == []


def test_set_null_removes_a_field_as_in_a_variant():
    study = load_study(ROOT / "studies" / "clue_ai.yaml", ["streams.vision=null", "streams.audio=null", "explain=null"])
    assert list(study.streams) == ["gripper"] and study.explain.episodes == 0 and not study.explain.per_class
    row = dict(variant_studies(load_study(ROOT / "studies" / "table_6_8_modalities.yaml")))["sp"]
    assert study.streams == row.streams
    raw = {"a": {"x": {"k": 1}, "y": {"k": 2}}}
    apply_override(raw, "a.*.k=null")
    assert raw == {"a": {"x": {}, "y": {}}}


def test_set_errors_name_the_file_and_the_override():
    with pytest.raises(StudyError, match=r"uci_lp1_lstm.yaml: --set train.lr: an override is written path=value"):
        load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["train.lr"])
    with pytest.raises(StudyError, match=r"uci_lp1_lstm.yaml: --set train.lr=fast: Input should be a valid number"):
        load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["train.lr=fast"])
    # nothing after '=' (YAML's null, which removes the field) is refused, not taken as the default unasked
    with pytest.raises(StudyError, match=r"--set protocol.seeds=: no value; give one, or protocol.seeds=null"):
        load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["protocol.seeds="])
    assert load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["protocol.seeds=null"]).protocol.seeds == 10
    with pytest.raises(StudyError, match=r"--set name=#1: no value \(YAML reads '#' .*: quote it, name='#1'\)"):
        load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["name=#1"])  # a YAML comment: null too
    with pytest.raises(StudyError, match=r"--set =: an override needs a field path before '='"):
        load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["="])


def test_a_folder_given_as_the_study_is_named_as_one(tmp_path):
    (tmp_path / "d.yaml").mkdir()
    with pytest.raises(StudyError, match=r"d.yaml' is a folder, not a study file"):
        load_study(tmp_path / "d.yaml")


def test_set_into_a_list_needs_an_existing_item():
    raw = {"streams": {"a": {"encoders": ["x"]}}}
    with pytest.raises(StudyError, match="no list item 3"):
        apply_override(raw, "streams.a.encoders[3].x.k=1")


def test_resolved_study_round_trips_through_yaml(tmp_path):
    study = load_study(ROOT / "studies" / "uci_lp1_lstm.yaml", ["train.lr=3e-4"])
    (tmp_path / "r.yaml").write_text(study.to_yaml())
    again = yaml.safe_load(study.to_yaml())
    assert "extends" not in again and again["train"]["lr"] == 3e-4
    copy = load_study(tmp_path / "r.yaml")
    assert copy.model_dump() == study.model_dump() or copy.data.params["root"] == study.data.params["root"]


def test_yaml_is_loaded_safely(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("name: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(StudyError, match="is not valid YAML"):
        load_study(path)


def test_a_study_copied_elsewhere_still_finds_its_base_among_the_ready_studies(tmp_path):
    copy = tmp_path / "mine.yaml"
    copy.write_text((ROOT / "studies" / "uci_lp1_gru.yaml").read_text())
    study = load_study(copy)
    assert study.head.name == "gru" and study.data.source == "uci-robot-failures"
    assert (
        Path(study.data.params["root"]).resolve()
        == (ROOT / ".." / "shared" / "data" / "uci-robot-execution-failures").resolve()
    )


def test_fw_study_path_is_searched(tmp_path, monkeypatch):
    (tmp_path / "bases").mkdir()
    (tmp_path / "bases" / "b.yaml").write_text((ROOT / "studies" / "uci_base.yaml").read_text())
    (tmp_path / "child.yaml").write_text("extends: b.yaml\nname: child\n")
    monkeypatch.setenv("FW_STUDY_PATH", str(tmp_path / "bases"))
    assert load_study(tmp_path / "child.yaml").name == "child"


def test_rows_pick_a_whole_label_exactly_else_by_text():
    from fw.framework.comparison import picked_rows

    labels = ["sp", "sa", "sv+sp (attention)", "sv+sa+sp (attention)"]
    picked = lambda text: picked_rows([text], labels)  # noqa: E731
    assert picked("sp") == ["sp"] and picked("SA") == ["sa"]
    assert picked("attention") == ["sv+sp (attention)", "sv+sa+sp (attention)"] and picked("sv+sa") == [
        "sv+sa+sp (attention)"
    ]


@pytest.mark.parametrize(
    "assignment",
    ["data.params.path=./sim28", "data.params={path: ./sim28}", "data={source: episodes, params: {path: ./sim28}}"],
)
def test_a_relative_data_path_given_with_set_is_the_working_folders_however_it_is_written(
    assignment, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    raw = {"data": {"source": "episodes", "params": {"path": "/elsewhere"}}}
    apply_override(raw, assignment)
    assert raw["data"]["params"]["path"] == str((tmp_path / "sim28").resolve())
