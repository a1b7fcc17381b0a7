"""Recurrent sequence models (LSTM, GRU, Elman RNN), written once for two places:

- as a **head** after fusion: logits for every step (``decision: majority-vote``) or for the
  episode (from the last valid step);
- as the last **encoder** of a stream's chain: the sequence becomes one vector.
"""
from __future__ import annotations

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from fw.framework.hookspecs import hookimpl

CELLS = {"lstm": nn.LSTM, "gru": nn.GRU, "rnn": nn.RNN}


class RecurrentConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    hidden: int = Field(128, ge=1)
    layers: int = Field(2, ge=1)
    dropout: float = Field(0.0, ge=0, lt=1, description="between recurrent layers and before the output layer")
    bidirectional: bool = False


def _last_valid(out: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return out[:, -1]
    last = mask.long().sum(dim=1).clamp(min=1) - 1
    return out[torch.arange(len(out)), last]


class RecurrentModule(nn.Module):
    def __init__(self, cell: str, in_dim: int, config: RecurrentConfig, n_classes: int | None, steps: bool):
        super().__init__()
        self.rnn = CELLS[cell](in_dim, config.hidden, num_layers=config.layers, batch_first=True,
                               dropout=config.dropout if config.layers > 1 else 0.0,
                               bidirectional=config.bidirectional)
        width = config.hidden * (2 if config.bidirectional else 1)
        self.drop = nn.Dropout(config.dropout)
        self.steps = steps
        self.out = nn.Linear(width, n_classes) if n_classes else None
        self.out_dim = n_classes or width

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is not None:
            lengths = mask.long().sum(dim=1).clamp(min=1).cpu()
            packed = nn.utils.rnn.pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
            out, _ = self.rnn(packed)
            out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
        else:
            out, _ = self.rnn(x)
        out = self.drop(out)
        if self.out is None:
            return _last_valid(out, mask)
        return self.out(out) if self.steps else self.out(_last_valid(out, mask))


class Recurrent:
    """A recurrent network; the cell is fixed per registered name."""

    cell = "lstm"

    def __init__(self, config: RecurrentConfig):
        self.config = config

    def build(self, in_dim: int, n_classes: int | None = None, steps: bool = False) -> RecurrentModule:
        return RecurrentModule(self.cell, in_dim, self.config, n_classes, steps)


def _variant(cell: str, doc: str) -> type[Recurrent]:
    return type(cell.upper(), (Recurrent,), {"cell": cell, "__doc__": doc})


VARIANTS = {
    "lstm": _variant("lstm", "LSTM (thesis §5.4.4: 2 layers, 128 units)"),
    "gru": _variant("gru", "GRU (thesis §5.4.4: 2 layers, 128 units)"),
    "rnn": _variant("rnn", "Elman RNN with tanh units"),
}


@hookimpl
def fw_register(registry):
    for name, cls in VARIANTS.items():
        registry.add("head", name, cls, config=RecurrentConfig,
                     tags={"input": "sequence", "steps": True, "trainer": "lightning"})
        registry.add("encoder", name, cls, config=RecurrentConfig,
                     tags={"input": "sequence", "output": "vector", "trainer": "lightning"})
