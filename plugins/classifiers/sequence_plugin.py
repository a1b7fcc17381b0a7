"""The recurrent models as fw discovers them: their config and registration (the torch modules are in ``sequence``,
imported when built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from pydantic import Field, model_validator

from fw.framework.contract import Config, Registrar, hookimpl


class RecurrentConfig(Config):
    hidden: int = Field(128, ge=1, description="units of each recurrent layer")
    layers: int = Field(2, ge=1, description="recurrent layers")
    dropout: float = Field(0.0, ge=0, lt=1, description="between recurrent layers and before the output layer")
    bidirectional: bool = Field(False, description="read the sequence both ways (not online)")
    attention: bool = Field(False, description="scaled dot-product self-attention over the outputs, concatenated")
    input_dropout: float = Field(0.0, ge=0, lt=1, description="dropout on the input features")
    project: int | None = Field(
        None,
        ge=1,
        description="a learned linear layer of this many outputs before the "
        "recurrent cell (none: the features enter it directly)",
    )
    cells: int | None = Field(
        None,
        ge=1,
        le=4096,
        description="with project: the step is this many grid cells "
        "(cells fastest within each channel, as a CNN encoder's grid gives them); one layer "
        "shared by the cells projects each cell's channels, cells x project enter the cell",
    )

    @model_validator(mode="after")
    def _cells_need_project(self) -> "RecurrentConfig":
        if self.cells and not self.project:
            raise ValueError("cells needs project: the number of outputs of the layer shared by the cells")
        return self


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "head",
        "lstm",
        "fw.plugins.classifiers.sequence:LSTM",
        config=RecurrentConfig,
        tags={"input": "sequence", "steps": True, "trainer": "lightning"},
        doc="LSTM (thesis §5.4.4: 2 layers, 128 units).",
    )
    registry.add(
        "encoder",
        "lstm",
        "fw.plugins.classifiers.sequence:LSTM",
        config=RecurrentConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="LSTM (thesis §5.4.4: 2 layers, 128 units).",
    )
    registry.add(
        "head",
        "gru",
        "fw.plugins.classifiers.sequence:GRU",
        config=RecurrentConfig,
        tags={"input": "sequence", "steps": True, "trainer": "lightning"},
        doc="GRU (thesis §5.4.4: 2 layers, 128 units).",
    )
    registry.add(
        "encoder",
        "gru",
        "fw.plugins.classifiers.sequence:GRU",
        config=RecurrentConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="GRU (thesis §5.4.4: 2 layers, 128 units).",
    )
    registry.add(
        "head",
        "rnn",
        "fw.plugins.classifiers.sequence:RNN",
        config=RecurrentConfig,
        tags={"input": "sequence", "steps": True, "trainer": "lightning"},
        doc="Elman RNN with tanh units.",
    )
    registry.add(
        "encoder",
        "rnn",
        "fw.plugins.classifiers.sequence:RNN",
        config=RecurrentConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="Elman RNN with tanh units.",
    )
