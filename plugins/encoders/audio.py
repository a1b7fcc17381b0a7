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
from torch import nn

from fw.framework.contract import Features
from fw.framework.errors import DataError
from fw.framework.steppers import ConvMaxStepper
from fw.plugins.encoders.audio_plugin import SOUND_CLASSES, MfccCnnConfig, MfccConfig, SoundClassesConfig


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
    m = librosa.feature.mfcc(
        y=samples,
        sr=config.sample_rate,
        n_mfcc=config.n_mfcc,
        n_fft=n_fft,
        hop_length=hop,
        n_mels=config.n_mels,
        center=False,
    )
    return m.T.astype(np.float32), hop / config.sample_rate


def mfcc_sequence(stream: Any, config: MfccConfig) -> tuple[np.ndarray, np.ndarray]:
    """MFCC of an audio stream and the time of every row (the centre of its frame, on the stream's clock)."""
    values, hop = mfcc_frames(audio_samples(stream, config.sample_rate), config)
    return values, float(stream.times[0]) + config.frame_ms / 2000 + hop * np.arange(len(values))


TOP_DB = 80.0  # librosa's power_to_db floor: this far below the loudest value


class OnlineMfcc:
    """MFCC of audio arriving in chunks: a frame is computed once its last sample has arrived.

    Offline, librosa floors the log-mel values at 80 dB below the loudest one of the whole recording;
    online the floor follows the loudest value so far (the rows agree unless a band is more than 80 dB
    below the loudest sound). Audio at another rate than ``sample_rate`` is resampled chunk by chunk."""

    def __init__(self, config: MfccConfig):
        self.config = config
        self.n_fft = int(round(config.sample_rate * config.frame_ms / 1000))
        self.hop = int(round(config.sample_rate * (config.hop_ms or config.frame_ms / 2) / 1000))
        self.buffer = np.zeros(0, np.float32)
        self.frame = 0  # index of the next frame; the buffer starts at its first sample
        self.start: float | None = None
        self.loudest = -np.inf

    def _rows(self, samples: np.ndarray) -> np.ndarray:
        import librosa

        c = self.config
        mel = librosa.feature.melspectrogram(
            y=samples, sr=c.sample_rate, n_fft=self.n_fft, hop_length=self.hop, n_mels=c.n_mels, center=False
        )
        db = librosa.power_to_db(mel, top_db=None)
        self.loudest = max(self.loudest, float(db.max()))
        db = np.maximum(db, self.loudest - TOP_DB)
        return librosa.feature.mfcc(S=db, n_mfcc=c.n_mfcc).T.astype(np.float32)

    def _features(self, rows: np.ndarray, first: int) -> Features:
        hop_s = self.hop / self.config.sample_rate
        times = self.start + self.config.frame_ms / 2000 + hop_s * np.arange(first, first + len(rows))
        return Features(rows, times, "sequence")

    def push(self, stream: Any) -> Features | None:
        if len(stream.times) == 0:
            return None
        if self.start is None:
            self.start = float(stream.times[0])
        self.buffer = np.concatenate([self.buffer, audio_samples(stream, self.config.sample_rate)])
        n = 0 if len(self.buffer) < self.n_fft else 1 + (len(self.buffer) - self.n_fft) // self.hop
        if n == 0:
            return None
        rows = self._rows(self.buffer[: (n - 1) * self.hop + self.n_fft])
        first = self.frame
        self.frame += n
        self.buffer = self.buffer[n * self.hop :]
        return self._features(rows, first)

    def finish(self) -> Features | None:
        if self.frame == 0 and self.start is not None:  # shorter than one frame: offline pads it to one
            rows = self._rows(np.pad(self.buffer, (0, self.n_fft - len(self.buffer))))
            self.frame = 1
            return self._features(rows, 0)
        return None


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

    def online(self) -> OnlineMfcc:
        return OnlineMfcc(self.config)

    def state(self) -> dict[str, Any]:
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Stateless."""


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

    def time_layers(self) -> list[tuple[int, int, int]]:
        """(kernel, stride, padding) along time of every convolution (for the online stepper)."""
        return [(c.kernel_size[0], c.stride[0], c.padding[0]) for c in self.convs]

    def feature_map(self, x: torch.Tensor) -> torch.Tensor:
        h = x[:, None]  # B x 1 x T x D
        for conv in self.convs:
            # a strided kernel larger than what is left would leave nothing: pad up to the kernel
            short_t, short_f = max(0, self.kernel[0] - h.shape[2]), max(0, self.kernel[1] - h.shape[3])
            if short_t or short_f:
                h = F.pad(h, (0, short_f, 0, short_t))
            h = torch.relu(conv(h))
        return h  # B x C x T' x D'

    def from_pooled(self, pooled: torch.Tensor) -> torch.Tensor:
        return self.drop(torch.relu(self.dense(pooled)))

    def online(self) -> ConvMaxStepper:
        """Tick by tick: the running max of the settled positions, the last few recomputed."""
        return ConvMaxStepper(self)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if mask is not None:
            x = x.masked_fill(~mask[..., None], 0.0)
        return self.from_pooled(self.feature_map(x).amax(dim=(2, 3)))


class MfccCnn:
    """Four conv layers with ReLU over the MFCC matrix, max pool, dense: a 64-d audio vector (CLUE-AI)."""

    def __init__(self, config: MfccCnnConfig):
        self.config = config

    def build(self, in_dim: int) -> MfccCnnModule:
        return MfccCnnModule(in_dim, self.config)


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
            raise DataError(
                f"sound-classes learns from ground-truth sound events (episode meta "
                f"'{self.config.events_key}': [{{start, end, class}}]) of at least two classes; the train "
                f"split has {len(y)} event(s) of {len(np.unique(y))} class(es)"
            )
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

    def online(self) -> "OnlineSoundClasses":
        return OnlineSoundClasses(self)

    def score(self, episodes: list[Any]) -> dict[str, float]:
        """Accuracy on the ground-truth events of ``episodes`` (e.g. the test split) and the train CV accuracy."""
        X, y = self._labelled(episodes)
        out = {"sound_accuracy": float(np.mean(self.classify(X) == y)) if len(y) else float("nan")}
        if self.cv_accuracy is not None:
            out["sound_cv_accuracy_train"] = self.cv_accuracy
        return out

    def state(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "std": self.std,
            "coef": self.coef,
            "intercept": self.intercept,
            "classes": self.classes,
            "cv_accuracy": self.cv_accuracy,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.mean, self.std, self.coef, self.intercept = state["mean"], state["std"], state["coef"], state["intercept"]
        self.classes, self.cv_accuracy = list(state["classes"]), state.get("cv_accuracy")


class OnlineSoundClasses:
    """Sound classes online: a fragment is classified once the MFCC rows reach its end (a lag of ``window``)."""

    def __init__(self, encoder: SoundClasses):
        self.encoder = encoder
        self.mfcc = OnlineMfcc(encoder.config.mfcc)
        self.rows: Features | None = None  # MFCC rows from the next fragment's start on
        self.t0: float | None = None
        self.k = 0  # the next fragment

    def _fragments(self, final: bool) -> Features | None:
        c = self.encoder.config
        if self.rows is None or len(self.rows.values) == 0:
            return None
        if self.t0 is None:
            self.t0 = float(self.rows.times[0])
        last = float(self.rows.times[-1])
        starts = []
        while self.k * c.hop < (last - c.window + 1e-9) - self.t0:
            starts.append(self.t0 + self.k * c.hop)
            self.k += 1
        if final and self.k == 0:
            starts.append(self.t0)
            self.k = 1
        if not starts:
            return None
        v, t = self.rows.values, self.rows.times
        feats = np.stack([fragment_features(v[(t >= a) & (t < a + c.window)]) for a in starts])
        keep = t >= self.t0 + self.k * c.hop
        self.rows = Features(v[keep], t[keep], "sequence")
        labels = self.encoder.classify(feats)
        return Features(
            np.eye(len(self.encoder.classes), dtype=np.float32)[labels], np.asarray(starts) + c.window / 2, "sequence"
        )

    def _add(self, f: Features | None) -> None:
        if f is not None and len(f.values):
            if self.rows is None:
                self.rows = f
            else:
                self.rows = Features(
                    np.concatenate([self.rows.values, f.values]), np.concatenate([self.rows.times, f.times]), "sequence"
                )

    def push(self, stream: Any) -> Features | None:
        self._add(self.mfcc.push(stream))
        return self._fragments(final=False)

    def finish(self) -> Features | None:
        self._add(self.mfcc.finish())
        return self._fragments(final=True)

    lag_s = property(lambda self: self.encoder.config.window)
