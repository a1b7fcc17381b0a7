"""Bad, damaged and hostile input: every case ends in one clear error (exit 3), never a traceback, a hang or a
silently wrong result; nothing the user had is deleted."""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
import struct
import wave
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, write_dataset
from fw.framework.errors import EXIT_BAD_EPISODES, EXIT_ERROR, EXIT_USAGE

UCI_STUDY = ROOT / "studies" / "uci_lp1_gru.yaml"


def refused(fw, *args, phrase: str | None = None) -> str:
    code, out, err = fw(*args)
    assert code == EXIT_ERROR, (code, out, err)
    assert "Traceback" not in err and err.startswith("error:")
    assert len(err) < 3000  # a message never prints an unbounded value
    if phrase:
        assert phrase in " ".join(err.split()), err
    return err


# ---- study files ----------------------------------------------------------------------------


def bomb(levels: int = 10) -> str:
    lines = ['    a: &a ["x","x","x","x","x","x","x","x","x","x"]']
    prev = "a"
    for name in "bcdefghijklmnop"[:levels]:
        lines.append(f"    {name}: &{name} [" + ",".join([f"*{prev}"] * 10) + "]")
        prev = name
    return "data:\n  params:\n" + "\n".join(lines) + "\n"


HOSTILE_YAML = {
    "alias-bomb": (bomb(), "alias bomb"),
    "small-alias-bomb": (bomb(4), "alias bomb"),
    "recursive-list": ("data: {params: {a: &a [1, *a]}}\n", "recursive alias"),
    "recursive-map": ("data: {params: &m {a: *m}}\n", "recursive alias"),
    "deep-nesting": ("data: {params: {a: " + "[" * 500 + "]" * 500 + "}}\n", "nested deeper"),
    "deep-mappings": ("data: {params: " + "{a: " * 300 + "1" + "}" * 300 + "}\n", "nested deeper"),
    "duplicate-top-key": ("head: {gru: {hidden: 8}}\nhead: {lstm: {hidden: 8}}\n", "written twice"),
    "duplicate-nested-key": ("train: {lr: 0.1, lr: 0.2}\n", "written twice"),
    "unclosed": ("train: {lr: 0.1\n", "not valid YAML"),
    "python-tag": ("train: !!python/object/apply:os.system ['true']\n", "not valid YAML"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_YAML))
def test_hostile_yaml_is_refused_with_a_clear_error(fw, tmp_path, case):
    text, phrase = HOSTILE_YAML[case]
    path = tmp_path / "s.yaml"
    path.write_text(f"extends: {UCI_STUDY}\n" + text)
    refused(fw, "validate", path, phrase=phrase)


def test_a_study_that_is_not_utf8_names_the_byte(fw, tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(f"extends: {UCI_STUDY}\nname: caf\xe9\n".encode("latin-1"))
    refused(fw, "validate", path, phrase="is not UTF-8 text")


def test_a_huge_study_file_is_refused_unread(fw, tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_text("name: x\n" + "#" * (2 << 20) + "\n")
    refused(fw, "validate", path, phrase="a study file holds at most")


def test_a_long_bad_value_is_shown_cut(fw):
    err = refused(fw, "validate", UCI_STUDY, "--set", "decision=" + "v" * 100_000)
    assert "chars)" in err and len(err) < 2000


BAD_SETS = {
    "train.lr=.inf": "must be a finite number",
    "train.lr=-.inf": "must be a finite number",
    "train.lr=.nan": "must be a finite number",
    "head.gru.hidden=.nan": "must be a finite number",
    "protocol.seeds=yes": "not the boolean true",
    "train.epochs=no": "not the boolean false",
    "head.gru.hidden=on": "not the boolean true",
    "protocol.test_size=true": "not the boolean true",
    "protocol.seeds=0": "greater than or equal to 1",
    "protocol.seeds=1000000": "less than or equal to 1000",
    "protocol.first_seed=-1": "greater than or equal to 0",
    "protocol.first_seed=99999999999": "less than",
    "train.threads=0": "greater than or equal to 1",
    "train.threads=100000": "less than or equal to 1024",
    "train.devices=0": "devices is a count",
    "train.devices=banana": "devices is a count",
    "train.strategy=ddp_magic": "train.strategy",
    "train.accelerator=quantum": "train.accelerator",
    "tracking.experiment='   '": "tracking.experiment",
    "name=" + "n" * 300: "at most 200",
    "data.params.bad key(1)=3": "MLflow takes parameter names",
    "search.seed=-5": "search.seed",
}


@pytest.mark.parametrize("assignment", sorted(BAD_SETS))
def test_bad_set_values_are_refused(fw, assignment):
    refused(fw, "validate", UCI_STUDY, "--set", assignment, phrase=BAD_SETS[assignment])


def test_a_gpu_this_machine_lacks_is_refused_by_validate(fw):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    refused(fw, "validate", UCI_STUDY, "--set", "train.accelerator=gpu", phrase="this machine has none")


def test_a_parameter_value_mlflow_cannot_keep_is_refused(fw, tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text(f"extends: {UCI_STUDY}\ndata: {{params: {{note: '{'x' * 7000}'}}}}\n")
    refused(fw, "validate", path, phrase="MLflow keeps at most 6000")


def test_an_alias_bomb_in_a_set_value_is_refused(fw):
    value = (
        "[&a [1,1,1,1,1,1,1,1,1,1], "
        + ", ".join(f"&{n} [" + ",".join([f"*{p}"] * 10) + "]" for p, n in zip("abcdefg", "bcdefgh"))
        + "]"
    )
    refused(fw, "validate", UCI_STUDY, "--set", f"data.params.x={value}", phrase="alias bomb")


def test_aliases_within_bounds_still_work(fw, tmp_path):
    path = tmp_path / "anchors.yaml"
    path.write_text(f"extends: {UCI_STUDY}\nx-common: &common {{epochs: 3, lr: 0.01}}\n")
    # an unknown top-level field is still refused, but the anchors themselves parse
    refused(fw, "validate", path, phrase="unknown field")
    path.write_text(
        f"extends: {UCI_STUDY}\ntrain: &t {{epochs: 3, lr: 0.01}}\n"
        "search: {params: {train.lr: {type: float, low: 0.001, high: 0.1}}, protocol: {seeds: 1}}\n"
    )
    code, out, err = fw("validate", path)
    assert code == 0, err


# ---- fw validate checks what fw run would refuse --------------------------------------------


def episodes_study(tmp_path: Path, data: Path, extra: str = "") -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(
        f"name: tiny\ndata: {{source: episodes, params: {{path: {data}}}}}\n"
        "streams: {gripper: {modality: gripper, encoders: [standardize, {pool: {stats: [mean, std]}}]}}\n"
        "head: logreg\nprotocol: {seeds: 1, test_size: 0.34, groups: off}\n"
        "train: {progress: false}\n" + extra
    )
    return path


def test_validate_refuses_a_missing_data_root(fw, tmp_path):
    refused(fw, "validate", UCI_STUDY, "--set", f"data.params.root={tmp_path / 'nowhere'}", phrase="not found")
    refused(fw, "validate", episodes_study(tmp_path, tmp_path / "nowhere"), phrase="does not exist")
    refused(fw, "run", episodes_study(tmp_path, tmp_path / "nowhere"), phrase="nowhere does not exist; give the folder")


def test_validate_refuses_a_root_that_is_a_file_or_no_data_set(fw, tmp_path):
    (tmp_path / "file").write_text("x")
    refused(fw, "validate", episodes_study(tmp_path, tmp_path / "file"), phrase="is not a folder")
    (tmp_path / "plain").mkdir()
    refused(fw, "validate", episodes_study(tmp_path, tmp_path / "plain"), phrase="is not an fw data set")
    (tmp_path / "plain" / "dataset.json").write_text("[1, 2]")
    refused(fw, "validate", episodes_study(tmp_path, tmp_path / "plain"), phrase="it holds a JSON list, not an object")


def test_validate_refuses_data_without_episodes_or_with_one_class(fw, tmp_path):
    data = write_dataset(tmp_path / "one", n=4, classes=("safe",))
    refused(fw, "validate", episodes_study(tmp_path, data), phrase="one class only")
    manifest = json.loads((data / "dataset.json").read_text())
    manifest["episodes"] = []
    (data / "dataset.json").write_text(json.dumps(manifest))
    refused(fw, "validate", episodes_study(tmp_path, data), phrase="holds no episodes")


def test_validate_refuses_a_modality_the_data_lacks(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=6, frames=False)
    study = episodes_study(tmp_path, data, "")
    text = study.read_text().replace(
        "streams: {gripper: {modality: gripper, encoders: [standardize, {pool: {stats: [mean, std]}}]}}",
        "streams: {wrench: {modality: wrench, encoders: [standardize, {pool: {stats: [mean]}}]}}",
    )
    study.write_text(text)
    refused(fw, "validate", study, phrase="reads 'wrench', which the episodes")


def test_validate_names_the_share_a_group_split_would_use(fw):
    err = refused(fw, "validate", UCI_STUDY, "--set", "protocol.test_size=0.4")
    # (the share of each seed's group folds: 50-51 %, one episode's difference)
    assert "would put 50%-51% of the episodes in the test side" in err and "protocol.test_size to 0.50" in err


def test_validate_refuses_more_folds_or_test_shares_than_groups(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=24)
    edit_manifest(data, lambda m: [e.update(group=f"g{i // 6}") for i, e in enumerate(m["episodes"])])  # 4 groups
    study = episodes_study(tmp_path, data)
    refused(
        fw,
        "validate",
        study,
        "--set",
        "protocol.groups=auto",
        "--set",
        "protocol.split=kfold",
        "--set",
        "protocol.folds=5",
        phrase="needs at least 5 recording groups",
    )
    refused(
        fw,
        "validate",
        study,
        "--set",
        "protocol.groups=auto",
        "--set",
        "protocol.test_size=0.1",
        phrase="needs at least 10 recording groups",
    )


def test_validate_and_run_agree_on_a_good_tiny_study(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=9)
    code, out, err = fw("validate", episodes_study(tmp_path, data))
    assert code == 0, err
    assert "9 of 3 classes" in " ".join(out.split())


# ---- one episode check for every reader ------------------------------------------------------


def refresh_checksums(root: Path) -> None:
    manifest = json.loads((root / "dataset.json").read_text())
    for e in manifest["episodes"]:
        folder = root / "episodes" / e["id"]
        e["files"] = {
            k: hashlib.sha256((folder / k).read_bytes()).hexdigest()
            for k in e.get("files", {})
            if (folder / k).is_file()
        }
    (root / "dataset.json").write_text(json.dumps(manifest, indent=1))


def edit_manifest(root: Path, change) -> None:
    manifest = json.loads((root / "dataset.json").read_text())
    change(manifest)
    (root / "dataset.json").write_text(json.dumps(manifest, indent=1))


def write_wav(path: Path, frames: int = 8000) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(b"".join(struct.pack("<h", int(8000 * math.sin(i / 8))) for i in range(frames)))


def damage_duplicate(root: Path) -> None:
    edit_manifest(root, lambda m: m["episodes"].append(dict(m["episodes"][0])))


def damage_outside_id(root: Path) -> None:
    outside = root.parent / "outside"
    shutil.move(root / "episodes" / "ep000", outside)
    edit_manifest(root, lambda m: m["episodes"][0].update(id="../../outside"))


def damage_symlinked_file(root: Path) -> None:
    folder = root / "episodes" / "ep000"
    secret = root.parent / "secret.csv"
    shutil.move(folder / "gripper.csv", secret)
    (folder / "gripper.csv").symlink_to(secret)
    refresh_checksums(root)


def damage_symlinked_episode(root: Path) -> None:
    moved = root.parent / "elsewhere"
    shutil.move(root / "episodes" / "ep000", moved)
    (root / "episodes" / "ep000").symlink_to(moved)


def damage_stream_path(root: Path) -> None:
    doc_path = root / "episodes" / "ep000" / "episode.json"
    doc = json.loads(doc_path.read_text())
    shutil.copy(root / "episodes" / "ep000" / "gripper.csv", root.parent / "g.csv")
    doc["streams"]["gripper"]["file"] = "../../../g.csv"
    doc_path.write_text(json.dumps(doc))
    refresh_checksums(root)


def damage_truncated_wav(root: Path) -> None:
    wav = root / "episodes" / "ep000" / "audio.wav"
    data = wav.read_bytes()
    wav.write_bytes(data[: len(data) // 2])
    refresh_checksums(root)


def damage_inf_values(root: Path) -> None:
    csv = root / "episodes" / "ep000" / "gripper.csv"
    lines = csv.read_text().splitlines()
    lines[3] = ",".join([lines[3].split(",")[0], "inf", "1.0"])
    csv.write_text("\n".join(lines) + "\n")
    refresh_checksums(root)


def damage_times(root: Path) -> None:
    csv = root / "episodes" / "ep000" / "gripper.csv"
    lines = csv.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    csv.write_text("\n".join(lines) + "\n")
    refresh_checksums(root)


def damage_columns(root: Path) -> None:
    csv = root / "episodes" / "ep001" / "gripper.csv"
    lines = csv.read_text().splitlines()
    lines[0] = "t,force,opening"
    csv.write_text("\n".join(lines) + "\n")
    doc_path = root / "episodes" / "ep001" / "episode.json"
    doc = json.loads(doc_path.read_text())
    doc["streams"]["gripper"]["columns"] = ["force", "opening"]
    doc_path.write_text(json.dumps(doc))
    refresh_checksums(root)


def damage_header_vs_doc(root: Path) -> None:
    csv = root / "episodes" / "ep000" / "gripper.csv"
    csv.write_text(csv.read_text().replace("t,opening,force", "t,force,opening", 1))
    refresh_checksums(root)


def damage_big_image(root: Path) -> None:
    from PIL import Image

    Image.new("L", (4200, 4200)).save(root / "episodes" / "ep000" / "frames" / "000000.png")
    refresh_checksums(root)


def damage_onset_type(root: Path) -> None:
    doc_path = root / "episodes" / "ep001" / "episode.json"
    doc = json.loads(doc_path.read_text())
    doc["onset"] = "soon"
    doc_path.write_text(json.dumps(doc))
    refresh_checksums(root)


def damage_episode_json_list(root: Path) -> None:
    (root / "episodes" / "ep000" / "episode.json").write_text("[1, 2]")
    refresh_checksums(root)


DAMAGE = {
    "duplicate-id": (damage_duplicate, "listed 2 times"),
    "id-outside": (damage_outside_id, "not a folder name"),
    "symlinked-file": (damage_symlinked_file, "symlink to outside"),
    "symlinked-episode": (damage_symlinked_episode, "is a symlink"),
    "stream-path-outside": (damage_stream_path, "resolves outside the episode folder"),
    "truncated-wav": (damage_truncated_wav, "shorter than its header says"),
    "inf-values": (damage_inf_values, "NaN values (or infinite ones)"),
    "times-not-increasing": (damage_times, "not increasing"),
    "columns-differ": (damage_columns, "the other episodes"),
    "header-vs-episode-json": (damage_header_vs_doc, "are not the ones episode.json names"),
    "image-too-big": (damage_big_image, "beyond the limit"),
    "onset-not-a-number": (damage_onset_type, "'onset' has the wrong type"),
    "episode-json-not-object": (damage_episode_json_list, "must be a JSON object"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_data_check_refuses_each_damage_behind_fresh_checksums(fw, tmp_path, case):
    root = write_dataset(tmp_path / "ds", n=6)
    damage, phrase = DAMAGE[case]
    damage(root)
    code, out, err = fw("data", "check", root)
    assert code == EXIT_BAD_EPISODES, (out, err)
    assert phrase in " ".join(out.split()) and "Traceback" not in err


@pytest.mark.parametrize("case", ["duplicate-id", "truncated-wav", "id-outside"])
def test_run_refuses_the_same_damage(fw, tmp_path, case):
    root = write_dataset(tmp_path / "ds", n=9)
    DAMAGE[case][0](root)
    refused(fw, "run", episodes_study(tmp_path, root), phrase="bad episode")


MANIFEST_DAMAGE = {
    "classes-not-a-list": (lambda m: m.update(classes="safe"), "'classes' must be"),
    "class-name-with-slash": (lambda m: m.update(classes=["safe", "a/b"]), "'classes' must be"),
    "no-episodes-key": (lambda m: m.pop("episodes"), "'episodes' must be"),
    "episode-without-id": (lambda m: m["episodes"][0].pop("id"), "episodes[0]' must be"),
    "id-a-number": (lambda m: m["episodes"][0].update(id=7), "episodes[0]' must be"),
    "files-a-list": (lambda m: m["episodes"][0].update(files=["a"]), "episodes[0].files' must be"),
    "safe-class-missing": (lambda m: m.pop("safe_class"), "'safe_class' must be"),
    "modalities-a-string": (lambda m: m.update(modalities="frames"), "'modalities' must be"),
}


@pytest.mark.parametrize("case", sorted(MANIFEST_DAMAGE))
def test_a_manifest_with_missing_keys_or_wrong_types_is_one_clear_error(fw, tmp_path, case):
    root = write_dataset(tmp_path / "ds", n=3)
    change, phrase = MANIFEST_DAMAGE[case]
    edit_manifest(root, change)
    refused(fw, "data", "check", root, phrase=phrase)
    refused(fw, "data", "info", root, phrase=phrase)


def test_a_manifest_that_is_not_an_object_or_not_utf8(fw, tmp_path):
    root = write_dataset(tmp_path / "ds", n=3)
    (root / "dataset.json").write_text("[]")
    refused(fw, "data", "check", root, phrase="not an fw episode manifest")
    (root / "dataset.json").write_bytes(b"\xff\xfe{")
    refused(fw, "data", "check", root, phrase="not valid JSON")


# ---- nothing the user had is deleted ----------------------------------------------------------


def test_a_failed_import_into_a_foreign_folder_keeps_every_file(fw, tmp_path):
    keep = tmp_path / "keep"
    (keep / "sub").mkdir(parents=True)
    (keep / "sub" / "important.txt").write_text("keep")
    refused(fw, "data", "import", "files", "--out", keep, tmp_path / "missing.gif", phrase="not empty")
    assert (keep / "sub" / "important.txt").read_text() == "keep"
    write_wav(tmp_path / "a.wav")
    refused(fw, "data", "import", "files", "--out", keep, tmp_path / "a.wav", phrase="not an fw data set")
    assert sorted(p.name for p in keep.rglob("*")) == ["important.txt", "sub"]


def test_a_failed_import_into_the_working_folder_deletes_nothing(fw, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    refused(fw, "data", "import", "files", "--out", ".", tmp_path / "missing.gif")
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_failed_import_removes_only_the_folders_it_made(fw, tmp_path):
    write_wav(tmp_path / "a.wav")
    (tmp_path / "bad.wav").write_bytes(b"RIFF....not a wav")
    refused(
        fw,
        "data",
        "import",
        "files",
        "--out",
        tmp_path / "new" / "deeper" / "ds",
        tmp_path / "a.wav",
        tmp_path / "bad.wav",
    )
    assert not (tmp_path / "new").exists()
    (tmp_path / "empty").mkdir()
    refused(fw, "data", "import", "files", "--out", tmp_path / "empty", tmp_path / "a.wav", tmp_path / "bad.wav")
    assert (tmp_path / "empty").is_dir() and not any((tmp_path / "empty").iterdir())


def test_a_failed_import_into_a_data_set_keeps_its_episodes(fw, tmp_path):
    write_wav(tmp_path / "a.wav")
    write_wav(tmp_path / "b.wav")
    (tmp_path / "bad.wav").write_bytes(b"RIFF....not a wav")
    assert fw("data", "import", "files", "--out", tmp_path / "ds", tmp_path / "a.wav")[0] == 0
    before = (tmp_path / "ds" / "dataset.json").read_text()
    refused(fw, "data", "import", "files", "--out", tmp_path / "ds", tmp_path / "b.wav", tmp_path / "bad.wav")
    assert (tmp_path / "ds" / "dataset.json").read_text() == before
    assert sorted(p.name for p in (tmp_path / "ds" / "episodes").iterdir()) == ["a"]


def test_an_out_that_is_a_file_is_refused(fw, tmp_path):
    (tmp_path / "f").write_text("x")
    write_wav(tmp_path / "a.wav")
    refused(fw, "data", "import", "files", "--out", tmp_path / "f", tmp_path / "a.wav", phrase="is a file")
    assert (tmp_path / "f").read_text() == "x"


def test_simulate_refuses_a_foreign_non_empty_folder(fw, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    refused(fw, "data", "simulate", "--out", tmp_path / "mine", "--episodes", "1", phrase="not empty")
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "x"


# ---- fw predict and saved models ---------------------------------------------------------------


@pytest.fixture
def tiny_model(tmp_path, capsys):
    """A logistic-regression model (no training loop) saved by fw run on a tiny written set."""
    from fw.framework.runner import run
    from fw.framework.studyfile import load_study

    data = write_dataset(tmp_path / "train", n=9, frames=False)
    result = run(load_study(episodes_study(tmp_path, data)), console=None)
    root = Path(result.artifact_uri.removeprefix("file://")).parent.parent
    (model,) = root.glob("*/artifacts/model")
    capsys.readouterr()  # the run's table is not the output of the commands under test
    return model, data


def test_predict_never_reports_nan_and_json_is_valid(fw, tmp_path, tiny_model):
    model, data = tiny_model
    code, out, err = fw("predict", model, data / "episodes" / "ep000", "--json")
    assert code == 0, err
    rows = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert all(math.isfinite(p) for p in rows[0]["probabilities"].values())
    bad = tmp_path / "bad"
    shutil.copytree(data / "episodes" / "ep000", bad)
    csv = bad / "gripper.csv"
    lines = csv.read_text().splitlines()
    lines[2] = ",".join([lines[2].split(",")[0], "inf", "nan"])
    csv.write_text("\n".join(lines) + "\n")
    err = refused(fw, "predict", model, bad, "--json", phrase="NaN values")
    assert "nan" not in err.split("NaN values")[0].lower().replace(str(bad).lower(), "")


def test_predict_refuses_duplicate_episodes(fw, tiny_model):
    model, data = tiny_model
    refused(fw, "predict", model, data / "episodes" / "ep000", data / "episodes" / "ep000", phrase="more than once")


def test_predict_matches_csv_columns_by_name(fw, tmp_path, tiny_model):
    model, data = tiny_model
    ep = data / "episodes" / "ep001"
    code, out, err = fw("predict", model, ep, "--json")
    assert code == 0, err
    expected = json.loads(out)[0]["probabilities"]
    swapped = tmp_path / "swapped"
    shutil.copytree(ep, swapped)
    rows = [line.split(",") for line in (swapped / "gripper.csv").read_text().splitlines()]
    (swapped / "gripper.csv").write_text("\n".join(",".join([r[0], r[2], r[1], "7"]) for r in rows) + "\n")
    (swapped / "gripper.csv").write_text((swapped / "gripper.csv").read_text().replace(",7\n", ",extra\n", 1))
    doc = json.loads((swapped / "episode.json").read_text())
    doc["streams"]["gripper"]["columns"] = ["force", "opening", "extra"]
    (swapped / "episode.json").write_text(json.dumps(doc))
    code, out, err = fw("predict", model, swapped, "--json")
    assert code == 0, err
    got = json.loads(out)[0]["probabilities"]
    assert got == pytest.approx(expected)  # the same episode, columns reordered and one added: the same answer
    renamed = tmp_path / "renamed"
    shutil.copytree(ep, renamed)
    (renamed / "gripper.csv").write_text((renamed / "gripper.csv").read_text().replace("t,opening,force", "t,a,force"))
    doc = json.loads((renamed / "episode.json").read_text())
    doc["streams"]["gripper"]["columns"] = ["a", "force"]
    (renamed / "episode.json").write_text(json.dumps(doc))
    refused(fw, "predict", model, renamed, phrase="lacks the column(s) opening")


def test_a_tampered_model_folder_names_the_file_and_loads_no_pickle(fw, tmp_path, tiny_model):
    import pickle

    model, data = tiny_model
    episode = data / "episodes" / "ep000"

    class Boom:
        def __reduce__(self):
            return (Path.write_text, (tmp_path / "PWNED", "x"))

    cases = {
        "pipeline.json": lambda f: (f / "pipeline.json").write_text("{not json"),
        "pipeline.json ": lambda f: (f / "pipeline.json").write_text(json.dumps({"study": 3})),
        "encoders.npz": lambda f: np.savez(f / "encoders.npz", evil=np.array([Boom()], dtype=object)),
        "model.pt": lambda f: (f / "model.pt").write_bytes(pickle.dumps(Boom())),
    }
    for name, tamper in cases.items():
        folder = tmp_path / f"model-{len(name)}-{name.strip()}"
        shutil.copytree(model, folder)
        tamper(folder)
        err = refused(fw, "predict", folder, episode, phrase=name.strip())
        assert "weights_only" not in err and "allow_pickle" not in err and "trusted" not in err
        assert not (tmp_path / "PWNED").exists()


def test_a_foreign_folder_is_no_model(fw, tmp_path, tiny_model):
    _, data = tiny_model
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "pipeline.json").write_text(
        json.dumps({"study": {"name": "x"}, "classes": ["a"], "safe_class": "a", "seed": 0, "encoder_states": {}})
    )
    refused(fw, "predict", tmp_path / "foreign", data / "episodes" / "ep000", phrase="encoders.npz")


# ---- exit codes -----------------------------------------------------------------------------------


def test_fw_errors_exit_3_and_usage_errors_exit_2(fw, tmp_path):
    with pytest.raises(SystemExit) as usage:
        fw("validate")
    assert usage.value.code == EXIT_USAGE == 2
    assert fw("validate", tmp_path / "none.yaml")[0] == EXIT_ERROR == 3


# ---- runs: kill -9, --resume while alive, concurrent first use, a full disk ----------------------

import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402


HOLDER = """
import os, signal, sys, time
from fw.framework.tracking import Tracker
uri, experiment, config, how = sys.argv[1:5]
tracker = Tracker(uri, experiment)
with tracker.run("held", tags={"fw.kind": "run", "fw.config": config}) as parent:
    with tracker.run("seed0", parent=parent, tags={"fw.split": "seed0"}):
        print(parent, flush=True)
        if how == "kill9":
            os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(600)
"""


def hold_a_run(tmp_path: Path, experiment: str, config: str, how: str) -> tuple[subprocess.Popen, str]:
    """A process that opens a parent and a split run, then dies by kill -9 (how=kill9) or stays (how=stay)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, f"sqlite:///{tmp_path / 'mlflow.db'}", experiment, config, how],
        stdout=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    return proc, proc.stdout.readline().strip()


def statuses(tmp_path: Path, experiment: str) -> dict[str, str]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name(experiment)
    return {r.info.run_name: r.info.status for r in client.search_runs([exp.experiment_id])}


def test_runs_of_a_process_killed_with_kill_9_are_failed_at_the_next_start(tmp_path):
    from fw.framework.tracking import Tracker

    proc, parent = hold_a_run(tmp_path, "exp", "c0ffee", "kill9")
    assert proc.wait(timeout=120) == -signal.SIGKILL and parent
    assert statuses(tmp_path, "exp") == {"held": "RUNNING", "seed0": "RUNNING"}  # what kill -9 leaves
    Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "exp")  # the next start
    assert statuses(tmp_path, "exp") == {"held": "FAILED", "seed0": "FAILED"}


def test_resume_refuses_while_the_first_run_is_alive_and_resumes_after_it_died(fw, tmp_path):
    from fw.framework.runner import config_hash
    from fw.framework.studyfile import load_study

    data = write_dataset(tmp_path / "ds", n=9, frames=False)
    study = episodes_study(tmp_path, data)
    loaded = load_study(study)
    proc, parent = hold_a_run(tmp_path, loaded.name, config_hash(loaded), "stay")
    try:
        err = refused(fw, "run", study, "--resume", phrase="is still running in process")
        assert parent in err and "twice" in err
        assert statuses(tmp_path, loaded.name)["held"] == "RUNNING"
    finally:
        proc.kill()
        proc.wait(timeout=60)
    code, out, err = fw("run", study, "--resume")
    assert code == 0, err
    assert f"resuming run {parent}" in " ".join(out.split())
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name(loaded.name).experiment_id])
    # the killed split is FAILED, the resumed parent FINISHED with the split run again
    assert sorted((r.info.run_name, r.info.status) for r in runs) == [
        ("held", "FINISHED"),
        ("seed0", "FAILED"),
        ("seed0", "FINISHED"),
    ]


def test_two_runs_at_once_in_a_fresh_folder_both_succeed(tmp_path):
    data = write_dataset(tmp_path / "ds", n=9, frames=False)
    study = episodes_study(tmp_path, data)
    exe = str(Path(sys.executable).with_name("fw"))
    procs = [
        subprocess.Popen(
            [exe, "run", str(study)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outputs]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("tiny").experiment_id])
    assert [r.info.status for r in runs] == ["FINISHED"] * 4  # two parents, one split each


def test_a_full_disk_ends_with_a_clear_message_and_the_run_failed(fw, tmp_path, monkeypatch):
    import errno
    from fw.framework import runner

    data = write_dataset(tmp_path / "ds", n=9, frames=False)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "mlruns" / "x.npz"))

    monkeypatch.setattr(runner, "run_split", full)
    err = refused(fw, "run", episodes_study(tmp_path, data), phrase="No space left on device")
    assert "x.npz" in err
    assert set(statuses(tmp_path, "tiny").values()) == {"FAILED"}


def test_a_validation_share_the_groups_cannot_give_is_said_with_its_share(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=12)  # 6 recording groups of 2
    study = tmp_path / "gru.yaml"
    study.write_text(
        f"name: tiny-gru\ndata: {{source: episodes, params: {{path: {data}}}}}\n"
        "streams: {gripper: {modality: gripper, encoders: [standardize]}}\nhead: {gru: {hidden: 4}}\n"
        "protocol: {seeds: 1, test_size: 0.34, groups: auto}\n"
        "train: {epochs: 1, val_fraction: 0.15, progress: false}\n"
    )
    code, out, err = fw("validate", study)
    assert code == 0, err
    flat = " ".join(out.split())
    share = re.search(r"note: train\.val_fraction 0\.15: the group-aware validation split .* holds out (\d+)%", flat)
    assert share and abs(int(share[1]) - 15) > 5, flat  # a share of whole groups, said as it is (here 25 %)


def test_output_read_by_a_pipe_that_closes_early_ends_quietly(tmp_path):
    """`fw validate study.yaml | head -1`: the reader goes away; fw stops without a traceback or a hint about
    disk space (before, it said "cannot read or write: Broken pipe (free some space ...)")."""
    import subprocess
    import sys

    study = Path(__file__).resolve().parents[1] / "studies" / "clue_ai_steps.yaml"
    proc = subprocess.Popen(
        [str(Path(sys.executable).with_name("fw")), "validate", str(study)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    proc.stdout.close()  # before fw has written anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) != 0
    assert "Traceback" not in err and "free some space" not in err, err


def test_a_layer_larger_than_the_memory_is_one_clear_line_and_the_run_failed(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=9, frames=False)
    study = tmp_path / "huge.yaml"
    study.write_text(
        f"name: tiny\ndata: {{source: episodes, params: {{path: {data}}}}}\n"
        "streams: {gripper: {modality: gripper, encoders: [standardize]}}\n"
        "head: {gru: {hidden: 4, project: 1000000000000}}\n"  # a 1e12-wide projection: terabytes
        "protocol: {seeds: 1, test_size: 0.34, groups: off}\ntrain: {epochs: 1, progress: false}\n"
    )
    err = refused(fw, "run", study, phrase="out of memory")
    assert "GiB asked for at once" in err and "project" in err and "Traceback" not in err
    assert set(statuses(tmp_path, "tiny").values()) == {"FAILED"}


def test_a_group_aware_holdout_with_more_folds_than_any_class_has_episodes_says_what_to_set(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=9, frames=False)  # 3 episodes of each class, in recording groups
    study = episodes_study(tmp_path, data).read_text().replace("test_size: 0.34, groups: off", "test_size: 0.2")
    (tmp_path / "study.yaml").write_text(study)
    for verb in ("validate", "run"):
        refused(fw, verb, tmp_path / "study.yaml", phrase="the largest has 3. Set protocol.test_size to 0.33")
