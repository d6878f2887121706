"""Write a completed import as a case TOML (the format ``fscuc/system/case.py`` loads), every
value commented with its source, the assumptions and changes listed in the header; written
atomically and only after the written text has loaded as a System."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
import textwrap
from pathlib import Path

import fscuc
from fscuc.errors import FscucError, ParamError
from fscuc.system.case import BRANCH_COLUMNS, UNIT_FIELDS, WIND_FIELDS, load_system
from fscuc.system.imports.complete import Completed, Table
from fscuc.system.imports.defaults import BRANCH_RATING_MW
from fscuc.types import System

WIDTH = 95
DEFAULTS_FILE = "fscuc/system/imports/defaults.py"


def number(value) -> str:
    """A TOML number without conversion noise (9999.000000000002 -> 9999.0)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(f"{float(value):.12g}"))


def _wrap(text: str, indent: str = "#   ", later: str = "#       ") -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=indent, subsequent_indent=later,
                         break_on_hyphens=False)


def _names(names: list[str]) -> str:
    """G1, G2, G3, G5 -> G1-G3, G5 (runs of one prefix)."""
    out: list[str] = []
    run: list[tuple[str, int]] = []

    def flush():
        if run:
            a, b = run[0], run[-1]
            out.append(f"{a[0]}{a[1]}" if a == b else f"{a[0]}{a[1]}-{b[0]}{b[1]}")
            run.clear()

    for name in names:
        head, digits = name.rstrip("0123456789"), name[len(name.rstrip("0123456789")):]
        if digits and run and run[-1][0] == head and run[-1][1] + 1 == int(digits):
            run.append((head, int(digits)))
            continue
        flush()
        if digits and "_" not in name:
            run.append((head, int(digits)))
        else:
            out.append(name)
    flush()
    return ", ".join(out)


def header(done: Completed, name: str) -> list[str]:
    grid = done.grid
    lines = [f"# {name}: imported by `fscuc case import` (fscuc {fscuc.__version__}); load it "
             "with [system] case_file.", "#",
             "# Sources (each value's comment names the file by its tag, then the table and "
             "column):"]
    for tag, what in grid.sources.items():
        lines += _wrap(f"{tag}  {what}")
    lines += _wrap(f"[A]  an assumption: a default of {DEFAULTS_FILE} (typical magnitudes "
                   "cited there), listed below")
    lines += ["#", *_wrap(
        "Bases: h_s (= M / 2 = H), d_pu and xd1_pu on the machine MVA base; gov_r_pu and "
        "gov_pmax_pu on the unit's MW rating (a source R on a governor base S becomes "
        "R x Pmax / S, VMAX becomes VMAX x S / Pmax; S is the governor's Tn, else the "
        "machine MVA); branch x on base_mva; MVA ratings taken as MW (DC network).",
        "# ", "# "), "#", "# Assumptions (field: rule -- where):"]
    order = ["f_nominal_hz", "load_damping_pu", "rating_mw", *UNIT_FIELDS, "capacity_mw",
             *WIND_FIELDS]
    for (field, rule), where in sorted(done.assumptions.items(),
                                       key=lambda kv: order.index(kv[0][0])):
        lines += _wrap(f"{field}: {rule} -- {_names(where)}")
    if grid.changes:
        lines += ["#", "# Changes made to fit the case format:"]
        for change in grid.changes:
            lines += _wrap(change)
    lines += ["#", "# Units: MW, MVA, s; per-unit on the machine MVA base unless the name says "
              "otherwise.", ""]
    return lines


def _array(key: str, values: list, indent: str = "    ") -> list[str]:
    body = ", ".join(number(v) for v in values)
    wrapped = textwrap.wrap(body, WIDTH - len(indent), break_on_hyphens=False) or [""]
    if len(wrapped) == 1 and len(key) + len(body) + 5 <= WIDTH:
        return [f"{key} = [{body}]"]
    return [f"{key} = ["] + [indent + w for w in wrapped] + ["]"]


def _table(title: str, tab: Table, fields) -> list[str]:
    lines = [f"[{title}]" + (f"   # {tab.comment}" if tab.comment else "")]
    for field in fields:
        text = f"{field} = {number(tab.values[field])}"
        src = tab.sources.get(field, "")
        lines.append(f"{text:<30} # {src}" if src else text)
    return lines + [""]


def render(done: Completed, name: str) -> str:
    """The case file's text."""
    grid = done.grid
    lines = header(done, name)
    lines += ["[case]", f"name = {json.dumps(name)}"]
    for key in ("f_nominal_hz", "base_mva", "load_damping_pu"):
        lines.append(f"{key + ' = ' + number(done.case.values[key]):<30} # "
                     f"{done.case.sources[key]}")
    loads = sorted((b, mw) for b, mw in grid.loads_mw.items())
    lines += ["", "[network]", f"# {grid.bus_source}", *_array("bus", grid.buses),
              *_wrap(f"{grid.load_source}; the loader normalises them to load shares",
                     "# ", "# "),
              *_array("load_bus", [b for b, _ in loads]),
              *_array("load_pd_mw", [mw for _, mw in loads]), "",
              "[network.branches]", *_wrap(f"{grid.branch_source}; rating 0 = no limit",
                                           "# ", "# "),
              f"columns = {list(BRANCH_COLUMNS)!r}".replace("'", '"'), "rows = ["]
    lines += [f"  [{br.bus_from}, {br.bus_to}, {number(br.x_pu)}, "
              f"{number(BRANCH_RATING_MW if br.rating_mw is None else br.rating_mw)}],"
              for br in grid.branches]
    lines += ["]", ""]
    for tab in done.units:
        lines += _table(f"units.{tab.name}", tab, UNIT_FIELDS)
    if not done.wind:
        lines += ["# No wind farms: the source has none.  Add [wind.<name>] tables (bus,",
                  "# capacity_mw, synthetic_h_s, droop_r_pu) to study wind.", ""]
    for tab in done.wind:
        lines += _table(f"wind.{tab.name}", tab, WIND_FIELDS)
    return "\n".join(lines).rstrip() + "\n"


def check_output(out: Path, force: bool) -> None:
    """``out`` can be written: its directory exists, and it does not unless ``force``."""
    if out.exists() and not force:
        raise FscucError(f"{out}: already exists; give --force to overwrite it")
    if not out.parent.is_dir():
        raise FscucError(f"{out}: no such directory {out.parent}")


def write_case(text: str, out: Path, force: bool, source: str) -> System:
    """Write ``text`` to ``out`` through a temporary file in the same directory, renamed
    into place only once it loads as a System (returned): a failure leaves nothing."""
    check_output(out, force)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            system = load_system({"case_file": tmp})
        except ParamError as exc:
            raise FscucError(f"{source}: the imported case does not load: {exc.key}: "
                             f"{exc.message}") from None
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return system
