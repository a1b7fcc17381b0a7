"""Property-based tests (hypothesis): random bad values through the study schema (mutated files, --set values),
data manifests, the Python API's arguments and a live source's messages. Each ends in a clear answer — fw's own
error (exit 3, or FwError from the API) or a result —, never a traceback, a hang, a NaN decision or invalid JSON."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT, write_dataset
from fw.framework.errors import EXIT_BAD_EPISODES, EXIT_ERROR

UCI_STUDY = ROOT / "studies" / "uci_lp1_gru.yaml"

# ---- property-based: random mutations never give a traceback or a hang -------------------------

FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
BASE_STUDY = (
    f"extends: {UCI_STUDY}\nname: fuzz\nhead: {{gru: {{hidden: 8, layers: 1}}}}\n"
    "train: {epochs: 2, lr: 0.01, batch_size: 8, val_fraction: 0.15, early_stopping: {patience: 3}}\n"
    "protocol: {split: holdout, test_size: 0.2, seeds: 2, groups: auto}\n"
    "tracking: {save_models: false}\n"
)
YAML_BITS = [
    "&a ",
    "*a",
    "<<: ",
    "{",
    "}",
    "[",
    "]",
    ": ",
    "- ",
    "\n  ",
    "'",
    '"',
    "!!",
    ".inf",
    ".nan",
    "yes",
    "off",
    "~",
    "null",
    "1e999",
    "-1",
    "0x10",
    "\t",
    "#",
    "\\",
    "%",
    "@",
    "|",
    ">",
    "?",
    ",",
    "\x00",
    "\u2028",
    "\ud7ff",
    "ü",
    "name: x\n",
    "head: lstm\n",
    "extends: nowhere.yaml\n",
]
SET_PATHS = [
    "train.lr",
    "train.epochs",
    "train.devices",
    "train.strategy",
    "train.accelerator",
    "train.threads",
    "protocol.seeds",
    "protocol.test_size",
    "protocol.folds",
    "protocol.split",
    "protocol.first_seed",
    "head",
    "head.gru.hidden",
    "streams.wrench.encoders",
    "streams.wrench.encoders[0]",
    "data.params.root",
    "data.params.problems",
    "name",
    "decision",
    "fusion",
    "variants",
    "search.params",
    "tracking.uri",
    "streams.*.modality",
    "a.b[3].c",
    "[0]",
    "train..lr",
    "protocol.seeds[2]",
]


def _no_traceback(argv: list[str], allowed=(0, EXIT_ERROR)) -> None:
    from fw.framework.cli import main

    code = main(argv)  # any exception but a handled FwError escapes here and fails the test
    assert code in allowed


@FUZZ
@given(
    st.lists(
        st.tuples(
            st.integers(0, len(BASE_STUDY)),
            st.integers(0, 3),
            st.one_of(st.sampled_from(YAML_BITS), st.text(max_size=4)),
        ),
        min_size=1,
        max_size=6,
    )
)
def test_mutated_study_files_give_a_clear_answer(tmp_path_factory, edits):
    text = BASE_STUDY
    for pos, cut_len, insert in edits:
        pos = min(pos, len(text))
        text = text[:pos] + insert + text[pos + cut_len :]
    path = tmp_path_factory.mktemp("fuzz") / "s.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _no_traceback(["validate", str(path)])


yaml_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True),
        st.text(max_size=12),
        st.sampled_from(YAML_BITS),
    ),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12,
)


@FUZZ
@given(
    st.lists(
        st.tuples(st.sampled_from(SET_PATHS), st.one_of(yaml_values.map(json.dumps), st.text(max_size=20))),
        min_size=1,
        max_size=3,
    )
)
def test_random_set_values_give_a_clear_answer(sets):
    argv = ["validate", str(UCI_STUDY)]
    for path, value in sets:
        argv.append(f"--set={path}={value}")
    _no_traceback(argv)


def _mutate(doc, path: list, action: int, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    key = path[-1]
    if action == 0 and isinstance(node, dict):
        node.pop(key, None)
    else:
        node[key] = value


def _paths(doc, prefix=()):
    yield list(prefix)
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


@pytest.fixture(scope="module")
def fuzz_dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("fuzzdata") / "ds", n=3, frames=False)


@FUZZ
@given(st.data())
def test_mutated_manifests_give_a_clear_answer(tmp_path_factory, fuzz_dataset, data):
    root = tmp_path_factory.mktemp("m") / "ds"
    shutil.copytree(fuzz_dataset, root)
    manifest = json.loads((root / "dataset.json").read_text())
    doc_path = root / "episodes" / "ep000" / "episode.json"
    episode = json.loads(doc_path.read_text())
    for _ in range(data.draw(st.integers(1, 3))):
        target = data.draw(st.sampled_from(["manifest", "episode"]))
        doc = manifest if target == "manifest" else episode
        candidates = [p for p in _paths(doc) if p]
        path = data.draw(st.sampled_from(candidates))
        _mutate(doc, path, data.draw(st.integers(0, 2)), data.draw(yaml_values))
    (root / "dataset.json").write_text(json.dumps(manifest))
    doc_path.write_text(json.dumps(episode))
    _no_traceback(["data", "check", str(root)], allowed=(0, EXIT_BAD_EPISODES, EXIT_ERROR))
    _no_traceback(["data", "info", str(root)], allowed=(0, EXIT_ERROR))


# ---- the Python API: any argument gives a result or fw.FwError ----------------------------------------

odd_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 10**12),
    st.floats(allow_nan=True),
    st.text(max_size=12),
    st.binary(max_size=6),
    st.lists(st.text(max_size=6), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
    st.sampled_from(
        ["", "nowhere.yaml", "/", "../../etc/passwd", "a=b", "train.lr=abc", "protocol.seeds=0", str(UCI_STUDY.parent)]
    ).map(str),
)


@FUZZ
@given(study=odd_values, set_=st.one_of(odd_values, st.lists(odd_values, max_size=3)))
def test_the_api_answers_any_arguments_with_a_result_or_fw_error(study, set_):
    import fw

    try:
        fw.validate(study, set=set_)
    except fw.FwError as exc:
        assert str(exc).strip() and "Traceback" not in str(exc)


@FUZZ
@given(names=st.lists(odd_values, max_size=3), metric=odd_values, uri=odd_values)
def test_the_apis_compare_answers_any_arguments_with_a_table_or_fw_error(tmp_path_factory, names, metric, uri):
    import fw

    store = f"sqlite:///{tmp_path_factory.mktemp('cmp') / 'm.db'}"
    try:
        fw.compare(*names, tracking_uri=store if isinstance(uri, str) and uri == "" else uri, metric=metric)
    except fw.FwError as exc:
        assert str(exc).strip()


# ---- a live source's messages: checked, never a NaN decision ------------------------------------------

MODALITIES = ["gripper", "audio", "frames", "symbols", "wrench"]
readings = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=4).map(np.asarray),
    st.integers(0, 3)
    .flatmap(lambda nd: st.lists(st.integers(0, 5), min_size=nd, max_size=nd))
    .map(lambda shape: np.zeros(shape, np.uint8)),
    st.none(),
    st.text(max_size=5),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@FUZZ
@given(
    t=st.floats(allow_nan=True, allow_infinity=True),
    last=st.floats(-1, 100),
    modality=st.sampled_from(MODALITIES),
    data=readings,
)
def test_a_message_is_either_well_formed_or_named_in_one_line(t, last, modality, data):
    from fw.framework.episodes import storage_of
    from fw.framework.messages import MAX_GAP_S, Message, check_message

    problem = check_message(Message(t, modality, data), last)
    if problem is not None:
        assert isinstance(problem, str) and "\n" not in problem and modality in problem or "time order" in problem
        return
    assert math.isfinite(t) and last - 1e-9 <= t <= last + MAX_GAP_S
    if storage_of(modality) in ("table", "wav"):
        assert np.isfinite(np.asarray(data, dtype=np.float64)).all()


@pytest.fixture(scope="module")
def gripper_pipeline(tmp_path_factory):
    from fw.framework.compose import compose
    from fw.framework.dataformat import open_dataset
    from fw.framework.pipeline import Pipeline
    from fw.framework.studyfile import study_from_dict

    root = write_dataset(tmp_path_factory.mktemp("live") / "ds", n=8, classes=("safe", "LOC"), frames=False)
    data = open_dataset(root)
    study = study_from_dict(
        {
            "name": "live-fuzz",
            "data": {"source": "episodes", "params": {"path": str(root)}},
            "streams": {"gripper": {"modality": "gripper", "encoders": ["standardize", {"pool": {}}]}},
            "head": "logreg",
        }
    )
    pipe = Pipeline(compose(study), data.classes, data.safe_class, seed=0)
    return pipe.fit(data.episodes), data.episodes[0]


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.data())
def test_a_mutated_live_stream_ends_in_one_line_or_in_finite_decisions(gripper_pipeline, data):
    from fw.framework.errors import FwError
    from fw.framework.messages import LiveEpisode, Message, episode_messages
    from fw.framework.monitor import OnlineSettings, run_online

    pipe, episode = gripper_pipeline
    msgs = list(episode_messages(episode, ["gripper"]))
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(msgs) - 1))
        m = msgs[i]
        what = data.draw(st.sampled_from(["value", "time", "drop", "type"]))
        if what == "value":
            try:  # a reading an earlier draw made of another type has no numbers to change
                row = np.array(m.data, dtype=np.float64, copy=True)
            except (TypeError, ValueError):
                continue
            if row.size == 0:
                continue
            row.flat[data.draw(st.integers(0, row.size - 1))] = data.draw(
                st.floats(allow_nan=True, allow_infinity=True)
            )
            msgs[i] = Message(m.t, m.modality, row, m.rate, m.start, m.columns)
        elif what == "time":
            # (a time up to a minute off, or one no clock of seconds gives: a jump beyond MAX_GAP_S is refused)
            t = data.draw(st.one_of(st.floats(-5, 60), st.sampled_from([math.nan, math.inf, -math.inf, 1.7e18])))
            msgs[i] = Message(t, m.modality, m.data, m.rate, m.start, m.columns)
        elif what == "drop":
            del msgs[i]
        else:
            msgs[i] = Message(m.t, m.modality, data.draw(readings), m.rate, m.start, m.columns)
        if not msgs:
            return
    try:
        out = run_online(pipe, LiveEpisode(episode.id, iter(msgs)), OnlineSettings(tick=0.1), stop_at_detection=False)
    except FwError as exc:
        assert "\n" not in str(exc).strip()
        return
    for tick in out["ticks"]:
        json.dumps(tick, allow_nan=False)  # the JSONL log is valid JSON
        probs = tick.get("probs") or {}
        assert all(math.isfinite(v) for v in (probs.values() if isinstance(probs, dict) else probs))


def test_a_clock_in_nanoseconds_is_refused_not_played_tick_by_tick():
    from fw.framework.messages import Message, check_message

    problem = check_message(Message(1.7e18, "gripper", np.zeros(3)), 0.5)
    assert problem is not None and "seconds from the episode start" in problem
