"""`fw data info` and `fw data check`, and runs over data sets with bad episodes."""

from __future__ import annotations


from fw.framework.errors import EXIT_ERROR
from conftest import TESTS, write_dataset

BROKEN = TESTS / "data" / "broken-dataset"


def test_data_info_summarises(fw, tiny_dataset):
    code, out, _ = fw("data", "info", tiny_dataset)
    assert code == 0
    assert "6 episodes" in out and "LOC" in out and "gripper" in out and "16000.0" in out


def test_data_check_passes_a_good_set(fw, tiny_dataset):
    code, out, _ = fw("data", "check", tiny_dataset)
    assert code == 0 and "all 6 episodes are good" in out


def test_data_check_lists_every_bad_episode_and_fails(fw):
    code, out, _ = fw("data", "check", BROKEN)
    assert code == 1
    assert "7 bad episode(s) of 8" in out
    for name in (
        "missing-stream",
        "unreadable-image",
        "unreadable-wav",
        "times-not-increasing",
        "nan-values",
        "unknown-label",
        "checksum-mismatch",
    ):
        assert f"  {name}: " in out


def test_data_check_on_a_folder_without_manifest(fw, tmp_path):
    (tmp_path / "ds" / "bogus").mkdir(parents=True)
    code, _, err = fw("data", "check", tmp_path / "ds")
    assert code == EXIT_ERROR and "has no dataset.json" in err and "Traceback" not in err


def _study(tmp_path, data_path, extra=""):
    path = tmp_path / "s.yaml"
    path.write_text(f"""
name: bad-data
data: {{source: episodes, params: {{path: {data_path}}}}}
streams: {{gripper: {{modality: gripper, encoders: [standardize, pool]}}}}
head: {{mlp: {{hidden: [8]}}}}
train: {{epochs: 2, progress: false}}
protocol: {{seeds: 1, test_size: 0.5, groups: "off"}}
{extra}
""")
    return path


def test_a_run_over_bad_episodes_stops_with_the_list(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=8, classes=("safe", "LOC"))
    (data / "episodes" / "ep003" / "gripper.csv").write_text("t,opening,force\n0.0,nan,1\n")
    code, _, err = fw("run", _study(tmp_path, data))
    assert code == EXIT_ERROR
    assert "1 bad episode(s)" in err and "ep003" in err and "--skip-bad" in err


def test_skip_bad_runs_and_says_how_many_it_skipped(fw, tmp_path):
    data = write_dataset(tmp_path / "ds", n=8, classes=("safe", "LOC"))
    (data / "episodes" / "ep003" / "gripper.csv").write_text("t,opening,force\n0.0,nan,1\n")
    code, out, err = fw("run", _study(tmp_path, data), "--skip-bad")
    assert code == 0, err
    assert "skipped 1 bad episode(s)" in out
