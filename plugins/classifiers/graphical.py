"""Probabilistic sequence heads of the symbol-based framework (thesis §5.3.2-5.3.3, Table 6.6).

- ``hmm``: Algorithm 4. One Gaussian HMM (hmmlearn) per anomaly class with two hidden states,
  safe and that anomaly. Each model starts from the labelled steps of its class's episodes and of
  the safe episodes (state means, covariances, start and transition probabilities counted), then
  ``em_iter`` Baum-Welch iterations refine it. An episode goes to the model with the highest
  likelihood, whose Viterbi path labels its steps (safe / that anomaly); the majority vote of the
  steps gives the episode label.
- ``crf``: a linear-chain CRF (python-crfsuite) over the fused observations, trained with
  ``arow`` or ``lbfgs``; every feature is a real-valued attribute of the step (plus a bias and,
  with ``context``, the previous and next steps' features).
- ``ipca-hmm``: incremental PCA (scikit-learn) of the observations (frame pixels) to
  ``components`` dimensions, then the per-class HMMs; the last ``passthrough`` columns (e.g. the
  sound classes that early-window fusion appends) join the components unreduced — the HMM
  baseline of Table 6.6, "combined with the audio stage".

Every head saves its parameters as numpy arrays and JSON, or crfsuite's own model file: no pickles.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from fw.framework.contract import Config, Features, hookimpl
from fw.framework.errors import DataError


class HmmConfig(Config):
    covariance: Literal["diag", "spherical"] = Field("diag", description="the Gaussian emissions' covariance per state")
    em_iter: int = Field(5, ge=0, description="Baum-Welch iterations after the supervised start (0: none)")
    min_covar: float = Field(1e-3, gt=0, description="floor on the covariances' diagonal")


def _gaussian_hmm(config: HmmConfig, n_iter: int):
    from hmmlearn.hmm import GaussianHMM

    return GaussianHMM(
        n_components=2,
        covariance_type=config.covariance,
        n_iter=max(n_iter, 1),
        min_covar=config.min_covar,
        init_params="",
        params="stmc",
        random_state=0,
    )


class Hmm:
    """Per-class binary Gaussian HMMs (safe vs. that anomaly): most likely model, Viterbi steps (Algorithm 4)."""

    def __init__(self, config: HmmConfig):
        self.config = config
        self.classes: list[int] = []  # the anomaly class index of every model
        self.safe = 0
        self.n_classes = 0
        self.models: list[Any] = []

    def bind(self, classes: list[str], safe_class: str) -> None:
        """The data set's classes: the safe one is every model's first hidden state."""
        self.n_classes = len(classes)
        self.safe = classes.index(safe_class) if safe_class in classes else 0

    # hmmlearn warns when EM does not improve; the supervised start is kept then
    def _fit_one(self, seqs: list[np.ndarray], states: list[np.ndarray]) -> Any:
        X, S = np.concatenate(seqs), np.concatenate(states)
        dim = X.shape[1]
        model = _gaussian_hmm(self.config, self.config.em_iter)
        means, covars = np.zeros((2, dim)), np.ones((2, dim))
        overall_mean, overall_var = X.mean(0), X.var(0) + self.config.min_covar
        for s in (0, 1):
            rows = X[S == s]
            means[s] = rows.mean(0) if len(rows) else overall_mean
            covars[s] = (rows.var(0) if len(rows) > 1 else overall_var) + self.config.min_covar
        start = np.bincount([st[0] for st in states], minlength=2) + 1.0
        trans = np.ones((2, 2))
        for st in states:
            np.add.at(trans, (st[:-1], st[1:]), 1)
        model.startprob_ = start / start.sum()
        model.transmat_ = trans / trans.sum(1, keepdims=True)
        model.means_ = means
        model.covars_ = covars if self.config.covariance == "diag" else covars.mean(1)
        if self.config.em_iter:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model.fit(X, lengths=[len(s) for s in seqs])
        return model

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        if y_steps is None:
            raise DataError("hmm labels steps: use it with decision: majority-vote")
        self.classes = sorted(set(int(c) for steps in y_steps for c in steps) - {self.safe})
        if not self.classes:
            raise DataError("hmm needs episodes of at least one anomaly class in the train split")
        self.models = []
        safe_eps = [i for i, steps in enumerate(y_steps) if np.all(steps == self.safe)]
        for c in self.classes:
            idx = [i for i, steps in enumerate(y_steps) if c in steps] + safe_eps
            seqs = [self._obs(X[i].values) for i in idx]
            states = [(y_steps[i] == c).astype(int) for i in idx]
            self.models.append(self._fit_one(seqs, states))

    def _obs(self, values: np.ndarray) -> np.ndarray:
        return np.asarray(values, dtype=np.float64)

    def _best(self, values: np.ndarray) -> tuple[int, np.ndarray]:
        obs = self._obs(values)
        scores = [m.score(obs) for m in self.models]
        j = int(np.argmax(scores))
        _, path = self.models[j].decode(obs, algorithm="viterbi")
        return j, np.where(path == 1, self.classes[j], self.safe)

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        return [self._best(f.values)[1] for f in X]

    def online(self) -> "OnlineHmm":
        """Forward and Viterbi recursions step by step: each new step is labelled by the most likely model's
        most likely current state (the last state of the prefix's Viterbi path), at a cost that does not grow."""
        return OnlineHmm(self)

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        n = self.n_classes or max([*self.classes, self.safe]) + 1
        out = np.zeros((len(X), n))
        for i, f in enumerate(X):
            steps = self._best(f.values)[1]
            out[i] = np.bincount(steps, minlength=n) / max(len(steps), 1)
        return out

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays = {}
        for k, m in enumerate(self.models):
            arrays.update(
                {
                    f"m{k}.startprob": m.startprob_,
                    f"m{k}.transmat": m.transmat_,
                    f"m{k}.means": m.means_,
                    f"m{k}.covars": m._covars_,
                }
            )
        return arrays

    def parameter_count(self) -> int:
        """Every model's start and transition probabilities, means and variances (with ipca-hmm, its projection)."""
        if not self.models:
            return 0
        return int(sum(np.size(a) for a in self._arrays().values()))

    def save(self, folder: Path) -> None:
        np.savez(folder / "hmm.npz", **self._arrays())
        (folder / "hmm.json").write_text(
            json.dumps({"classes": self.classes, "safe": self.safe, "n_classes": self.n_classes})
        )

    def load(self, folder: Path) -> None:
        doc = json.loads((folder / "hmm.json").read_text())
        self.classes, self.safe, self.n_classes = doc["classes"], doc["safe"], doc.get("n_classes", 0)
        self.models = []
        with np.load(folder / "hmm.npz", allow_pickle=False) as z:
            for k in range(len(self.classes)):
                m = _gaussian_hmm(self.config, 1)
                m.startprob_, m.transmat_, m.means_ = z[f"m{k}.startprob"], z[f"m{k}.transmat"], z[f"m{k}.means"]
                m.n_features = m.means_.shape[1]
                m._covars_ = z[f"m{k}.covars"]
                self.models.append(m)


class OnlineHmm:
    """:meth:`Hmm.online`: per model the forward log-probabilities (which model explains the prefix best) and the
    Viterbi scores (which state it is in now). At the end the whole sequence is decoded once (``whole``)."""

    exact_rows = False  # Viterbi may revise earlier steps once later ones are seen

    def __init__(self, hmm: Hmm):
        self.hmm = hmm
        self.alpha: list[np.ndarray | None] = [None] * len(hmm.models)
        self.delta: list[np.ndarray | None] = [None] * len(hmm.models)
        self.prefix: list[np.ndarray] = []
        self.n = hmm.n_classes or max([*hmm.classes, hmm.safe]) + 1

    def push(self, item: Features) -> np.ndarray | None:
        from scipy.special import logsumexp

        if item.kind == "vector" or len(item.values) == 0:
            return None
        self.prefix.append(np.asarray(item.values))
        obs = self.hmm._obs(item.values)
        labels = []
        for t in range(len(obs)):
            for j, m in enumerate(self.hmm.models):
                logb = m._compute_log_likelihood(obs[t : t + 1])[0]
                log_a = np.log(np.maximum(m.transmat_, 1e-300))
                if self.alpha[j] is None:
                    start = np.log(np.maximum(m.startprob_, 1e-300))
                    self.alpha[j], self.delta[j] = start + logb, start + logb
                else:
                    self.alpha[j] = logsumexp(self.alpha[j][:, None] + log_a, axis=0) + logb
                    self.delta[j] = np.max(self.delta[j][:, None] + log_a, axis=0) + logb
            best = int(np.argmax([logsumexp(a) for a in self.alpha]))
            labels.append(self.hmm.classes[best] if int(np.argmax(self.delta[best])) == 1 else self.hmm.safe)
        return np.eye(self.n)[labels]

    def whole(self) -> np.ndarray | None:
        if not self.prefix:
            return None
        return np.eye(self.n)[self.hmm.predict_steps([Features(np.concatenate(self.prefix), None)])[0]]


class IpcaHmmConfig(HmmConfig):
    components: int = Field(20, ge=1, description="incremental PCA components of the observations")
    batch_size: int = Field(512, ge=2, description="observations per incremental PCA batch")
    passthrough: int = Field(0, ge=0, description="last columns kept as they are (e.g. sound classes)")


class IpcaHmm(Hmm):
    """Incremental PCA of the observations (frame pixels), then per-class binary HMMs (Table 6.6's HMM)."""

    def __init__(self, config: IpcaHmmConfig):
        super().__init__(config)
        self.mean = self.basis = self.scale = None

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        from sklearn.decomposition import IncrementalPCA

        keep = self.config.passthrough
        rows = np.concatenate([f.values for f in X])
        reduce = rows[:, : rows.shape[1] - keep] if keep else rows
        k = min(self.config.components, reduce.shape[1], len(reduce))
        ipca = IncrementalPCA(n_components=k, batch_size=max(self.config.batch_size, k))
        ipca.fit(reduce)
        self.mean, self.basis = ipca.mean_, ipca.components_
        self.scale = np.sqrt(ipca.explained_variance_) + 1e-6
        super().fit(X, y, y_steps)

    def _obs(self, values: np.ndarray) -> np.ndarray:
        keep = self.config.passthrough
        reduce, rest = (
            (values[:, : values.shape[1] - keep], values[:, values.shape[1] - keep :])
            if keep
            else (values, values[:, :0])
        )
        z = (np.asarray(reduce, np.float64) - self.mean) @ self.basis.T / self.scale
        return np.concatenate([z, rest], axis=1)

    def _arrays(self) -> dict[str, np.ndarray]:
        return {**super()._arrays(), "ipca.mean": self.mean, "ipca.basis": self.basis, "ipca.scale": self.scale}

    def load(self, folder: Path) -> None:
        super().load(folder)
        with np.load(folder / "hmm.npz", allow_pickle=False) as z:
            self.mean, self.basis, self.scale = z["ipca.mean"], z["ipca.basis"], z["ipca.scale"]


class CrfConfig(Config):
    algorithm: Literal["lbfgs", "arow"] = Field("lbfgs", description="CRFsuite training algorithm")
    max_iterations: int = Field(100, ge=1, description="training iterations of python-crfsuite")
    c1: float = Field(0.0, ge=0, description="L1 regularisation (lbfgs)")
    c2: float = Field(1.0, ge=0, description="L2 regularisation (lbfgs)")
    variance: float = Field(1.0, gt=0, description="initial variance of the parameters (arow)")
    gamma: float = Field(1.0, gt=0, description="trade-off between loss and parameter change (arow)")
    context: bool = Field(False, description="also the previous and next steps' features")
    decimals: int = Field(4, ge=0, le=8, description="feature values are rounded to this")


class Crf:
    """A linear-chain CRF (python-crfsuite) labelling every step; trained with AROW or L-BFGS."""

    def __init__(self, config: CrfConfig):
        self.config = config
        self.labels: list[int] = []
        self.n_classes = 0
        self._model_bytes: bytes | None = None
        self._tagger: Any = None

    def bind(self, classes: list[str], safe_class: str) -> None:
        self.n_classes = len(classes)

    def _items(self, values: np.ndarray) -> list[dict[str, float]]:
        v = np.round(np.asarray(values, dtype=np.float64), self.config.decimals)
        items = []
        for t, row in enumerate(v):
            item = {"bias": 1.0, **{f"f{j}": float(x) for j, x in enumerate(row) if x != 0.0}}
            if self.config.context:
                if t > 0:
                    item.update({f"p{j}": float(x) for j, x in enumerate(v[t - 1]) if x != 0.0})
                if t + 1 < len(v):
                    item.update({f"n{j}": float(x) for j, x in enumerate(v[t + 1]) if x != 0.0})
            items.append(item)
        return items

    def fit(self, X: list[Features], y: np.ndarray, y_steps: list[np.ndarray] | None) -> None:
        import pycrfsuite

        if y_steps is None:
            y_steps = [np.full(len(f.values), label) for f, label in zip(X, y)]
        trainer = pycrfsuite.Trainer(algorithm=self.config.algorithm, verbose=False)
        for f, steps in zip(X, y_steps):
            trainer.append(self._items(f.values), [str(int(s)) for s in steps])
        params = {"max_iterations": self.config.max_iterations}
        if self.config.algorithm == "lbfgs":
            params.update({"c1": self.config.c1, "c2": self.config.c2})
        else:
            params.update({"variance": self.config.variance, "gamma": self.config.gamma})
        trainer.set_params(params)
        self.labels = sorted({int(s) for steps in y_steps for s in steps})
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "model.crfsuite"
            trainer.train(str(path))
            self._model_bytes = path.read_bytes()
        self._tagger = None

    def _open(self) -> Any:
        if self._tagger is None:
            import pycrfsuite

            self._tmp = tempfile.TemporaryDirectory()
            path = Path(self._tmp.name) / "model.crfsuite"
            path.write_bytes(self._model_bytes)
            self._tagger = pycrfsuite.Tagger()
            self._tagger.open(str(path))
        return self._tagger

    def predict_steps(self, X: list[Features]) -> list[np.ndarray]:
        tagger = self._open()
        return [np.array([int(s) for s in tagger.tag(self._items(f.values))], dtype=int) for f in X]

    def predict_proba(self, X: list[Features]) -> np.ndarray:
        steps = self.predict_steps(X)
        n = self.n_classes or max(self.labels) + 1
        return np.stack([np.bincount(s, minlength=n) / max(len(s), 1) for s in steps])

    def parameter_count(self) -> int:
        """The weights crfsuite kept: one per (feature, label) pair it uses and one per label transition."""
        if self._model_bytes is None:
            return 0
        info = self._open().info()
        return len(info.state_features) + len(info.transitions)

    def save(self, folder: Path) -> None:
        (folder / "model.crfsuite").write_bytes(self._model_bytes)
        (folder / "crf.json").write_text(json.dumps({"labels": self.labels}))

    def load(self, folder: Path) -> None:
        self._model_bytes = (folder / "model.crfsuite").read_bytes()
        self.labels = json.loads((folder / "crf.json").read_text())["labels"]
        self._tagger = None


@hookimpl
def fw_register(registry):
    tags = {"input": "sequence", "steps": True, "trainer": "fit"}
    registry.add("head", "hmm", Hmm, config=HmmConfig, tags=tags)
    registry.add("head", "ipca-hmm", IpcaHmm, config=IpcaHmmConfig, tags=tags)
    registry.add("head", "crf", Crf, config=CrfConfig, tags=tags)
