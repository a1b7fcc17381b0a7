"""The MLP head as fw discovers it: its config and registration (the torch module is in ``mlp``, imported when built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from pydantic import Field

from fw.framework.contract import Config, Registrar, hookimpl


class MlpConfig(Config):
    hidden: list[int] = Field(default_factory=lambda: [256], description="widths of the hidden layers")
    dropout: float = Field(0.4, ge=0, lt=1, description="dropout between the dense layers")


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "head",
        "mlp",
        "fw.plugins.classifiers.mlp:Mlp",
        config=MlpConfig,
        tags={"input": "vector", "steps": False, "trainer": "lightning"},
        doc="Dense layers with ReLU and dropout, then a linear layer to the classes.",
    )
