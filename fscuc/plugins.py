"""Plugin-manager factory and the component registry.

Built-in plugins (``plugins/`` in the source tree) and third-party ones load the same way:
through the ``fscuc`` entry-point group.  A plugin that fails to import, whose hooks raise, or
that registers something that is not a component is recorded as *failed* with its error and
left out; the CLI keeps working and ``fscuc plugins`` shows why.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import pluggy

from fscuc import hookspecs
from fscuc.errors import FscucError, closest
from fscuc.protocols import KINDS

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
            failed = [p.name for p in self.plugins if not p.ok]
            hint = f" (failed plugins: {', '.join(failed)}; see `fscuc plugins`)" if failed else ""
            raise FscucError(f"unknown {kind} {name!r}; {closest(name, table)}{hint}")
        return table[name]

    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def rows(self) -> list[dict[str, Any]]:
        """One row per component and per failed plugin, for ``fscuc plugins``."""
        out = []
        for kind, table in self.entries.items():
            for name, e in sorted(table.items()):
                out.append({"kind": kind, "name": name, "version": e.version,
                            "plugin": e.plugin.name, "origin": e.plugin.origin,
                            "dist": f"{e.plugin.dist} {e.plugin.version}", "status": "ok"})
        for p in self.plugins:
            if not p.ok:
                out.append({"kind": "-", "name": "-", "version": p.version, "plugin": p.name,
                            "origin": p.origin, "dist": f"{p.dist} {p.version}",
                            "status": f"failed: {p.error}"})
        return out


def _origin(dist: str) -> str:
    return "built-in" if dist == HOST_DIST else "third-party"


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
            info = PluginInfo(ep.name, dist, version, _origin(dist))
            infos.append(info)
            try:
                plugin = ep.load()
                pm.register(plugin, name=ep.name)
            except Exception as exc:  # a broken plugin must never lock users out
                info.error = f"{type(exc).__name__}: {exc}"
    for name, plugin in (extra or {}).items():
        info = PluginInfo(name, "-", "-", "in-process")
        infos.append(info)
        try:
            pm.register(plugin, name=name)
        except Exception as exc:
            info.error = f"{type(exc).__name__}: {exc}"
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        bad = getattr(exc, "plugin", None)
        for info in infos:
            if pm.get_plugin(info.name) is bad:
                info.error = f"unknown hook: {exc}"
                pm.unregister(name=info.name)
    return pm, infos


def build_registry(pm: pluggy.PluginManager, infos: list[PluginInfo]) -> Registry:
    """Call every plugin's registration hooks, one plugin at a time, collecting components."""
    reg = Registry(plugins=infos)
    by_name = {i.name: i for i in infos}
    for kind, hook_name in HOOK_OF_KIND.items():
        protocol = KINDS[kind]
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            info = by_name.get(impl.plugin_name)
            if info is None or not info.ok:
                continue
            found: list[Any] = []
            try:
                impl.function(register=found.append)
                for comp in found:
                    if not isinstance(comp, protocol):
                        raise TypeError(f"{comp!r} is not a {kind} (see fscuc.protocols."
                                        f"{protocol.__name__})")
            except Exception as exc:
                info.error = f"{hook_name}: {type(exc).__name__}: {exc}"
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
    return reg


def load_registry(*, entry_points: bool = True, extra: dict[str, Any] | None = None) -> Registry:
    pm, infos = make_plugin_manager(entry_points=entry_points, extra=extra)
    return build_registry(pm, infos)
