"""The trainable part of a pipeline as one torch module (``ComposedModel``), an ensemble of such models, and what
they answer (class probabilities, logits and embeddings).

Generic over components: it wires whatever modules the encoders, fusion and head build.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from .batches import EpisodeData, make_loader
from .contract import Features


class ComposedModel(nn.Module):
    """Per-stream trainable encoders -> (module fusion) -> head, like TorchMultimodal's LateFusion."""

    def __init__(
        self,
        dims: dict[str, int],
        kinds: dict[str, str],
        neural: dict[str, list[Any]],
        fusion: Any,
        head: Any,
        n_classes: int,
        steps: bool,
        stream_heads: bool = False,
        names: dict[str, list[str]] | None = None,
    ):
        super().__init__()
        self.names = names or {}  # each stream's trainable encoders' names, for a message on a wrong output
        self.chains = nn.ModuleDict()
        out_dims = {}
        for name, dim in dims.items():
            modules = []
            for enc in neural.get(name, []):
                module = enc.build(dim)
                dim = module.out_dim
                modules.append(module)
            self.chains[name] = nn.ModuleList(modules)
            out_dims[name] = dim
        self.fusion = fusion.build(out_dims) if fusion is not None else None
        head_in = self.fusion.out_dim if self.fusion is not None else next(iter(out_dims.values()))
        self.head = head.build(head_in, n_classes, steps)
        # train.stream_loss: a linear classifier on each stream's vector, trained beside the head, never answering
        self.stream_heads = (
            nn.ModuleDict({n: nn.Linear(d, n_classes) for n, d in out_dims.items()}) if stream_heads else None
        )

    def forward(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> torch.Tensor:
        return self.head(*self.head_input(inputs))

    def forward_streams(
        self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The head's logits and, with stream heads, each stream's own classifier's logits (one pass)."""
        outs = self.stream_outputs(inputs)
        logits = self.head(*self.fused(outs))
        if self.stream_heads is None:
            return logits, {}
        return logits, {n: self.stream_heads[n](x) for n, (x, _) in outs.items()}

    def head_input(
        self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What the head reads: the fused features (x, mask)."""
        return self.fused(self.stream_outputs(inputs))

    def fused(
        self, outs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.fusion is not None:
            return self.fusion({n: x for n, (x, _) in outs.items()}), None
        ((x, mask),) = outs.values()
        return x, mask

    def stream_outputs(
        self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor | None]]:
        """Each stream's chain's output (x, mask)."""
        outs = {}
        for name, chain in self.chains.items():
            x, mask = inputs[name]
            for i, module in enumerate(chain):
                x = module(x, mask)
                if x.shape[-1] != module.out_dim:  # the next module was built for out_dim
                    from .errors import ComponentError

                    named = self.names.get(name, [])
                    raise ComponentError(
                        f"encoder '{named[i] if i < len(named) else i}' (stream '{name}') built a module whose "
                        f"output has {x.shape[-1]} features, but its out_dim says {module.out_dim}; fix the encoder"
                    )
                if x.ndim == 2:
                    mask = None
            outs[name] = (x, mask)
        return outs


class Ensemble(nn.Module):
    """Several trained models of one composition answering as one (``train.early_stopping.final: ensemble``): the
    mean of their probabilities, returned as logits (``combine``), so that everything reading a model's logits reads
    the ensemble's."""

    def __init__(self, members: list[nn.Module], sigmoid: bool = False):
        super().__init__()
        self.members = nn.ModuleList(members)
        self.sigmoid = sigmoid

    def forward(self, inputs: dict[str, tuple[torch.Tensor, torch.Tensor | None]]) -> torch.Tensor:
        return combine(torch.stack([m(inputs) for m in self.members]), self.sigmoid)


def combine(outs: torch.Tensor, sigmoid: bool) -> torch.Tensor:
    """Members' logits (M x ...) -> the ensemble's: the log of the mean softmax plus the members' mean logsumexp (the
    same probabilities; an energy score reads the members' mean energy), or with ``sigmoid`` the logit of each
    class' mean probability."""
    if sigmoid:
        return torch.logit(torch.sigmoid(outs).mean(0), eps=1e-6)
    return torch.log(torch.softmax(outs, dim=-1).mean(0).clamp_min(1e-12)) + torch.logsumexp(
        outs, dim=-1, keepdim=True
    ).mean(0)


def members(model: nn.Module) -> list[nn.Module]:
    """The ComposedModels a trained model is: an ensemble's members, else the model itself."""
    return list(model.members) if isinstance(model, Ensemble) else [model]


def predict_model(
    model: nn.Module, feats: dict[str, list[Features]], steps: bool, sigmoid: bool = False
) -> list[np.ndarray]:
    """Class probabilities of every episode: T x C (its valid steps) when ``steps``, else C; with ``sigmoid`` each
    class' own probability (multi-label heads), else the softmax."""
    n = len(next(iter(feats.values())))
    data = EpisodeData(feats, [0] * n)
    model.eval()
    out: list[np.ndarray] = []
    with torch.no_grad():
        for batch in make_loader(data, 64):
            logits = model(batch["inputs"])
            probs = (torch.sigmoid(logits) if sigmoid else torch.softmax(logits, dim=-1)).numpy()
            if steps:
                lengths = batch["lengths"].numpy()
                out.extend(probs[i, : lengths[i]] for i in range(len(probs)))
            else:
                out.extend(probs)
    return out


def model_outputs(
    model: nn.Module,
    feats: dict[str, list[Features]],
    steps: bool,
    embedding: Callable[[Any, torch.Tensor, torch.Tensor | None], torch.Tensor],
) -> tuple[np.ndarray, np.ndarray]:
    """Every episode's logits (N x C; a per-step head's averaged over its valid steps) and its embedding (N x D, from
    the head component's ``embedding``): what the unknown-anomaly scores read."""
    if isinstance(model, Ensemble):  # the ensemble's logits; the members' embeddings side by side
        parts = [model_outputs(m, feats, steps, embedding) for m in model.members]
        mean = combine(torch.as_tensor(np.stack([lg for lg, _ in parts])), model.sigmoid)
        return mean.numpy().astype(np.float64), np.concatenate([e for _, e in parts], axis=1)
    n = len(next(iter(feats.values())))
    data = EpisodeData(feats, [0] * n)
    model.eval()
    logits, embeddings = [], []
    with torch.no_grad():
        for batch in make_loader(data, 64):
            x, mask = model.head_input(batch["inputs"])
            out = model.head(x, mask)
            if steps:
                lengths = batch["lengths"]
                valid = (torch.arange(out.shape[1])[None, :] < lengths[:, None]).to(out.dtype)[:, :, None]
                out = (out * valid).sum(1) / valid.sum(1).clamp(min=1)
            logits.append(out.numpy().astype(np.float64))
            embeddings.append(embedding(model.head, x, mask).reshape(len(out), -1).numpy().astype(np.float64))
    return np.concatenate(logits), np.concatenate(embeddings)
