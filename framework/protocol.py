"""Evaluation protocols: repeated stratified holdout (the thesis: 80/20 over 10 seeds), stratified
k-fold, and their group-aware versions that keep every recording group on one side."""
from __future__ import annotations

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


def _group_folds(n_splits: int, seed: int) -> StratifiedGroupKFold:
    return StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)


def _check_counts(y: np.ndarray, spec: ProtocolSpec) -> None:
    need = spec.folds if spec.split == "kfold" else 2
    values, counts = np.unique(y, return_counts=True)
    few = [f"{v} ({c})" for v, c in zip(values, counts) if c < need]
    if few:
        raise FwError(f"stratified {spec.split} splits need at least {need} episodes of every class; too few: "
                      f"{', '.join(few)}. Add episodes, or leave those classes out of the data set")


def splits(spec: ProtocolSpec, labels: list[str], groups: list[str] | None) -> list[Split]:
    y = np.asarray(labels)
    _check_counts(y, spec)
    idx = np.arange(len(y))
    use_groups = groups is not None and spec.groups == "auto"
    g = np.asarray(groups) if use_groups else None
    out: list[Split] = []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*least populated class.*")
        for seed in range(spec.first_seed, spec.first_seed + spec.seeds):
            if spec.split == "holdout":
                if use_groups:
                    train, test = next(_group_folds(max(2, round(1 / spec.test_size)), seed).split(idx, y, g))
                else:
                    train, test = next(StratifiedShuffleSplit(1, test_size=spec.test_size, random_state=seed).split(idx, y))
                out.append(Split(f"seed{seed}", seed, np.sort(train), np.sort(test)))
            else:
                folds = _group_folds(spec.folds, seed) if use_groups else \
                    StratifiedKFold(spec.folds, shuffle=True, random_state=seed)
                for k, (train, test) in enumerate(folds.split(idx, y, g)):
                    out.append(Split(f"seed{seed}-fold{k}", seed, np.sort(train), np.sort(test)))
    return out


def validation_split(y: np.ndarray, groups: list[str] | None, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation positions inside a train split (for early stopping); group-aware when groups exist."""
    idx = np.arange(len(y))
    if fraction <= 0 or len(y) < 4:
        return idx, idx[:0]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*least populated class.*")
        if groups is not None:
            train, val = next(_group_folds(max(2, round(1 / fraction)), seed).split(idx, y, np.asarray(groups)))
        else:
            try:
                train, val = next(StratifiedShuffleSplit(1, test_size=fraction, random_state=seed).split(idx, y))
            except ValueError:  # a class with a single member cannot be stratified
                train, val = next(ShuffleSplit(1, test_size=fraction, random_state=seed).split(idx))
    return np.sort(train), np.sort(val)
