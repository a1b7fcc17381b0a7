"""The study schema: what a study file may say, as pydantic models (``Study`` and its blocks).

A study composes a data source, per-stream encoder chains, a fusion and a head, and says
how to train, evaluate, search and track. Reading study files (YAML, ``extends:``, ``--set``, variants, errors
that name the file and field) is ``studyfile.py``.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator


ACCELERATORS = ("cpu", "auto", "gpu", "cuda", "mps", "tpu")
STRATEGIES = (
    "auto",
    "ddp",
    "ddp_spawn",
    "ddp_fork",
    "ddp_notebook",
    "ddp_find_unused_parameters_true",
    "ddp_find_unused_parameters_false",
    "ddp_spawn_find_unused_parameters_true",
    "ddp_spawn_find_unused_parameters_false",
    "ddp_fork_find_unused_parameters_true",
    "ddp_fork_find_unused_parameters_false",
    "fsdp",
    "fsdp_cpu_offload",
    "single_device",
    "deepspeed",
    "deepspeed_stage_1",
    "deepspeed_stage_2",
    "deepspeed_stage_2_offload",
    "deepspeed_stage_3",
    "deepspeed_stage_3_offload",
    "xla",
    "single_xla",
    "single_tpu",
)
SEED_LIMIT = 2**32  # numpy and scikit-learn take seeds below this


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ComponentRef(_Strict):
    """A component by name with its parameters; in YAML ``lstm`` or ``{lstm: {hidden: 128}}``."""

    name: str = Field(description="the component's name in the registry (`fw plugins`)")
    params: dict[str, Any] = Field(
        default_factory=dict, description="the component's config fields (listed per component in the plugin catalogue)"
    )

    @model_validator(mode="before")
    @classmethod
    def _from_yaml(cls, value: Any) -> Any:
        if isinstance(value, str):
            return {"name": value, "params": {}}
        if isinstance(value, dict) and set(value) != {"name", "params"} and set(value) != {"name"}:
            if len(value) != 1:
                raise ValueError(
                    f"a component is a name or a one-key mapping {{name: {{params}}}}, got keys {sorted(value)}"
                )
            ((name, params),) = value.items()
            if params is not None and not isinstance(params, dict):
                raise ValueError(f"the parameters of '{name}' must be a mapping, got {params!r}")
            return {"name": name, "params": params or {}}
        return value

    def to_yaml(self) -> Any:
        """A new mapping each time: a caller may edit it without touching this reference."""
        return {self.name: copy.deepcopy(self.params)} if self.params else self.name


class DataSpec(_Strict):
    source: str = Field(description="a dataset plugin's name (`fw plugins --kind dataset`)")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="the dataset plugin's parameters; paths that "
        "start with ./, ../ or ~ are relative to the study file",
    )
    skip_bad: bool = Field(
        False, description="leave bad episodes out (and say how many) instead of stopping, as `fw run --skip-bad`"
    )


class StreamSpec(_Strict):
    modality: str = Field(
        description="the episode stream it reads: frames, audio, gripper, symbols, wrench, ...; a "
        "second sensor of a kind is KIND.QUALIFIER (frames.workspace)"
    )
    encoders: list[ComponentRef] = Field(
        default_factory=list, description="the encoders applied in turn, each a name or {name: {params}}"
    )

    @field_validator("modality")
    @classmethod
    def _modality_name(cls, value: str) -> str:
        from .episodes import modality_problem

        problem = modality_problem(value)
        if problem:
            raise ValueError(problem)
        return value


class EarlyStopping(_Strict):
    monitor: Literal["val_loss", "val_acc"] = Field(
        "val_loss",
        description="what the validation part decides by: its loss (least is best) or its accuracy "
        "(most is best; a tie goes to the epoch of less validation loss)",
    )
    patience: int = Field(10, ge=0, description="epochs without improvement of the monitored value; 0 turns it off")
    min_delta: float = Field(
        0.0,
        description="the least change of the monitored value that counts as an improvement "
        "(in accuracy with monitor: val_acc)",
    )
    min_val_episodes: int = Field(
        30,
        ge=0,
        description="a validation part with fewer episodes does not decide when to stop: its loss moves "
        "more from one episode to the next than from one epoch to the next (0: always let it)",
    )
    small: Literal["inner-cv", "fixed"] = Field(
        "inner-cv",
        description="what is done instead: inner-cv trains on `inner_folds` folds of the train split, "
        "each stopping with the usual patience on its held-out part, takes the median of their "
        "best epochs as the budget and trains on all of the train split for that many epochs (with "
        "final: ensemble, the folds' models answer instead); fixed trains on all of it for "
        "train.epochs",
    )
    inner_folds: int = Field(3, ge=2, description="folds of the train split for inner-cv")
    final: Literal["refit", "ensemble"] = Field(
        "refit",
        description="what inner-cv gives: refit trains one model on all of the train split for the folds' "
        "median best epoch; ensemble keeps the folds' models, each at its best epoch, and "
        "averages their probabilities (no refit; each saw 1 - 1/inner_folds of the train split)",
    )

    @model_validator(mode="after")
    def _ensemble_needs_folds(self) -> "EarlyStopping":
        if self.final == "ensemble" and self.small != "inner-cv":
            raise ValueError("final: ensemble averages the inner folds' models: it needs small: inner-cv")
        if self.final == "ensemble" and (self.patience == 0 or self.min_val_episodes == 0):
            raise ValueError(
                "final: ensemble averages the inner folds' models, which only run when a validation "
                "part too small to decide stops early: it needs patience >= 1 and min_val_episodes >= 1"
            )
        return self


class TrainSpec(_Strict):
    epochs: int = Field(100, ge=1, description="the most epochs a training runs (early stopping may stop it sooner)")
    lr: float = Field(1e-3, gt=0, description="the optimiser's learning rate")
    batch_size: int = Field(16, ge=1, description="episodes per batch")
    weight_decay: float = Field(0.0, ge=0, description="the optimiser's weight decay")
    class_weights: Literal["balanced", "none"] = Field(
        "none",
        description="balanced: the cross-entropy weighs each "
        "class inversely to its share of the train split; none: every "
        "episode alike",
    )
    val_fraction: float = Field(
        0.15,
        ge=0,
        lt=1,
        description="the share of the train split held out as early "
        "stopping's validation part (see early_stopping.min_val_episodes for small sets)",
    )
    early_stopping: EarlyStopping = Field(
        default_factory=EarlyStopping,
        description="when training stops, and how many epochs the final fit trains on small sets",
    )
    gradient_clip: float | None = Field(
        None, gt=0, description="clip the gradients' norm to this value (default: no clipping)"
    )
    accelerator: Literal[ACCELERATORS] = Field("cpu", description="Lightning's accelerator")  # type: ignore[valid-type]  # pydantic reads a tuple's Literal
    strategy: Literal[STRATEGIES] = Field("auto", description="Lightning's strategy; ddp: several processes")  # type: ignore[valid-type]  # as above
    devices: int | str = Field(
        1, description="Lightning's devices: a count >= 1, -1 (all), 'auto', or indices such as '0,1'"
    )
    num_nodes: int = Field(
        1, ge=1, le=1024, description="Lightning's num_nodes: machines that train one model together"
    )
    progress: bool = Field(True, description="Lightning's progress bar on a terminal")
    threads: int | None = Field(
        None,
        ge=1,
        le=1024,
        description="torch CPU threads per process (default: torch's); "
        "with several workers on one machine, cores / workers",
    )
    stream_loss: float = Field(
        0.0,
        ge=0,
        le=100,
        allow_inf_nan=False,
        description="deep supervision of late fusion (Wang et al., CVPR 2020, 'What makes training multi-modal "
        "classification networks hard?'): each stream's vector also feeds a linear classifier of its own, "
        "and the training loss is the fused head's plus this times the mean of the streams' losses, so "
        "every stream learns what it can tell on its own before the head leans on the one that learns the "
        "training split fastest; the fused head alone answers, and its loss alone is logged (train_loss, val_loss) and decides "
        "early stopping. 0 = off",
    )
    prefixes: int = Field(
        0,
        ge=0,
        le=20,
        description="random prefixes of every training episode added to the training "
        "set (for online use), each labelled with what had happened by its end",
    )
    onset_prefixes: list[Annotated[float, Field(gt=0, le=600)]] = Field(
        default_factory=list,
        max_length=20,
        description="seconds after the onset at which every anomalous training episode is also cut and added to "
        "the training set, labelled with its class (for online use: the histories a detector hands the "
        "identifier end shortly after an onset; e.g. [0.25, 0.5, 1, 2])",
    )

    @field_validator("devices")
    @classmethod
    def _devices(cls, value: int | str) -> int | str:
        if isinstance(value, int) and (value >= 1 or value == -1) and value <= 4096:
            return value
        if isinstance(value, str) and re.fullmatch(r"auto|-1|\d{1,4}(,\d{1,4})*,?", value.strip()):
            return value.strip()
        raise ValueError("devices is a count from 1, -1 (all), 'auto', or device indices such as '0,1'")

    @model_validator(mode="after")
    def _ensemble_has_folds(self) -> "TrainSpec":
        if self.early_stopping.final == "ensemble" and self.val_fraction == 0:
            raise ValueError(
                "early_stopping.final: ensemble averages the inner folds' models, which only run when "
                "the validation part is too small to decide: it needs val_fraction > 0"
            )
        return self

    @model_validator(mode="after")
    def _machine_has_it(self) -> "TrainSpec":
        """An accelerator or strategy this machine cannot give is refused now, not when training starts."""
        if self.accelerator in ("gpu", "cuda", "mps"):
            import torch

            have = torch.cuda.is_available() if self.accelerator != "mps" else torch.backends.mps.is_available()
            if not have:
                raise ValueError(f"accelerator '{self.accelerator}': this machine has none; use cpu or auto")
        if self.accelerator == "tpu" or self.strategy.startswith(("xla", "single_tpu", "single_xla", "deepspeed")):
            import importlib.util

            package = "deepspeed" if self.strategy.startswith("deepspeed") else "torch_xla"
            if importlib.util.find_spec(package) is None:
                raise ValueError(
                    f"accelerator '{self.accelerator}', strategy '{self.strategy}' need the "
                    f"'{package}' package, which is not installed"
                )
        return self


class ProtocolSpec(_Strict):
    split: Literal["holdout", "kfold"] = Field(
        "holdout", description="holdout: one stratified train/test split per seed; kfold: stratified folds per seed"
    )
    test_size: float = Field(0.2, gt=0, lt=1, description="holdout: the test share of each split")
    folds: int = Field(5, ge=2, le=1000, description="kfold: the number of folds")
    seeds: int = Field(
        10, ge=1, le=1000, description="how many seeds: the splits of a holdout, the shuffles of a k-fold"
    )
    first_seed: int = Field(
        0, ge=0, lt=SEED_LIMIT - 1000, description="the first seed: the seeds are first_seed, first_seed + 1, ..."
    )
    groups: Literal["auto", "off"] = Field(
        "auto", description="auto: keep each recording group on one side when the data set has groups"
    )
    unknown: list[str] | Literal["leave-one-class-out"] = Field(
        default_factory=list,
        description="anomaly classes held out of training (unknown anomalies: every episode of "
        "them is tested, none trained on); leave-one-class-out: every anomaly class in turn, each split once per class",
    )
    unknown_score: Literal["msp", "energy", "mahalanobis", "knn"] | None = Field(
        None,
        description="the unknown-anomaly score whose threshold fw predict and fw monitor use (msp: 1 - maximum "
        "softmax; energy: -logsumexp of the logits; mahalanobis / knn: distance in the head's feature space); fw run "
        "reports all four. Default msp when unknown is set, else no unknown-anomaly threshold is fitted",
    )
    unknown_quantile: float = Field(
        0.95,
        gt=0.5,
        lt=1,
        description="the threshold: this quantile of the score on the "
        "training split (so about 1 - q of known episodes are called unknown)",
    )
    dedupe: bool = Field(
        False,
        description="drop repeated recordings (episodes whose streams are identical, the first "
        "one kept) before splitting; with groups: off, the stratified splits of a data set's usual peers",
    )
    draws: list[Annotated[int, Field(strict=True, ge=0, lt=SEED_LIMIT)]] | None = Field(
        None,
        description="independent draws of a simulated data set: the set once per seed listed (its seed parameter "
        "replaced by the draw's), the splits made in each draw, the scores reported over draws x splits and the spread "
        "between the draws' means; absent: the one set data.params names",
    )

    @field_validator("groups", mode="before")
    @classmethod
    def _yaml_off(cls, value: Any) -> Any:
        return "off" if value is False else value  # YAML 1.1 reads a bare off as false

    @field_validator("draws")
    @classmethod
    def _distinct_draws(cls, value: list[int] | None) -> list[int] | None:
        if value is None:
            return value
        if not value:
            raise ValueError("name at least one draw seed (e.g. draws: [101, 102]), or leave draws out")
        twice = sorted({d for d in value if value.count(d) > 1})
        if twice:
            raise ValueError(f"draw {twice[0]} is listed twice; each draw is a set of its own, list a seed once")
        return value

    @field_validator("unknown", mode="before")
    @classmethod
    def _unknown_form(cls, value: Any) -> Any:
        if isinstance(value, str) and value != "leave-one-class-out":
            raise ValueError(f"write a list of anomaly classes ([{value}]) or leave-one-class-out")
        return value


class Distribution(_Strict):
    type: Literal["float", "int", "categorical"] = Field(description="the distribution: float, int or categorical")
    low: float | None = Field(None, description="float, int: the range's lower end")
    high: float | None = Field(None, description="float, int: the range's upper end")
    log: bool = Field(False, description="sample on a log scale (low must be above 0)")
    step: float | None = Field(None, description="float, int: the grid step of the range")
    choices: list[Any] | None = Field(None, description="categorical: the values")
    when: dict[str, Any] | None = Field(None, description="only sampled when these other parameters take these values")

    @model_validator(mode="after")
    def _complete(self) -> "Distribution":
        if self.type == "categorical" and not self.choices:
            raise ValueError("a categorical distribution needs 'choices'")
        if self.type != "categorical" and (self.low is None or self.high is None or self.low > self.high):
            raise ValueError(f"a {self.type} distribution needs 'low' <= 'high'")
        if self.log and self.type != "categorical" and self.low <= 0:
            raise ValueError(
                f"a log {self.type} distribution needs 'low' > 0 (got {self.low:g}; a value of 0 that "
                "means 'off' cannot be sampled on a log scale: start at the smallest value worth trying)"
            )
        if self.log and self.step is not None and not (self.type == "int" and self.step == 1):
            raise ValueError(f"a log {self.type} distribution takes no 'step' (Optuna samples log scales without one)")
        return self


MAX_TRIALS = 100_000  # of one search (search.trials, fw tune --trials)


class SearchSpec(_Strict):
    params: dict[str, Distribution] = Field(
        description="config path -> distribution, e.g. train.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}"
    )
    metric: str = Field(
        "f1_weighted",
        description="the objective: a case-level score such as f1_weighted or "
        "case_accuracy, or a state-level one such as state_f1_weighted",
    )
    direction: Literal["maximize", "minimize"] = Field("maximize", description="maximize or minimize the metric")
    trials: int = Field(
        20, ge=1, le=MAX_TRIALS, description="trials of the search (`fw tune --trials` overrides it for one worker)"
    )
    sampler: Literal["tpe", "random"] = Field("tpe", description="Optuna's sampler (seeded)")
    seed: int = Field(0, ge=0, lt=SEED_LIMIT // 2, description="the sampler's seed")
    pruner: Literal["none", "median", "hyperband"] = Field(
        "median",
        description="stop unpromising trials early, on Lightning's per-epoch val_acc (val_loss when minimising)",
    )
    protocol: dict[str, Any] = Field(
        default_factory=dict, description="overrides of `protocol` for each trial, e.g. {seeds: 3}"
    )


class TrackingSpec(_Strict):
    uri: str | None = Field(None, description="MLflow tracking URI; default sqlite:///mlflow.db in the working folder")
    experiment: str | None = Field(
        None, min_length=1, max_length=200, pattern=r"\S", description="MLflow experiment; default the study name"
    )

    @field_validator("experiment")
    @classmethod
    def _one_folder(cls, value: str | None) -> str | None:
        from .tracking import experiment_problem  # (light: MLflow is imported where a store opens)

        problem = experiment_problem(value) if value is not None else None
        if problem:
            raise ValueError(problem)
        return value

    save_models: bool = Field(
        True, description="save each split's trained model as an MLflow artifact (off in tuning trials)"
    )
    plots: bool = Field(True, description="confusion-matrix, learning-curve and noise PNGs (off in tuning trials)")


class ExplainSpec(_Strict):
    episodes: int = Field(
        0,
        ge=0,
        description="test episodes of the first split explained: Grad-CAM overlays of "
        "their frames and the attention over the frame sequence",
    )
    frames: int = Field(4, ge=1, le=16, description="frames per explained episode")
    per_class: bool = Field(
        False, description="one test episode of every class (Figs. 6.10-6.16) instead of the first `episodes`"
    )


class OnlineSpec(_Strict):
    """Online evaluation (Algorithm 1 over every test episode) and the defaults of `fw monitor`."""

    tick: float = Field(0.1, gt=0, le=10, description="seconds between decisions")
    threshold: float = Field(0.8, gt=0, le=1, description="probability an anomaly class needs to be detected")
    persistence: int = Field(3, ge=1, le=1000, description="consecutive ticks it needs it")
    window: int | None = Field(
        None, ge=1, description="whole-sequence parts see the last N steps (default: the prefix)"
    )
    background_lag: float = Field(
        0.2,
        ge=0,
        le=10,
        description="seconds a background encoder (a frame CNN, in a "
        "worker thread) may take before the decision needs its features; 0: on the tick",
    )
    after_onset: list[float] = Field(
        default_factory=lambda: [0.0, 0.5, 1.0, 2.0, 3.0, 5.0],
        description="seconds after the true onset at which the earliness curve is read",
    )


class MultiLabelSpec(_Strict):
    """Episodes with several anomalies at once (an episode's ``labels``): how the set of classes is decided."""

    mode: Literal["sigmoid", "scores"] = Field(
        "sigmoid",
        description="sigmoid: one sigmoid per class trained with binary cross-entropy, every class above "
        "the threshold; scores: one multi-class (softmax) model, trained on the label sets as soft targets, every "
        "class whose probability reaches the threshold (the thesis' alternative, §7.2)",
    )
    threshold: float | None = Field(None, gt=0, lt=1, description="default 0.5 (sigmoid) or 0.3 (scores)")

    @property
    def cut(self) -> float:
        return self.threshold if self.threshold is not None else (0.5 if self.mode == "sigmoid" else 0.3)


class EvaluateSpec(_Strict):
    online: OnlineSpec | None = Field(
        None,
        description="also run every test episode tick by tick: detection delay, "
        "false alarms, onset error, earliness curve",
    )


class DetectSpec(_Strict):
    """The anomaly detector of Algorithm 1 (``detect:``): in YAML a detector (``hmm-monitor`` or
    ``{hmm-monitor: {states: 8}}``), or a mapping with ``detector:`` and the settings below."""

    detector: ComponentRef = Field(
        description="the detector component (`fw plugins --kind detector`) and its parameters"
    )
    streams: dict[str, StreamSpec] | None = Field(
        None,
        description="what the detector reads, each stream through fit encoders that keep a sequence (default: "
        "each of the study's streams up to its first vector or trained encoder)",
    )
    false_alarms: float = Field(
        0.02,
        gt=0,
        lt=1,
        description="the false-alarm budget: the share of safe episodes on which the calibrated threshold may alarm",
    )
    folds: int = Field(
        4,
        ge=2,
        le=50,
        description="the safe training episodes are cut into this many folds; each "
        "fold is scored by the detector fitted without it, and the threshold is calibrated on those "
        "held-out scores",
    )
    tick: float | None = Field(
        None, gt=0, le=10, description="seconds between the detector's rows (default: evaluate.online.tick, else 0.1)"
    )

    @model_validator(mode="before")
    @classmethod
    def _from_yaml(cls, value: Any) -> Any:
        fields = {"detector", "streams", "false_alarms", "folds", "tick"}
        if isinstance(value, str) or (isinstance(value, dict) and len(value) == 1 and not set(value) & fields):
            return {"detector": value}
        return value

    @field_validator("streams")
    @classmethod
    def _stream_names(cls, streams: dict[str, StreamSpec] | None) -> dict[str, StreamSpec] | None:
        for name in streams or {}:
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
                raise ValueError(f"stream name {name!r} must be an identifier (letters, digits, _)")
        return streams

    def to_yaml(self) -> Any:
        out = self.model_dump(mode="json", exclude_none=True, exclude_unset=True)  # what the study said, no more
        out["detector"] = self.detector.to_yaml()
        if self.streams:
            out["streams"] = {
                k: {"modality": s.modality, "encoders": [e.to_yaml() for e in s.encoders]}
                for k, s in self.streams.items()
            }
        return out


class RobustnessSpec(_Strict):
    pixel_dropout: list[float] = Field(
        default_factory=list,
        description="test-time noise: each pixel of the test "
        "frames (of every camera) is zeroed with probability p, for every p listed "
        "(Fig. 6.17)",
    )

    @field_validator("pixel_dropout")
    @classmethod
    def _probabilities(cls, value: list[float]) -> list[float]:
        bad = [p for p in value if not 0 <= p < 1]
        if bad:
            raise ValueError(f"a pixel dropout probability must be in [0, 1), got {bad[0]}")
        return value


class Study(_Strict):
    name: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$",
        max_length=200,
        description="the study's name: its MLflow experiment, and what `fw compare` and `fw ui` find it by",
    )
    data: DataSpec = Field(description="the dataset plugin and its parameters")
    streams: dict[str, StreamSpec] = Field(
        min_length=1, description="one chain of encoders per stream: name -> {modality, encoders}"
    )
    fusion: ComponentRef | None = Field(
        None,
        description="how the encoded streams are combined (needed with several "
        "streams): late-concat, early-window, late-stack, ...",
    )
    head: ComponentRef = Field(description="the classifier after the fusion")
    detect: DetectSpec | None = Field(
        None,
        description="a detector that says *that* something went wrong, tick by "
        "tick (Algorithm 1); the head then says what, on the history up to the detection",
    )
    decision: Literal["majority-vote", "episode"] = Field(
        "episode",
        description="episode: the head labels the "
        "episode; majority-vote: the head labels every step and the "
        "episode's label is their vote",
    )
    vote: Literal["anomalies", "all"] = Field(
        "anomalies",
        description="majority-vote: over the anomaly classes (Algorithm 3: safe only when no step is an "
        "anomaly), or over all classes",
    )
    train: TrainSpec = Field(default_factory=TrainSpec, description="how the trainable parts are trained")
    protocol: ProtocolSpec = Field(
        default_factory=ProtocolSpec, description="the splits every row and trial is evaluated on"
    )
    search: SearchSpec | None = Field(None, description="an Optuna search space over any config path, run by `fw tune`")
    tracking: TrackingSpec = Field(
        default_factory=TrackingSpec, description="where MLflow records the runs, and what they keep"
    )
    explain: ExplainSpec = Field(
        default_factory=ExplainSpec, description="Grad-CAM overlays and attention plots of test episodes"
    )
    robustness: RobustnessSpec = Field(default_factory=RobustnessSpec, description="test-time noise (Fig. 6.17)")
    evaluate: EvaluateSpec = Field(default_factory=EvaluateSpec, description="evaluations beside the offline one")
    multi_label: MultiLabelSpec | None = Field(
        None,
        description="decide a set of classes per episode (simultaneous "
        "anomalies): per-class F, subset accuracy, Hamming loss",
    )
    variants: dict[str, dict[str, Any]] | None = Field(
        None,
        description="rows of a comparison: label -> {field.path: value} overrides of this study, each run "
        "on the same splits; the run ends with one table of all rows",
    )

    _file: Path | None = PrivateAttr(None)
    _overrides: tuple[str, ...] = PrivateAttr(())  # the --set of the command line (re-applied to every variant)

    @field_validator("streams")
    @classmethod
    def _stream_names(cls, streams: dict[str, StreamSpec]) -> dict[str, StreamSpec]:
        for name in streams:
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
                raise ValueError(f"stream name {name!r} must be an identifier (letters, digits, _)")
        return streams

    @property
    def file(self) -> Path | None:
        return self._file

    @property
    def base_dir(self) -> Path:
        return self._file.parent if self._file else Path.cwd()

    def resolve_path(self, value: str | Path) -> Path:
        """A path written in the study, relative to the study file."""
        path = Path(value).expanduser()
        return path if path.is_absolute() else (self.base_dir / path).resolve()

    def to_dict(self) -> dict[str, Any]:
        """The study as a new plain mapping (never sharing a dict or list with this study)."""
        out = self.model_dump(mode="json", exclude_none=True)
        out["streams"] = {
            k: {"modality": s.modality, "encoders": [e.to_yaml() for e in s.encoders]} for k, s in self.streams.items()
        }
        out["head"] = self.head.to_yaml()
        if self.fusion:
            out["fusion"] = self.fusion.to_yaml()
        if self.detect:
            out["detect"] = self.detect.to_yaml()
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)
