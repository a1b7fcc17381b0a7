"""The peers inside fw: the tree heads (random-forest, gradient-boosting) and aeon's kernel heads (minirocket,
multirocket, hydra) on the real UCI force/torque data — fitted, saved, reloaded, seeded by the split, conforming to
the contract — and the protocol that removes repeated recordings before stratified splits."""

from __future__ import annotations


import numpy as np
import pytest
import yaml

from conftest import ROOT, UCI
from fw.framework.compose import compose
from fw.framework.contract import Features, optional
from fw.framework.episodes import Episode, EpisodeSet, Stream, content_digest
from fw.framework.errors import FwError, StudyError
from fw.framework.protocol import described, splits
from fw.framework.registry import load_registry
from fw.framework.comparison import run_variants
from fw.framework.runner import run
from fw.framework.studyfile import load_study, variant_studies


from fw.framework.testing import check_component
from fw.plugins.datasets.uci import UciConfig, UciRobotFailures
from fw.plugins.encoders.signal import Pool, PoolConfig

VECTOR_HEADS = {
    "random-forest": {"n_estimators": 100},
    "extra-trees": {"n_estimators": 100},
    "gradient-boosting": {"max_iter": 50},
}
SEQUENCE_HEADS = {
    "minirocket": {"kernels": 840},
    "multirocket": {"kernels": 168},
    "hydra": {"kernels": 8, "groups": 16},
}
PEER_HEADS = {**VECTOR_HEADS, **SEQUENCE_HEADS}


@pytest.fixture(scope="module")
def lp1():
    """LP1's episodes as the heads get them: the sequences, their pooled statistics, the labels, a fixed 70/18 split."""
    data = UciRobotFailures(UciConfig(root=str(UCI), problems=["lp1"])).open(UCI)
    index = {c: i for i, c in enumerate(data.classes)}
    y = np.array([index[e.label] for e in data.episodes])
    pool = Pool(PoolConfig(stats=["mean", "std", "min", "max", "first", "last", "slope"]))
    sequences = [Features.from_stream(e.streams["wrench"]) for e in data.episodes]
    vectors = [pool.transform(e.streams["wrench"]) for e in data.episodes]
    order = np.random.default_rng(0).permutation(len(y))
    return data, y, sequences, vectors, order[:70], order[70:]


def fitted(name, params, lp1, seed=0):
    data, y, sequences, vectors, train, _ = lp1
    X = vectors if name in VECTOR_HEADS else sequences
    head = load_registry().build("head", name, params)
    optional(head, "bind")(data.classes, data.safe_class)
    optional(head, "use_seed")(seed)
    head.fit([X[i] for i in train], y[train], None)
    return head, X


@pytest.mark.parametrize("name", PEER_HEADS)
def test_each_peer_head_learns_lp1_and_predicts_alike_after_save_and_load(name, lp1, tmp_path):
    _, y, _, _, _, test = lp1
    head, X = fitted(name, PEER_HEADS[name], lp1)
    probs = head.predict_proba([X[i] for i in test])
    assert probs.shape == (len(test), 4) and np.allclose(probs.sum(axis=1), 1)
    # 18 test episodes of 4 classes, the largest a third of them: well above what guessing gets
    assert (probs.argmax(axis=1) == y[test]).mean() >= 0.7
    head.save(tmp_path)
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".pkl", ".pickle", ".joblib")]
    fresh = load_registry().build("head", name, PEER_HEADS[name])
    fresh.load(tmp_path)
    assert np.allclose(fresh.predict_proba([X[i] for i in test]), probs, atol=1e-9)


@pytest.mark.parametrize("name", PEER_HEADS)
def test_the_split_seed_fixes_each_peer_head(name, lp1):
    _, _, _, _, _, test = lp1
    params = PEER_HEADS[name]
    first, X = fitted(name, params, lp1, seed=1)
    again, _ = fitted(name, params, lp1, seed=1)
    other, _ = fitted(name, params, lp1, seed=2)
    rows = [X[i] for i in test]
    assert np.array_equal(first.predict_proba(rows), again.predict_proba(rows))
    if name != "gradient-boosting":  # without subsampling or early stopping, boosting draws nothing at random
        assert not np.allclose(first.predict_proba(rows), other.predict_proba(rows))
    named, _ = fitted(name, {**params, "seed": 1}, lp1, seed=2)  # a seed in the config wins over the split's
    assert np.array_equal(named.predict_proba(rows), first.predict_proba(rows))


def test_the_tree_heads_give_scikit_learns_own_probabilities(lp1):
    from sklearn.ensemble import ExtraTreesClassifier, HistGradientBoostingClassifier, RandomForestClassifier

    _, y, _, vectors, train, test = lp1
    V = np.stack([v.values for v in vectors])
    forest, _ = fitted("random-forest", {"n_estimators": 100, "max_features": 0.5, "min_samples_leaf": 2}, lp1, seed=3)
    ref = RandomForestClassifier(100, max_features=0.5, min_samples_leaf=2, random_state=3).fit(V[train], y[train])
    assert np.allclose(forest.predict_proba([vectors[i] for i in test]), ref.predict_proba(V[test]), atol=1e-12)
    extra, _ = fitted("extra-trees", {"n_estimators": 100, "min_samples_leaf": 2}, lp1, seed=3)
    ref_extra = ExtraTreesClassifier(100, min_samples_leaf=2, random_state=3).fit(V[train], y[train])
    assert np.allclose(extra.predict_proba([vectors[i] for i in test]), ref_extra.predict_proba(V[test]), atol=1e-12)
    boost, _ = fitted(
        "gradient-boosting", {"max_iter": 50, "learning_rate": 0.2, "max_leaf_nodes": 7, "l2_regularization": 0.5}, lp1
    )
    ref = HistGradientBoostingClassifier(
        max_iter=50,
        learning_rate=0.2,
        max_leaf_nodes=7,
        l2_regularization=0.5,
        min_samples_leaf=5,
        early_stopping=False,
    ).fit(V[train], y[train])
    assert np.allclose(boost.predict_proba([vectors[i] for i in test]), ref.predict_proba(V[test]), atol=1e-9)
    # what they learnt, counted as a network's parameters are: every split's threshold and the leaves' values, from
    # scikit-learn's own node counts
    nodes = sum(t.tree_.node_count for t in ref_extra.estimators_)
    leaves = sum(t.tree_.n_leaves for t in ref_extra.estimators_)
    assert extra.parameter_count() == (nodes - leaves) + leaves * ref_extra.n_classes_
    nodes = sum(len(p.nodes) for per_class in ref._predictors for p in per_class)
    assert boost.parameter_count() == nodes + ref.n_trees_per_iteration_


ALL_STATS = PoolConfig.model_fields["stats"].annotation.__args__[0].__args__


@pytest.mark.parametrize("cuts", [(17,), (1, 6, 7, 17), (3, 4, 5, 16, 17)])
def test_every_pool_statistic_online_equals_the_whole_sequences(cuts):
    """Pushed in pieces of any size (one row at a time too), the running statistics are those of the whole
    sequence: the quartiles, the summed change across pieces, the time of a repeated extreme (its first)."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(17, 3)).astype(np.float32)
    v[5, 1] = v[9, 1] = v.max() + 1  # a maximum reached twice: argmax is the first
    v[2, 0] = v[11, 0] = v.min() - 1
    t = np.linspace(0.5, 3.7, 17)
    pool = Pool(PoolConfig(stats=list(ALL_STATS)))
    whole = pool.transform(Features(v, t, "sequence")).values
    running, start = pool.online(), 0
    for end in cuts:
        out = running.push(Features(v[start:end], t[start:end], "sequence"))
        start = end
    assert len(whole) == 3 * len(ALL_STATS) == 45
    np.testing.assert_allclose(out.values, whole, rtol=1e-6, atol=1e-6)
    named = dict(zip(ALL_STATS, whole.reshape(len(ALL_STATS), 3)))
    assert named["argmax"][1] == pytest.approx(t[5] - t[0]) and named["argmin"][0] == pytest.approx(t[2] - t[0])
    assert named["variation"][2] == pytest.approx(np.abs(np.diff(v[:, 2])).sum(), rel=1e-5)


def test_a_channel_with_nan_has_no_extreme_online_or_offline():
    """argmax/argmin of a channel that holds NaN are NaN (named by the pipeline's finite check), however pushed."""
    v = np.array([[0.0, 1.0], [2.0, 5.0], [1.0, 0.0], [np.nan, 2.0], [3.0, 1.0], [0.5, 0.2]], np.float32)
    t = np.arange(6) * 0.5
    pool = Pool(PoolConfig(stats=["argmax", "argmin"]))
    whole = pool.transform(Features(v, t, "sequence")).values
    assert np.isnan(whole[[0, 2]]).all() and whole[1] == 0.5 and whole[3] == 1.0
    for step in (1, 2, 6):
        running = pool.online()
        for i in range(0, 6, step):
            out = running.push(Features(v[i : i + step], t[i : i + step], "sequence"))
        np.testing.assert_array_equal(out.values, whole)


def test_a_pool_of_no_statistics_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        PoolConfig(stats=[])


def test_gradient_boosting_of_two_classes_and_a_class_the_split_lacks(lp1):
    data, y, _, vectors, train, test = lp1
    two = [i for i in train if y[i] in (1, 3)]
    head = load_registry().build("head", "gradient-boosting", {"max_iter": 20})
    head.bind(data.classes, data.safe_class)
    head.fit([vectors[i] for i in two], y[two], None)
    probs = head.predict_proba([vectors[i] for i in test])
    assert probs.shape == (len(test), 4) and np.allclose(probs[:, [0, 2]], 0) and np.allclose(probs.sum(axis=1), 1)


@pytest.mark.parametrize("name", PEER_HEADS)
def test_each_peer_head_passes_the_conformance_suite(name):
    failed = [c.line() for c in check_component(load_registry(), "head", name) if c.ok is not True]
    assert not failed, "\n".join(failed)


@pytest.mark.parametrize(
    "params, says",
    [
        ({"random-forest": {"max_features": 1.5}}, "max_features 1.5: give a share in (0, 1]"),
        ({"random-forest": {"n_trees": 10}}, "n_trees"),
        ({"gradient-boosting": {"learning_rate": 0}}, "learning_rate"),
        ({"hydra": {"groups": 1}}, "groups"),
        ({"extra-trees": {"class_weight": "balanced_subsample"}}, "class_weight"),  # no bootstrap sample to weigh
    ],
)
def test_a_bad_peer_config_is_refused_in_one_line(params, says, tmp_path):
    raw = yaml.safe_load((ROOT / "studies" / "uci_lp1_methods.yaml").read_text())
    raw.pop("variants")
    raw["extends"] = str(ROOT / "studies" / "uci_base.yaml")
    raw["head"] = params
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(StudyError) as info:
        compose(load_study(path))  # what fw validate and fw run do before any work
    assert says in str(info.value) and "\n" not in str(info.value).strip()


def test_a_tree_head_on_a_sequence_is_refused_before_any_work():
    with pytest.raises(FwError, match="head 'random-forest' takes vectors, but stream 'wrench' gives a sequence"):
        compose(load_study(ROOT / "studies" / "uci_base.yaml", ["head=random-forest"]))
    with pytest.raises(FwError, match="head 'hydra' takes sequences"):
        compose(load_study(ROOT / "studies" / "uci_base.yaml", ["head=hydra", "streams.wrench.encoders=[pool]"]))


# ---- the protocol: repeated recordings removed, stratified splits --------------------------------------
def test_dedupe_removes_lp4s_repeated_recording_and_nothing_else():
    data = UciRobotFailures(UciConfig(root=str(UCI), problems=["lp4"])).open(UCI)
    distinct, dropped = data.without_repeats()
    assert len(data.episodes) == 117 and len(distinct.episodes) == 116 and len(dropped) == 1
    digests = [content_digest(e) for e in distinct.episodes]
    assert len(set(digests)) == len(digests)
    twin = next(e for e in data.episodes if e.id == dropped[0])
    assert any(np.array_equal(e.streams["wrench"].data, twin.streams["wrench"].data) for e in distinct.episodes)
    # two problems at once: repeats across the files are found too (LP1 and LP4 share none)
    both = UciRobotFailures(UciConfig(root=str(UCI), problems=["lp1", "lp4"])).open(UCI)
    assert len(both.without_repeats()[1]) == 1


def test_validate_states_the_protocol_as_the_run_will(fw):
    study = ROOT / "studies" / "uci_lp4_methods.yaml"
    code, out, _ = fw("validate", study)
    assert code == 0 and "  protocol: group-aware stratified 80/20 holdout, 10 seeds\n" in out
    code, out, _ = fw("validate", study, "--set", "protocol.dedupe=true", "--set", "protocol.groups=off")
    assert code == 0 and "  protocol: stratified 80/20 holdout, 10 seeds, repeated recordings removed\n" in out
    # (the preview holds the repeats: said, and the run checks the splits again without them)
    assert "117 of 3 classes" in out and "before repeated recordings are removed: fw run checks" in out


def test_dedupe_keeps_the_first_copy_whatever_its_id_label_or_group():
    t = np.linspace(0, 1, 5)
    rng = np.random.default_rng(0)
    values = [rng.normal(size=(5, 2)) for _ in range(3)]
    episodes = [
        Episode(f"e{i}", label, {"wrench": Stream("wrench", t, values[k].copy())}, group=f"g{i}")
        for i, (label, k) in enumerate([("a", 0), ("b", 1), ("a", 0), ("b", 2), ("b", 0)])
    ]
    distinct, dropped = EpisodeSet("x", ["a", "b"], "a", episodes, "f").without_repeats()
    assert [e.id for e in distinct.episodes] == ["e0", "e1", "e3"] and dropped == ["e2", "e4"]


def test_a_dedupe_run_splits_only_distinct_recordings_and_says_so(tmp_path):
    study = load_study(
        ROOT / "studies" / "uci_lp4_methods.yaml", ["protocol.seeds=2", "protocol.dedupe=true", "protocol.groups=off"]
    )
    ((label, row),) = [(label, v) for label, v in variant_studies(study) if label.startswith("logistic")]
    result = run(row, tracking_uri=f"sqlite:///{tmp_path / 'm.db'}")
    assert result.protocol == "stratified 80/20 holdout, 2 seeds, 1 repeated recording removed"
    # the logistic regression's weights and intercepts: 3 classes x (42 pooled numbers + 1)
    assert (
        result.extras["parameters"]["trained"]["mean"] == 3 * 43 and result.extras["parameters"]["fixed"]["mean"] == 0
    )
    tested = [r["episode"] for r in result.predictions]
    data = UciRobotFailures(UciConfig(root=str(UCI), problems=["lp4"])).open(UCI)
    _, dropped = data.without_repeats()
    assert dropped[0] not in tested and len(tested) == 2 * 24  # ceil(0.2 * 116) test episodes per seed
    plain = load_study(ROOT / "studies" / "uci_lp4_methods.yaml", ["protocol.seeds=2"])
    groups = data.groups
    assert described(plain.protocol, groups) == "group-aware stratified 80/20 holdout, 2 seeds"
    assert (
        len(splits(plain.protocol, data.labels, groups)[0].test)
        + len(splits(plain.protocol, data.labels, groups)[0].train)
        == 117
    )


def test_a_comparison_row_cannot_change_the_protocol(tmp_path):
    raw = yaml.safe_load((ROOT / "studies" / "uci_lp1_methods.yaml").read_text())
    raw["extends"] = str(ROOT / "studies" / "uci_base.yaml")
    raw["variants"]["HMM (per-class, Viterbi + vote)"]["protocol.seeds"] = 3
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(StudyError, match="a row cannot change the protocol"):
        variant_studies(load_study(path))


def test_every_peer_row_of_a_methods_study_runs_on_the_same_splits_and_is_paired(tmp_path):
    raw = yaml.safe_load((ROOT / "studies" / "uci_lp1_methods.yaml").read_text())
    raw["extends"] = str(ROOT / "studies" / "uci_base.yaml")
    smaller = {
        "forest": {"random-forest": {"n_estimators": 50}},
        "MultiRocket": {"multirocket": {"kernels": 168}},
        "MiniRocket": {"minirocket": {"kernels": 840}},
    }
    for label, row in raw["variants"].items():
        row.update({"head": head for key, head in smaller.items() if key in label})
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(raw))
    result = run_variants(
        load_study(tmp_path / "s.yaml", ["protocol.seeds=2"]),
        tracking_uri=f"sqlite:///{tmp_path / 'm.db'}",
        rows=["forest", "boosting", "rocket", "HYDRA", "logistic"],
    )
    assert len(result.rows) == 6
    assert {tuple(r.per_split) for r in result.rows.values()} == {("seed0", "seed1")}
    assert set(result.tests) == set(result.rows) - {result.best}
    assert all(t["n"] == 2 for t in result.tests.values())
    tested = {label: sorted(p["episode"] for p in r.predictions) for label, r in result.rows.items()}
    assert len({tuple(v) for v in tested.values()}) == 1  # the same test episodes in every row


def test_the_trees_search_tunes_forest_and_boosting_parameters(tmp_path):
    from fw.framework.tuning import tune

    study = load_study(ROOT / "studies" / "uci_lp1_trees.yaml", ["search.protocol.seeds=1", "protocol.seeds=1"])
    result = tune(study, trials=3, out=tmp_path, tracking_uri=f"sqlite:///{tmp_path / 'm.db'}")
    best = load_study(result.best_file)
    assert best.head.name in ("random-forest", "gradient-boosting")
    for path, value in result.best_params.items():
        if path != "head":
            assert best.head.params[path.rsplit(".", 1)[1]] == value
