"""``hmm-monitor``: an HMM execution monitor with a progress-based threshold (Park, Erickson, Bhattacharjee and
Kemp, "Multimodal execution monitoring for anomaly detection during robot manipulation", ICRA 2016).

A left-right Gaussian HMM (hmmlearn, diagonal covariances) is fitted on the rows of normal executions (safe
episodes, and anomalous ones up to their onset). Online, the forward algorithm is stepped once per tick (its cost is
one K x K product, whatever the episode's length), giving the cumulative log-likelihood of the rows so far and the
execution's *progress*: the expected hidden state under the filtered state distribution. As in Park et al., the
expected log-likelihood depends on the progress: from the fit executions fw keeps, per progress bin, the mean and
the standard deviation of the cumulative log-likelihood; a tick's score is how many of those standard deviations
the episode's log-likelihood lies below the mean of its progress bin. The alarm level on that score (Park's
constant c) is calibrated on held-out safe episodes for the study's false-alarm budget.

Reads the detector's streams (by default each of the study's streams up to its first vector or trained encoder)."""

from __future__ import annotations

import logging
import warnings
from typing import Any

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, hookimpl

from .scaling import Scaler, safe_rows


class HmmMonitorConfig(Config):
    states: int = Field(10, ge=2, le=100, description="hidden states of the left-right HMM (the task's phases)")
    em_iter: int = Field(20, ge=1, le=500, description="Baum-Welch iterations")
    min_covar: float = Field(0.05, gt=0, description="smallest variance of a feature in a state (scaled rows)")
    bins: int = Field(2, ge=1, le=10, description="progress bins per hidden state for the expected log-likelihood")
    min_std: float = Field(
        0.05,
        gt=0,
        description="smallest scale of a feature (a feature constant in normal "
        "executions counts its changes in units of this)",
    )
    seed: int = Field(0, description="the seed of the HMM's initialisation")


def _logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out.squeeze(axis=axis) if axis is not None else out.squeeze()


class _Model:
    """The fitted HMM's arrays and its one-tick forward step."""

    def __init__(self, start: np.ndarray, trans: np.ndarray, means: np.ndarray, var: np.ndarray):
        self.log_start = np.log(np.clip(start, 1e-300, None))
        self.log_trans = np.log(np.clip(trans, 1e-300, None))
        self.means, self.var = means, var
        self.norm = -0.5 * (np.log(2 * np.pi * var).sum(axis=1))

    def emission(self, z: np.ndarray) -> np.ndarray:
        return self.norm - 0.5 * (((z[None, :] - self.means) ** 2) / self.var).sum(axis=1)

    def step(self, log_alpha: np.ndarray | None, z: np.ndarray) -> np.ndarray:
        b = self.emission(z)
        if log_alpha is None:
            return self.log_start + b
        return _logsumexp(log_alpha[:, None] + self.log_trans, axis=0) + b


class _Stepper:
    def __init__(self, owner: "HmmMonitor"):
        self.owner = owner
        self.log_alpha: np.ndarray | None = None

    def push(self, row: np.ndarray) -> float:
        o = self.owner
        self.log_alpha = o.model.step(self.log_alpha, o.scaler(row))
        return o.score_of(self.log_alpha)


class HmmMonitor:
    """An HMM execution monitor with a progress-based threshold (Park et al., ICRA 2016)."""

    def __init__(self, config: HmmMonitorConfig):
        self.config = config
        self.scaler = Scaler(config.min_std)
        self.safe: int | None = None
        self.model: _Model | None = None
        self.mu: np.ndarray | None = None
        self.sd: np.ndarray | None = None

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.safe = classes.index(safe_class) if safe_class in classes else None

    def fit(self, X: list[np.ndarray], y: np.ndarray, onsets: list[int | None]) -> None:
        from hmmlearn.hmm import GaussianHMM

        rows = safe_rows(X, y, onsets, self.safe)
        self.scaler.fit(rows)
        z = [self.scaler(r) for r in rows]
        k = min(self.config.states, max(2, min(len(r) for r in z)))
        start = np.zeros(k)
        start[0] = 1.0
        trans = np.zeros((k, k))
        for i in range(k):
            trans[i, i] = 0.5 if i < k - 1 else 1.0
            if i < k - 1:
                trans[i, i + 1] = 0.5
        hmm = GaussianHMM(
            k,
            covariance_type="diag",
            n_iter=self.config.em_iter,
            min_covar=self.config.min_covar,
            init_params="mc",
            params="tmc",
            random_state=self.config.seed,
        )
        hmm.startprob_, hmm.transmat_ = start, trans
        quiet = logging.getLogger("hmmlearn.base")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # "no transition from the state was ever observed": repaired below
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                hmm.fit(np.concatenate(z), [len(r) for r in z])
        finally:
            quiet.setLevel(level)
        # a state no fit execution reached keeps the left-right start (EM leaves its row empty)
        fitted = np.asarray(hmm.transmat_, dtype=np.float64)
        sums = fitted.sum(axis=1)
        bad = ~np.isfinite(sums) | (sums <= 0) | ~np.isfinite(fitted).all(axis=1)
        fitted[bad] = trans[bad]
        fitted = fitted / fitted.sum(axis=1, keepdims=True)
        means = np.asarray(hmm.means_, dtype=np.float64)
        var = np.asarray(hmm.covars_, dtype=np.float64)
        var = np.stack([np.diag(v) if v.ndim == 2 else v for v in var])
        broken = ~np.isfinite(means).all(axis=1) | ~np.isfinite(var).all(axis=1)
        means[broken], var[broken] = 0.0, 1.0
        self.model = _Model(start, fitted, means, np.maximum(var, self.config.min_covar))
        # the expected cumulative log-likelihood per progress bin, over the fit executions
        bins = k * self.config.bins
        per_bin: list[list[float]] = [[] for _ in range(bins)]
        for r in z:
            log_alpha = None
            for row in r:
                log_alpha = self.model.step(log_alpha, row)
                per_bin[self._bin(log_alpha)].append(float(_logsumexp(log_alpha)))
        counts = np.array([len(v) for v in per_bin])
        mu = np.array([np.mean(v) if v else np.nan for v in per_bin])
        sd = np.array([np.std(v) if len(v) > 1 else np.nan for v in per_bin])
        # a bin no fit execution reached borrows from its nearest visited neighbour
        seen = np.flatnonzero(counts > 0)
        for b in range(bins):
            if counts[b] == 0:
                nearest = seen[np.argmin(np.abs(seen - b))]
                mu[b], sd[b] = mu[nearest], sd[nearest]
        spread = np.nanmedian(sd) if np.isfinite(sd).any() else 1.0
        self.mu, self.sd = mu, np.maximum(np.nan_to_num(sd, nan=spread), max(spread * 0.1, 1e-3))

    def _bin(self, log_alpha: np.ndarray) -> int:
        total = _logsumexp(log_alpha)
        if not np.isfinite(total):  # nothing the model allows: the last phase
            return len(log_alpha) * self.config.bins - 1
        post = np.exp(log_alpha - total)
        progress = float(np.dot(post, np.arange(len(post))))  # 0 .. k-1
        bins = len(post) * self.config.bins
        return int(min(bins - 1, max(0, round(progress * self.config.bins))))

    def score_of(self, log_alpha: np.ndarray) -> float:
        b = self._bin(log_alpha)
        return float((self.mu[b] - _logsumexp(log_alpha)) / self.sd[b])

    def online(self) -> _Stepper:
        if self.model is None:
            raise RuntimeError("hmm-monitor is not fitted")
        return _Stepper(self)

    def state(self) -> dict[str, Any]:
        m = self.model
        return {
            **self.scaler.state(),
            "log_start": m.log_start,
            "log_trans": m.log_trans,
            "means": m.means,
            "var": m.var,
            "mu": self.mu,
            "sd": self.sd,
            "safe": self.safe,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.scaler.load_state(state)
        self.model = _Model(
            np.exp(state["log_start"]), np.exp(state["log_trans"]), np.asarray(state["means"]), np.asarray(state["var"])
        )
        self.mu, self.sd, self.safe = np.asarray(state["mu"]), np.asarray(state["sd"]), state.get("safe")

    @classmethod
    def example_params(cls) -> dict[str, Any]:
        return {"states": 3, "em_iter": 3}


@hookimpl
def fw_register(registry):
    registry.add(
        "detector", "hmm-monitor", HmmMonitor, config=HmmMonitorConfig, tags={"input": "streams", "fit_on": "all"}
    )
