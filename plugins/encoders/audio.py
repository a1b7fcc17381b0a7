"""Audio encoders: MFCC features (librosa) and CLUE-AI's MFCC-CNN (thesis §6.1.2, Fig. 6.18).

- ``mfcc`` (fixed, cached): the audio at 16 kHz, 32 ms frames, ``n_mfcc`` coefficients per frame,
  as a sequence on the stream's clock.
- ``mfcc-cnn`` (trained): the MFCC matrix [time, coefficient] as a one-channel image through four
  convolution layers with ReLU, a max pool over what is left, and a dense layer to ``out`` (64)
  values. ``kernel``/``stride`` choose square kernels (3 x 3, stride 1) or the rectangular ones of
  Fig. 6.18 ((16, 4) or (16, 5) with strides of the same size).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from fw.framework.components import Features
from fw.framework.errors import DataError
from fw.framework.hookspecs import hookimpl


class MfccConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    sample_rate: int = Field(16000, ge=4000, description="audio is resampled to this rate first")
    frame_ms: float = Field(32.0, gt=1, description="analysis window")
    hop_ms: float | None = Field(None, gt=0, description="hop between frames (default: half a frame)")
    n_mfcc: int = Field(20, ge=2, le=128)
    n_mels: int = Field(40, ge=8, le=256)


def audio_samples(stream: Any, rate: int) -> np.ndarray:
    """The stream's samples as float32 mono at ``rate``."""
    import librosa
    x = np.asarray(stream.data, dtype=np.float32)
    if x.ndim > 1:
        x = x.mean(axis=1)
    if np.issubdtype(np.asarray(stream.data).dtype, np.integer):
        x = x / 32768.0
    src = getattr(stream, "rate", None) or (1.0 / np.median(np.diff(stream.times)) if len(stream.times) > 1 else rate)
    if int(round(src)) != rate:
        x = librosa.resample(x, orig_sr=float(src), target_sr=rate)
    return x


def mfcc_frames(samples: np.ndarray, config: MfccConfig) -> tuple[np.ndarray, float]:
    """MFCC of every frame (frames x n_mfcc) and the hop in seconds."""
    import librosa
    n_fft = int(round(config.sample_rate * config.frame_ms / 1000))
    hop = int(round(config.sample_rate * (config.hop_ms or config.frame_ms / 2) / 1000))
    if len(samples) < n_fft:
        samples = np.pad(samples, (0, n_fft - len(samples)))
    m = librosa.feature.mfcc(y=samples, sr=config.sample_rate, n_mfcc=config.n_mfcc, n_fft=n_fft, hop_length=hop,
                             n_mels=config.n_mels, center=False)
    return m.T.astype(np.float32), hop / config.sample_rate


def mfcc_sequence(stream: Any, config: MfccConfig) -> tuple[np.ndarray, np.ndarray]:
    """MFCC of an audio stream and the time of every row (the centre of its frame, on the stream's clock)."""
    values, hop = mfcc_frames(audio_samples(stream, config.sample_rate), config)
    return values, float(stream.times[0]) + config.frame_ms / 2000 + hop * np.arange(len(values))


class Mfcc:
    """MFCC (librosa) of the audio: one row of coefficients every hop, on the stream's clock."""

    def __init__(self, config: MfccConfig):
        self.config = config

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        """Nothing to learn."""

    def transform(self, stream: Any) -> Features:
        if len(stream.times) == 0:
            raise DataError("an audio stream has no samples")
        return Features(*mfcc_sequence(stream, self.config), "sequence")

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


class MfccCnnConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    channels: list[int] = Field(default_factory=lambda: [16, 32, 32, 64], min_length=1,
                                description="output channels of the convolution layers (4 in the thesis)")
    kernel: list[int] = Field(default_factory=lambda: [3, 3], min_length=2, max_length=2,
                              description="(time, coefficient) kernel, e.g. [3, 3] or [16, 4]")
    stride: list[int] | None = Field(None, min_length=2, max_length=2,
                                     description="(time, coefficient) stride; default 1 x 1")
    out: int = Field(64, ge=1, description="size of the audio vector")
    dropout: float = Field(0.0, ge=0, lt=1)

    @model_validator(mode="after")
    def _positive(self) -> "MfccCnnConfig":
        if min(self.kernel) < 1 or (self.stride and min(self.stride) < 1):
            raise ValueError("kernel and stride sizes must be >= 1")
        return self


class MfccCnnModule(nn.Module):
    def __init__(self, in_dim: int, config: MfccCnnConfig):
        super().__init__()
        self.kernel = tuple(config.kernel)
        stride = tuple(config.stride or (1, 1))
        padding = tuple(k // 2 if s == 1 else 0 for k, s in zip(self.kernel, stride))
        convs, c_in = [], 1
        for c_out in config.channels:
            convs.append(nn.Conv2d(c_in, c_out, self.kernel, stride=stride, padding=padding))
            c_in = c_out
        self.convs = nn.ModuleList(convs)
        self.dense = nn.Linear(c_in, config.out)
        self.drop = nn.Dropout(config.dropout)
        self.out_dim = config.out

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is not None:
            x = x.masked_fill(~mask[..., None], 0.0)
        h = x[:, None]  # B x 1 x T x D
        for conv in self.convs:
            # a strided kernel larger than what is left would leave nothing: pad up to the kernel
            short_t, short_f = max(0, self.kernel[0] - h.shape[2]), max(0, self.kernel[1] - h.shape[3])
            if short_t or short_f:
                h = F.pad(h, (0, short_f, 0, short_t))
            h = torch.relu(conv(h))
        pooled = h.amax(dim=(2, 3))
        return self.drop(torch.relu(self.dense(pooled)))


class MfccCnn:
    """Four conv layers with ReLU over the MFCC matrix, max pool, dense: a 64-d audio vector (CLUE-AI)."""

    def __init__(self, config: MfccCnnConfig):
        self.config = config

    def build(self, in_dim: int) -> MfccCnnModule:
        return MfccCnnModule(in_dim, self.config)


SOUND_CLASSES = ("drop", "ego-noise", "no-sound")  # in priority order (thesis §5.3.1.1)


class SoundClassesConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mfcc: MfccConfig = Field(default_factory=MfccConfig)
    window: float = Field(0.3, gt=0.02, description="length of the audio fragments classified at test time (s)")
    hop: float = Field(0.15, gt=0.01, description="step between fragments (s)")
    C: float = Field(1.0, gt=0, description="SVM regularisation")
    events_key: str = Field("sound_events", description="episode meta key of the ground-truth sound events "
                                                        "[{start, end, class}] used for training")


def fragment_features(mfcc: np.ndarray) -> np.ndarray:
    """A fragment's MFCC frames -> one vector: mean, std, min and max of every coefficient."""
    if len(mfcc) == 0:
        mfcc = np.zeros((1, mfcc.shape[1]), np.float32)
    return np.concatenate([mfcc.mean(0), mfcc.std(0), mfcc.min(0), mfcc.max(0)]).astype(np.float32)


class SoundClasses:
    """A linear SVM on MFCC statistics of audio fragments: drop / ego-noise / no-sound events with their times.

    ``fit`` trains only on the ground-truth sound events (episode meta ``sound_events``) of the episodes it
    is given — the train split — and measures its own accuracy by 5-fold cross-validation there;
    ``score`` gives its accuracy on other (test) episodes. ``transform`` slides a ``window`` over the
    audio and yields, per fragment, the one-hot class (columns drop, ego-noise, no-sound) at its centre.
    """

    def __init__(self, config: SoundClassesConfig):
        self.config = config
        self.classes = list(SOUND_CLASSES)
        self.mean = self.std = self.coef = self.intercept = None
        self.trained_on: list[str] = []  # the episodes whose events it learnt from
        self.cv_accuracy: float | None = None

    def _labelled(self, episodes: list[Any]) -> tuple[np.ndarray, np.ndarray]:
        X, y = [], []
        for ep in episodes:
            events = ep.meta.get(self.config.events_key) or []
            if not events or "audio" not in ep.streams:
                continue
            values, times = mfcc_sequence(ep.streams["audio"], self.config.mfcc)
            for ev in events:
                if ev.get("class") not in self.classes:
                    continue
                inside = (times >= float(ev["start"])) & (times <= max(float(ev["end"]), float(ev["start"]) + 0.05))
                if inside.any():
                    X.append(fragment_features(values[inside]))
                    y.append(self.classes.index(ev["class"]))
        return (np.stack(X) if X else np.zeros((0, 4 * self.config.mfcc.n_mfcc), np.float32)), np.asarray(y, int)

    def fit(self, inputs: list[Any], episodes: list[Any]) -> None:
        from sklearn.model_selection import cross_val_score
        from sklearn.svm import LinearSVC
        X, y = self._labelled(episodes)
        if len(np.unique(y)) < 2:
            raise DataError(f"sound-classes learns from ground-truth sound events (episode meta "
                            f"'{self.config.events_key}': [{{start, end, class}}]) of at least two classes; the train "
                            f"split has {len(y)} event(s) of {len(np.unique(y))} class(es)")
        self.trained_on = [ep.id for ep in episodes]
        self.mean, self.std = X.mean(0), X.std(0) + 1e-6
        Z = (X - self.mean) / self.std
        svm = LinearSVC(C=self.config.C, class_weight="balanced", max_iter=5000)
        folds = min(5, int(np.bincount(y).min())) if np.bincount(y).min() > 1 else 0
        self.cv_accuracy = float(cross_val_score(svm, Z, y, cv=folds).mean()) if folds >= 2 else None
        svm.fit(Z, y)
        coef = np.zeros((len(self.classes), X.shape[1]), np.float32)
        intercept = np.full(len(self.classes), -1e9, np.float32)
        present = svm.classes_
        if len(present) == 2:  # a binary LinearSVC has one row: +/- for its two classes
            coef[present[1]], intercept[present[1]] = svm.coef_[0], svm.intercept_[0]
            coef[present[0]], intercept[present[0]] = -svm.coef_[0], -svm.intercept_[0]
        else:
            coef[present], intercept[present] = svm.coef_, svm.intercept_
        self.coef, self.intercept = coef, intercept

    def classify(self, X: np.ndarray) -> np.ndarray:
        return np.argmax(((X - self.mean) / self.std) @ self.coef.T + self.intercept, axis=1)

    def events(self, stream: Any) -> tuple[np.ndarray, np.ndarray]:
        """(centre times, class indices) of the sliding fragments of one audio stream."""
        values, times = mfcc_sequence(stream, self.config.mfcc)
        if len(values) == 0:
            return np.zeros(0), np.zeros(0, int)
        starts = np.arange(times[0], max(times[-1] - self.config.window, times[0]) + 1e-9, self.config.hop)
        feats = [fragment_features(values[(times >= a) & (times < a + self.config.window)]) for a in starts]
        return starts + self.config.window / 2, self.classify(np.stack(feats))

    def transform(self, stream: Any) -> Features:
        centres, labels = self.events(stream)
        return Features(np.eye(len(self.classes), dtype=np.float32)[labels], centres, "sequence")

    def score(self, episodes: list[Any]) -> dict[str, float]:
        """Accuracy on the ground-truth events of ``episodes`` (e.g. the test split) and the train CV accuracy."""
        X, y = self._labelled(episodes)
        out = {"sound_accuracy": float(np.mean(self.classify(X) == y)) if len(y) else float("nan")}
        if self.cv_accuracy is not None:
            out["sound_cv_accuracy_train"] = self.cv_accuracy
        return out

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std, "coef": self.coef, "intercept": self.intercept,
                "classes": self.classes, "cv_accuracy": self.cv_accuracy}

    def load_state(self, state: dict[str, Any]) -> None:
        self.mean, self.std, self.coef, self.intercept = state["mean"], state["std"], state["coef"], state["intercept"]
        self.classes, self.cv_accuracy = list(state["classes"]), state.get("cv_accuracy")


@hookimpl
def fw_register(registry):
    registry.add("encoder", "sound-classes", SoundClasses, config=SoundClassesConfig,
                 tags={"modality": ("audio",), "output": "sequence", "trainer": "fit", "events": True})
    registry.add("encoder", "mfcc", Mfcc, config=MfccConfig,
                 tags={"modality": ("audio",), "output": "sequence", "trainer": "fit", "frozen": True})
    registry.add("encoder", "mfcc-cnn", MfccCnn, config=MfccCnnConfig,
                 tags={"input": "sequence", "output": "vector", "trainer": "lightning"})
