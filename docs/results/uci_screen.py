"""The screening behind fw's extra-trees row on the UCI data (docs/results/uci.md): fourteen variants beside the peers'
forest and boosting, on fw's own group-aware splits of LP1-LP5 at the development seeds 100-109 (never the reported
0-9), each variant's gap to the best peer per problem. fw's `pool` encoder computes the statistics and scikit-learn
fits the models in a plain loop (13 minutes on 2 cores); unlike fw's rows it does not standardize the channels first,
which moves the largest-magnitude statistic and so the figures by up to 4 points — the variant it picks
was then run in fw itself, as the page says. (The screening was first run with the statistics in float64, where
`pool` gives float32: the boosting rows' figures moved by up to 1 point, the trees' not at all, every worst gap and
the choice stayed the same.)

    .venv/bin/python docs/results/uci_screen.py FOLDER   # FOLDER holds lp1.data.txt ... lp5.data.txt
"""

from __future__ import annotations

import hashlib
import sys
import warnings
from pathlib import Path

import numpy as np
from sklearn.ensemble import ExtraTreesClassifier, HistGradientBoostingClassifier, RandomForestClassifier
from sklearn.metrics import f1_score

from fw.framework.protocol import splits
from fw.framework.study import ProtocolSpec
from fw.framework.features import Features
from fw.plugins.datasets.uci import WINDOW_S, parse
from fw.plugins.encoders.signal import Pool
from fw.plugins.encoders.signal_plugin import PoolConfig

PROBLEMS = ["lp1", "lp2", "lp3", "lp4", "lp5"]
S7 = ["mean", "std", "min", "max", "first", "last", "slope"]
S15 = S7 + ["variation", "diff_std", "q25", "median", "q75", "argmax", "argmin", "abs_max"]


def stats(v: np.ndarray, which: list[str]) -> np.ndarray:
    """fw's `pool` encoder's statistics of every channel of v (steps x channels), on the UCI clock."""
    times = np.linspace(0, WINDOW_S, len(v))
    return Pool(PoolConfig(stats=which)).transform(Features(v, times, "sequence")).values


def magnitudes(v: np.ndarray) -> np.ndarray:
    """The six axes and the force's and the torque's magnitude."""
    return np.column_stack([v, np.linalg.norm(v[:, :3], axis=1), np.linalg.norm(v[:, 3:], axis=1)])


FEATURES = {
    "7 stats": lambda v: stats(v, S7),
    "15 stats": lambda v: stats(v, S15),
    "15 stats + magnitudes": lambda v: stats(magnitudes(v), S15),
    "15 stats + changes' 7": lambda v: np.concatenate([stats(v, S15), stats(np.diff(v, axis=0), S7)]),
    "15 stats + magnitudes + changes' 7": lambda v: np.concatenate(
        [stats(magnitudes(v), S15), stats(np.diff(magnitudes(v), axis=0), S7)]
    ),
}


def forest(seed: int, **kw) -> RandomForestClassifier:
    return RandomForestClassifier(500, random_state=seed, n_jobs=2, **kw)


def extra(seed: int, trees: int = 500, **kw) -> ExtraTreesClassifier:
    return ExtraTreesClassifier(trees, random_state=seed, n_jobs=2, **kw)


def boosting(seed: int) -> HistGradientBoostingClassifier:  # fw's gradient-boosting defaults
    return HistGradientBoostingClassifier(
        max_iter=200, max_leaf_nodes=15, min_samples_leaf=5, early_stopping=False, random_state=seed
    )


class Average:
    """The mean of the members' class probabilities."""

    def __init__(self, members):
        self.members = members

    def fit(self, X, y):
        for m in self.members:
            m.fit(X, y)
        self.classes_ = self.members[0].classes_
        return self

    def predict(self, X):
        return self.classes_[np.mean([m.predict_proba(X) for m in self.members], 0).argmax(1)]


PEERS = {
    "forest, 7 stats (peer)": ("7 stats", forest),
    "boosting, 7 stats (peer)": ("7 stats", boosting),
}
VARIANTS = {
    "extra trees, 15 stats (first version)": ("15 stats", extra),
    "extra trees, 15 stats, half the stats": ("15 stats", lambda s: extra(s, max_features=0.5)),
    "extra trees, 15 stats, all the stats": ("15 stats", lambda s: extra(s, max_features=1.0)),
    "extra trees, 15 stats, log2": ("15 stats", lambda s: extra(s, max_features="log2")),
    "extra trees, 15 stats, balanced": ("15 stats", lambda s: extra(s, class_weight="balanced")),
    "extra trees, 15 stats, half, balanced": (
        "15 stats",
        lambda s: extra(s, max_features=0.5, class_weight="balanced"),
    ),
    "extra trees, 15 stats, 2000 trees": ("15 stats", lambda s: extra(s, 2000)),
    "extra trees, + magnitudes": ("15 stats + magnitudes", extra),
    "extra trees, + changes": ("15 stats + changes' 7", extra),
    "extra trees, + magnitudes + changes": ("15 stats + magnitudes + changes' 7", extra),
    "forest, + magnitudes": ("15 stats + magnitudes", forest),
    "boosting, 15 stats": ("15 stats", boosting),
    "boosting, + magnitudes": ("15 stats + magnitudes", boosting),
    "extra trees + boosting, averaged": ("15 stats", lambda s: Average([extra(s), boosting(s)])),
    "extra trees (half) + boosting, averaged": (
        "15 stats",
        lambda s: Average([extra(s, max_features=0.5), boosting(s)]),
    ),
}


def main(folder: Path) -> None:
    warnings.filterwarnings("ignore")
    spec = ProtocolSpec(split="holdout", test_size=0.2, seeds=10, first_seed=100, groups="auto")
    rows = {**PEERS, **VARIANTS}
    score: dict[tuple[str, str], float] = {}
    for problem in PROBLEMS:
        episodes = parse((folder / f"{problem}.data.txt").read_text(), problem)
        y = np.array([label for label, _ in episodes])
        series = [v.astype(np.float64) for _, v in episodes]
        groups = [hashlib.sha1(v.tobytes()).hexdigest()[:12] for _, v in episodes]  # as fw's uci source groups
        X = {name: np.stack([f(v) for v in series]) for name, f in FEATURES.items()}
        for name, (features, make) in rows.items():
            fs = []
            for s in splits(spec, list(y), groups):
                model = make(s.seed).fit(X[features][s.train], y[s.train])
                fs.append(100 * f1_score(y[s.test], model.predict(X[features][s.test]), average="weighted"))
            score[problem, name] = float(np.mean(fs))
        print(f"{problem} done", file=sys.stderr)
    print(f"{'seeds 100-109':42s}" + "".join(f"{p:>8s}" for p in PROBLEMS) + "   worst gap to the best peer")
    for name in rows:
        best = [max(score[p, k] for k in PEERS) for p in PROBLEMS]
        gaps = [score[p, name] - b for p, b in zip(PROBLEMS, best)]
        worst = "" if name in PEERS else f"   {min(gaps):+.2f} ({PROBLEMS[int(np.argmin(gaps))].upper()})"
        print(f"{name:42s}" + "".join(f"{score[p, name]:8.2f}" for p in PROBLEMS) + worst)


if __name__ == "__main__":
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_dir():
        sys.exit("usage: python docs/results/uci_screen.py FOLDER (the folder holding lp1.data.txt ... lp5.data.txt)")
    missing = [f"{p}.data.txt" for p in PROBLEMS if not (Path(sys.argv[1]) / f"{p}.data.txt").is_file()]
    if missing:
        sys.exit(f"error: {sys.argv[1]} lacks {', '.join(missing)}: the screening needs all five problems")
    main(Path(sys.argv[1]))
