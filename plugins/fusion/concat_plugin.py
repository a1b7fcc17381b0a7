"""Late concatenation as fw discovers it: its config and registration (the fusion is in ``concat``, imported when
built).

Registering imports no torch: each factory is an import path, imported when the component is first built or
checked, so that `fw plugins` and `fw validate` start at once."""

from __future__ import annotations

from pydantic import Field

from fw.framework.contract import Config, Registrar, hookimpl


class LateConcatConfig(Config):
    stream_dropout: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="ModDrop (Neverova et al., TPAMI 2016): while training, each stream's vector of an episode is "
        "zeroed with this probability (never all of an episode's streams), so the head cannot lean on "
        "one stream alone; 0 = the thesis' plain concatenation",
    )


@hookimpl
def fw_register(registry: Registrar) -> None:
    registry.add(
        "fusion",
        "late-concat",
        "fw.plugins.fusion.concat:LateConcat",
        config=LateConcatConfig,
        tags={"input": "vector", "output": "vector", "trainer": "lightning"},
        doc="Concatenate one vector per stream (numpy before training, or a module inside it).",
    )
