"""Late fusion: the streams' vectors side by side (thesis ch. 6: 1024 + 64 + 64 = 1152)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fw.framework.contract import Features
from fw.plugins.fusion.concat_plugin import LateConcatConfig


class _ConcatModule(nn.Module):
    def __init__(self, in_dims: dict[str, int], stream_dropout: float = 0.0):
        super().__init__()
        self.order = list(in_dims)
        self.out_dim = sum(in_dims.values())
        self.stream_dropout = stream_dropout

    def forward(self, vectors: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [vectors[n] for n in self.order]
        if self.training and self.stream_dropout > 0 and len(parts) > 1:
            n = parts[0].shape[0]
            keep = torch.rand(n, len(parts), device=parts[0].device) >= self.stream_dropout
            # an episode whose every stream was dropped keeps one of them, drawn uniformly
            none = ~keep.any(dim=1)
            if none.any():
                keep[none, torch.randint(len(parts), (int(none.sum()),), device=keep.device)] = True
            parts = [p * keep[:, i : i + 1].to(p.dtype) for i, p in enumerate(parts)]
        return torch.cat(parts, dim=-1)


class LateConcat:
    """Concatenate one vector per stream (numpy before training, or a module inside it)."""

    def __init__(self, config: LateConcatConfig):
        self.config = config

    def combine(self, features: dict[str, Features]) -> Features:
        return Features.vector(np.concatenate([features[n].values for n in features]))

    def build(self, in_dims: dict[str, int]) -> nn.Module:
        return _ConcatModule(in_dims, self.config.stream_dropout)
