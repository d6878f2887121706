"""Plugin-manager factory and the component registry.

Built-in plugins (``plugins/`` in the source tree) and third-party ones load the same way:
through the ``fscuc`` entry-point group.  A plugin that fails to import, whose hooks raise, or
that registers something that is not a component is recorded as *failed* with its error (the
plugin file and line where there is one, see :mod:`fscuc.blame`) and left out; a plugin that
registers nothing is listed with the reason.  The CLI keeps working and ``fscuc plugins``
shows why.

Every hook is called through the plugin manager, one plugin at a time, so a broken plugin is
blamed alone and ``FSCUC_TRACE_PLUGINS=1`` traces every call (one line each on stderr).
"""
from __future__ import annotations

import os
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import click
import pluggy

from fscuc import blame, hookspecs
from fscuc.errors import FscucError, closest, nearest
from fscuc.plugin_info import Entry, PluginInfo
from fscuc.protocols import KINDS, conformance

ENTRY_POINT_GROUP = "fscuc"
HOST_DIST = "fscuc"
#: Comma-separated plugin (entry-point) names not to load, like pytest's ``-p no:name``.
DISABLE_ENV = "FSCUC_DISABLE_PLUGINS"
#: Set (to anything but ``0``) to print every hook call: hook, plugins, duration, outcome.
TRACE_ENV = "FSCUC_TRACE_PLUGINS"

HOOK_OF_KIND = {
    "simulator": "fscuc_register_simulators",
    "loss": "fscuc_register_losses",
    "predictor": "fscuc_register_predictors",
    "backend": "fscuc_register_backends",
    "executor": "fscuc_register_executors",
}
#: The hook through which (executor) plugins add options to ``fscuc run``.
RUN_OPTIONS_HOOK = "fscuc_add_run_options"
#: ``click.Option`` attributes a plugin's run option may not have: its value reaches the
#: executor only when given, so it has no default, and it never stops a run that does not use
#: the plugin.
REFUSED_OPTION_ATTRS = ("default", "required", "prompt")


@dataclass(frozen=True)
class RunOption:
    """An option a plugin adds to ``fscuc run`` (:func:`fscuc.hookspecs.fscuc_add_run_options`):
    the arguments of its ``click.Option``, and the key its value gets in the executor's
    parameters (``name``, click's parameter name)."""

    plugin: PluginInfo
    decls: tuple[str, ...]
    attrs: dict[str, Any]
    name: str
    flags: tuple[str, ...]

    def click_option(self) -> click.Option:
        return click.Option(self.decls, **self.attrs)


@dataclass
class Registry:
    """All loaded components by kind and name, the options plugins add to ``fscuc run``, and
    every plugin with its load status."""

    plugins: list[PluginInfo] = field(default_factory=list)
    entries: dict[str, dict[str, Entry]] = field(default_factory=lambda: {k: {} for k in KINDS})
    run_options: list[RunOption] = field(default_factory=list)

    def get(self, kind: str, name: str) -> Any:
        return self.entry(kind, name).component

    def entry(self, kind: str, name: str) -> Entry:
        table = self.entries[kind]
        if name not in table:
            raise FscucError(f"unknown {kind} {name!r}; {closest(name, table)}{self.hint()}")
        return table[name]

    def versions(self) -> dict[str, str]:
        """``{"fscuc": version, "KIND:NAME": version}`` of every loaded component: what a
        stored result records."""
        import fscuc

        out = {"fscuc": fscuc.__version__}
        for kind, table in self.entries.items():
            for name, e in table.items():
                out[f"{kind}:{name}"] = e.version
        return out

    def hint(self) -> str:
        """Plugins that failed or register nothing may be why a name is unknown."""
        failed = [p.name for p in self.plugins if not p.ok]
        empty = [f"plugin {p.name!r} {p.note}" for p in self.plugins if p.ok and p.note]
        parts = ([f"failed plugins: {', '.join(failed)}"] if failed else []) + empty
        return f" ({'; '.join(parts)}; see `fscuc plugins`)" if parts else ""

    def fail(self, plugin: PluginInfo, error: str) -> None:
        """Record ``plugin`` as failed after the registry was built (the CLI does, for a run
        option that clashes with one of ``fscuc run``'s own): it contributes nothing."""
        plugin.error = error
        self._drop_failed()

    def _drop_failed(self) -> None:
        for kind in self.entries:
            self.entries[kind] = {n: e for n, e in self.entries[kind].items() if e.plugin.ok}
        self.run_options = [o for o in self.run_options if o.plugin.ok]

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
    if os.environ.get(TRACE_ENV, "0") not in ("", "0"):
        _trace(pm)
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


def _trace(pm: pluggy.PluginManager) -> None:
    """One line on stderr per hook call: ``fscuc: trace: HOOK [PLUGIN, ...] 0.12 ms ok``
    (or ``raised Type: message``)."""
    started: list[float] = []  # a stack: a hook may build a registry of its own

    def before(hook_name, hook_impls, kwargs) -> None:
        started.append(time.perf_counter())

    def after(outcome, hook_name, hook_impls, kwargs) -> None:
        ms = (time.perf_counter() - started.pop()) * 1e3
        names = ", ".join(dict.fromkeys(impl.plugin_name for impl in hook_impls))
        exc = outcome.exception
        result = "ok" if exc is None else f"raised {blame.exc_text(exc)}"
        print(f"fscuc: trace: {hook_name} [{names}] {ms:.2f} ms {result}", file=sys.stderr,
              flush=True)

    pm.add_hookcall_monitoring(before, after)


class PluginLoadError(Exception):
    """A hook failed; recorded on the plugin, never raised to the user."""


def _implementers(pm: pluggy.PluginManager, hook_name: str, infos: list[PluginInfo]
                  ) -> list[PluginInfo]:
    """The loaded plugins that implement ``hook_name``, in pluggy's order."""
    by_name = {i.name: i for i in infos}
    names = dict.fromkeys(impl.plugin_name for impl in getattr(pm.hook, hook_name).get_hookimpls())
    return [by_name[n] for n in names if n in by_name]


def _call(pm: pluggy.PluginManager, hook_name: str, info: PluginInfo, register: Callable
          ) -> None:
    """Call ``info``'s implementation of a hook through the plugin manager (so tracing sees
    it), leaving every other plugin out: what raises is blamed on this plugin alone."""
    plugin = pm.get_plugin(info.name)
    others = [p for p in pm.get_plugins() if p is not plugin]
    try:
        pm.subset_hook_caller(hook_name, remove_plugins=others)(register=register)
    except Exception as exc:
        raise PluginLoadError(blame.located(f"{hook_name} raised", blame.locate(exc, info), exc,
                                            during=hook_name)) from exc


def _components(pm: pluggy.PluginManager, kind: str, info: PluginInfo) -> list[Any]:
    """The components one plugin registers; raises with a message naming what is wrong."""
    found: list[Any] = []
    _call(pm, HOOK_OF_KIND[kind], info, found.append)
    for comp in found:
        problem = conformance(comp, kind)
        if problem:
            raise PluginLoadError(problem)
    return found


def run_option(plugin: PluginInfo, decls: tuple[str, ...], attrs: dict[str, Any]) -> RunOption:
    """A plugin's ``register(*decls, **attrs)`` in :func:`~fscuc.hookspecs.fscuc_add_run_options`
    checked (click's own error for what ``click.Option`` refuses); raises in the plugin's call,
    so the error shows the plugin's file and line."""
    refused = [a for a in REFUSED_OPTION_ATTRS if attrs.get(a) not in (None, False)]
    if refused:
        raise ValueError(f"run option {list(decls)}: {refused[0]!r} is not allowed (an option "
                         f"reaches the executor only when given, and never stops a run)")
    opt = click.Option(decls, **attrs)
    return RunOption(plugin, tuple(decls), dict(attrs), opt.name, (*opt.opts, *opt.secondary_opts))


def _run_options(pm: pluggy.PluginManager, info: PluginInfo, taken: list[RunOption]
                 ) -> list[RunOption]:
    """The options one plugin adds to ``fscuc run``; a flag or key another plugin already
    added fails this one."""
    found: list[RunOption] = []
    _call(pm, RUN_OPTIONS_HOOK, info,
          lambda *decls, **attrs: found.append(run_option(info, decls, attrs)))
    for i, opt in enumerate(found):
        for other in [*taken, *found[:i]]:
            same = sorted({opt.name, *opt.flags} & {other.name, *other.flags})
            if same:
                by = f"plugin {other.plugin.name!r}" if other.plugin is not info else "itself"
                raise PluginLoadError(f"{RUN_OPTIONS_HOOK}: option {same[0]!r} is already "
                                      f"added by {by}")
    return found


def _hook_failed(info: PluginInfo, exc: PluginLoadError) -> None:
    info.error = str(exc)
    info.traceback = blame.traceback_text(exc.__cause__ or exc)


def build_registry(pm: pluggy.PluginManager, infos: list[PluginInfo]) -> Registry:
    """Call every plugin's hooks, one plugin at a time, collecting components and the
    options they add to ``fscuc run``."""
    reg = Registry(plugins=infos)
    for kind, hook_name in HOOK_OF_KIND.items():
        for info in _implementers(pm, hook_name, infos):
            if not info.ok:
                continue
            try:
                found = _components(pm, kind, info)
            except PluginLoadError as exc:
                _hook_failed(info, exc)
                continue
            for comp in found:
                other = reg.entries[kind].get(comp.name)
                if other is not None:
                    raise FscucError(
                        f"duplicate {kind} name {comp.name!r}: registered by plugin "
                        f"{other.plugin.name!r} ({other.plugin.dist}) and by plugin "
                        f"{info.name!r} ({info.dist}); disable one with {DISABLE_ENV}")
                reg.entries[kind][comp.name] = Entry(kind, comp, info)
    for info in _implementers(pm, RUN_OPTIONS_HOOK, infos):
        if not info.ok:
            continue
        try:
            reg.run_options += _run_options(pm, info, reg.run_options)
        except PluginLoadError as exc:
            _hook_failed(info, exc)
    # A plugin that failed in one hook contributes nothing at all.
    reg._drop_failed()
    contributing = {id(e.plugin) for t in reg.entries.values() for e in t.values()}
    contributing |= {id(o.plugin) for o in reg.run_options}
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
