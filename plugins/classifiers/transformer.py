"""A transformer encoder over a sequence (thesis Table 6.9: in place of CLUE-AI's LSTM + attention).

The inputs are projected to ``d_model``, given sinusoidal positions of their step index and run
through ``layers`` encoder layers of ``heads``-head self-attention (padding masked). As a **head**
it labels every step (causal attention, so a step's label only sees the past, as a recurrent
head does) or the episode (mean over valid steps); as the last **encoder** of a chain it gives the
mean of the valid outputs.
"""
from __future__ import annotations

import math

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from fw.framework.hookspecs import hookimpl


class TransformerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    layers: int = Field(4, ge=1, description="encoder layers")
    heads: int = Field(2, ge=1, description="attention heads per layer")
    d_model: int = Field(128, ge=2, description="width of the encoder (a multiple of heads)")
    feedforward: int = Field(256, ge=1)
    dropout: float = Field(0.1, ge=0, lt=1)
    causal: bool | None = Field(None, description="steps attend only to the past (default: yes when labelling steps)")

    @model_validator(mode="after")
    def _divisible(self) -> "TransformerConfig":
        if self.d_model % self.heads:
            raise ValueError(f"d_model ({self.d_model}) must be a multiple of heads ({self.heads})")
        return self


def positions(length: int, width: int, device: torch.device) -> torch.Tensor:
    pos = torch.arange(length, device=device, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, width, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / width))
    pe = torch.zeros(length, width, device=device)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)[:, : width // 2]
    return pe


class TransformerModule(nn.Module):
    def __init__(self, in_dim: int, config: TransformerConfig, n_classes: int | None, steps: bool):
        super().__init__()
        self.proj = nn.Linear(in_dim, config.d_model)
        layer = nn.TransformerEncoderLayer(config.d_model, config.heads, config.feedforward, config.dropout,
                                           batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.steps = steps
        self.causal = steps if config.causal is None else config.causal
        self.out = nn.Linear(config.d_model, n_classes) if n_classes else None
        self.out_dim = n_classes or config.d_model

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        h = self.proj(x) + positions(x.shape[1], self.proj.out_features, x.device)
        t = x.shape[1]
        attn_mask = torch.triu(torch.ones(t, t, dtype=torch.bool, device=x.device), 1) if self.causal else None
        pad = ~mask if mask is not None else None
        h = self.encoder(h, mask=attn_mask, src_key_padding_mask=pad)
        if self.out is not None and self.steps:
            return self.out(h)
        valid = mask.float()[..., None] if mask is not None else torch.ones_like(h[..., :1])
        pooled = (h * valid).sum(1) / valid.sum(1).clamp(min=1)
        return self.out(pooled) if self.out is not None else pooled


class Transformer:
    """Transformer encoder layers (multi-head self-attention) over the sequence."""

    def __init__(self, config: TransformerConfig):
        self.config = config

    def build(self, in_dim: int, n_classes: int | None = None, steps: bool = False) -> TransformerModule:
        return TransformerModule(in_dim, self.config, n_classes, steps)


@hookimpl
def fw_register(registry):
    registry.add("head", "transformer", Transformer, config=TransformerConfig,
                 tags={"input": "sequence", "steps": True, "trainer": "lightning"})
    registry.add("encoder", "transformer", Transformer, config=TransformerConfig,
                 tags={"input": "sequence", "output": "vector", "trainer": "lightning"})
