"""The plugin contract of fw.

A plugin is any module that a distribution names under the entry-point group ``fw``
(in its ``pyproject.toml``: ``[project.entry-points.fw] name = "package.module"``) and that
implements the hook below. fw's own built-in components are registered the very same way.

Example::

    from fw.framework.hookspecs import hookimpl

    @hookimpl
    def fw_register(registry):
        registry.add("head", "my-head", MyHead, config=MyHeadConfig,
                     tags={"input": "sequence", "steps": True, "trainer": "lightning"})
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from .registry import Registry

PROJECT = "fw"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def fw_register(registry: "Registry") -> None:
    """Add components to the registry.

    Call ``registry.add(kind, name, factory, config=PydanticModel, tags={...})`` once per
    component. ``kind`` is one of ``dataset``, ``encoder``, ``fusion``, ``head``, ``importer``. The
    factory is called with one validated config instance. Tags say what the component
    accepts and gives, so that incompatible studies are refused before any work starts:

    - ``modality``: the stream modalities an encoder accepts as raw input (a tuple, or ``"any"``),
      or ``input``: ``"sequence"``/``"vector"`` for an encoder that follows another one;
    - ``output``: ``"sequence"`` (T x D on a clock) or ``"vector"`` (D), or ``"same"`` as the
      input (with ``input: "any"``);
    - ``trainer``: ``"lightning"`` (a torch module trained end to end) or ``"fit"``
      (a scikit-learn style estimator fitted on the train split);
    - ``frozen``: True for a fit encoder whose output does not depend on the train split
      (pretrained CNNs, MFCC, fixed statistics): its features are cached on disk;
    - importers (``fw data import NAME``): the factory is the class itself, with
      ``add_arguments(parser)`` and ``run(args) -> Path`` (see ``fw.framework.importing``);
    - heads: ``input`` (``sequence``/``vector``) and ``steps`` (True when it labels every step).
    """
