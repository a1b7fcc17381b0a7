"""The transformer as fw discovers it: its config and registration (the torch modules are in ``transformer``, imported
when built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from pydantic import Field, model_validator

from fw.framework.contract import Config, Registrar, hookimpl


class TransformerConfig(Config):
    layers: int = Field(4, ge=1, description="encoder layers")
    heads: int = Field(2, ge=1, description="attention heads per layer")
    d_model: int = Field(128, ge=2, description="width of the encoder (a multiple of heads)")
    feedforward: int = Field(256, ge=1, description="width of each layer's feed-forward part")
    dropout: float = Field(0.1, ge=0, lt=1, description="dropout inside every layer")
    causal: bool | None = Field(None, description="steps attend only to the past (default: yes when labelling steps)")

    @model_validator(mode="after")
    def _divisible(self) -> "TransformerConfig":
        if self.d_model % self.heads:
            raise ValueError(f"d_model ({self.d_model}) must be a multiple of heads ({self.heads})")
        return self


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "head",
        "transformer",
        "fw.plugins.classifiers.transformer:Transformer",
        config=TransformerConfig,
        tags={"input": "sequence", "steps": True, "trainer": "lightning"},
        doc="Transformer encoder layers (multi-head self-attention) over the sequence.",
    )
    registry.add(
        "encoder",
        "transformer",
        "fw.plugins.classifiers.transformer:Transformer",
        config=TransformerConfig,
        tags={"input": "sequence", "output": "vector", "trainer": "lightning"},
        doc="Transformer encoder layers (multi-head self-attention) over the sequence.",
    )
