"""The one place components are named, checked against the contract, described and built.

Every component — built-in or third-party — arrives through an entry point of group ``fw``
whose module implements :func:`fw.framework.contract.fw_register`.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import pluggy
from pydantic import BaseModel, TypeAdapter, ValidationError

from . import contract
from .contract import KINDS, Config, REQUIRED as REQUIRED_TAG, TAGS
from .errors import RegistryError, shown


class _Required:
    def __repr__(self) -> str:
        return "(required)"


REQUIRED = _Required()


class NoConfig(Config):
    """Config of a component without parameters."""


def _first_sentence(doc: str) -> str:
    """A docstring's first sentence (of its first paragraph, its lines joined): the component's one-line description."""
    paragraph = " ".join(line.strip() for line in doc.split("\n\n", 1)[0].splitlines())
    # a sentence ends at . ! or ? before a capital, not after an abbreviation (e.g., i.e., vs., et al., Fig.)
    end = r"(?<!\be\.g\.)(?<!\bi\.e\.)(?<!\bvs\.)(?<!\bal\.)(?<!\bFig\.)(?<!\bcf\.)(?<=[.!?])\s+(?=[A-Z`(])"
    return re.split(end, paragraph, maxsplit=1)[0]


@dataclass(frozen=True)
class Component:
    kind: str
    name: str
    target: Any  # the factory: a callable, or an import path "module:attr" imported when first needed
    config: type[BaseModel]
    tags: dict[str, Any]
    source: str
    doc: str = ""
    _loaded: list[Any] = field(default_factory=list, repr=False, compare=False)

    @property
    def factory(self) -> Callable[[BaseModel], Any]:
        """The factory; an import path is imported now (once) and checked against the contract."""
        if not isinstance(self.target, str):
            return self.target
        if not self._loaded:
            self._loaded.append(_imported(self))
        return self._loaded[0]

    def make(self, config: BaseModel) -> Any:
        """The component built from a validated config; what a function factory returns is checked against the
        contract's interface here (a class was checked when it was registered or imported)."""
        factory = self.factory
        built = factory(config)
        if not isinstance(factory, type):
            problems = contract.method_problems(built, KINDS[self.kind].interface(self.tags), self.tags)
            if problems:
                raise RegistryError(
                    f"{self.source}: {self.kind} '{self.name}': the factory {_named(factory)} built "
                    f"a {type(built).__name__}, which {'; '.join(problems)} (the "
                    f"{KINDS[self.kind].interface(self.tags).__name__} interface of "
                    "fw.framework.contract)"
                )
        return built

    def tags_for(self, config: BaseModel) -> dict[str, Any]:
        """The tags this config sets (``Interface.tags_for``): the factory's; for an import-path factory its config
        class's, so that they are known without importing the factory."""
        if isinstance(self.target, str):
            own = getattr(self.config, "tags_for", None)
            return dict(own(config)) if own is not None else {}
        return dict(contract.optional(self.factory, "tags_for")(config))

    def parameters(self) -> list[tuple[str, str, Any]]:
        """(name, type, default) of every config field."""
        rows = []
        for fname, info in self.config.model_fields.items():
            default = REQUIRED if info.is_required() else info.get_default(call_default_factory=True)
            rows.append((fname, type_name(info.annotation), default))
        return rows


def _named(factory: Any) -> str:
    return getattr(factory, "__qualname__", None) or repr(factory)


def _imported(component: Component) -> Any:
    """The factory an import path names, checked like a class given to ``add``."""
    module_name, _, attr = component.target.partition(":")
    what = f"{component.kind} '{component.name}'"
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except Exception as exc:  # the plugin's module or name is wrong: that plugin's fault
        raise RegistryError(
            f"{component.source}: {what}: its factory {component.target} failed to import: {type(exc).__name__}: {exc}"
        ) from exc
    problem = contract_problem(component.kind, component.name, factory, component.config, component.tags)
    if problem:
        raise RegistryError(f"{component.source}: {problem}")
    own = contract._own(factory, "tags_for") if isinstance(factory, type) else None
    if own is not None and getattr(own, "__func__", own) is not getattr(
        getattr(component.config, "tags_for", None), "__func__", None
    ):
        raise RegistryError(
            f"{component.source}: {what}: registered by import path, its config-dependent tags must be "
            f"its config's: move tags_for to {component.config.__name__}"
        )
    return factory


def type_name(annotation: Any) -> str:
    """A config field's type as a reader writes it: a Literal's choices (`head|workspace`), `int | None`, `list[str]`."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:  # pydantic strips it at the top level only: list[PositiveInt]
        return type_name(args[0])
    if origin is typing.Literal:
        plain = all(isinstance(a, str) and a and "|" not in a and " " not in a for a in args)
        return "|".join(a if plain else repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join("None" if a is type(None) else type_name(a) for a in args)
    if annotation is Ellipsis:
        return "..."
    if isinstance(annotation, list):  # Callable's argument list
        return f"[{', '.join(type_name(a) for a in annotation)}]"
    if origin is not None and args:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(type_name(a) for a in args)}]"
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def did_you_mean(name: str, choices: list[str]) -> str:
    """'; did you mean X?' with the closest of ``choices`` (letter case apart), or nothing."""
    lower = {c.lower(): c for c in choices}
    close = difflib.get_close_matches(name.lower(), list(lower), n=1, cutoff=0.5)
    return f"; did you mean '{lower[close[0]]}'?" if close else ""


_IMPORT_PATH = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


def contract_problem(kind: str, name: str, factory: Any, config: Any, tags: dict[str, Any]) -> str | None:
    """What keeps a component from fitting the contract (one sentence that says what to change), or None."""
    if kind not in KINDS:
        return (
            f"cannot add '{name}' of unknown kind '{kind}'{did_you_mean(kind, list(KINDS))} Kinds: {', '.join(KINDS)}"
        )
    spec = KINDS[kind]
    what = f"{kind} '{name}'"
    for tag, value in tags.items():
        if tag not in TAGS:
            return f"{what} has unknown tag '{tag}'{did_you_mean(tag, list(TAGS))} Tags: {', '.join(TAGS)}"
        allowed = TAGS[tag][0]
        if allowed is not None and value not in allowed:
            return f"{what} has tag {tag}={value!r}; allowed: {', '.join(map(str, allowed))}"
    for tag, default in spec.tags.items():
        if default is REQUIRED_TAG and tag not in tags:
            ways = " or ".join(
                f"tags={{'{tag}': '{t}'}} ({i.__name__}: {', '.join(i.required)})" for t, i in spec.interfaces.items()
            )
            return f"{what} has no '{tag}' tag, which every {kind} must give: {ways}"
    if isinstance(factory, str):
        if not _IMPORT_PATH.fullmatch(factory):
            return f"{what}: the factory {factory!r} is not an import path 'package.module:Name'"
    elif not callable(factory):
        return f"{what}: the factory {factory!r} is not callable; give the class (called with its config)"
    elif isinstance(factory, type):
        interface = spec.interface(tags)
        problems = contract.method_problems(factory, interface, tags)
        if problems:
            trainer = f" (trainer: {tags['trainer']})" if "trainer" in tags else ""
            return (
                f"{what}{trainer} {'; '.join(problems)}, required by the {interface.__name__} interface "
                "of fw.framework.contract"
            )
    if not (isinstance(config, type) and issubclass(config, BaseModel)):
        return f"{what}: config={config!r} is not a pydantic model class"
    if config.model_config.get("extra") != "forbid":
        return (
            f"{what}: its config {config.__name__} is not strict, so a misspelt option would be ignored; "
            "derive it from fw.framework.contract.Config (or set model_config = "
            'ConfigDict(extra="forbid") on it)'
        )
    problem = defaults_problem(config)
    return f"{what}: {problem}" if problem else None


def defaults_problem(config: type[BaseModel]) -> str | None:
    """A default that its own field's type or bounds refuse (pydantic does not validate defaults, so it would surface
    as a traceback in the first run that leaves the field out), or None. The field's validators are not run: they
    are the author's code, which registering must not start."""
    for fname, info in config.model_fields.items():
        if info.is_required():
            continue
        try:
            default = info.get_default(call_default_factory=True)
        except Exception as exc:  # the author's default_factory: its failure is the author's to see
            return f"the default of {config.__name__}.{fname} cannot be made: {type(exc).__name__}: {exc}"
        field_type: Any = typing.Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
        try:
            TypeAdapter(field_type).validate_python(default)
        except ValidationError as exc:
            why = exc.errors(include_url=False)[0]["msg"]
            return (
                f"{config.__name__}.{fname} defaults to {shown(default, 60)}, which the field itself refuses "
                f"({why}); fix the default or the field's type"
            )
        except Exception:  # a type pydantic cannot check alone (a forward reference): model_validate will
            continue
    return None


@dataclass
class Registry:
    """Components by (kind, name). ``add`` binds a factory to its pydantic config and tags."""

    components: dict[tuple[str, str], Component] = field(default_factory=dict)
    _source: str = "?"

    def add(
        self,
        kind: str,
        name: str,
        factory: Callable[[BaseModel], Any] | str,
        config: type[BaseModel] = NoConfig,
        tags: dict[str, Any] | None = None,
        doc: str | None = None,
    ) -> None:
        """Register one component after checking it against its kind's interface (one line if it does not fit).
        ``factory`` may be an import path ``"module:Name"``, imported (and checked) when first built or checked, so
        that registering does not import what the component needs to run; ``doc``: its one-line description
        (default: the first sentence of the factory's docstring)."""
        key = (kind, name)
        if key in self.components:
            other = self.components[key].source
            raise RegistryError(
                f"{kind} '{name}' is registered twice: by '{other}' and by '{self._source}'; "
                "uninstall one of the two packages or rename the component"
            )
        problem = contract_problem(kind, name, factory, config, dict(tags or {}))
        if problem:
            raise RegistryError(f"{self._source}: {problem}")
        lines = (doc if doc is not None else "" if isinstance(factory, str) else factory.__doc__ or "").strip()
        self.components[key] = Component(
            kind,
            name,
            factory,
            config,
            contract.resolved_tags(kind, dict(tags or {})),
            self._source,
            _first_sentence(lines),
        )

    def names(self, kind: str) -> list[str]:
        return sorted(n for k, n in self.components if k == kind)

    def get(self, kind: str, name: str) -> Component:
        try:
            return self.components[(kind, name)]
        except KeyError:
            choices = self.names(kind)
            raise RegistryError(
                f"unknown {kind} '{name}'{did_you_mean(name, choices)} "
                f"Choices: {', '.join(choices) or 'none installed'}"
            ) from None

    def config(self, kind: str, name: str, params: dict[str, Any] | None) -> BaseModel:
        """Validate ``params`` against the component's config model (raises pydantic's ValidationError)."""
        return self.get(kind, name).config.model_validate(params or {})

    def build(self, kind: str, name: str, params: dict[str, Any] | BaseModel | None = None) -> Any:
        component = self.get(kind, name)
        config = params if isinstance(params, BaseModel) else component.config.model_validate(params or {})
        return component.make(config)

    def __iter__(self) -> Iterator[Component]:
        order = list(KINDS)
        return iter(sorted(self.components.values(), key=lambda c: (order.index(c.kind), c.name)))


class _ScopedRegistry:
    """What one plugin sees: ``add`` records that plugin's distribution as the source."""

    def __init__(self, registry: Registry, source: str):
        self._registry, self._source = registry, source

    def add(
        self,
        kind: str,
        name: str,
        factory: Any,
        config: Any = NoConfig,
        tags: dict[str, Any] | None = None,
        doc: str | None = None,
    ) -> None:
        self._registry._source = self._source
        try:
            self._registry.add(kind, name, factory, config, tags, doc)
        finally:
            self._registry._source = "?"


def _plugin_manager() -> tuple[pluggy.PluginManager, dict[str, str]]:
    pm = pluggy.PluginManager(contract.PROJECT)
    pm.add_hookspecs(contract)
    sources: dict[str, str] = {}
    for ep in sorted(importlib.metadata.entry_points(group=contract.PROJECT), key=lambda e: e.name):
        dist = ep.dist.name if ep.dist else "?"
        try:
            module = ep.load()
        except Exception as exc:  # any failure inside a plugin's import is that plugin's fault
            raise RegistryError(
                f"plugin '{ep.name}' ({ep.value}, from package '{dist}') failed to import: "
                f"{type(exc).__name__}: {exc}. Fix or uninstall that package."
            ) from exc
        if pm.is_registered(module):
            continue
        try:
            pm.register(module, name=f"{dist}:{ep.name}")
            pm.check_pending()  # a hook implementation without a spec: a misspelt hook name
        except pluggy.PluginValidationError as exc:
            hooks = [n for n in dir(contract) if n.startswith(f"{contract.PROJECT}_")]
            unknown = next(
                (
                    n
                    for n in dir(module)
                    if n.startswith(f"{contract.PROJECT}_")
                    and n not in hooks
                    and pm.parse_hookimpl_opts(module, n) is not None
                ),
                None,
            )
            why = (
                f"implements unknown hook '{unknown}'{did_you_mean(unknown, hooks)} Hooks: {', '.join(hooks)}"
                if unknown
                else f"does not fit the hook spec: {str(exc).splitlines()[0]}"
            )
            raise RegistryError(f"plugin '{ep.name}' ({ep.value}, from package '{dist}') {why}") from None
        sources[f"{dist}:{ep.name}"] = dist
    return pm, sources


_REGISTRY: Registry | None = None
_PM: pluggy.PluginManager | None = None


def plugin_manager() -> pluggy.PluginManager:
    """The plugins' hooks (the registry is loaded first, so a broken plugin is refused before any hook runs)."""
    load_registry()
    assert _PM is not None
    return _PM


def load_registry(refresh: bool = False) -> Registry:
    """The registry of every installed component (built once per process)."""
    global _REGISTRY, _PM
    if _REGISTRY is not None and not refresh:
        return _REGISTRY
    pm, sources = _plugin_manager()
    registry = Registry()
    for plugin_name, plugin in pm.list_name_plugin():
        others = [p for _, p in pm.list_name_plugin() if p is not plugin]
        caller = pm.subset_hook_caller(contract.fw_register.__name__, remove_plugins=others)
        try:
            caller(registry=_ScopedRegistry(registry, sources.get(plugin_name, plugin_name)))
        except RegistryError:
            raise
        except Exception as exc:
            raise RegistryError(
                f"plugin '{plugin_name}' failed while registering: {type(exc).__name__}: {exc}"
            ) from exc
    _REGISTRY, _PM = registry, pm
    return registry
