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
from torch import nn

from fw.plugins.classifiers.transformer_plugin import TransformerConfig


def positions(length: int, width: int, device: torch.device, start: int = 0) -> torch.Tensor:
    """Sinusoidal encodings of the step indices start .. start + length - 1."""
    pos = torch.arange(start, start + length, device=device, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, width, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / width))
    pe = torch.zeros(length, width, device=device)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)[:, : width // 2]
    return pe


class CausalStepper:
    """A causal transformer online: per layer the keys and values of the steps so far are kept, and only the
    new steps are computed (each attends to the steps up to it). Exact: a step's output never changes."""

    exact_rows = True

    def __init__(self, module: "TransformerModule"):
        self.m = module
        self.cache: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * len(module.encoder.layers)
        self.t = 0

    def _layer(self, i: int, layer: nn.TransformerEncoderLayer, x: torch.Tensor) -> torch.Tensor:
        attn = layer.self_attn
        heads, width = attn.num_heads, x.shape[-1]
        q, k, v = nn.functional.linear(x, attn.in_proj_weight, attn.in_proj_bias).chunk(3, dim=-1)
        old = self.cache[i]
        keys, values = (k, v) if old is None else (torch.cat([old[0], k]), torch.cat([old[1], v]))
        self.cache[i] = (keys, values)
        split = lambda z: z.reshape(len(z), heads, width // heads).transpose(0, 1)  # heads x T x dh
        scores = split(q) @ split(keys).transpose(1, 2) / (width // heads) ** 0.5
        later = torch.arange(len(keys))[None, :] > (self.t + torch.arange(len(x)))[:, None]
        mixed = torch.softmax(scores.masked_fill(later, float("-inf")), dim=-1) @ split(values)
        x = layer.norm1(x + attn.out_proj(mixed.transpose(0, 1).reshape(len(x), width)))
        return layer.norm2(x + layer.linear2(layer.activation(layer.linear1(x))))

    def push(self, x: torch.Tensor) -> torch.Tensor:
        m = self.m
        h = m.proj(x) + positions(len(x), m.proj.out_features, x.device, start=self.t)
        for i, layer in enumerate(m.encoder.layers):
            h = self._layer(i, layer, h)
        self.t += len(x)
        return m.out(h)


class TransformerModule(nn.Module):
    def __init__(self, in_dim: int, config: TransformerConfig, n_classes: int | None, steps: bool):
        super().__init__()
        self.proj = nn.Linear(in_dim, config.d_model)
        layer = nn.TransformerEncoderLayer(
            config.d_model, config.heads, config.feedforward, config.dropout, batch_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.steps = steps
        self.causal = steps if config.causal is None else config.causal
        self.out = nn.Linear(config.d_model, n_classes) if n_classes else None
        self.out_dim = n_classes or config.d_model

    def online(self) -> object:
        """A causal head labelling steps: the keys and values cached (:class:`CausalStepper`); otherwise (pooled
        over the episode, or attending both ways) the transformer runs on the prefix every tick."""
        from fw.framework.steppers import PrefixStepper

        norm_first = any(layer.norm_first for layer in self.encoder.layers)
        if self.causal and self.steps and self.out is not None and not norm_first:
            return CausalStepper(self)
        return PrefixStepper(self)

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

    memory_params = ("d_model",)  # what bounds the memory a run takes (the out-of-memory hint)

    def __init__(self, config: TransformerConfig):
        self.config = config

    def build(self, in_dim: int, n_classes: int | None = None, steps: bool = False) -> TransformerModule:
        return TransformerModule(in_dim, self.config, n_classes, steps)
