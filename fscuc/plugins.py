"""Plugin-manager factory and the component registry.

Built-in plugins (``plugins/`` in the source tree) and third-party ones load the same way:
through the ``fscuc`` entry-point group.  A plugin that fails to import, whose hooks raise, or
that registers something that is not a component is recorded as *failed* with its error (the
plugin file and line where there is one, see :mod:`fscuc.blame`) and left out; a plugin that
registers nothing is listed with the reason.  The CLI keeps working and ``fscuc plugins``
shows why.
"""
from __future__ import annotations

import os
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import pluggy

from fscuc import blame, hookspecs
from fscuc.errors import FscucError, closest, nearest
from fscuc.protocols import KINDS, conformance

ENTRY_POINT_GROUP = "fscuc"
HOST_DIST = "fscuc"
#: Comma-separated plugin (entry-point) names not to load, like pytest's ``-p no:name``.
DISABLE_ENV = "FSCUC_DISABLE_PLUGINS"

HOOK_OF_KIND = {
    "simulator": "fscuc_register_simulators",
    "loss": "fscuc_register_losses",
    "predictor": "fscuc_register_predictors",
    "backend": "fscuc_register_backends",
    "executor": "fscuc_register_executors",
}


@dataclass
class PluginInfo:
    name: str  # entry-point name (or the name given to an in-process plugin)
    dist: str  # distribution that provides it
    version: str  # distribution version
    origin: str  # "built-in", "third-party" or "in-process"
    error: str | None = None
    module: str | None = None  # the plugin's module, for locating its errors (fscuc.blame)
    #: why a plugin that loaded contributes no component ("registers nothing: ...")
    note: str | None = None
    traceback: str | None = None  # of ``error``, printed with --debug

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class Entry:
    kind: str
    component: Any
    plugin: PluginInfo

    @property
    def name(self) -> str:
        return self.component.name

    @property
    def version(self) -> str:
        return str(self.component.version)


@dataclass
class Registry:
    """All loaded components by kind and name, and every plugin with its load status."""

    plugins: list[PluginInfo] = field(default_factory=list)
    entries: dict[str, dict[str, Entry]] = field(default_factory=lambda: {k: {} for k in KINDS})

    def get(self, kind: str, name: str) -> Any:
        return self.entry(kind, name).component

    def entry(self, kind: str, name: str) -> Entry:
        table = self.entries[kind]
        if name not in table:
            raise FscucError(f"unknown {kind} {name!r}; {closest(name, table)}{self._hint()}")
        return table[name]

    def _hint(self) -> str:
        """Plugins that failed or register nothing may be why a name is unknown."""
        failed = [p.name for p in self.plugins if not p.ok]
        empty = [f"plugin {p.name!r} {p.note}" for p in self.plugins if p.ok and p.note]
        parts = ([f"failed plugins: {', '.join(failed)}"] if failed else []) + empty
        return f" ({'; '.join(parts)}; see `fscuc plugins`)" if parts else ""

    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def rows(self) -> list[dict[str, Any]]:
        """One row per component and per plugin that failed or registers nothing, for
        ``fscuc plugins``."""
        out = []
        for kind, table in self.entries.items():
            for name, e in sorted(table.items()):
                out.append({"kind": kind, "name": name, "version": e.version,
                            "plugin": e.plugin.name, "origin": e.plugin.origin,
                            "dist": f"{e.plugin.dist} {e.plugin.version}", "status": "ok"})
        for p in self.plugins:
            if not p.ok or p.note:
                out.append({"kind": "-", "name": "-", "version": p.version, "plugin": p.name,
                            "origin": p.origin, "dist": f"{p.dist} {p.version}",
                            "status": p.note if p.ok else f"failed: {p.error}"})
        return out


def _origin(dist: str) -> str:
    return "built-in" if dist == HOST_DIST else "third-party"


def _hook_names() -> list[str]:
    return [n for n in dir(hookspecs) if n.startswith("fscuc_")]


def _unknown_hooks(pm: pluggy.PluginManager, plugin: Any, info: PluginInfo) -> list[str]:
    """Every hookimpl whose hook does not exist, with where it is and the closest hook name
    (pluggy's ``check_pending`` stops at the first and suggests nothing)."""
    hooks, out = _hook_names(), []
    for attr in dir(plugin):
        opts = pm.parse_hookimpl_opts(plugin, attr)
        if opts is None or opts.get("optionalhook"):
            continue
        hook = opts.get("specname") or attr
        if hook in hooks:
            continue
        where = blame.defined_at(getattr(plugin, attr), info)
        at = f" ({where.path}:{where.line})" if where else ""
        best = nearest(hook, hooks)
        hint = f"did you mean {best!r}?" if best else f"hooks are {', '.join(hooks)}"
        out.append(f"unknown hook {hook!r} in plugin {info.name!r}{at}; {hint}")
    return out


def _registers_nothing(pm: pluggy.PluginManager, plugin: Any) -> str | None:
    """Why a registered plugin has no hookimpl at all, or None if it has one."""
    if pm.get_hookcallers(plugin):
        return None
    bare = [a for a in dir(plugin) if a.startswith("fscuc_") and callable(getattr(plugin, a))]
    if bare:
        return "registers nothing: " + "; ".join(
            f"function {a!r} lacks @fscuc.hookimpl" for a in bare)
    return "registers nothing: no fscuc_* hook implementations"


def _fail(info: PluginInfo, what: str, exc: BaseException) -> None:
    info.error = blame.located(what, blame.locate(exc, info), exc)
    info.traceback = blame.traceback_text(exc)


def _add(pm: pluggy.PluginManager, info: PluginInfo, load: Callable[[], Any]) -> None:
    """Load and register one plugin; a failure is recorded on ``info``, never raised."""
    try:
        plugin = load()
    except Exception as exc:  # a broken plugin must never lock users out
        _fail(info, f"cannot import {info.module}", exc)
        return
    unknown = _unknown_hooks(pm, plugin, info)
    if unknown:
        info.error = "; ".join(unknown)
        return
    try:
        pm.register(plugin, name=info.name)
    except Exception as exc:  # e.g. a hookimpl argument the hookspec does not have
        _fail(info, "cannot register", exc)
        return
    info.note = _registers_nothing(pm, plugin)


def _module_of(plugin: Any) -> str:
    return plugin.__name__ if isinstance(plugin, types.ModuleType) else type(plugin).__module__


def make_plugin_manager(
    *, entry_points: bool = True, extra: dict[str, Any] | None = None
) -> tuple[pluggy.PluginManager, list[PluginInfo]]:
    """A fresh plugin manager with every loadable plugin registered.

    :param entry_points: load the ``fscuc`` entry-point group (built-ins and third parties).
    :param extra: in-process plugins ``{name: module_or_object}`` (tests, notebooks).
    """
    pm = pluggy.PluginManager("fscuc")
    pm.add_hookspecs(hookspecs)
    infos: list[PluginInfo] = []
    disabled = {s.strip() for s in os.environ.get(DISABLE_ENV, "").split(",") if s.strip()}
    if entry_points:
        for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            if ep.name in disabled:
                continue
            dist = ep.dist.name if ep.dist is not None else "?"
            version = ep.dist.version if ep.dist is not None else "?"
            infos.append(PluginInfo(ep.name, dist, version, _origin(dist), module=ep.module))
            _add(pm, infos[-1], ep.load)
    for name, plugin in (extra or {}).items():
        infos.append(PluginInfo(name, "-", "-", "in-process", module=_module_of(plugin)))
        _add(pm, infos[-1], lambda plugin=plugin: plugin)
    try:  # _unknown_hooks has kept every unknown hook out; this is pluggy's own safety net
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        bad = getattr(exc, "plugin", None)
        for info in infos:
            if pm.get_plugin(info.name) is bad:
                info.error = f"unknown hook: {blame.exc_text(exc)}"
                pm.unregister(name=info.name)
    return pm, infos


class PluginLoadError(Exception):
    """A registration hook failed; recorded on the plugin, never raised to the user."""


def _call_hook(impl: Any, kind: str, info: PluginInfo) -> list[Any]:
    """The components one hookimpl registers; raises with a message naming what is wrong."""
    found: list[Any] = []
    try:
        impl.function(register=found.append)
    except Exception as exc:
        hook = impl.function.__name__
        raise PluginLoadError(blame.located(f"{hook} raised", blame.locate(exc, info), exc,
                                            during=hook)) from exc
    for comp in found:
        problem = conformance(comp, kind)
        if problem:
            raise PluginLoadError(problem)
    return found


def build_registry(pm: pluggy.PluginManager, infos: list[PluginInfo]) -> Registry:
    """Call every plugin's registration hooks, one plugin at a time, collecting components."""
    reg = Registry(plugins=infos)
    by_name = {i.name: i for i in infos}
    for kind, hook_name in HOOK_OF_KIND.items():
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            info = by_name.get(impl.plugin_name)
            if info is None or not info.ok:
                continue
            try:
                found = _call_hook(impl, kind, info)
            except PluginLoadError as exc:
                info.error = str(exc)
                info.traceback = blame.traceback_text(exc.__cause__ or exc)
                continue
            for comp in found:
                other = reg.entries[kind].get(comp.name)
                if other is not None:
                    raise FscucError(
                        f"duplicate {kind} name {comp.name!r}: registered by plugin "
                        f"{other.plugin.name!r} ({other.plugin.dist}) and by plugin "
                        f"{info.name!r} ({info.dist}); disable one with {DISABLE_ENV}")
                reg.entries[kind][comp.name] = Entry(kind, comp, info)
    # A plugin that failed in one hook contributes nothing at all.
    for kind in reg.entries:
        reg.entries[kind] = {n: e for n, e in reg.entries[kind].items() if e.plugin.ok}
    contributing = {id(e.plugin) for t in reg.entries.values() for e in t.values()}
    for info in infos:
        if info.ok and info.note is None and id(info) not in contributing:
            info.note = "registers nothing: its hooks called register() for no component"
    return reg


def _print_tracebacks(reg: Registry) -> None:
    """With --debug or FSCUC_DEBUG, the traceback of every plugin that failed to load."""
    for p in reg.plugins:
        if p.traceback and not p.ok:
            print(f"fscuc: plugin {p.name!r} failed: {p.error}\n{p.traceback}", file=sys.stderr)


def load_registry(*, entry_points: bool = True, extra: dict[str, Any] | None = None) -> Registry:
    pm, infos = make_plugin_manager(entry_points=entry_points, extra=extra)
    reg = build_registry(pm, infos)
    if blame.debug_enabled():
        _print_tracebacks(reg)
    return reg
