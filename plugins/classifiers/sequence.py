"""Recurrent sequence models (LSTM, GRU, Elman RNN), written once for two places:

- as a **head** after fusion: logits for every step (``decision: majority-vote``) or for the
  episode (from the last valid step);
- as the last **encoder** of a stream's chain: the sequence becomes one vector.

With ``attention: true`` the recurrent outputs go through scaled dot-product self-attention and a
dense layer (CLUE-AI's temporal block, thesis §6.1.1): the output is the concatenation of the
attention output and the recurrent output (2 x 512 = 1024 with the thesis' 512 units).
``input_dropout`` is the dropout on the incoming features (0.4 after the CNN in CLUE-AI). ``project: N``
puts a learned linear layer of N outputs between them and the recurrent cell (a low-rank factorisation of the
cell's input weights, trained with the rest): with CLUE-AI's 10 240 inputs a step (2 x 2 cells of 1280
features and their change) the LSTM's input weights are 21 M parameters, with ``project: 256`` 2.6 M + 0.5 M.
``cells: N`` with ``project`` reads the step as the N cells of a frame grid (the CNN encoder's ``grid``, cells
fastest within each channel, as ``grid`` then ``delta`` lay them out) and projects every cell's channels with one
layer shared by all cells: a finer grid for few weights (4 x 4 cells of 1280 features and their change with
``project: 32``: 82 k weights, 512 inputs a step), and a change seen in one cell is read as it would be in another.
It assumes the step comes from ``grid`` through ``delta`` and ``standardize`` with nothing that mixes the features
between: composing a study checks that (framework/compose.py ``_check_cells``: a CNN's ``grid: g`` with g x g = N
before it, only encoders tagged ``cells: keep`` between); the module checks the width when it is built.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from fw.framework.errors import FwError
from fw.plugins.classifiers.sequence_plugin import RecurrentConfig

if TYPE_CHECKING:
    from fw.framework.steppers import PrefixStepper

CELLS = {"lstm": nn.LSTM, "gru": nn.GRU, "rnn": nn.RNN}


class CellProjection(nn.Module):
    """One linear layer applied to every cell of a grid: B x T x (channels * cells), cells fastest, becomes
    B x T x (cells * out)."""

    def __init__(self, in_dim: int, cells: int, out: int):
        super().__init__()
        if in_dim % cells:
            raise FwError(
                f"cells: {cells}: the step's {in_dim} features are not a whole number of channels for each "
                f"of {cells} cells; set cells to the grid's cells (grid g gives g x g)"
            )
        self.cells = cells
        self.linear = nn.Linear(in_dim // cells, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        per_cell = x.reshape(*x.shape[:-1], -1, self.cells).transpose(-1, -2)  # ... x cells x channels
        return self.linear(per_cell).flatten(-2)


def _last_valid(out: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return out[:, -1]
    last = mask.long().sum(dim=1).clamp(min=1) - 1
    return out[torch.arange(len(out)), last]


class RecurrentModule(nn.Module):
    def __init__(self, cell: str, in_dim: int, config: RecurrentConfig, n_classes: int | None, steps: bool):
        super().__init__()
        if config.project and config.cells:
            self.project: nn.Module | None = CellProjection(in_dim, config.cells, config.project)
        else:
            self.project = nn.Linear(in_dim, config.project) if config.project else None
        width_in = config.project * (config.cells or 1) if config.project else in_dim
        self.rnn = CELLS[cell](
            width_in,
            config.hidden,
            num_layers=config.layers,
            batch_first=True,
            dropout=config.dropout if config.layers > 1 else 0.0,
            bidirectional=config.bidirectional,
        )
        width = config.hidden * (2 if config.bidirectional else 1)
        self.in_drop = nn.Dropout(config.input_dropout)
        self.attend = nn.Linear(width, width) if config.attention else None
        self.last_attention: torch.Tensor | None = None  # B x T: attention each step receives (for plots)
        if config.attention:
            width *= 2
        self.drop = nn.Dropout(config.dropout)
        self.steps = steps
        self.out = nn.Linear(width, n_classes) if n_classes else None
        self.out_dim = n_classes or width

    def _attention(self, out: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """Scaled dot-product self-attention (queries, keys and values: the recurrent outputs), then dense."""
        scores = out @ out.transpose(1, 2) / out.shape[-1] ** 0.5
        if mask is not None:
            scores = scores.masked_fill(~mask[:, None, :], float("-inf"))
        weights = torch.softmax(scores, dim=-1)
        valid = mask.float() if mask is not None else torch.ones(out.shape[:2], device=out.device)
        # how much attention every step receives, averaged over the valid query steps
        self.last_attention = ((weights * valid[:, :, None]).sum(1) / valid.sum(1, keepdim=True).clamp(min=1)).detach()
        return torch.cat([self.attend(weights @ out), out], dim=-1)

    def enter(self, x: torch.Tensor) -> torch.Tensor:
        """The features as the recurrent cell receives them: dropped out, then projected where asked."""
        if self.in_drop.p:  # (dropout of 0 is the identity)
            x = self.in_drop(x)
        return self.project(x) if self.project is not None else x

    def online(self) -> "RecurrentStepper | PrefixStepper":
        """Tick by tick: the hidden state carried from one push to the next (a bidirectional network runs on
        the prefix instead)."""
        if self.rnn.bidirectional:
            from fw.framework.steppers import PrefixStepper

            return PrefixStepper(self)
        return RecurrentStepper(self)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        out, mask = self._features(x, mask)
        if self.out is None:
            return _last_valid(out, mask)
        return self.out(out) if self.steps else self.out(_last_valid(out, mask))

    def embed(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """B x width: what the output layer reads (the last valid step; with per-step logits their mean)."""
        out, mask = self._features(x, mask)
        if not self.steps or self.out is None:
            return _last_valid(out, mask)
        m = mask.to(out.dtype)[:, :, None] if mask is not None else torch.ones_like(out[:, :, :1])
        return (out * m).sum(1) / m.sum(1).clamp(min=1)

    def _features(self, x: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The (attended, dropped-out) recurrent outputs B x T x width, and the mask: None when every step is
        valid (the last valid step is then the last step, no gather)."""
        x = self.enter(x)
        if mask is not None and bool(mask.all()):
            mask = None  # every sequence fills the batch: the same numbers without masking, faster
        if mask is not None and self.rnn.bidirectional:
            # the backward direction must begin at each sequence's own last step: packed
            lengths = mask.long().sum(dim=1).clamp(min=1).cpu()
            packed = nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
            out, _ = self.rnn(packed)
            out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
        else:
            # One direction: a step's output depends on the steps before it only, so the padding after a sequence
            # changes none of its valid outputs, and everything after reads them through the mask (the last valid
            # step, masked attention keys, masked means, per-step outputs cut to each length). Packing gives the
            # same numbers up to rounding, but its backward on the CPU grows with the square of the length (torch
            # slices the packed steps one by one; each slice's gradient is a zeroed tensor of the whole): 4.6x the
            # time at 300 steps of a 2 x 128 LSTM, 21x at 1000 (bench/recurrent_padding.py). The padding is zeroed
            # first: a plugin's non-finite padding would otherwise reach the gradients (0 x NaN). (With dropout
            # between layers or after the cell its random masks fall on other elements than packing's: the same
            # training in distribution, not to the digit.)
            if mask is not None:
                x = x.masked_fill(~mask[..., None], 0.0)
            out, _ = self.rnn(x)
        if self.attend is not None:
            out = self._attention(out, mask)
        return (self.drop(out) if self.drop.p else out), mask


class RecurrentStepper:
    """The module online: new rows in, the hidden state carried. With attention the recurrent outputs so far
    are kept as keys and values; only the newest step's query is computed (exact for the episode vector,
    which reads the last step; a step's label sees the steps up to it, where offline it also sees later
    ones: ``exact_rows`` is then False and the whole sequence is labelled once at the end)."""

    def __init__(self, module: RecurrentModule):
        self.m = module
        self.h = None
        self.keys: torch.Tensor | None = None
        self.exact_rows = module.attend is None or module.out is None or not module.steps

    def _attend(self, new: torch.Tensor) -> torch.Tensor:
        """[attention output, recurrent output] of every new step, attending to the steps up to it."""
        start = 0 if self.keys is None else len(self.keys)
        self.keys = new if self.keys is None else torch.cat([self.keys, new])
        scores = new @ self.keys.T / new.shape[-1] ** 0.5  # n x T
        later = torch.arange(len(self.keys))[None, :] > (start + torch.arange(len(new)))[:, None]
        weights = torch.softmax(scores.masked_fill(later, float("-inf")), dim=-1)
        return torch.cat([self.m.attend(weights @ self.keys), new], dim=-1)

    def push(self, x: torch.Tensor) -> torch.Tensor:
        m = self.m
        out, self.h = m.rnn(m.enter(x)[None], self.h)
        out = out[0]
        if m.attend is not None:
            if m.out is None or not m.steps:
                new = out
                self.keys = new if self.keys is None else torch.cat([self.keys, new])
                last = self.keys[-1]
                weights = torch.softmax(self.keys @ last / last.shape[-1] ** 0.5, dim=0)
                out = torch.cat([m.attend(weights @ self.keys), last])[None]
            else:
                out = self._attend(out)
        out = m.drop(out)
        if m.out is None:
            return out[-1]
        return m.out(out) if m.steps else m.out(out[-1])


class Recurrent:
    """A recurrent network; the cell is fixed per registered name."""

    memory_params = ("hidden", "project")  # what bounds the memory a run takes (the out-of-memory hint)

    cell = "lstm"

    def __init__(self, config: RecurrentConfig):
        self.config = config

    def build(self, in_dim: int, n_classes: int | None = None, steps: bool = False) -> RecurrentModule:
        return RecurrentModule(self.cell, in_dim, self.config, n_classes, steps)

    def embedding(self, module: RecurrentModule, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The recurrent state the output layer reads (see the contract's NeuralHead.embedding)."""
        return module.embed(x, mask)


def _variant(cell: str, doc: str) -> type[Recurrent]:
    return type(cell.upper(), (Recurrent,), {"cell": cell, "__doc__": doc})


VARIANTS = {
    "lstm": _variant("lstm", "LSTM (thesis §5.4.4: 2 layers, 128 units)."),
    "gru": _variant("gru", "GRU (thesis §5.4.4: 2 layers, 128 units)."),
    "rnn": _variant("rnn", "Elman RNN with tanh units."),
}
LSTM, GRU, RNN = VARIANTS["lstm"], VARIANTS["gru"], VARIANTS["rnn"]  # the factories sequence_plugin names
