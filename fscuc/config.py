"""Declared settings: every key of a study section (or of any settings table) once, with its
type, default, range and description, read by one generic function (after tox's
``config/sets.py``: a key is declared where its meaning lives, and the loader, the error
messages and the generated reference all read the same declaration).

A :class:`Key`'s ``kind`` is ``"bool"``, ``"int"``, ``"num"``, ``"str"``, ``"interval"`` (a
``[min, max]`` pair, or one number for both), a tuple of allowed strings, ``"any"`` (the value
is passed through; ``check`` validates it), a :class:`Ref` (a component: a plugin name or a
table with a name), a :class:`Table` (a nested table) or a :class:`Many` (a non-empty list).
A default, a bound or a tuple of choices may be :class:`Derived`: known only when the table is
read, from the values of the :class:`Scope` it is read in.

Errors are :class:`~fscuc.errors.ParamError` with the key relative to the table read
(``sampler.load_mw``, ``simulators[2].name``); the study loader names the file and the line.
``python -m fscuc.config`` writes the reference of every section into the README.
"""
from __future__ import annotations

import re
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fscuc.errors import ParamError, check_keys, closest, number


@dataclass(frozen=True)
class Required:
    """``default`` of a key that must be given; ``message`` says so when it is missing."""

    message: str = ""


REQUIRED = Required()


@dataclass(frozen=True)
class Derived:
    """A default, bound or set of choices computed when the table is read: ``of(values)`` from
    the values of the :class:`Scope` (what was read before); ``text`` says what it is."""

    text: str
    of: Callable[[Mapping[str, Any]], Any]


@dataclass(frozen=True)
class Scope:
    """What a table is read in: the values a :class:`Derived` reads, and the resolver of
    component references (``resolve(kind, value)``; without one a reference is passed on)."""

    values: Mapping[str, Any] = field(default_factory=dict)
    resolve: Callable[[str, Any], Any] | None = None

    def derive(self, value: Any) -> Any:
        return value.of(self.values) if isinstance(value, Derived) else value


@dataclass(frozen=True)
class Ref:
    """Kind of a component reference: a plugin name or a table ``{name = …, parameters}``.
    With ``rest``, the component's parameters are the table's undeclared keys instead
    (``[[predictors]]``: ``predictor = "mlp"`` and ``hidden = [8]`` beside it)."""

    kind: str
    rest: bool = False


@dataclass(frozen=True)
class Table:
    """Kind of a nested table, declared by ``section`` and read by ``read`` (default:
    ``section.read``; a module's check function where the keys depend on each other)."""

    section: Section
    read: Callable[[Mapping[str, Any]], Any] | None = None


@dataclass(frozen=True)
class Many:
    """Kind of a non-empty list whose items are of kind ``item``."""

    item: Any


def within(prefix: str, exc: ParamError) -> ParamError:
    """``exc`` (same class and attributes) with its key under ``prefix``: ``sampler`` and
    ``load_mw`` give ``sampler.load_mw``, ``simulators`` and ``[2]`` give ``simulators[2]``."""
    if not prefix:
        return exc
    sep = "" if exc.key.startswith("[") else "."
    return _rekeyed(exc, f"{prefix}{sep}{exc.key}" if exc.key else prefix)


def _rekeyed(exc: ParamError, key: str) -> ParamError:
    out = type(exc).__new__(type(exc))
    out.__dict__.update(exc.__dict__)
    ParamError.__init__(out, key, exc.message)
    return out


@dataclass(frozen=True)
class Key:
    name: str
    kind: Any
    default: Any
    description: str
    #: (lo, hi) for "int", "num", "interval"; either may be None (unbounded) or Derived
    range: tuple[Any, Any] | None = None
    lo_open: bool = False
    hi_open: bool = False
    #: extra validation of the value read: ``check(value) -> value`` raising ParamError(key, …)
    check: Callable[[Any], Any] | None = None
    #: None is a valid value (the key may be given as absent by default)
    optional: bool = False
    #: the allowed values in words where the kind cannot say them ("any")
    values: str = ""

    def read(self, table: Mapping[str, Any], scope: Scope | None = None) -> Any:
        """The value of this key in ``table`` (its default when absent), checked; raises
        :class:`ParamError` naming the key and the allowed values."""
        scope = scope or Scope()
        if self.name not in table and isinstance(self.default, Required):
            raise ParamError(self.name, self.default.message or f"required; {self.allowed()}")
        value = table[self.name] if self.name in table else scope.derive(self.default)
        if value is None and self.optional:
            return None
        value = self._coerce(scope.derive(self.kind), value, scope)
        return self.check(value) if self.check is not None else value

    def _coerce(self, kind: Any, value: Any, scope: Scope) -> Any:
        name = self.name
        if isinstance(kind, tuple):
            if value not in kind:
                raise ParamError(name, f"{value!r} is not allowed; {closest(str(value), kind)}")
        elif isinstance(kind, (Ref, Table, Many)):
            return self._compound(kind, value, scope)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise ParamError(name, f"expected true or false, got {value!r}")
        elif kind in ("int", "num"):
            return self._number(value, scope, kind == "int")
        elif kind == "interval":
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = [value, value]
            if not isinstance(value, list) or len(value) != 2:
                raise ParamError(name, f"expected [min, max], got {value!r}")
            lo, hi = (self._number(v, scope, False) for v in value)
            if lo > hi:
                raise ParamError(name, f"min {lo} > max {hi}")
            return [lo, hi]
        elif kind == "str":
            if not isinstance(value, str):
                raise ParamError(name, f"expected a string, got {value!r}")
        elif kind != "any":
            raise TypeError(f"key {name!r}: unknown kind {kind!r}")
        return value

    def _number(self, value: Any, scope: Scope, integer: bool) -> Any:
        lo, hi = (scope.derive(b) for b in self.range or (None, None))
        return number({self.name: value}, self.name, None, lo=lo, hi=hi, lo_open=self.lo_open,
                      hi_open=self.hi_open, integer=integer)

    def _compound(self, kind: Ref | Table | Many, value: Any, scope: Scope) -> Any:
        try:
            if isinstance(kind, Ref):
                return value if scope.resolve is None else scope.resolve(kind.kind, value)
            if isinstance(kind, Table):
                if not isinstance(value, dict):
                    raise ParamError("", f"expected a table, got {type(value).__name__} "
                                         f"{value!r}")
                return kind.read(value) if kind.read else kind.section.read(value, scope=scope)
        except ParamError as exc:
            raise within(self.name, exc) from None
        if not isinstance(value, list) or not value:
            what = f"{kind.item.kind}s" if isinstance(kind.item, Ref) else "values"
            raise ParamError(self.name, f"expected a non-empty list of {what}")
        item = Key("", kind.item, REQUIRED, "", self.range, self.lo_open, self.hi_open)
        out = []
        for i, v in enumerate(value, start=1):
            try:
                out.append(item.read({"": v}, scope))
            except ParamError as exc:
                raise within(f"{self.name}[{i}]", exc) from None
        return out

    def allowed(self) -> str:
        """The allowed values in words, for messages and the reference."""
        return _allowed(self.kind, self)


def _allowed(kind: Any, key: Key, md: bool = False) -> str:
    """``key``'s allowed values in words; ``md``: for Markdown (literals in backticks)."""
    if key.values:
        return key.values
    if isinstance(kind, Derived):
        return kind.text
    if isinstance(kind, tuple):
        return "one of " + ", ".join(f'`"{k}"`' if md else repr(k) for k in kind)
    if isinstance(kind, Ref):
        table = "`{name = …}`" if md else "{name = …}"
        return f"a {kind.kind} name" + ("" if kind.rest else f" or table {table}")
    if isinstance(kind, Table):
        return f"a table: {kind.section.heading}"
    if isinstance(kind, Many):
        item = Key(key.name, kind.item, None, "", key.range, key.lo_open, key.hi_open)
        return "a non-empty list, each " + _allowed(kind.item, item, md)
    if kind == "bool":
        return "true or false"
    words = {"int": "an integer", "num": "a number", "str": "a string",
             "interval": "[min, max] or one number"}
    if kind in ("int", "num", "interval") and key.range is not None:
        lo, hi = (b.text if isinstance(b, Derived) else b for b in key.range)
        lo_s = "(-inf" if lo is None else ("(" if key.lo_open else "[") + _num(lo)
        hi_s = "inf)" if hi is None else _num(hi) + (")" if key.hi_open else "]")
        return f"{words[kind]}{', each' if kind == 'interval' else ''} in {lo_s}, {hi_s}"
    return words.get(kind, "see text")


def _num(bound: Any) -> str:
    if isinstance(bound, str):
        return bound
    return str(int(bound)) if float(bound).is_integer() else f"{bound:g}"


@dataclass(frozen=True)
class Section:
    """A table of declared keys (``[uc]``, ``[dataset]``, …)."""

    name: str
    description: str
    keys: tuple[Key, ...]
    #: keys accepted beside the declared ones (read by their own parser)
    extra: tuple[str, ...] = field(default=())
    #: what undeclared keys are (they are then accepted; a ``Ref(rest=True)`` key takes them)
    rest: str = ""
    #: how the table is written: "table" (``[name]``), "array" (``[[name]]``) or "inline"
    form: str = "table"

    def __post_init__(self):
        names = [k.name for k in self.keys]
        if len(set(names)) != len(names):
            raise TypeError(f"section {self.name!r}: a key is declared twice")
        takers = [k for k in self.keys if isinstance(k.kind, Ref) and k.kind.rest]
        if len(takers) > 1 or (takers and not self.rest):
            raise TypeError(f"section {self.name!r}: one Ref(rest=True) key, with rest=…")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keys)

    @property
    def heading(self) -> str:
        return {"table": f"`[{self.name}]`", "array": f"`[[{self.name}]]`"}.get(
            self.form, f"`{self.name} = {{…}}`")

    def key(self, name: str) -> Key:
        for k in self.keys:
            if k.name == name:
                return k
        raise KeyError(name)

    def defaults(self) -> dict[str, Any]:
        return {k.name: k.default for k in self.keys if not isinstance(k.default, Required)}

    def read(self, table: Mapping[str, Any] | None, only: Iterable[str] | None = None, *,
             scope: Scope | None = None) -> dict[str, Any]:
        """Every declared key (or those in ``only``) of ``table``, defaults filled in.
        Unknown key -> ParamError with the closest name; a bad value -> ParamError with what
        is allowed."""
        table = dict(table or {})
        if not self.rest:
            check_keys(table, self.names + self.extra)
        wanted = set(self.names if only is None else only)
        out = {}
        for k in self.keys:
            if k.name in wanted:
                out[k.name] = self._rest(k, table, scope) if isinstance(k.kind, Ref) and \
                    k.kind.rest else k.read(table, scope)
        return out

    def _rest(self, key: Key, table: dict[str, Any], scope: Scope | None) -> Any:
        """The component named by ``key`` with the undeclared keys as its parameters; an error
        about its name is the key's, one about a parameter is the table's."""
        value = {"name": table.get(key.name),
                 **{k: v for k, v in table.items() if k not in self.names + self.extra}}
        if scope is None or scope.resolve is None:
            return value
        try:
            return scope.resolve(key.kind.kind, value)
        except ParamError as exc:
            if exc.key in ("", "name"):
                raise _rekeyed(exc, key.name) from None
            raise

    def markdown(self) -> str:
        """The section's reference as a Markdown table (the README's study reference)."""
        lines = [f"### {self.heading}", "", self.description, ""]
        if self.keys:
            lines += ["| key | default | allowed | meaning |", "|---|---|---|---|"]
        for k in self.keys:
            default = "required" if isinstance(k.default, Required) else k.default.text \
                if isinstance(k.default, Derived) else _toml(k.default)
            lines.append(f"| `{k.name}` | {_cell(default)} | "
                         f"{_cell(_allowed(k.kind, k, md=True))} | {_cell(k.description)} |")
        if self.rest:
            lines += [""] * bool(self.keys) + [
                f"{'Any other key' if self.keys else 'Its keys'}: {self.rest}"]
        return "\n".join(lines) + "\n"


def read_layers(read: Callable[[dict[str, Any]], Any],
                layers: Sequence[tuple[str, Mapping[str, Any]]]) -> Any:
    """``read`` the tables of ``layers`` (``(prefix, table)``) laid over each other: a later
    layer's key wins (a case's ``uc = {…}`` over the study's ``[uc]``), and an error is named
    in the last layer that sets its key (``cases[2].uc.mip_gap``, else ``uc.mip_gap``)."""
    merged: dict[str, Any] = {}
    for _, table in layers:
        merged.update(table)
    try:
        return read(merged)
    except ParamError as exc:
        head = re.split(r"[.\[]", exc.key, maxsplit=1)[0]
        prefix = next((p for p, t in reversed(layers) if head in t), layers[0][0])
        raise within(prefix, exc) from None


def _tables(section: Section) -> list[Section]:
    kinds = [k.kind.item if isinstance(k.kind, Many) else k.kind for k in section.keys]
    return [k.section for k in kinds if isinstance(k, Table)]


def sections_of(root: Section) -> list[Section]:
    """``root``'s sections in order, each followed by its nested tables that are not sections
    of their own; one section per heading (a case's ``uc`` is a part of ``[uc]``)."""
    top = _tables(root)
    out: list[Section] = []

    def visit(section: Section) -> None:
        if section.heading in {s.heading for s in out}:
            return
        out.append(section)
        for nested in _tables(section):
            if nested.heading not in {s.heading for s in top}:
                visit(nested)

    for section in top:
        visit(section)
    return out


def reference(root: Section) -> str:
    """The Markdown reference of a file declared by ``root`` (its keys are its sections): an
    overview, then every section and nested table."""
    lines = [root.description, "", "| section | meaning |", "|---|---|"]
    for k, section in zip(root.keys, _tables(root)):
        lines.append(f"| {section.heading} | {_cell(k.description)} |")
    return "\n".join(lines) + "\n\n" + "\n".join(s.markdown() for s in sections_of(root))


BEGIN = "<!-- study reference: generated from the declarations by `python -m fscuc.config`; " \
        "do not edit by hand -->"
END = "<!-- end of the generated study reference -->"


def splice(text: str, body: str) -> str:
    """``text`` with what stands between the reference markers replaced by ``body``."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"no reference markers ({BEGIN!r} ... {END!r})")
    return text[:start + len(BEGIN)] + "\n\n" + body.strip() + "\n\n" + text[end:]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fscuc.config [--check] [FILE] [MODULE:ROOT]``: write the reference of
    ``ROOT`` (default: the study file, ``fscuc.study:STUDY_FILE``) into FILE (default:
    README.md); ``--check``: exit 1 when FILE differs instead."""
    import importlib

    args = list(sys.argv[1:] if argv is None else argv)
    if {"-h", "--help"} & set(args):
        print(main.__doc__.replace("``", ""))
        return 0
    check = "--check" in args
    args = [a for a in args if a != "--check"]
    unknown = [a for a in args if a.startswith("-")]
    if unknown or len(args) > 2:
        print(f"python -m fscuc.config: unexpected argument {(unknown or args[2:])[0]!r}; "
              "usage: [--check] [FILE] [MODULE:ROOT]", file=sys.stderr)
        return 2
    path = Path(args[0] if args else "README.md")
    module, _, name = (args[1] if len(args) > 1 else "fscuc.study:STUDY_FILE").partition(":")
    try:
        # looked up by name: the declarations import this module, not the other way round
        root = getattr(importlib.import_module(module), name)
        text = path.read_text()
    except (ImportError, AttributeError, OSError) as exc:
        print(f"python -m fscuc.config: {exc}", file=sys.stderr)
        return 2
    new = splice(text, reference(root))
    if check:
        if new != text:
            print(f"{path}: the study reference is out of date; run python -m fscuc.config",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        path.write_text(new)
        print(f"{path}: study reference written")
    return 0


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _toml(value: Any) -> str:
    return "–" if value is None else f"`{_toml_text(value)}`"


def _toml_text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(_toml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_text(v)}" for k, v in value.items()) + "}"
    return repr(value)


if __name__ == "__main__":
    # the declarations' classes are those of the imported module, not of this __main__ copy
    from fscuc.config import main as _main

    sys.exit(_main())
