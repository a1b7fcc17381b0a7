"""``lstm-vae``: the reconstruction score of an LSTM variational autoencoder (Park, Hoshi and Kemp, "A multimodal
anomaly detector for robot-assisted feeding using an LSTM-based variational autoencoder", RA-L 2018).

The last ``window`` rows (a sliding window, padded with the first row at the start) are encoded by an LSTM into a
Gaussian latent code; an LSTM decoder reconstructs every row of the window as a Gaussian (a mean and a variance per
feature). It is trained on windows of normal executions (safe episodes, and anomalous ones up to their onset) by
the evidence lower bound. A tick's score is the negative log-likelihood of its row (the window's newest) under the
reconstruction from the latent mean, per feature; the threshold is calibrated on held-out safe episodes (Park et
al. make it depend on the latent state through a support vector regression; fw calibrates one level for the
false-alarm budget). A network trained again from another start scores on another scale: the detector that runs is
the one fitted without the calibration fold (tag ``refit: False``). One forward over a fixed window per tick: the cost does not grow with the episode.

Reads the detector's streams (by default each of the study's streams up to its first vector or trained encoder)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl

from .scaling import Scaler, safe_rows


class LstmVaeConfig(Config):
    window: int = Field(10, ge=2, le=500, description="rows per window (10: 1 s at 0.1 s ticks)")
    hidden: int = Field(32, ge=2, le=1024, description="LSTM units of the encoder and the decoder")
    latent: int = Field(8, ge=1, le=256, description="dimensions of the latent code")
    epochs: int = Field(30, ge=1, le=10000, description="training epochs on the normal executions")
    lr: float = Field(3e-3, gt=0, le=1, description="the optimiser's learning rate")
    batch_size: int = Field(128, ge=1, description="windows per batch")
    beta: float = Field(1.0, ge=0, description="weight of the KL term of the evidence lower bound")
    min_std: float = Field(0.05, gt=0, description="smallest scale of a feature")
    seed: int = Field(0, description="the seed of the initialisation and the batches")
    threads: int = Field(1, ge=1, le=64, description="torch threads while training")


def _module(dim: int, config: LstmVaeConfig) -> Any:
    import torch
    from torch import nn

    class Vae(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc = nn.LSTM(dim, config.hidden, batch_first=True)
            self.mu, self.logvar = nn.Linear(config.hidden, config.latent), nn.Linear(config.hidden, config.latent)
            self.dec = nn.LSTM(config.latent, config.hidden, batch_first=True)
            self.out_mu, self.out_logvar = nn.Linear(config.hidden, dim), nn.Linear(config.hidden, dim)

        def forward(self, x: torch.Tensor, sample: bool) -> tuple[torch.Tensor, ...]:
            _, (h, _) = self.enc(x)
            mu, logvar = self.mu(h[-1]), self.logvar(h[-1]).clamp(-8, 8)
            z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if sample else mu
            d, _ = self.dec(z[:, None, :].expand(-1, x.shape[1], -1))
            return self.out_mu(d), self.out_logvar(d).clamp(-6, 6), mu, logvar

    return Vae()


def _windows(rows: np.ndarray, w: int) -> np.ndarray:
    """T x w x D: the window ending at each row (the first row repeated before the start)."""
    padded = np.concatenate([np.repeat(rows[:1], w - 1, axis=0), rows])
    return np.stack([padded[i : i + w] for i in range(len(rows))])


def _nll(out_mu: Any, out_logvar: Any, x: Any) -> Any:
    """Per window: the Gaussian negative log-likelihood of its newest row, per feature."""
    import math

    last = x[:, -1]
    return 0.5 * (
        out_logvar[:, -1] + (last - out_mu[:, -1]) ** 2 / out_logvar[:, -1].exp() + math.log(2 * math.pi)
    ).mean(dim=1)


class _Stepper:
    def __init__(self, owner: "LstmVae"):
        self.owner = owner
        self.rows: deque[np.ndarray] = deque(maxlen=owner.config.window)

    def push(self, row: np.ndarray) -> float:
        z = self.owner.scaler(row)
        if not self.rows:
            self.rows.extend([z] * (self.owner.config.window - 1))
        self.rows.append(z)
        return float(self.owner.score_windows(np.stack(self.rows)[None])[0])


class LstmVae:
    """The reconstruction score of an LSTM variational autoencoder of normal executions (Park et al., RA-L 2018)."""

    def __init__(self, config: LstmVaeConfig):
        self.config = config
        self.scaler = Scaler(config.min_std)
        self.safe: int | None = None
        self.module: Any = None
        self.dim = 0

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.safe = classes.index(safe_class) if safe_class in classes else None

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        import torch

        rows = safe_rows(X, y, onsets, self.safe)
        self.scaler.fit(rows)
        data = torch.as_tensor(
            np.concatenate([_windows(self.scaler(r), self.config.window) for r in rows]), dtype=torch.float32
        )
        self.dim = int(data.shape[-1])
        threads = torch.get_num_threads()
        torch.set_num_threads(self.config.threads)
        try:
            torch.manual_seed(self.config.seed)
            self.module = _module(self.dim, self.config)
            opt = torch.optim.Adam(self.module.parameters(), lr=self.config.lr)
            gen = torch.Generator().manual_seed(self.config.seed)
            self.module.train()
            for _ in range(self.config.epochs):
                for idx in torch.randperm(len(data), generator=gen).split(self.config.batch_size):
                    x = data[idx]
                    out_mu, out_logvar, mu, logvar = self.module(x, sample=True)
                    rec = 0.5 * (out_logvar + (x - out_mu) ** 2 / out_logvar.exp()).mean(dim=(1, 2))
                    kl = -0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(dim=1) / (self.dim * self.config.window)
                    loss = (rec + self.config.beta * kl).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            self.module.eval()
        finally:
            torch.set_num_threads(threads)

    def score_windows(self, windows: np.ndarray) -> np.ndarray:
        import torch

        if self.module is None:
            raise RuntimeError("lstm-vae is not fitted")
        with torch.no_grad():
            x = torch.as_tensor(windows, dtype=torch.float32)
            out_mu, out_logvar, _, _ = self.module(x, sample=False)
            return _nll(out_mu, out_logvar, x).double().numpy()

    def online(self) -> _Stepper:
        return _Stepper(self)

    def scores(self, X: np.ndarray) -> np.ndarray:
        """All ticks' windows in one forward (the stepper's scores, computed at once)."""
        rows = np.asarray(X, dtype=np.float64)
        if len(rows) == 0:
            return np.zeros(0)
        return np.concatenate(
            [
                self.score_windows(w)
                for w in np.array_split(_windows(self.scaler(rows), self.config.window), max(1, len(rows) // 512))
            ]
        )

    def state(self) -> dict[str, Any]:
        out: dict[str, Any] = {**self.scaler.state(), "dim": self.dim, "safe": self.safe}
        for k, v in self.module.state_dict().items() if self.module is not None else ():
            out[f"w.{k}"] = v.detach().cpu().numpy()
        return out

    def load_state(self, state: dict[str, Any]) -> None:
        import torch

        self.scaler.load_state(state)
        self.dim, self.safe = int(state["dim"]), state.get("safe")
        self.module = _module(self.dim, self.config)
        self.module.load_state_dict(
            {k[2:]: torch.as_tensor(np.asarray(v)) for k, v in state.items() if k.startswith("w.")}
        )
        self.module.eval()

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"window": 4, "hidden": 8, "latent": 2, "epochs": 2}


@hookimpl
def fw_register(registry):
    registry.add(
        "detector",
        "lstm-vae",
        LstmVae,
        config=LstmVaeConfig,
        tags={"input": "streams", "fit_on": "all", "refit": False},
    )
