"""Registries of components: controllers, plants, scenarios, integrators, sensors, actuators.

A component is a value (a NamedTuple of pure functions and its default parameters)
made by a *factory* whose keyword arguments are the static choices, the way optax
builds a ``GradientTransformation`` and gymnax / brax ``make`` an environment::

    from funnel_jax import registry
    registry.controllers.register("my-law", my_law)      # my_law(**opts) -> Controller
    ctrl = registry.controllers.get("my-law", gain_schedule="fast")

A name is found, in this order, among

1. the registered names (the built-in components register themselves: every module of
   ``funnel_jax.model.controllers`` / ``.plants`` / ``.scenarios`` and ``funnel_jax.sim.solvers``
   is imported on the first lookup);
2. a module-qualified name ``package.module:factory`` (imported on use; no registration
   needed), e.g. ``--controller mypkg.ctrl:my_law``;
3. the Python entry points of the group ``funnel_jax.controllers`` (``.plants``,
   ``.scenarios``, ``.integrators``) of the installed distributions, the way pytest finds
   plug-ins: ``[project.entry-points."funnel_jax.controllers"] my-law = "mypkg.ctrl:my_law"``.

An unknown name raises :class:`UnknownComponent` (a ``ValueError``) naming the closest
registered one; the CLI reports it with exit status 2.

A registry may *adapt* what a factory returns, once, when the name is resolved: the integrators'
turns a plug-in's one-function ``Integrator(increment, order)`` into the full solver value
(funnel_jax.sim.solvers.base.as_solver), so that every caller reads the same value.
"""
from __future__ import annotations

import difflib
import functools
import importlib
import inspect
import pkgutil
from collections.abc import Callable
from importlib import metadata
from typing import Any


class UnknownComponent(ValueError):
    """A component name that is neither registered, importable, nor an entry point."""


class Registry:
    """Names → factories for one kind of component.

    Args:
      kind: "controller", "plant", "scenario" or "integrator" (for messages).
      builtins: modules (or packages, whose every submodule is imported) holding the
        built-in components, imported on the first lookup.
      adapt: ``"package.module:function"`` applied to what a factory returns (imported on first use),
        or None: the value as the factory made it.
    """

    def __init__(self, kind: str, builtins: tuple[str, ...], adapt: str | None = None):
        self.kind = kind
        self.group = f"funnel_jax.{kind}s"
        self._builtins = builtins
        self._adapt = adapt
        self._factories: dict[str, Callable[..., Any]] = {}
        self._loaded = False

    def register(self, name: str, factory: Callable[..., Any]) -> Callable[..., Any]:
        """Register ``factory`` (called with the static options, returns the component) as ``name``."""
        if ":" in name:
            raise ValueError(f"{self.kind} name {name!r} may not contain ':' (that marks module:factory)")
        if name in self._factories and self._factories[name] is not factory:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._factories[name] = factory
        return factory

    def names(self) -> tuple[str, ...]:
        """Registered names and entry points, sorted (module-qualified names are open-ended)."""
        self._load_builtins()
        return tuple(sorted(set(self._factories) | set(self._entry_points())))

    def factory(self, name: str) -> Callable[..., Any]:
        """The factory of ``name`` (see the module docstring for the lookup order)."""
        self._load_builtins()
        if name in self._factories:
            return self._factories[name]
        if ":" in name:
            return _import_qualified(name, self.kind)
        eps = self._entry_points()
        if name in eps:
            return eps[name].load()
        close = difflib.get_close_matches(name, self.names(), n=1, cutoff=0.4)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise UnknownComponent(
            f"unknown {self.kind} {name!r}{hint} (registered: {', '.join(self.names())}; "
            f"or a module-qualified name package.module:factory)")

    def check(self, name: str) -> None:
        """Raise :class:`UnknownComponent` unless ``name`` resolves."""
        self.factory(name)

    def get(self, name: str, **opts) -> Any:
        """The component ``name`` made with options ``opts``, adapted (cached: same name and options, same value)."""
        return _make(self, name, tuple(sorted(opts.items())))

    def adapted(self, name: str, value: Any) -> Any:
        """What the factory of ``name`` returned, through this registry's ``adapt`` (ValueError naming ``name``)."""
        if self._adapt is None:
            return value
        modname, _, attr = self._adapt.partition(":")
        try:
            return getattr(importlib.import_module(modname), attr)(value)
        except ValueError as e:
            raise ValueError(f"{self.kind} {name!r}: {e}") from None

    def accepts(self, name: str, option: str) -> bool:
        """Whether the factory of ``name`` takes the keyword option ``option``."""
        try:
            sig = inspect.signature(self.factory(name))
        except (TypeError, ValueError):
            return False
        return option in sig.parameters or any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())

    def _load_builtins(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for modname in self._builtins:
            mod = importlib.import_module(modname)
            if hasattr(mod, "__path__"):  # a package: every submodule registers itself
                for info in pkgutil.iter_modules(mod.__path__):
                    importlib.import_module(f"{modname}.{info.name}")

    def _entry_points(self) -> dict[str, metadata.EntryPoint]:
        return {ep.name: ep for ep in metadata.entry_points(group=self.group)}


@functools.lru_cache(maxsize=None)
def _make(reg: Registry, name: str, opts: tuple) -> Any:
    return reg.adapted(name, reg.factory(name)(**dict(opts)))


def _import_qualified(name: str, kind: str) -> Callable[..., Any]:
    modname, _, attr = name.partition(":")
    try:
        mod = importlib.import_module(modname)
    except ImportError as e:
        raise UnknownComponent(f"{kind} {name!r}: cannot import module {modname!r} ({e})") from None
    try:
        obj = mod
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise UnknownComponent(f"{kind} {name!r}: module {modname!r} has no attribute {attr!r}") from None
    if not callable(obj):
        raise UnknownComponent(f"{kind} {name!r}: {attr!r} is not a factory (a callable returning the {kind})")
    return obj


controllers = Registry("controller", ("funnel_jax.model.controllers",))
plants = Registry("plant", ("funnel_jax.model.plants",))
scenarios = Registry("scenario", ("funnel_jax.model.scenarios",))
integrators = Registry("integrator", ("funnel_jax.sim.solvers",), adapt="funnel_jax.sim.solvers.base:as_solver")
sensors = Registry("sensor", ("funnel_jax.model.sensors",))
actuators = Registry("actuator", ("funnel_jax.model.actuators",))
