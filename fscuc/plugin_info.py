"""What the host records about a loaded plugin and a registered component.

Beneath both :mod:`fscuc.plugins` (which fills them) and :mod:`fscuc.blame` (which names the
plugin and finds its files from them), so neither imports the other.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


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
