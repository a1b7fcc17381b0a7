"""Evaluation protocols: repeated stratified holdout (the thesis: 80/20 over 10 seeds), stratified
k-fold, and their group-aware versions that keep every recording group on one side; classes held out
of training as unknown anomalies (``protocol.unknown``), also one class at a time (leave-one-class-out).
With ``protocol.dedupe`` the runner drops repeated recordings first (``EpisodeSet.without_repeats``), so the
splits index the distinct recordings; ``described`` says which protocol ran."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from sklearn.model_selection import ShuffleSplit, StratifiedGroupKFold, StratifiedKFold, StratifiedShuffleSplit

from .errors import FwError
from .study import ProtocolSpec


@dataclass(frozen=True)
class Split:
    name: str  # "seed3" or "seed3-fold2"
    seed: int
    train: np.ndarray
    test: np.ndarray
    unknown: tuple[str, ...] = ()  # classes held out: none of their episodes in train, all of them in test
    draw: int | None = None  # protocol.draws: the draw whose episodes the split indexes


def _group_folds(n_splits: int, seed: int) -> StratifiedGroupKFold:
    return StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)


def _group_holdout(idx: np.ndarray, y: np.ndarray, groups: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, ...]:
    """A group-aware stratified holdout: one of ``k`` group folds as the held-out part. scikit-learn builds the folds
    group by group, the groups with the most episodes of a class first, each into the best fold so far, the first on
    a tie: a group of repeated recordings lands in fold 0 at every seed (and keeps its class's other episodes out of
    it). So the held-out fold is drawn with the seed, among the folds that leave an episode of every class to train
    on (a class whose episodes are all one group is then never held out: it could not be trained on), and every other
    group is held out with about the same chance, 1/k. When every group is one episode, the folds are a stratified
    draw over the episodes and fold 0 is taken, as fw always did (the same splits as before on such data)."""
    folds = list(_group_folds(k, seed).split(idx, y, groups))
    if len(set(groups.tolist())) == len(groups):
        return folds[0]
    classes = len(set(y.tolist()))
    fit = [f for f in folds if len(set(y[f[0]].tolist())) == classes] or folds
    return fit[int(np.random.default_rng(seed).integers(len(fit)))]


def _check_counts(y: np.ndarray, spec: ProtocolSpec) -> None:
    need = spec.folds if spec.split == "kfold" else 2
    values, counts = np.unique(y, return_counts=True)
    few = [f"{v} ({c})" for v, c in zip(values, counts) if c < need]
    if few:
        raise FwError(
            f"stratified {spec.split} splits need at least {need} episodes of every class; too few: "
            f"{', '.join(few)}. Add episodes, or leave those classes out of the data set (data.params.classes: "
            "the classes to keep, for an episodes set or a simulated one)"
        )


def described(spec: ProtocolSpec, groups: list[str] | None, dropped: int | None = None) -> str:
    """The protocol in words, for the results: e.g. ``group-aware stratified 80/20 holdout, 10 seeds`` or
    ``stratified 80/20 holdout, 10 seeds, 1 repeated recording removed`` (``dropped``: how many, None when not known
    yet: said without a number when the protocol deduplicates)."""
    grouped = "group-aware " if groups is not None and spec.groups == "auto" else ""
    # a group-aware holdout holds out one of round(1 / test_size) group folds: its share is that fold's
    share = round(100 / max(2, round(1 / spec.test_size))) if grouped else round(100 * spec.test_size)
    split = f"{100 - share}/{share} holdout" if spec.split == "holdout" else f"{spec.folds}-fold"
    seeds = f"{spec.seeds} seed{'s' if spec.seeds != 1 else ''}"
    if spec.first_seed:
        seeds += f" from {spec.first_seed}"
    text = f"{grouped}stratified {split}, {seeds}"
    if dropped is not None:
        text += f", {dropped} repeated recording{'s' if dropped != 1 else ''} removed"
    elif spec.dedupe:
        text += ", repeated recordings removed"
    if spec.unknown:
        text += ", unknown: " + (spec.unknown if isinstance(spec.unknown, str) else "+".join(spec.unknown))
    if spec.draws:
        text += f", in each of {len(spec.draws)} draw{'s' if len(spec.draws) != 1 else ''} " + ", ".join(
            map(str, spec.draws)
        )
    return text


SHARE_TOLERANCE = 0.05  # a group-aware split may miss test_size / val_fraction by at most this much


def held_out(spec: ProtocolSpec, labels: list[str], safe_class: str | None) -> list[tuple[str, ...]]:
    """The class sets held out of training, one per round of splits: () when none; each anomaly class alone for
    ``leave-one-class-out``; else the listed classes together. Refuses a class the data lacks, the safe class, and
    a hold-out that leaves fewer than two known classes."""
    present = list(dict.fromkeys(labels))
    if not spec.unknown:
        return [()]
    rounds: list[tuple[str, ...]]
    if spec.unknown == "leave-one-class-out":
        rounds = [(c,) for c in present if c != safe_class]
    else:
        rounds = [tuple(dict.fromkeys(spec.unknown))]
    for held in rounds:
        missing = [c for c in held if c not in present]
        if missing:
            raise FwError(
                f"protocol.unknown: the data set has no class {', '.join(missing)}; its classes: "
                f"{', '.join(sorted(present))}"
            )
        if safe_class in held:
            raise FwError(
                f"protocol.unknown: '{safe_class}' is the safe class, not an anomaly; hold out anomaly classes only"
            )
        if len([c for c in present if c not in held]) < 2:
            raise FwError(
                f"protocol.unknown: holding out {', '.join(held)} leaves fewer than two known classes to train on"
            )
    return rounds


def _share_misses(spec: ProtocolSpec, every: list[Split], n: int) -> tuple[list[float], Split] | None:
    """A group-aware holdout's test shares over its splits (of ``n`` episodes) and the split that misses test_size
    most, when one misses it by more than SHARE_TOLERANCE (else None)."""
    shares = [len(s.test) / n for s in every]
    worst = max(range(len(shares)), key=lambda i: abs(shares[i] - spec.test_size))
    return (shares, every[worst]) if abs(shares[worst] - spec.test_size) > SHARE_TOLERANCE else None


def _share_fits(spec: ProtocolSpec, y: np.ndarray, groups: list[str]) -> bool:
    """Whether the group-aware holdout of ``spec`` passes the share check (not when the data cannot give its folds)."""
    try:
        return _share_misses(spec, _splits(spec, list(y), groups), len(y)) is None
    except (FwError, ValueError):  # too few groups or episodes for that many folds
        return False


def _share_refusal(spec: ProtocolSpec, y: np.ndarray, groups: list[str], every: list[Split], where: str) -> None:
    """Refuse a group-aware holdout (its splits ``every``) whose test share misses test_size at some seed, suggesting
    a test_size only when the split it gives passes the same check (another test_size is another number of group
    folds)."""
    missed = _share_misses(spec, every, len(y))
    if missed is None:
        return
    shares, worst = missed
    low, high = f"{min(shares):.0%}", f"{max(shares):.0%}"
    said = (
        f"{low} of the episodes in the test side"
        if low == high
        else f"{low}-{high} of the episodes in the test side over its seeds (seed {worst.seed}: "
        f"{len(worst.test) / len(y):.0%})"
    )
    suggested = round(float(np.mean(shares)), 2)
    fix = (
        f"protocol.test_size to {suggested:.2f}, or protocol.groups: off"
        if 0 < suggested < 1
        and suggested != spec.test_size
        and _share_fits(spec.model_copy(update={"test_size": suggested}), y, groups)
        else "protocol.groups: off, or add recordings"
    )
    raise FwError(
        f"protocol.test_size {spec.test_size:g}: the group-aware split of {where} ({len(set(groups))} recording "
        f"groups) would put {said}; set {fix}"
    )


def check_protocol(
    spec: ProtocolSpec,
    labels: list[str],
    groups: list[str] | None,
    val_fraction: float | None,
    where: str = "the data set",
    safe_class: str | None = None,
) -> list[str]:
    """Refuse, before any work, splits that the data cannot give: too few episodes of a class, more folds than
    groups, a group-aware test split whose share misses test_size by more than 5 points at some seed, a group-aware
    split with a class missing from its train side. Said (returned as notes): a class that a group-aware holdout
    never tests (its episodes are one recording group), a group-aware validation split that misses val_fraction."""
    y = np.asarray(labels)
    _check_counts(y, spec)
    held_out(spec, labels, safe_class)
    every = splits(spec.model_copy(update={"unknown": []}), labels, groups)  # (no draws: the plain protocol's)
    notes: list[str] = []
    if groups is not None and spec.groups == "auto":
        if spec.split == "holdout":
            _share_refusal(spec, y, groups, every, where)
        for s in every:
            missing = sorted(set(labels) - set(y[s.train].tolist()))
            if missing:
                raise FwError(
                    f"the group-aware split {s.name} of {where} has no episode of {', '.join(missing)} to train on: "
                    "every recording group of it is on the test side. Set protocol.groups: off, or add recordings of "
                    "those classes"
                )
        tested = set(y[np.concatenate([s.test for s in every])].tolist())
        never = [c for c in dict.fromkeys(labels) if c not in tested]
        if never:
            notes.append(
                f"class {', '.join(never)}: its episodes are one recording group, which the group-aware holdout keeps "
                "on the train side: trained on, never tested (protocol.groups: off tests it, or add recordings)"
            )
    if not val_fraction:
        return notes
    train = every[0].train
    if len(train) < 4 or groups is None:
        return notes  # too few to hold any out (training runs without early stopping), or a stratified split
    _, val = validation_split(y[train], list(np.asarray(groups)[train]), val_fraction, every[0].seed)
    share = len(val) / len(train)
    if abs(share - val_fraction) > SHARE_TOLERANCE:
        # said, not refused: early stopping still works, only on another share than asked
        notes.append(
            f"train.val_fraction {val_fraction:g}: the group-aware validation split of {where} holds out "
            f"{share:.0%} of the train episodes ({len(set(np.asarray(groups)[train]))} recording groups); set "
            f"train.val_fraction to {share:.2f} to say so, or add recordings"
        )
    return notes


def splits(
    spec: ProtocolSpec,
    labels: list[str],
    groups: list[str] | None,
    safe_class: str | None = None,
    draws: list[int] | None = None,
) -> list[Split]:
    """The protocol's splits; with ``protocol.unknown`` every split of the plain protocol once per held-out class set,
    its held-out episodes moved from train to test (so every round tests on the same known episodes). With ``draws``
    (the draw of every episode, ``protocol.draws``) each draw is split on its own, its splits named ``draw101-...``:
    no split trains on one draw and tests on another."""
    if draws is not None:
        return _drawn_splits(spec, labels, groups, safe_class, draws)
    base = _splits(spec, labels, groups)
    rounds = held_out(spec, labels, safe_class)
    if rounds == [()]:
        return base
    y = np.asarray(labels)
    out = []
    for held in rounds:
        out_of = np.isin(y, held)
        suffix = f"-out-{'+'.join(held)}" if spec.unknown == "leave-one-class-out" else ""
        for s in base:
            out.append(
                Split(
                    s.name + suffix,
                    s.seed,
                    s.train[~out_of[s.train]],
                    np.sort(np.concatenate([s.test, s.train[out_of[s.train]]])),
                    held,
                )
            )
    return out


def _drawn_splits(
    spec: ProtocolSpec, labels: list[str], groups: list[str] | None, safe_class: str | None, draws: list[int]
) -> list[Split]:
    from .draws import draw_name

    of = np.asarray(draws)
    out = []
    for draw in dict.fromkeys(draws):
        where = np.flatnonzero(of == draw)
        mine = splits(
            spec, [labels[i] for i in where], None if groups is None else [groups[i] for i in where], safe_class
        )
        out += [
            Split(f"{draw_name(draw)}-{s.name}", s.seed, where[s.train], where[s.test], s.unknown, draw) for s in mine
        ]
    return out


def _check_holdout_sizes(n: int, classes: int, test_size: float) -> None:
    """A stratified holdout puts an episode of every class on each side: refuse sizes that cannot (the parts'
    sizes as scikit-learn's StratifiedShuffleSplit computes them)."""
    n_test = math.ceil(test_size * n)
    n_train = math.floor((1 - test_size) * n)
    for part, size, share in (("test", n_test, test_size), ("train", n_train, 1 - test_size)):
        if size < classes:
            fix = (
                f"protocol.test_size to at least {math.ceil(100 * classes / n) / 100:.2f}"
                if part == "test"
                else f"protocol.test_size to at most {math.floor(100 * (1 - classes / n)) / 100:.2f}"
            )
            raise FwError(
                f"a stratified holdout of {n} episodes puts {size} in its {part} part (a share of "
                f"{share:.2f}), fewer than the {classes} classes, which each need one there. Set {fix}, "
                "or add episodes"
            )


def _splits(spec: ProtocolSpec, labels: list[str], groups: list[str] | None) -> list[Split]:
    y = np.asarray(labels)
    _check_counts(y, spec)
    idx = np.arange(len(y))
    use_groups = groups is not None and spec.groups == "auto"
    g = np.asarray(groups) if use_groups else None
    if use_groups:
        n_groups = len(set(groups)) if groups is not None else 0
        need = spec.folds if spec.split == "kfold" else max(2, round(1 / spec.test_size))
        if n_groups < need:
            raise FwError(
                f"a group-aware {spec.split} split needs at least {need} recording groups; the data has "
                f"{n_groups}. Set protocol.groups: off, or add recordings"
            )
        largest = int(np.unique(y, return_counts=True)[1].max())
        if largest < need:  # scikit-learn's StratifiedGroupKFold refuses when every class is smaller than its folds
            how = (
                f"protocol.folds to {largest}"
                if spec.split == "kfold"
                else f"protocol.test_size to {1 / max(largest, 2):.2f} ({max(largest, 2)} group folds)"
            )
            raise FwError(
                f"a group-aware {spec.split} split uses {need} folds of recording groups and needs a class "
                f"with at least {need} episodes; the largest has {largest}. Set {how}, or "
                "protocol.groups: off, or add episodes"
            )
    if spec.split == "holdout" and not use_groups:
        _check_holdout_sizes(len(y), len(set(labels)), spec.test_size)
    out: list[Split] = []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*least populated class.*")
        for seed in range(spec.first_seed, spec.first_seed + spec.seeds):
            if spec.split == "holdout":
                if g is not None:  # (use_groups)
                    train, test = _group_holdout(idx, y, g, max(2, round(1 / spec.test_size)), seed)
                else:
                    train, test = next(
                        StratifiedShuffleSplit(1, test_size=spec.test_size, random_state=seed).split(idx, y)
                    )
                out.append(Split(f"seed{seed}", seed, np.sort(train), np.sort(test)))
            else:
                folds = (
                    _group_folds(spec.folds, seed)
                    if use_groups
                    else StratifiedKFold(spec.folds, shuffle=True, random_state=seed)
                )
                for k, (train, test) in enumerate(folds.split(idx, y, g)):
                    out.append(Split(f"seed{seed}-fold{k}", seed, np.sort(train), np.sort(test)))
    return out


def validation_split(
    y: np.ndarray, groups: list[str] | None, fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation positions inside a train split (for early stopping); group-aware when groups exist."""
    idx = np.arange(len(y))
    if fraction <= 0 or len(y) < 4:
        return idx, idx[:0]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*least populated class.*")
        if groups is not None:
            # never more folds than groups, nor than the largest class has members
            folds = min(max(2, round(1 / fraction)), len(set(groups)), int(np.unique(y, return_counts=True)[1].max()))
            if folds < 2:
                return idx, idx[:0]
            train, val = _group_holdout(idx, y, np.asarray(groups), folds, seed)
        else:
            try:
                train, val = next(StratifiedShuffleSplit(1, test_size=fraction, random_state=seed).split(idx, y))
            except ValueError:  # a class with a single member cannot be stratified
                train, val = next(ShuffleSplit(1, test_size=fraction, random_state=seed).split(idx))
    return np.sort(train), np.sort(val)


def inner_folds(y: np.ndarray, groups: list[str] | None, k: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """k stratified folds of a train split (group-aware when groups exist), for choosing an epoch budget."""
    idx = np.arange(len(y))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*least populated class.*")
        k = min(k, len(y))
        # scikit-learn's group folds refuse when every class has fewer members than folds: stratify without groups
        if groups is not None and len(set(groups)) >= k and np.unique(y, return_counts=True)[1].max() >= k:
            folds = _group_folds(k, seed).split(idx, y, np.asarray(groups))
        else:
            try:
                folds = list(StratifiedKFold(k, shuffle=True, random_state=seed).split(idx, y))
            except ValueError:  # too few members of every class to stratify
                from sklearn.model_selection import KFold

                folds = KFold(k, shuffle=True, random_state=seed).split(idx)
        return [(np.sort(a), np.sort(b)) for a, b in folds]
