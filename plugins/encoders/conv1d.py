"""CLUE-AI's gripper stream encoder: a small 1-D CNN over a table stream's channels, max pool over time, dense,
dropout (trained with the model)."""

from __future__ import annotations

import torch
from torch import nn

from fw.framework.steppers import ConvMaxStepper
from fw.plugins.encoders.signal_plugin import Conv1dConfig


class Conv1dModule(nn.Module):
    def __init__(self, in_dim: int, config: Conv1dConfig):
        super().__init__()
        layers, c_in = [], in_dim
        for c_out in config.channels:
            layers += [nn.Conv1d(c_in, c_out, config.kernel, padding=config.kernel // 2), nn.ReLU()]
            c_in = c_out
        self.convs = nn.Sequential(*layers)
        self.dense = nn.Linear(c_in, config.out)
        self.drop = nn.Dropout(config.dropout)
        self.out_dim = config.out

    def time_layers(self) -> list[tuple[int, int, int]]:
        """(kernel, stride, padding) along time of every convolution (for the online stepper)."""
        return [(m.kernel_size[0], m.stride[0], m.padding[0]) for m in self.convs if isinstance(m, nn.Conv1d)]

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        return self.convs(x.transpose(1, 2))  # B x C x T

    def from_pooled(self, pooled: torch.Tensor) -> torch.Tensor:
        return self.drop(torch.relu(self.dense(pooled)))

    def online(self) -> ConvMaxStepper:
        """Tick by tick: the running max of the settled positions, the last few recomputed."""
        return ConvMaxStepper(self)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is not None:  # padding reads as zeros, as at the true end of a sequence
            x = x.masked_fill(~mask[..., None], 0.0)
        h = self.feature_map(x)
        if mask is not None:
            h = h.masked_fill(~mask[:, None, :], float("-inf"))
        return self.from_pooled(h.amax(dim=2))


class Conv1d:
    """A small 1-D CNN over the channels, max pool over time, dense, dropout (CLUE-AI's gripper stream)."""

    def __init__(self, config: Conv1dConfig):
        self.config = config

    def build(self, in_dim: int) -> Conv1dModule:
        return Conv1dModule(in_dim, self.config)
