"""What does running a padded batch through the recurrent cell unpacked save over packing it?

fw's recurrent modules (``plugins/classifiers/sequence.py``) run a one-direction cell on the padded batch as it
is; packing (``pack_padded_sequence``) gives the valid steps the same outputs up to rounding, but its backward on
the CPU slices the packed steps one at a time, and each slice's gradient is a zeroed tensor the size of the whole,
so it grows with the square of the length. For the shapes fw trains — the symbol-based LSTM (2 x 128 on a few
dozen symbols a step, hundreds to thousands of steps) and CLUE-AI's frame LSTM (512 units on 1280 features, tens
of steps) — it times one forward and backward of a batch of 16 whose lengths are drawn between a third of the
longest and the longest, packed and unpacked, with the same weights and inputs, interleaved (packed first in
even rounds), and prints the median of each and the ratio packed / unpacked measured in this run.
Usage: python bench/recurrent_padding.py [--repeat 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from fw.plugins.classifiers.sequence import RecurrentConfig, RecurrentModule

SHAPES = [  # (label, cell, input width, hidden, layers, attention, longest sequence)
    ("symbol-based LSTM 2 x 128, 300 steps", "lstm", 40, 128, 2, False, 300),
    ("symbol-based LSTM 2 x 128, 1000 steps", "lstm", 40, 128, 2, False, 1000),
    ("symbol-based GRU 2 x 128, 1000 steps", "gru", 40, 128, 2, False, 1000),
    ("CLUE-AI frame LSTM 512 + attention, 60 steps", "lstm", 1280, 512, 1, True, 60),
]


def _packed(module: RecurrentModule, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The module's episode logits with the batch packed (what fw did before)."""
    lengths = mask.long().sum(dim=1)
    packed = nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
    out, _ = module.rnn(packed)
    out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
    if module.attend is not None:
        out = module._attention(out, mask)
    assert module.out is not None
    return module.out(out[torch.arange(len(out)), lengths - 1])


def _seconds(step, module: RecurrentModule) -> float:
    module.zero_grad()
    start = time.perf_counter()
    step().sum().backward()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)  # as fw trains
    print(f"{'shape':<48} {'packed s':>9} {'unpacked s':>11} {'packed / unpacked':>18}")
    for label, cell, width, hidden, layers, attention, longest in SHAPES:
        torch.manual_seed(0)
        config = RecurrentConfig(hidden=hidden, layers=layers, attention=attention)
        module = RecurrentModule(cell, width, config, 7, steps=False)
        x = torch.randn(16, longest, width)
        lengths = torch.randint(longest // 3, longest + 1, (16,))
        lengths[0] = longest
        mask = torch.arange(longest)[None, :] < lengths[:, None]
        with torch.no_grad():  # the two give the same logits (up to rounding) before either is timed
            torch.testing.assert_close(module(x, mask), _packed(module, x, mask), rtol=1e-4, atol=1e-5)
        _seconds(lambda: module(x, mask), module)  # warm-up
        packed, unpacked = [], []
        for r in range(args.repeat):
            runs = [(packed, lambda: _packed(module, x, mask)), (unpacked, lambda: module(x, mask))]
            for times, step in runs if r % 2 == 0 else runs[::-1]:
                times.append(_seconds(step, module))
        p, u = sorted(packed)[len(packed) // 2], sorted(unpacked)[len(unpacked) // 2]
        print(f"{label:<48} {p:>9.3f} {u:>11.3f} {p / u:>17.1f}x")


if __name__ == "__main__":
    main()
