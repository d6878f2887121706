"""Declared settings: every key of a study section (or of any settings table) once, with its
type, default, range and description, read by one generic function (after tox's
``config/sets.py``: a key is declared where its meaning lives, and the loader, the error
messages and the generated reference all read the same declaration).

A :class:`Key`'s ``kind`` is ``"bool"``, ``"int"``, ``"num"``, ``"str"``, a tuple of allowed
strings, or ``"any"`` (the value is passed through; ``check`` validates it).
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from fscuc.errors import ParamError, check_keys, choice, number

#: ``default`` of a key that must be given.
REQUIRED = object()


@dataclass(frozen=True)
class Key:
    name: str
    kind: str | tuple[str, ...]
    default: Any
    description: str
    #: (lo, hi) for "int"/"num"; either may be None (unbounded)
    range: tuple[float | None, float | None] | None = None
    lo_open: bool = False
    hi_open: bool = False
    #: extra validation of the value read: ``check(value) -> value`` raising ParamError(key, …)
    check: Callable[[Any], Any] | None = None
    #: None is a valid value (the key may be given as absent by default)
    optional: bool = False

    def read(self, table: Mapping[str, Any]) -> Any:
        """The value of this key in ``table`` (its default when absent), checked; raises
        :class:`ParamError` naming the key and the allowed values."""
        if self.name not in table and self.default is REQUIRED:
            raise ParamError(self.name, f"required; {self.allowed()}")
        value = table.get(self.name, self.default)
        if value is None and self.optional:
            return None
        kind = self.kind
        if isinstance(kind, tuple):
            value = choice(dict(table), self.name, kind, self.default)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise ParamError(self.name, f"expected true or false, got {value!r}")
        elif kind in ("int", "num"):
            lo, hi = self.range or (None, None)
            value = number({self.name: value}, self.name, None, lo=lo, hi=hi,
                           lo_open=self.lo_open, hi_open=self.hi_open, integer=kind == "int")
        elif kind == "str":
            if not isinstance(value, str):
                raise ParamError(self.name, f"expected a string, got {value!r}")
        elif kind != "any":
            raise TypeError(f"key {self.name!r}: unknown kind {kind!r}")
        return self.check(value) if self.check is not None else value

    def allowed(self) -> str:
        """The allowed values in words, for messages and the reference."""
        kind = self.kind
        if isinstance(kind, tuple):
            return "one of " + ", ".join(repr(k) for k in kind)
        if kind == "bool":
            return "true or false"
        if kind in ("int", "num") and self.range is not None:
            lo, hi = self.range
            lo_s = "(-inf" if lo is None else ("(" if self.lo_open else "[") + f"{lo:g}"
            hi_s = "inf)" if hi is None else f"{hi:g}" + (")" if self.hi_open else "]")
            return f"{'an integer' if kind == 'int' else 'a number'} in {lo_s}, {hi_s}"
        return {"int": "an integer", "num": "a number", "str": "a string"}.get(kind, "see text")


@dataclass(frozen=True)
class Section:
    """A table of declared keys (``[uc]``, ``[dataset]``, …)."""

    name: str
    description: str
    keys: tuple[Key, ...]
    #: keys accepted beside the declared ones (read by their own parser)
    extra: tuple[str, ...] = field(default=())

    def __post_init__(self):
        names = [k.name for k in self.keys]
        if len(set(names)) != len(names):
            raise TypeError(f"section {self.name!r}: a key is declared twice")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    def key(self, name: str) -> Key:
        for k in self.keys:
            if k.name == name:
                return k
        raise KeyError(name)

    def defaults(self) -> dict[str, Any]:
        return {k.name: k.default for k in self.keys if k.default is not REQUIRED}

    def read(self, table: Mapping[str, Any] | None, only: Iterable[str] | None = None
             ) -> dict[str, Any]:
        """Every declared key (or those in ``only``) of ``table``, defaults filled in.
        Unknown key -> ParamError with the closest name; a bad value -> ParamError with what
        is allowed."""
        table = dict(table or {})
        check_keys(table, self.names + self.extra)
        wanted = set(self.names if only is None else only)
        return {k.name: k.read(table) for k in self.keys if k.name in wanted}

    def markdown(self) -> str:
        """The section's reference as a Markdown table (the README's study reference)."""
        lines = [f"### `[{self.name}]`", "", self.description, "",
                 "| key | default | allowed | meaning |", "|---|---|---|---|"]
        for k in self.keys:
            default = "required" if k.default is REQUIRED else _toml(k.default)
            lines.append(f"| `{k.name}` | {default} | {k.allowed()} | {k.description} |")
        return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, float):
        return f"`{value:g}`"
    return f"`{value!r}`"
