"""How informative the simulated microphone is: the sound SVM (the `sound-classes` encoder of the symbol-based
studies: a linear SVM on MFCC statistics of fragments, thesis §5.1.1) trained on the ground-truth sound events
(drop / ego-noise / no-sound) of some simulated episodes and scored on the events of the others.

Episodes, not fragments, are split (2/3 train, 1/3 test, stratified by class), so no recording is on both
sides. Prints the test accuracy, the train split's 5-fold CV accuracy, the events per class and the confusion.
Usage: python bench/sim_audio.py [--episodes 28] [--seed 0] [--splits 3]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from fw.framework.dataformat import open_dataset
from fw.plugins.datasets.sim import SimConfig, generate
from fw.plugins.encoders.audio import SoundClasses, SoundClassesConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=28)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--splits", type=int, default=3, help="random episode splits to average over")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        config = SimConfig(
            episodes=args.episodes, seed=args.seed, image_size=16, proportions="uniform", workers=args.workers
        )
        data = open_dataset(generate(Path(tmp) / "set", config, progress=False))
        episodes = list(data.episodes)
        labels = [ep.label for ep in episodes]
        accs, cvs = [], []
        confusion = np.zeros((3, 3), int)
        for split in range(args.splits):
            rng = np.random.default_rng([args.seed, split])
            test = set()
            for c in sorted(set(labels)):
                members = [i for i, label in enumerate(labels) if label == c]
                rng.shuffle(members)
                test.update(members[: max(1, len(members) // 3)])
            train = [ep for i, ep in enumerate(episodes) if i not in test]
            held = [ep for i, ep in enumerate(episodes) if i in test]
            svm = SoundClasses(SoundClassesConfig())
            svm.fit([], train)
            X, y = svm._labelled(held)
            pred = svm.classify(X)
            accs.append(float(np.mean(pred == y)))
            cvs.append(svm.cv_accuracy)
            np.add.at(confusion, (y, pred), 1)
        counts = {c: int(np.sum(confusion[i])) for i, c in enumerate(svm.classes)}
    print(
        f"sound SVM on the simulated events ({args.episodes} episodes, uniform classes, seed {args.seed}, "
        f"{args.splits} episode splits 2/3 train : 1/3 test):"
    )
    print(
        f"  test accuracy {100 * np.mean(accs):.2f} % (per split: {', '.join(f'{100 * a:.1f}' for a in accs)}); "
        f"train 5-fold CV {100 * np.mean(cvs):.2f} %"
    )
    print(f"  test events per class (summed over the splits): {counts}")
    print("  confusion (rows true, columns predicted: " + ", ".join(svm.classes) + "):")
    for i, c in enumerate(svm.classes):
        print(f"    {c:10s} " + " ".join(f"{v:5d}" for v in confusion[i]))


if __name__ == "__main__":
    main()
