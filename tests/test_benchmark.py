"""The benchmark: development and test draws, the guard on the test draws, `fw benchmark` and its leaderboard page."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, write_dataset
from fw.framework.benchmark import load_benchmark, read_rows, render
from fw.framework.errors import FwError
from test_draws import DRAWS_STUDY, write

BENCH = load_benchmark()


def test_the_test_draws_are_no_development_draws_and_no_study_reads_them():
    for level in BENCH.levels.values():
        assert not set(level.development) & set(level.test)
    tests = {d for level in BENCH.levels.values() for d in level.test}
    for path in (ROOT / "studies").rglob("*.yaml"):
        seeds = {int(s) for s in re.findall(r"\bseed: (\d+)", path.read_text())}
        assert not seeds & tests, path


def _on_test_draw(tmp_path, **protocol):
    doc = {
        **DRAWS_STUDY,
        "data": {
            **DRAWS_STUDY["data"],
            "params": {**DRAWS_STUDY["data"]["params"], "seed": BENCH.levels["standard"].test[0]},
        },
        "protocol": {"split": "kfold", "folds": 2, "seeds": 1, **protocol},
        "variants": {"a": {}, "b": {"head": {"mlp": {"hidden": [4]}}}},
    }
    return write(tmp_path, doc)


def test_rows_and_tuning_on_a_test_draw_are_refused_unless_final(fw, tmp_path):
    study = _on_test_draw(tmp_path)
    for args in (("run", study, "--rows", "a"), ("tune", study)):
        code, out, err = fw(*args)
        assert code == 3 and "test draws" in err and "--final" in err and len(err.strip().splitlines()) == 1, err
    # protocol.draws touching a test draw is refused too; development draws are not
    code, _, err = fw("tune", _on_test_draw(tmp_path, draws=[BENCH.levels["standard"].test[1], 5]))
    assert code == 3 and "test draws" in err
    code, _, err = fw("tune", _on_test_draw(tmp_path, draws=BENCH.levels["standard"].development))
    assert "test draws" not in err  # refused later, for its missing search block
    code, _, err = fw("tune", study, "--final")
    assert "test draws" not in err and "search" in err


def test_only_the_rows_a_run_picks_are_checked(fw, tmp_path):
    on_test = {"data.params.seed": BENCH.levels["standard"].test[0]}
    doc = {
        **DRAWS_STUDY,
        "protocol": {"split": "kfold", "folds": 2, "seeds": 1},
        "variants": {"dev": {}, "probe": on_test},
    }
    study = write(tmp_path, doc)
    for args in (("run", study), ("run", study, "--rows", "probe")):
        code, _, err = fw(*args)
        assert code == 3 and "(row 'probe') reads the benchmark's test draws" in err, err
    doc["variants"]["probe 2"] = {"data.params.seed": BENCH.levels["standard"].test[1]}  # two of three rows
    for args in (("run", write(tmp_path, doc)), ("run", write(tmp_path, doc), "--rows", "probe", "probe 2")):
        code, _, err = fw(*args)  # both named with both their draws, and not "every row" when only they are picked
        says = f"(rows 'probe', 'probe 2') reads the benchmark's test draws {sorted(BENCH.levels['standard'].test[:2])}"
        assert code == 3 and says in err, err
    code, out, err = fw("run", study, "--rows", "dev", "--tracking-uri", f"sqlite:///{tmp_path / 'r.db'}")
    assert code == 0 and "test draws" not in err, err  # the row on the test draw does not run


TEST = BENCH.levels["standard"].test
_WHOLE_DATA = {**DRAWS_STUDY["data"], "params": {**DRAWS_STUDY["data"]["params"], "seed": TEST[0]}}


@pytest.mark.parametrize(
    "search, says",
    [  # a search that reaches a test draw through its values, not its study
        (
            {"params": {"data.params.seed": {"type": "int", "low": TEST[0] - 3, "high": TEST[0] + 5}}},
            f"(its search can draw data.params.seed={TEST[0]})",
        ),
        (
            {"params": {"data.params.seed": {"type": "categorical", "choices": [1, TEST[-1]]}}},
            f"(its search can draw data.params.seed={TEST[-1]})",
        ),
        (
            {"protocol": {"split": "kfold", "folds": 2, "seeds": 1, "draws": [1, TEST[1]]}},
            "(its search's protocol, search.protocol)",
        ),
        ({"params": {"data.params.seed": {"type": "float", "low": TEST[0] - 0.5, "high": TEST[0] + 0.5}}}, "seed="),
        ({"params": {"data.params.seed": {"type": "categorical", "choices": [0, f"0{TEST[0]}"]}}}, f"'0{TEST[0]}'"),
        (  # a whole data block as the searched value
            {"params": {"data": {"type": "categorical", "choices": [_WHOLE_DATA]}}},
            "(its search can draw data={",
        ),
    ],
)
def test_tuning_that_can_draw_a_test_draw_is_refused_unless_final(fw, tmp_path, search, says):
    one = {"split": "kfold", "folds": 2, "seeds": 1}  # (one set: its seed is the draw)
    doc = {**DRAWS_STUDY, "protocol": one, "search": {"metric": "f1_weighted", "params": {}, **search}}
    code, _, err = fw("tune", write(tmp_path, doc), "--trials", "1")
    assert code == 3 and "test draws" in err and says in err and len(err.strip().splitlines()) == 1, err
    code, out, err = fw("validate", write(tmp_path, doc))
    noted = code == 0 and "note: fw tune: mini-draws" in out and says in out  # (valid: only tuning it needs --final)
    assert noted or (code == 3 and "does not make a valid study" in err), out + err  # (a float range over a seed)
    # a seed range beside the test draws is not refused for them
    doc["search"] = {"metric": "f1_weighted", "params": {"data.params.seed": {"type": "int", "low": 1, "high": 3}}}
    code, _, err = fw("tune", write(tmp_path, doc), "--trials", "0")
    assert "test draws" not in err


def test_any_run_or_ablation_on_a_test_draw_needs_final(fw, tmp_path):
    study = _on_test_draw(tmp_path)
    code, out, _ = fw("validate", _on_test_draw(tmp_path, draws=[1, TEST[0]]))
    assert (
        code == 0
        and f"draws 1, {TEST[0]}" in out
        and "note: fw run: mini-draws (every row) reads the benchmark's test" in out  # (both rows, not the first)
    )
    for args in (("run", study), ("ablate", study), ("run", study, "--set", f'data.params.seed="0{TEST[0]}"')):
        code, _, err = fw(*args)
        assert code == 3 and f"{args[0]}: mini-draws" in err and "--final" in err, err
    plain = {**DRAWS_STUDY, "protocol": {"split": "kfold", "folds": 2, "seeds": 1}}
    code, out, err = fw(
        "run",
        write(tmp_path, plain),
        "--set",
        f"data.params.seed={TEST[0]}",
        "--final",
        "--tracking-uri",
        f"sqlite:///{tmp_path / 'f.db'}",
    )
    assert code == 0 and "f1_weighted" in out, err  # --final alone: the one final run


def test_a_folder_the_simulator_wrote_of_a_test_draw_is_a_test_draw(fw, tmp_path):
    code, _, err = fw(
        "data", "simulate", "--out", tmp_path / "d", "--episodes", "4", "--classes", "safe", "DIS",
        "--proportions", "uniform", "--image-size", "32", "--seed", str(BENCH.levels["hard"].test[0]),
        "--difficulty", "hard",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["sim"]["params"]["difficulty"] == "hard"
    doc = {**DRAWS_STUDY, "data": {"source": "episodes", "params": {"path": "d"}}}
    doc["protocol"] = {"split": "kfold", "folds": 2, "seeds": 1}
    code, _, err = fw("run", write(tmp_path, doc))
    assert code == 3 and len(err.strip().splitlines()) == 1, err
    assert f"test draws [{BENCH.levels['hard'].test[0]}] of level hard (its folder " in err and "--final" in err
    manifest = json.loads((tmp_path / "d" / "dataset.json").read_text())
    manifest["sim"]["params"]["seed"] = f"0{BENCH.levels['hard'].test[0]}"  # (read as the data set reads a seed)
    (tmp_path / "d" / "dataset.json").write_text(json.dumps(manifest))
    code, out, _ = fw("validate", write(tmp_path, doc))
    assert (
        code == 0
        and f"note: fw run: mini-draws reads the benchmark's test draws [{BENCH.levels['hard'].test[0]}]" in out
    )
    # a folder of a development draw is not refused
    manifest["sim"]["params"]["seed"] = BENCH.levels["hard"].development[0]
    (tmp_path / "d" / "dataset.json").write_text(json.dumps(manifest))
    code, _, err = fw("validate", write(tmp_path, doc))
    assert code == 0 and "test draws" not in err, err


def test_benchmark_refuses_what_it_cannot_run(fw, tmp_path):
    code, _, err = fw("benchmark", write(tmp_path, DRAWS_STUDY), "--level", "extreme")
    assert code == 3 and "no level 'extreme'" in err and "easy, standard, hard" in err
    write_dataset(tmp_path / "data", n=6)
    code, _, err = fw(
        "benchmark",
        write(tmp_path, {**DRAWS_STUDY, "data": {"source": "episodes", "params": {"path": str(tmp_path / "data")}}}),
    )
    assert code == 3 and "the benchmark's draws are of sim-tabletop" in err and "Traceback" not in err
    code, _, err = fw("benchmark")
    assert code == 3 and "--render" in err
    code, _, err = fw("benchmark", write(tmp_path, DRAWS_STUDY), "--level", "")
    assert code == 3 and "no level ''" in err
    code, _, err = fw("benchmark", write(tmp_path, DRAWS_STUDY), "--rows", "a")
    assert code == 3 and "has none" in err
    damaged = tmp_path / "damaged.json"
    damaged.write_text('[{"method": "m", "lev')
    code, out, err = fw("benchmark", write(tmp_path, DRAWS_STUDY), "--leaderboard", damaged)
    assert code == 3 and "not a leaderboard" in err and "splits" not in out  # refused before any run
    code, _, err = fw("benchmark", "--render", "--workers", "2", "--leaderboard", tmp_path / "b.json")
    assert code == 3 and "runs nothing" in err and "Traceback" not in err
    # a row that removes the data's parameters would escape the level's --set: refused, the other row is not
    rows = {**DRAWS_STUDY, "variants": {"ok": {}, "bare": {"data.params": None}}}
    code, out, err = fw("benchmark", write(tmp_path, rows), "--level", "hard", "--leaderboard", tmp_path / "r.json")
    assert code == 3 and "(row 'bare') would not run at level hard" in err and "splits" not in out, err
    code, _, err = fw("benchmark", write(tmp_path, rows), "--rows", "ok", "--leaderboard", tmp_path / "r.json")
    assert "would not run" not in err


def test_benchmark_writes_a_leaderboard_row_and_its_page(fw, tmp_path):
    board = tmp_path / "board.json"
    doc = {**DRAWS_STUDY, "protocol": {"split": "kfold", "folds": 2, "seeds": 1, "draws": [1, 2]}}
    code, out, err = fw(
        "benchmark",
        write(tmp_path, doc),
        "--level",
        "standard",
        "--leaderboard",
        board,
        "--tracking-uri",
        f"sqlite:///{tmp_path / 'b.db'}",
    )
    assert code == 0, err
    assert "note: the study's protocol.draws: [1, 2] gives way to fw benchmark's level standard" in err
    assert "data.params.difficulty" not in err  # (the study names no level: nothing to say)
    rows = json.loads(board.read_text())
    assert len(rows) == 1
    row = rows[0]
    assert row["method"] == "mini-draws" and row["level"] == "standard"
    assert row["data"]["draws"] == BENCH.levels["standard"].test and row["splits"] == 2 * len(row["data"]["draws"])
    assert set(row["case"]["per_class"]) == {"safe", "DIS"} and row["case"]["between_draws_std"] is not None
    assert row["parameters"]["trained"] > 0 and "train_s" in row["time_s"] and row["commit"]
    page = board.with_suffix(".md").read_text()
    assert "## standard" in page and "| mini-draws |" in page and "## hard" in page
    # the draws x splits as tasks of 2 workers: the same row
    again = tmp_path / "again.json"
    code, out, err = fw(
        "benchmark",
        write(tmp_path, doc),
        "--leaderboard",
        again,
        "--workers",
        "2",
        "--tracking-uri",
        f"sqlite:///{tmp_path / 'w.db'}",
    )
    assert code == 0 and "splits run on local pool" in out, err
    (parallel,) = json.loads(again.read_text())
    assert parallel["case"] == row["case"] and parallel["splits"] == row["splits"]
    # the development draws: their figure beside the test row, not a row of its own
    code, out, err = fw(
        "benchmark",
        write(tmp_path, doc),
        "--development",
        "--leaderboard",
        board,
        "--tracking-uri",
        f"sqlite:///{tmp_path / 'dev.db'}",
    )
    assert code == 0 and "not ranked" in out, err
    test_row, dev_row = json.loads(board.read_text())
    assert dev_row["draws_kind"] == "development" and dev_row["data"]["draws"] == BENCH.levels["standard"].development
    assert test_row == row
    page = board.with_suffix(".md").read_text()
    assert page.count("| mini-draws |") == 1
    dev_draws = ", ".join(map(str, BENCH.levels["standard"].development))
    assert f"{100 * dev_row['case']['f1_weighted']:.2f} ± {100 * dev_row['case']['std']:.2f} (draws {dev_draws}" in page
    # the same method again replaces its row; --render rewrites the page from the JSON alone
    board.with_suffix(".md").unlink()
    code, out, err = fw("benchmark", "--render", "--leaderboard", board)
    assert code == 0 and "| mini-draws |" in board.with_suffix(".md").read_text()


def test_the_page_ranks_rows_best_first():
    rows = [
        _row(method=m, case={"f1_weighted": f, "std": 0.01, "per_class": {}})
        for m, f in (("worse", 0.5), ("better", 0.8))
    ]
    page = render(rows, BENCH)
    assert page.index("| better |") < page.index("| worse |")
    # a row from before fitted classifiers were counted holds 0 trained parameters: not a count
    counted = render(
        [_row(parameters={"trained": 129, "fixed": 0}), _row(method="old", parameters={"trained": 0})], BENCH
    )
    assert "| 129 / 0 |" in counted and "| not counted / - |" in counted
    # an online row shows the share its detector found beside its delay and false alarms
    online = {"online_detection_rate": 0.3722, "online_delay_median_s": 1.5239, "online_false_alarm_rate": 0.025}
    assert "| 37.22 %, 1.52 s, 2.50 % |" in render([_row(online=online)], BENCH)


def test_shipped_leaderboard_page_is_the_render_of_its_json():
    board = ROOT / "docs" / "results" / "leaderboard.json"
    rows = json.loads(board.read_text())
    assert board.with_suffix(".md").read_text() == render(rows, BENCH)


@pytest.mark.parametrize("level", list(BENCH.levels))
def test_methods_study_validates_at_every_level(fw, level):
    code, _, err = fw(
        "validate", ROOT / "studies" / "benchmark" / "methods.yaml", "--set", f"data.params.difficulty={level}"
    )
    assert code == 0, err
    assert yaml.safe_load((ROOT / "studies" / "benchmark" / "methods.yaml").read_text())["variants"]


def _row(**change):
    row = {
        "method": "m",
        "level": "hard",
        "data": {"episodes": 60, "draws": BENCH.levels["hard"].test},
        "splits": 30,
        "case": {"f1_weighted": 0.5, "std": 0.1, "per_class": {"safe": 0.4}},
        "commit": "abc",
    }
    return {**row, **change}


DEV = {"draws_kind": "development", "data": {"episodes": 60, "draws": BENCH.levels["hard"].development}}


@pytest.mark.parametrize(
    "rows, says",
    [
        ([_row(case=None)], "row 1 ('m'), case: Input should be a valid dictionary"),
        ([_row(case={"f1_weighted": "0.5"})], "case.f1_weighted: Input should be a valid number"),
        ([_row(case={"f1_weighted": True})], "case.f1_weighted: Input should be a valid number"),
        ([_row(case={"f1_weighted": 67.3})], "case.f1_weighted: Input should be less than or equal to 1"),
        ([_row(case={"f1_weighted": float("nan")})], "case.f1_weighted: Input should be a finite number"),
        ([_row(data="episodes 60")], "data: Input should be a valid dictionary"),
        ([_row(data={"draws": 5})], "data.draws: Input should be a valid list"),
        ([_row(level="extreme")], "is at level 'extreme', which the benchmark has not"),
        (
            [_row(), _row(**{**DEV, "draws_kind": "dev"})],
            "row 2 ('m'), draws_kind: Input should be 'development' or 'test'",
        ),
        ([_row(), _row()], "row 2 repeats row 1"),
        ([_row(), _row(**DEV), _row(**{**DEV, "data": {"episodes": 60, "draws": [0]}})], "row 3 repeats row 2"),
        ([_row(online="fast")], "online: Input should be a valid dictionary"),
        ([_row(time_s=None)], "time_s: Input should be a valid dictionary"),
    ],
)
def test_a_damaged_leaderboard_is_one_line_naming_its_row_and_field(tmp_path, rows, says):
    board = tmp_path / "board.json"
    board.write_text(json.dumps(rows))
    with pytest.raises(FwError, match=re.escape(says)):
        read_rows(board, list(BENCH.levels))


def test_rows_on_other_sets_get_tables_of_their_own_and_studies_keep_their_rows(tmp_path):
    small = {"episodes": 6, "draws": BENCH.levels["hard"].test}
    tiny = _row(method="tiny", data=small, case={"f1_weighted": 0.99, "std": 0})
    page = render([_row(), _row(method="n"), tiny], BENCH)  # (the set of most rows first)
    hard = page[page.index("## hard") :]
    assert "### set 1 of 2: episodes 60" in hard and "### set 2 of 2: episodes 6" in hard
    assert hard.index("| m |") < hard.index("### set 2") < hard.index("| tiny |")  # never ranked above "m"
    from fw.framework.benchmark import add_rows

    board = tmp_path / "board.json"
    add_rows(board, [_row(study="a.yaml")])
    rows = add_rows(board, [_row(study="b.yaml", case={"f1_weighted": 0.7, "std": 0})])
    assert [r["study"] for r in rows] == ["a.yaml", "b.yaml"]  # the same method's name in another study
    page = render(rows, BENCH)
    assert "| m (b.yaml) | 70.00" in page and "| m (a.yaml) | 50.00" in page
    rows = add_rows(board, [_row(study="a.yaml", case={"f1_weighted": 0.6, "std": 0})])
    assert len(rows) == 2  # the same study's row again replaces its own


def test_a_development_figure_sits_beside_its_test_row_or_is_named_alone():
    page = render([_row(), _row(**DEV, case={"f1_weighted": 0.6, "std": 0.2}), _row(method="x | y\nz")], BENCH)
    dev = ", ".join(map(str, BENCH.levels["hard"].development))
    assert f"| m | 50.00 ± 10.00 | - | 60.00 ± 20.00 (draws {dev}; commit abc) |" in page
    assert "| x \\| y z |" in page and page.count("60.00 ± 20.00") == 1  # (a cell keeps its table; never ranked)
    alone = render([_row(**DEV)], BENCH)
    assert (
        "No rows yet" in alone
        and f"Development figures without a test row of the same set: m 50.00 ± 10.00 (draws {dev}" in alone
    )


def test_render_refuses_what_it_would_ignore_and_a_board_that_is_not_there(fw, tmp_path):
    code, _, err = fw("benchmark", "--render", "--level", "hard", "--rows", "x")
    assert code == 3 and "leave --level, --rows out" in err
    code, _, err = fw("benchmark", "--render", "--leaderboard", tmp_path / "none.json")
    assert code == 3 and "no leaderboard at" in err
    for bad in ("", str(tmp_path / "board.md")):
        code, _, err = fw("benchmark", "--render", "--leaderboard", bad)
        assert code == 3 and "ending in .json" in err and "Traceback" not in err


def _add_many(board: str, who: str) -> None:
    from fw.framework.benchmark import add_rows

    for i in range(15):
        add_rows(Path(board), [_row(method=f"{who}{i}")])


def test_two_writers_at_once_keep_each_others_rows(tmp_path):
    import multiprocessing

    board = tmp_path / "board.json"
    context = multiprocessing.get_context("fork")
    writers = [context.Process(target=_add_many, args=(str(board), who)) for who in ("a", "b")]
    for w in writers:
        w.start()
    for w in writers:
        w.join(60)
    assert [w.exitcode for w in writers] == [0, 0]
    assert sorted(r["method"] for r in read_rows(board)) == sorted(f"{w}{i}" for w in "ab" for i in range(15))
    assert not list(tmp_path.glob(".board.json.partial-*"))  # each write replaced the file whole
