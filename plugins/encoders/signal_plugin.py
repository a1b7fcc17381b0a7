"""The signal encoders as fw discovers them: their configs and registration (the encoders are in ``signal``, imported
when built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fw.framework.contract import Config, Registrar, hookimpl


class ChannelsConfig(Config):
    names: list[str] = Field(min_length=1, description="columns of the table stream to keep, in this order")


class StandardizeConfig(Config):
    eps: float = Field(1e-6, gt=0, description="added to each channel's std (a constant channel stays finite)")


class PcaConfig(Config):
    components: int = Field(
        256, ge=1, description="principal components kept (at most the train split's rows and the input's features)"
    )
    whiten: bool = Field(False, description="scale every component to unit variance on the train split")


class PoolConfig(Config):
    stats: list[
        Literal[
            "mean",
            "std",
            "min",
            "max",
            "first",
            "last",
            "slope",
            "median",
            "q25",
            "q75",
            "abs_max",
            "variation",
            "diff_std",
            "argmax",
            "argmin",
        ]
    ] = Field(
        default_factory=lambda: ["mean", "std", "min", "max", "last"],
        min_length=1,
        description="the statistics of every channel over the steps, side by side: mean, std, min, max, first, "
        "last, slope (least squares over time); median, q25, q75 (quartiles); abs_max (largest magnitude); variation "
        "(the summed absolute change from step to step); diff_std (the spread of those changes); argmax, argmin "
        "(seconds from the first step to the largest / smallest value). Online (fw monitor) every statistic costs "
        "the new rows only, except median, q25 and q75, which keep every row and cost a pass over them at each tick: "
        "leave them out for long live streams",
    )


class DeltaConfig(Config):
    keep: bool = Field(True, description="keep each step's features beside their change")
    after_s: float = Field(
        0.0,
        ge=0,
        description="the reference is the first step this many seconds into the stream "
        "(a camera's first frames may come before the scene is set or its exposure has settled); "
        "earlier steps are compared with it too",
    )
    cells: int | None = Field(
        None,
        ge=4,
        le=49,
        description=(
            "read each step as the N = g x g cells of a frame CNN's grid: g (channels, cells fastest within each, the "
            "layout `grid` gives) and give per channel the largest and the smallest change over the cells since the "
            "reference (what appeared anywhere, what vanished anywhere), after the cells' mean if keep: 3 x channels a "
            "step instead of 2 x N x channels (2 x channels instead of N x channels without keep)"
        ),
    )


class Conv1dConfig(Config):
    channels: list[int] = Field(default_factory=lambda: [32, 64], min_length=1, description="conv layer widths")
    kernel: int = Field(5, ge=1, description="width of every conv layer's kernel (steps)")
    out: int = Field(64, ge=1, description="size of the output vector")
    dropout: float = Field(0.4, ge=0, lt=1, description="dropout before the output layer")


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "encoder",
        "channels",
        "fw.plugins.encoders.signal:Channels",
        config=ChannelsConfig,
        tags={"input": "raw", "output": "sequence", "trainer": "fit"},
        doc="Some named columns of a table stream (e.g. the gripper's opening and force, as in CLUE-AI).",
    )
    registry.add(
        "encoder",
        "gripper-cnn",
        "fw.plugins.encoders.conv1d:Conv1d",
        config=Conv1dConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="A small 1-D CNN over the channels, max pool over time, dense, dropout (CLUE-AI's gripper stream).",
    )
    registry.add(
        "encoder",
        "standardize",
        "fw.plugins.encoders.signal:Standardize",
        config=StandardizeConfig,
        tags={"input": "any", "output": "same", "trainer": "fit", "cells": "keep"},
        doc="Per-channel (or per-feature, on vectors) z-score with the mean and std of the train split.",
    )
    registry.add(
        "encoder",
        "pca",
        "fw.plugins.encoders.signal:Pca",
        config=PcaConfig,
        tags={"input": "any", "output": "same", "trainer": "fit"},
        doc="Each row projected on the principal components of the train split's rows: a wide per-step vector made short.",
    )
    registry.add(
        "encoder",
        "delta",
        "fw.plugins.encoders.signal:Delta",
        config=DeltaConfig,
        tags={"input": "sequence", "output": "sequence", "trainer": "fit", "cells": "keep"},
        doc="Each step's features and their change since the reference step (the first, or the one after_s seconds in).",
    )
    registry.add(
        "encoder",
        "pool",
        "fw.plugins.encoders.signal:Pool",
        config=PoolConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "fit", "frozen": True},
        doc="Summary statistics of every channel over the sequence: one vector per episode.",
    )
