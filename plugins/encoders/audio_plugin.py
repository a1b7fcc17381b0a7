"""The audio encoders as fw discovers them: their configs and registration (MFCC, the MFCC-CNN and the sound SVM are in
``audio``, imported when built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from pydantic import Field, model_validator

from fw.framework.contract import Config, Registrar, hookimpl


SOUND_CLASSES = ("drop", "ego-noise", "no-sound")  # in priority order (thesis §5.3.1.1)


class MfccConfig(Config):
    sample_rate: int = Field(16000, ge=4000, description="audio is resampled to this rate first")
    frame_ms: float = Field(32.0, gt=1, description="analysis window")
    hop_ms: float | None = Field(None, gt=0, description="hop between frames (default: half a frame)")
    n_mfcc: int = Field(20, ge=2, le=128, description="MFCC coefficients per frame")
    n_mels: int = Field(40, ge=8, le=256, description="mel bands the MFCC are computed from")


class MfccCnnConfig(Config):
    channels: list[int] = Field(
        default_factory=lambda: [16, 32, 32, 64],
        min_length=1,
        description="output channels of the convolution layers (4 in the thesis)",
    )
    kernel: list[int] = Field(
        default_factory=lambda: [3, 3],
        min_length=2,
        max_length=2,
        description="(time, coefficient) kernel, e.g. [3, 3] or [16, 4]",
    )
    stride: list[int] | None = Field(
        None, min_length=2, max_length=2, description="(time, coefficient) stride; default 1 x 1"
    )
    out: int = Field(64, ge=1, description="size of the audio vector")
    dropout: float = Field(0.0, ge=0, lt=1, description="dropout before the output layer")

    @model_validator(mode="after")
    def _positive(self) -> "MfccCnnConfig":
        if min(self.kernel) < 1 or (self.stride and min(self.stride) < 1):
            raise ValueError("kernel and stride sizes must be >= 1")
        return self


class SoundClassesConfig(Config):
    mfcc: MfccConfig = Field(default_factory=MfccConfig, description="the MFCC of the fragments the SVM classifies")
    window: float = Field(0.3, gt=0.02, description="length of the audio fragments classified at test time (s)")
    hop: float = Field(0.15, gt=0.01, description="step between fragments (s)")
    C: float = Field(1.0, gt=0, description="SVM regularisation")
    events_key: str = Field(
        "sound_events",
        description="episode meta key of the ground-truth sound events [{start, end, class}] used for training",
    )


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "encoder",
        "sound-classes",
        "fw.plugins.encoders.audio:SoundClasses",
        config=SoundClassesConfig,
        tags={"modality": ("audio",), "output": "sequence", "trainer": "fit"},
        doc="A linear SVM on MFCC statistics of audio fragments: drop / ego-noise / no-sound events with their times.",
    )
    registry.add(
        "encoder",
        "mfcc",
        "fw.plugins.encoders.audio:Mfcc",
        config=MfccConfig,
        tags={"modality": ("audio",), "output": "sequence", "trainer": "fit", "frozen": True},
        doc="MFCC (librosa) of the audio: one row of coefficients every hop, on the stream's clock.",
    )
    registry.add(
        "encoder",
        "mfcc-cnn",
        "fw.plugins.encoders.audio:MfccCnn",
        config=MfccCnnConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="Four conv layers with ReLU over the MFCC matrix, max pool, dense: a 64-d audio vector (CLUE-AI).",
    )
