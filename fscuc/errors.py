"""User-facing errors: one line, exit status 2, no traceback (a plugin error's with --debug)."""
from __future__ import annotations

import difflib
from collections.abc import Iterable


class FscucError(Exception):
    """An error the CLI prints as one line and exits with status 2."""

    exit_code = 2


class ParamError(FscucError):
    """Raised by a component's ``check_params``: ``key`` is relative to its own table."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


class StudyError(FscucError):
    """A study file problem, located by file, key path and (where known) line."""

    def __init__(self, file: str, key: str | None, message: str, line: int | None = None):
        where = file + (f":{line}" if line else "")
        text = f"{where}: {key}: {message}" if key else f"{where}: {message}"
        super().__init__(text)
        self.file, self.key, self.message, self.line = file, key, message, line


class StoreError(FscucError):
    """The store cannot be opened or is not ours (corrupt, locked, too new)."""


class PluginError(FscucError):
    """Plugin code failed (not bad input, not fscuc): the message names the plugin, its file
    and line (see :mod:`fscuc.blame`); ``original`` is the exception, for ``--debug``."""

    def __init__(self, message: str, original: BaseException | None = None):
        super().__init__(message)
        self.original = original


def closest(word: str, choices: Iterable[str]) -> str:
    """'did you mean X?' or the list of allowed names, for error messages."""
    choices = sorted(choices)
    best = nearest(word, choices)
    allowed = ", ".join(choices) if choices else "(none)"
    if best:
        return f"did you mean {best!r}? (allowed: {allowed})"
    return f"allowed: {allowed}"


def nearest(word: str, choices: Iterable[str]) -> str | None:
    """The closest of ``choices`` to ``word``, if any is close."""
    near = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return near[0] if near else None


def check_keys(params: dict, allowed: Iterable[str]) -> None:
    """Raise ParamError for the first key not in ``allowed``."""
    allowed = list(allowed)
    for key in params:
        if key not in allowed:
            raise ParamError(key, f"unknown key; {closest(key, allowed)}")


def number(params: dict, key: str, default=None, *, lo=None, hi=None, lo_open=False,
           hi_open=False, integer=False):
    """Fetch a numeric parameter and check its type and range (for ``check_params``)."""
    value = params.get(key, default)
    if value is None:
        raise ParamError(key, "required")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(key, f"expected a {'integer' if integer else 'number'}, got {value!r}")
    if integer and not float(value).is_integer():
        raise ParamError(key, f"expected an integer, got {value!r}")
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
    if bad_lo or bad_hi:
        lo_s = "" if lo is None else ("(" if lo_open else "[") + f"{lo}"
        hi_s = "" if hi is None else f"{hi}" + (")" if hi_open else "]")
        rng = f"{lo_s or '(-inf'}, {hi_s or 'inf)'}"
        raise ParamError(key, f"{value!r} is out of range; allowed {rng}")
    return int(value) if integer else float(value)


def choice(params: dict, key: str, allowed: Iterable[str], default=None) -> str:
    value = params.get(key, default)
    allowed = list(allowed)
    if value not in allowed:
        raise ParamError(key, f"{value!r} is not allowed; {closest(str(value), allowed)}")
    return value
