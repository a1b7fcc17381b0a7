"""Splits and scores."""

from __future__ import annotations

import numpy as np
import pytest

from fw.framework.decision import majority_vote
from fw.framework.metrics import aggregate, scores
from fw.framework.errors import FwError
from fw.framework.protocol import check_protocol, described, inner_folds, splits, validation_split
from fw.framework.splitresult import SplitResult
from fw.framework.study import ProtocolSpec

LABELS = ["a"] * 20 + ["b"] * 10 + ["c"] * 10


def test_holdout_is_stratified_80_20_and_seeded():
    out = splits(ProtocolSpec(seeds=3), LABELS, None)
    assert [s.name for s in out] == ["seed0", "seed1", "seed2"]
    y = np.array(LABELS)
    for s in out:
        assert len(s.test) == 8 and sorted(y[s.test].tolist()) == ["a"] * 4 + ["b"] * 2 + ["c"] * 2
        assert not set(s.train) & set(s.test)
    assert not np.array_equal(out[0].test, out[1].test)
    assert np.array_equal(out[0].test, splits(ProtocolSpec(seeds=1), LABELS, None)[0].test)


def test_a_holdout_too_small_for_a_test_episode_of_every_class_is_refused_with_the_share_that_works():
    import pytest
    from fw.framework.errors import FwError

    labels = [c for c in "abcdefg" for _ in range(2)] + ["a"]  # 15 episodes of 7 classes: 3 test at 0.2
    with pytest.raises(FwError, match="puts 3 in its test part.*at least 0.47"):
        splits(ProtocolSpec(seeds=1, test_size=0.2), labels, None)
    with pytest.raises(FwError, match="puts 6 in its train part.*at most 0.53"):
        splits(ProtocolSpec(seeds=1, test_size=0.6), labels, None)
    for share in (0.47, 0.53):  # the shares it names work
        (s,) = splits(ProtocolSpec(seeds=1, test_size=share), labels, None)
        assert len(set(np.array(labels)[s.test])) == 7 == len(set(np.array(labels)[s.train]))


def test_kfold_covers_every_episode_once_per_seed():
    out = splits(ProtocolSpec(split="kfold", folds=4, seeds=2), LABELS, None)
    assert len(out) == 8
    for seed in (0, 1):
        tests = np.concatenate([s.test for s in out if s.seed == seed])
        assert sorted(tests) == list(range(len(LABELS)))


def test_group_aware_versions_keep_groups_together():
    groups = [f"g{i // 3}" for i in range(len(LABELS))]
    for spec in (ProtocolSpec(seeds=3), ProtocolSpec(split="kfold", folds=3, seeds=1)):
        for s in splits(spec, LABELS, groups):
            g = np.array(groups)
            assert not set(g[s.train]) & set(g[s.test])
    ungrouped = splits(ProtocolSpec(seeds=1, groups="off"), LABELS, groups)[0]
    assert len(ungrouped.test) == 8


def test_a_group_aware_holdout_holds_out_every_group_as_often_a_repeated_recording_too():
    """scikit-learn's group folds take the groups with the most episodes of a class first, into fold 0 on a tie: fold
    0 alone as the test split held a pair of repeated recordings out at every seed, and the other episodes of its class
    never (UCI LP3: 7 of its 9 slightly-moved episodes were never tested over 100 seeds)."""
    from sklearn.model_selection import StratifiedGroupKFold

    labels = ["a"] * 20 + ["b"] * 9 + ["c"] * 11
    groups = [f"e{i}" for i in range(len(labels))]
    groups[21] = groups[20]  # two recordings of one b episode
    y, n = np.array(labels), 200
    tested = np.zeros(len(labels))
    for s in splits(ProtocolSpec(seeds=n), labels, groups):
        tested[s.test] += 1
        g = np.array(groups)
        assert not set(g[s.train]) & set(g[s.test])
        assert sorted(set(y[s.test])) == ["a", "b", "c"] or 20 in s.test
    assert tested[20] == tested[21] and 0.1 < tested[20] / n < 0.3  # the pair: about 1 in 5, not every time
    assert tested.min() / n > 0.1 and tested.max() / n < 0.3  # every episode held out about 1 time in 5
    # every group one episode: the same splits as fold 0 of scikit-learn's group folds (fw's splits until now)
    single = [f"e{i}" for i in range(len(labels))]
    idx = np.arange(len(labels))
    for s in splits(ProtocolSpec(seeds=5), labels, single):
        fold0 = next(StratifiedGroupKFold(5, shuffle=True, random_state=s.seed).split(idx, y, np.array(single)))[1]
        assert np.array_equal(s.test, np.sort(fold0))


def test_a_group_aware_holdout_never_draws_the_fold_that_holds_a_whole_class_and_refuses_when_every_fold_does():
    """A class whose episodes are one recording group is kept on the train side (a test split holding it would train
    without the class and score it 0); when every fold holds such a class, the protocol check refuses, naming it."""
    labels = ["a"] * 8 + ["b"] * 8 + ["c"] * 2
    groups = [f"e{i}" for i in range(18)]
    groups[17] = groups[16]  # both c episodes: one recording
    assert all("c" in np.array(labels)[s.train] for s in splits(ProtocolSpec(seeds=50), labels, groups))
    y = np.array(["a"] * 100 + ["b"] * 100 + ["c"] * 3)
    g = [f"e{i}" for i in range(200)] + ["c"] * 3
    assert all("c" in y[validation_split(y, g, 0.15, seed)[0]] for seed in range(50))
    labels = ["a"] * 40 + [c for c in "bcdef" for _ in range(2)]  # five classes, each one group of two
    groups = [f"e{i}" for i in range(40)] + [c for c in "bcdef" for _ in range(2)]
    with pytest.raises(FwError, match=r"split seed\d+ of the data set has no episode of [b-f] to train on"):
        check_protocol(ProtocolSpec(), labels, groups, None)
    # a group-aware k-fold tests every group once: a class that is one group lacks from a fold's train side
    labels, groups = ["a"] * 3 + ["b"] * 3 + ["c"] * 4, ["A"] * 3 + ["B"] * 3 + ["c1", "c2", "c3", "c4"]
    with pytest.raises(FwError, match=r"split seed0-fold\d of the data set has no episode of [ab] to train on"):
        check_protocol(ProtocolSpec(split="kfold", folds=2, seeds=2), labels, groups, None)
    # a holdout keeps such a class on the train side at every seed: said, as never tested
    labels, groups = ["a"] * 20 + ["b"] * 20 + ["c"] * 3, [f"e{i}" for i in range(40)] + ["C"] * 3
    (note,) = check_protocol(ProtocolSpec(), labels, groups, None)
    assert note.startswith("class c: its episodes are one recording group") and "never tested" in note


def test_the_test_share_is_checked_at_every_seed_and_described_as_the_group_folds_give_it():
    rng = np.random.default_rng(0)
    for _ in range(400):  # a grouped data set whose first seed holds out 20 % and a later one does not
        sizes = rng.integers(1, 7, 12)
        groups = [f"g{i}" for i, m in enumerate(sizes) for _ in range(m)]
        labels = [("a", "b", "c")[i % 3] for i, m in enumerate(sizes) for _ in range(m)]
        try:
            shares = [len(s.test) / len(labels) for s in splits(ProtocolSpec(), labels, groups)]
        except FwError:
            continue
        if abs(shares[0] - 0.2) <= 0.05 and max(abs(x - 0.2) for x in shares) > 0.05:
            break
    else:
        raise AssertionError("no such data set drawn")
    with pytest.raises(FwError, match=r"in the test side over its seeds \(seed [1-9]: \d+%\)"):
        check_protocol(ProtocolSpec(), labels, groups, None)
    # a test_size is suggested only when the split it gives (another number of group folds) passes the check
    labels = [f"k{c}" for c, n in ((0, 14), (1, 3), (2, 7)) for _ in range(n)]
    groups = "g0 g1 g2 g2 g3 g3 g3 g4 g4 g4 g4 g4 g5 g5 g6 g6 g6 g7 g8 g8 g8 g8 g8 g9".split()
    with pytest.raises(FwError, match=r"set protocol.groups: off, or add recordings$"):
        check_protocol(ProtocolSpec(test_size=0.1), labels, groups, None)  # the mean share, 0.05, needs 20 groups
    with pytest.raises(
        FwError, match=r"would put 50% of the episodes in the test side; set protocol.test_size to 0.50"
    ):
        check_protocol(ProtocolSpec(test_size=0.4), ["a"] * 44 + ["b"] * 44, [f"e{i}" for i in range(88)], None)
    check_protocol(ProtocolSpec(test_size=0.5), ["a"] * 44 + ["b"] * 44, [f"e{i}" for i in range(88)], None)
    # round(1 / test_size) group folds, one held out: 0.22 holds out a fifth, 0.35 a third
    assert "80/20 holdout" in described(ProtocolSpec(test_size=0.22), groups)
    assert "67/33 holdout" in described(ProtocolSpec(test_size=0.35), groups)
    assert "65/35 holdout" in described(ProtocolSpec(test_size=0.35), None)
    assert described(ProtocolSpec(dedupe=True), None).endswith("10 seeds, repeated recordings removed")
    assert described(ProtocolSpec(dedupe=True), None, 2).endswith("10 seeds, 2 repeated recordings removed")


def test_validation_split_is_inside_the_train_split():
    y = np.array([0] * 10 + [1] * 10)
    train, val = validation_split(y, None, 0.2, 0)
    assert len(val) == 4 and not set(train) & set(val) and sorted([*train, *val]) == list(range(20))
    assert len(validation_split(y, None, 0.0, 0)[1]) == 0


def test_majority_vote_counts_and_breaks_ties_to_the_first_class():
    cls, share = majority_vote(np.array([0, 2, 2, 1]), 3)
    assert cls == 2 and np.allclose(share, [0.25, 0.25, 0.5])
    cls, share = majority_vote(np.array([1, 0, 1, 0]), 3)
    assert cls == 0 and np.allclose(share, [0.5, 0.5, 0])


def test_algorithm_3_votes_over_the_anomaly_classes():
    # five safe steps before the onset, then the anomaly: the anomaly set decides
    cls, share = majority_vote(np.array([0, 0, 0, 0, 0, 2, 2, 1]), 3, safe=0)
    assert cls == 2 and np.allclose(share, [5 / 8, 1 / 8, 2 / 8])
    assert majority_vote(np.array([0, 0, 0]), 3, safe=0)[0] == 0  # no anomaly step: safe
    assert majority_vote(np.array([0, 1, 2, 0]), 3, safe=0)[0] == 1  # a tie among anomalies: the first


def test_scores_weighted_and_per_class():
    s = scores(np.array([0, 0, 1, 1]), np.array([0, 1, 1, 1]), ["x", "y"])
    assert s["per_class"]["x"] == {"precision": 1.0, "recall": 0.5, "f1": 2 / 3, "support": 2}
    assert np.isclose(s["f1_weighted"], (2 / 3 + 0.8) / 2)
    assert s["confusion_normalized"] == [[0.5, 0.5], [0.0, 1.0]]


def test_aggregate_gives_mean_and_std():
    a = SplitResult(scores(np.array([0, 1]), np.array([0, 1]), ["x", "y"]))
    b = SplitResult(scores(np.array([0, 1]), np.array([1, 0]), ["x", "y"]))
    agg = aggregate([a, b], ["x", "y"])["case"]
    assert agg["f1_weighted"] == {"mean": 0.5, "std": 0.5}
    assert agg["confusion_normalized"] == [[0.5, 0.5], [0.5, 0.5]]


def test_inner_folds_of_classes_smaller_than_the_folds_cover_every_episode_once():
    y = np.array([0, 0, 1, 1, 2])  # 5 groups, no class with 3 members: group folds cannot be stratified
    folds = inner_folds(y, ["a", "b", "c", "d", "e"], 3, seed=0)
    assert len(folds) == 3
    assert sorted(np.concatenate([val for _, val in folds]).tolist()) == [0, 1, 2, 3, 4]
    assert all(set(tr).isdisjoint(val) for tr, val in folds)


def test_prefix_cuts_stay_on_their_episodes_side_of_the_validation_split():
    """train.prefixes without recording groups: an episode's cuts (ID@t) and the episode itself are one group, so the
    early-stopping validation never holds a cut of an episode the model trains on."""
    from fw.framework.episodes import Episode
    from fw.framework.pipeline import fold_groups
    from fw.framework.protocol import validation_split

    episodes, labels = [], []
    for i in range(24):
        label = ["safe", "LOC", "DIS"][i % 3]
        for cut in ("", "@1.000", "@2.500"):
            episodes.append(Episode(f"ep{i:03d}{cut}", label, {}))
            labels.append(i % 3)
    groups = fold_groups(episodes)
    assert groups is not None and len(set(groups)) == 24
    for seed in range(5):
        train, val = validation_split(np.array(labels), groups, 0.25, seed)
        assert len(val) and not {groups[i] for i in train} & {groups[i] for i in val}
    whole = [e for e in episodes if "@" not in e.id]
    assert fold_groups(whole) is None  # no groups, no cuts: stratified, as before
