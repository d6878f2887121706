"""Blame the plugin, not fscuc: which plugin an exception came from, and where.

The location is the innermost traceback frame inside the plugin's own files (the top-level
package or module its code lives in), shown relative to the directory holding them, e.g.
``fscuc_sfr/plugin.py:42``.  The files are found without importing the plugin, so this works
for a plugin whose import failed.  :func:`describe` is the one-line message::

    plugin 'sfr' (fscuc_sfr/plugin.py:42 in check_params): KeyError: 'oops'
    plugin 'sfr' raised inside simulate (fscuc_sfr/model.py:7 in _step): ValueError: ...
"""
from __future__ import annotations

import importlib.util
import os
import sys
import traceback
import types
from dataclasses import dataclass
from typing import Any

from fscuc.errors import FscucError, PluginError
from fscuc.plugin_info import Entry, PluginInfo

DEBUG_ENV = "FSCUC_DEBUG"
_debug = False  # set by the CLI for ``--debug``


def set_debug(on: bool) -> None:
    global _debug
    _debug = on


def debug_enabled() -> bool:
    """``--debug`` was given or ``FSCUC_DEBUG`` is set (to anything but ``0``)."""
    return _debug or os.environ.get(DEBUG_ENV, "0") not in ("", "0")


@dataclass(frozen=True)
class Where:
    path: str  # relative to the directory holding the plugin's top-level package or module
    line: int
    function: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line} in {self.function}"


def exc_text(exc: BaseException) -> str:
    """``Type: message`` on one line (pluggy's and others' messages span lines)."""
    message = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


def traceback_text(exc: BaseException) -> str:
    return "".join(traceback.format_exception(exc))


# -- which files are the plugin's own --------------------------------------------------------

def _module_names(plugin: Any) -> list[str]:
    """Modules whose top-level package holds the plugin's code."""
    if isinstance(plugin, str):
        return [plugin]
    if isinstance(plugin, types.ModuleType):
        return [plugin.__name__]
    if isinstance(plugin, PluginInfo):
        return [plugin.module] if plugin.module else []
    if isinstance(plugin, Entry):  # the plugin module and the component's class may differ
        return [*_module_names(plugin.plugin), type(plugin.component).__module__]
    return [type(plugin).__module__]


def label(plugin: Any) -> str:
    """How a message names the plugin: ``plugin 'sfr'`` (or ``component 'x'``)."""
    if isinstance(plugin, Entry):
        plugin = plugin.plugin
    if isinstance(plugin, PluginInfo):
        return f"plugin {plugin.name!r}"
    if isinstance(plugin, types.ModuleType):
        return f"plugin {plugin.__name__!r}"
    if isinstance(plugin, str):
        return f"plugin {plugin!r}"
    return f"component {getattr(plugin, 'name', type(plugin).__name__)!r}"


def _roots(module: str) -> list[str]:
    """Real paths of the top-level package directories (or module file) of ``module``."""
    top = module.split(".")[0]
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):  # e.g. ``__main__`` has no spec
        spec = None
    if spec is not None and spec.submodule_search_locations:
        return [os.path.realpath(p) for p in spec.submodule_search_locations]
    if spec is not None and spec.origin and os.path.isfile(spec.origin):
        return [os.path.realpath(spec.origin)]
    file = getattr(sys.modules.get(module), "__file__", None)
    return [os.path.realpath(file)] if file else []


def roots_of(plugin: Any) -> list[str]:
    return [r for m in dict.fromkeys(_module_names(plugin)) for r in _roots(m)]


def _relative(filename: str, roots: list[str]) -> str | None:
    """``filename`` relative to the parent of the root holding it, or None if outside."""
    path = os.path.realpath(filename)
    for root in roots:
        if path == root or path.startswith(root + os.sep):
            return os.path.relpath(path, os.path.dirname(root))
    return None


# -- locating ---------------------------------------------------------------------------------

def locate(exc: BaseException, plugin: Any) -> Where | None:
    """The innermost frame of ``exc``'s traceback inside the plugin's files."""
    roots = roots_of(plugin)
    found = None
    for frame, line in traceback.walk_tb(exc.__traceback__):
        rel = _relative(frame.f_code.co_filename, roots)
        if rel is not None:
            found = Where(rel, line, frame.f_code.co_name)
    if isinstance(exc, SyntaxError) and exc.filename and exc.lineno:  # no frame of its own
        rel = _relative(exc.filename, roots)
        if rel is not None:
            found = Where(rel, exc.lineno, "<module>")
    return found


def defined_at(fn: Any, plugin: Any) -> Where | None:
    """Where a plugin function is defined (for problems found without an exception)."""
    code = getattr(getattr(fn, "__func__", fn), "__code__", None)
    if code is None:
        return None
    rel = _relative(code.co_filename, roots_of(plugin)) or code.co_filename
    return Where(rel, code.co_firstlineno, code.co_name)


def located(head: str, where: Where | None, exc: BaseException, *, during: str | None = None
            ) -> str:
    """``head (path:line in fn): Type: message``; ``in fn`` is left out when it is ``during``."""
    if where is None:
        return f"{head}: {exc_text(exc)}"
    at = f"{where.path}:{where.line}" if where.function == during else str(where)
    return f"{head} ({at}): {exc_text(exc)}"


def describe(exc: BaseException, plugin: Any, during: str | None = None) -> str:
    """One line blaming ``plugin`` (a PluginInfo, registry Entry, module, module name or
    component) for ``exc``, with the plugin file and line it was raised from.

    :param during: the plugin method that raised (``"simulate"``, ``"fit"``, ...).
    """
    head = label(plugin) + (f" raised inside {during}" if during else "")
    return located(head, locate(exc, plugin), exc, during=during)


def call(registry: Any, kind: str, name: str, during: str, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with any exception but fscuc's own (and interrupts) raised as a
    :class:`PluginError` naming component ``name`` of ``kind`` in ``registry`` and where it
    failed, ``during`` its method of that name."""
    try:
        return fn(*args, **kwargs)
    except (KeyboardInterrupt, SystemExit, StopIteration, FscucError):
        raise
    except Exception as exc:
        raise PluginError(describe(exc, registry.entry(kind, name), during=during),
                          original=exc) from exc
