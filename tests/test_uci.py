"""The UCI Robot Execution Failures plugin reads any of LP1-LP5 and groups repeated recordings."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import UCI
from fw.framework.errors import DataError
from fw.plugins.datasets.uci import UciConfig, UciRobotFailures, parse


def open_uci(root, problems):
    return UciRobotFailures(UciConfig(root=str(root), problems=problems)).open(root)


def test_lp1_counts_match_the_readme():
    data = open_uci(UCI, ["lp1"])
    counts = {c: data.labels.count(c) for c in data.classes}
    assert counts == {"normal": 21, "collision": 17, "fr_collision": 16, "obstruction": 34}
    ep = data.episodes[0]
    wrench = ep.streams["wrench"]
    assert wrench.data.shape == (15, 6) and wrench.columns == ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]
    assert wrench.times[0] == 0 and wrench.times[-1] == pytest.approx(0.315)
    assert data.safe_class == "normal" and data.classes[0] == "normal"


def test_lp4_counts_and_the_repeated_recording():
    data = open_uci(UCI, ["lp4"])
    assert len(data.episodes) == 117
    assert {c: data.labels.count(c) for c in data.classes} == {"normal": 24, "collision": 72, "obstruction": 21}
    groups = data.groups
    assert len(set(groups)) == 116  # one recording appears twice in LP4


def test_any_of_the_five_files_parses(tmp_path):
    # LP2, LP3 and LP5 are not at hand; write files in the original format with their class names
    rng = np.random.default_rng(0)
    names = {
        "lp2": ["normal", "front_col", "back_col"],
        "lp3": ["ok", "slightly_moved", "lost"],
        "lp5": ["normal", "bottom_collision", "collision_in_part", "right_collision"],
    }
    for problem, classes in names.items():
        with open(tmp_path / f"{problem}.data.txt", "w") as f:
            for c in classes * 2:
                f.write(f"{c}\n")
                for row in rng.integers(-300, 300, (15, 6)):
                    f.write("\t" + "\t".join(map(str, row)) + "\n")
                f.write("\n\n")
        data = open_uci(tmp_path, [problem])
        assert sorted(set(data.labels)) == sorted(classes) and len(data.episodes) == 2 * len(classes)


def test_a_malformed_file_names_the_line(tmp_path):
    (tmp_path / "lp1.data.txt").write_text("normal\n\t1\t2\t3\n")
    with pytest.raises(DataError, match=r"lp1.data.txt: line 2: expected 6 values"):
        open_uci(tmp_path, ["lp1"])
    assert parse("normal\n" + "\t1\t2\t3\t4\t5\t6\n" * 15, "x")[0][1].shape == (15, 6)


def test_a_missing_file_says_where_to_point(tmp_path):
    with pytest.raises(DataError, match="set data.params.root"):
        open_uci(tmp_path, ["lp3"])
