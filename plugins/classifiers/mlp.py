"""A multilayer perceptron head for one vector per episode (CLUE-AI's dense -> dropout -> dense)."""

from __future__ import annotations

import torch
from torch import nn

from fw.plugins.classifiers.mlp_plugin import MlpConfig


class _MlpModule(nn.Module):
    def __init__(self, in_dim: int, config: MlpConfig, n_classes: int):
        super().__init__()
        layers: list[nn.Module] = []
        for width in config.hidden:
            layers += [nn.Linear(in_dim, width), nn.ReLU(), nn.Dropout(config.dropout)]
            in_dim = width
        layers.append(nn.Linear(in_dim, n_classes))
        self.net = nn.Sequential(*layers)
        self.out_dim = n_classes

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(x)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """The last hidden layer's output (what the output layer reads)."""
        return self.net[:-1](x)


class Mlp:
    """Dense layers with ReLU and dropout, then a linear layer to the classes."""

    def __init__(self, config: MlpConfig):
        self.config = config

    def build(self, in_dim: int, n_classes: int, steps: bool = False) -> nn.Module:
        return _MlpModule(in_dim, self.config, n_classes)

    def embedding(self, module: _MlpModule, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The last hidden layer (see the contract's NeuralHead.embedding)."""
        return module.embed(x)
