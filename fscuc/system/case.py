"""Case files: load a :class:`~fscuc.types.System` from a TOML case and apply study overrides.

A case file has four parts (see ``cases/ieee39-wind.toml``, which documents every number)::

    [case]      name, f_nominal_hz, base_mva, load_damping_pu
    [network]   bus, load_bus, load_pd_mw;
                [network.branches] columns/rows (from, to, x_pu, rating_mw)
    [units.<name>]   one table per synchronous unit with every :class:`~fscuc.types.Units` field
    [wind.<name>]    one table per wind farm: bus, capacity_mw, synthetic_h_s, droop_r_pu

The study's ``[system]`` table picks the case and overrides values::

    [system]
    case = "ieee39-wind"            # a built-in case, or
    case_file = "my-case.toml"      # a case of the same format, relative to the study file
    load_damping_pu = 1.5
    f_nominal_hz = 50.0
    [system.units.G10]
    h_s = 4.5
    [system.wind]
    synthetic_h_s = 2.0             # a scalar for every farm, or a list (one per farm)

Errors raise :class:`~fscuc.errors.ParamError` with the dotted key (``units.G10.h_s``).
"""
from __future__ import annotations

import copy
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fscuc.config import Key, Section
from fscuc.errors import ParamError, closest
from fscuc.types import Network, System, Units, WindFarms

CASES_DIR = Path(__file__).with_name("cases")

#: Units fields and their kind: "f" float, "i" int, "b" bool (``name`` comes from the table key).
UNIT_FIELDS: dict[str, str] = {
    "bus": "i", "mva": "f", "pmin_mw": "f", "pmax_mw": "f", "h_s": "f", "d_pu": "f",
    "xd1_pu": "f", "gov_r_pu": "f", "gov_t1_s": "f", "gov_t2_s": "f", "gov_t3_s": "f",
    "gov_pmax_pu": "f", "cost_noload_per_h": "f", "cost_per_mwh": "f", "cost_startup": "f",
    "min_up_h": "f", "min_down_h": "f", "ramp_mw_per_h": "f", "startup_ramp_mw": "f",
    "shutdown_ramp_mw": "f", "init_on": "b", "init_hours": "f", "init_p_mw": "f",
}
WIND_FIELDS: dict[str, str] = {
    "bus": "i", "capacity_mw": "f", "synthetic_h_s": "f", "droop_r_pu": "f",
}
BRANCH_COLUMNS = ("from", "to", "x_pu", "rating_mw")
#: The study's ``[system]`` table, declared for the reference and the unknown-key check;
#: :func:`load_system` reads it (a case file's overrides are checked field by field there).
SYSTEM = Section("system", "The power system: a case and overrides of its values "
                 "(read by `load_system` in `fscuc/system/case.py`).", (
    Key("case", "any", "ieee39-wind", "a built-in case (`fscuc/system/cases/`)",
        values="a built-in case name"),
    Key("case_file", "any", None, "a case file of the same format instead, relative to the "
        "study", optional=True, values="a path string"),
    Key("units", "any", {}, "per-unit overrides, `[system.units.G10] h_s = 3.0`; fields: "
        + ", ".join(f"`{f}`" for f in UNIT_FIELDS), values="a table of unit tables"),
    Key("wind", "any", {}, "wind-farm overrides for every farm (`[system.wind] synthetic_h_s "
        "= 2.0`, a scalar or one value per farm) or one farm (`[system.wind.W2]`); fields: "
        + ", ".join(f"`{f}`" for f in WIND_FIELDS), values="a table"),
    Key("load_damping_pu", "any", None, "load damping (pu); absent: the case's",
        optional=True, values="a number"),
    Key("f_nominal_hz", "any", None, "nominal frequency (Hz); absent: the case's",
        optional=True, values="a number > 0"),
))
SYSTEM_KEYS = SYSTEM.names

# Allowed ranges: (lo, hi, lo_open).  Fields absent here only need to be finite numbers.
_UNIT_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "mva": (0.0, None, True), "pmin_mw": (0.0, None, False), "pmax_mw": (0.0, None, True),
    "h_s": (0.0, None, True), "d_pu": (0.0, None, False), "xd1_pu": (0.0, None, True),
    "gov_r_pu": (0.0, None, True), "gov_t1_s": (0.0, None, True), "gov_t2_s": (0.0, None, False),
    "gov_t3_s": (0.0, None, True), "gov_pmax_pu": (0.0, None, True),
    "cost_noload_per_h": (0.0, None, False), "cost_per_mwh": (0.0, None, False),
    "cost_startup": (0.0, None, False), "min_up_h": (0.0, None, False),
    "min_down_h": (0.0, None, False), "ramp_mw_per_h": (0.0, None, True),
    "startup_ramp_mw": (0.0, None, True), "shutdown_ramp_mw": (0.0, None, True),
    "init_hours": (0.0, None, False), "init_p_mw": (0.0, None, False),
}
_WIND_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "capacity_mw": (0.0, None, False), "synthetic_h_s": (0.0, None, False),
    "droop_r_pu": (0.0, None, False),
}


def list_cases() -> list[str]:
    """Names of the built-in cases (``case = "<name>"`` in a study)."""
    return sorted(p.stem for p in CASES_DIR.glob("*.toml"))


def load_system(params: Mapping[str, Any], base_dir: Path | str = ".") -> System:
    """Build the System described by a study's whole ``[system]`` table.

    :param params: ``case`` (built-in name) or ``case_file`` (path, relative to ``base_dir``),
        plus optional overrides ``units.<name>.<field>``, ``wind.<field>`` (scalar or list, or
        ``wind.<farm>.<field>``), ``load_damping_pu``, ``f_nominal_hz``.
    :param base_dir: the directory relative case files are resolved against (the study's).
    """
    params = dict(params or {})
    for key in params:
        if key not in SYSTEM_KEYS:
            raise ParamError(key, f"unknown key; {closest(key, SYSTEM_KEYS)}")
    if "case" in params and "case_file" in params:
        raise ParamError("case", "give either 'case' or 'case_file', not both")
    if "case_file" in params:
        if not isinstance(params["case_file"], str):
            raise ParamError("case_file", f"expected a path string, got {params['case_file']!r}")
        path = Path(params["case_file"]).expanduser()
        if not path.is_absolute():
            path = Path(base_dir) / path
        if not path.is_file():
            raise ParamError("case_file", f"no such file: {path}")
        key = "case_file"
    else:
        name = params.get("case", "ieee39-wind")
        if not isinstance(name, str) or name not in list_cases():
            raise ParamError("case", f"unknown case {name!r}; {closest(str(name), list_cases())}")
        path = CASES_DIR / f"{name}.toml"
        key = "case"
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(key, f"{path}: not valid TOML: {exc}") from None
    data = _apply_overrides(data, params)
    return _build(data, source=str(path))


# -- overrides -----------------------------------------------------------------------------


def _apply_overrides(data: dict, params: dict) -> dict:
    data = copy.deepcopy(data)
    case = data.setdefault("case", {})
    for key in ("load_damping_pu", "f_nominal_hz"):
        if key in params:
            case[key] = params[key]
            _check_scalar(params[key], key, "f")
    units = data.get("units", {})
    over_units = params.get("units", {})
    if not isinstance(over_units, Mapping):
        raise ParamError("units", "expected a table of unit tables, e.g. [system.units.G10]")
    for name, fields in over_units.items():
        if name not in units:
            raise ParamError(f"units.{name}", f"unknown unit; {closest(name, units)}")
        if not isinstance(fields, Mapping):
            raise ParamError(f"units.{name}", "expected a table of unit fields")
        for field, value in fields.items():
            if field not in UNIT_FIELDS:
                raise ParamError(f"units.{name}.{field}",
                                 f"unknown unit field; {closest(field, UNIT_FIELDS)}")
            _check_scalar(value, f"units.{name}.{field}", UNIT_FIELDS[field])
            units[name][field] = value
    farms = data.get("wind", {})
    over_wind = params.get("wind", {})
    if not isinstance(over_wind, Mapping):
        raise ParamError("wind", "expected a table, e.g. [system.wind] synthetic_h_s = 2.0")
    names = list(farms)
    for field, value in over_wind.items():
        if field in farms:  # [system.wind.W2] per-farm table
            if not isinstance(value, Mapping):
                raise ParamError(f"wind.{field}", "expected a table of wind-farm fields")
            for sub, v in value.items():
                if sub not in WIND_FIELDS:
                    raise ParamError(f"wind.{field}.{sub}",
                                     f"unknown wind-farm field; {closest(sub, WIND_FIELDS)}")
                _check_scalar(v, f"wind.{field}.{sub}", WIND_FIELDS[sub])
                farms[field][sub] = v
            continue
        if field not in WIND_FIELDS:
            raise ParamError(f"wind.{field}",
                             f"unknown wind-farm field or farm; "
                             f"{closest(field, list(WIND_FIELDS) + names)}")
        values = value if isinstance(value, list) else [value] * len(names)
        if len(values) != len(names):
            raise ParamError(f"wind.{field}",
                             f"expected a scalar or a list of {len(names)} values "
                             f"({', '.join(names)}), got {len(values)}")
        for farm, v in zip(names, values):
            _check_scalar(v, f"wind.{field}", WIND_FIELDS[field])
            farms[farm][field] = v
    return data


def _check_scalar(value: Any, key: str, kind: str) -> None:
    if kind == "b":
        if not isinstance(value, bool):
            raise ParamError(key, f"expected true or false, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(key, f"expected a number, got {value!r}")
    if not np.isfinite(value):
        raise ParamError(key, f"expected a finite number, got {value!r}")
    if kind == "i" and not float(value).is_integer():
        raise ParamError(key, f"expected an integer, got {value!r}")


def _check_range(value: float, key: str, rng: tuple[float | None, float | None, bool]) -> None:
    lo, hi, lo_open = rng
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ParamError(key, f"{value!r} is out of range; must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and value > hi:
        raise ParamError(key, f"{value!r} is out of range; must be <= {hi}")


# -- building ------------------------------------------------------------------------------


def _section(data: dict, key: str) -> dict:
    value = data.get(key)
    if not isinstance(value, dict) or not value:
        raise ParamError(key, "missing section in the case file")
    return value


def _get(table: dict, field: str, key: str, kind: str) -> Any:
    if field not in table:
        raise ParamError(key, "missing column in the case file")
    value = table[field]
    _check_scalar(value, key, kind)
    return value


def _build(data: dict, source: str) -> System:
    """The System of a case file's data, validated section by section in file order."""
    case = _section(data, "case")
    f_nom = _get(case, "f_nominal_hz", "f_nominal_hz", "f")
    _check_range(f_nom, "f_nominal_hz", (0.0, None, True))
    base_mva = _get(case, "base_mva", "base_mva", "f")
    _check_range(base_mva, "base_mva", (0.0, None, True))
    d_load = _get(case, "load_damping_pu", "load_damping_pu", "f")
    _check_range(d_load, "load_damping_pu", (0.0, None, False))
    network = _network(_section(data, "network"), base_mva)
    known = set(network.bus.tolist())
    units = _units(_section(data, "units"), known)
    wind = _wind(data.get("wind", {}) or {}, known)
    return System(name=str(case.get("name", Path(source).stem)), f_nominal_hz=float(f_nom),
                  units=units, wind=wind, network=network, load_damping_pu=float(d_load),
                  source=source, meta={"base_mva": float(base_mva)})


def _network(net: dict, base_mva: float) -> Network:
    """``[network]``: buses, the load shares and the branches of a connected network."""
    for col in ("bus", "load_bus", "load_pd_mw", "branches"):
        if col not in net:
            raise ParamError(f"network.{col}", "missing column in the case file")
    bus = np.asarray(net["bus"], dtype=np.int64)
    if len(set(bus.tolist())) != len(bus):
        raise ParamError("network.bus", "bus numbers must be unique")
    known = set(bus.tolist())
    share = _load_share(net, bus, known)
    b_from, b_to, rows = _branches(net["branches"], known)
    network = Network(bus=bus, base_mva=float(base_mva), branch_from=b_from, branch_to=b_to,
                      branch_x_pu=rows[:, 2].copy(), branch_rating_mw=rows[:, 3].copy(),
                      load_share=share)
    _check_connected(network)
    return network


def _load_share(net: dict, bus: np.ndarray, known: set) -> np.ndarray:
    """Each bus's share of the total load, from ``load_bus`` / ``load_pd_mw``."""
    load_bus = np.asarray(net["load_bus"], dtype=np.int64)
    load_pd = np.asarray(net["load_pd_mw"], dtype=np.float64)
    if load_bus.shape != load_pd.shape:
        raise ParamError("network.load_pd_mw", "needs one value per entry of network.load_bus")
    if (bad := set(load_bus.tolist()) - known):
        raise ParamError("network.load_bus", f"unknown buses {sorted(bad)}")
    if np.any(load_pd < 0) or load_pd.sum() <= 0:
        raise ParamError("network.load_pd_mw", "loads must be >= 0 with a positive total")
    index = {b: i for i, b in enumerate(bus.tolist())}
    share = np.zeros(len(bus))
    np.add.at(share, [index[b] for b in load_bus.tolist()], load_pd)
    share /= share.sum()
    return share


def _branches(br: Any, known: set) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[network.branches]``: from and to buses, and the rows [from, to, x_pu, rating_mw]."""
    cols = br.get("columns") if isinstance(br, dict) else None
    if cols is None or list(cols) != list(BRANCH_COLUMNS):
        raise ParamError("network.branches.columns", f"must be {list(BRANCH_COLUMNS)}")
    rows = np.asarray(br.get("rows", []), dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 4 or len(rows) == 0:
        raise ParamError("network.branches.rows", "expected rows of [from, to, x_pu, rating_mw]")
    b_from, b_to = rows[:, 0].astype(np.int64), rows[:, 1].astype(np.int64)
    if (bad := (set(b_from.tolist()) | set(b_to.tolist())) - known):
        raise ParamError("network.branches.rows", f"unknown buses {sorted(bad)}")
    if np.any(rows[:, 2] <= 0) or np.any(rows[:, 3] < 0):
        raise ParamError("network.branches.rows", "x_pu must be > 0 and rating_mw >= 0")
    return b_from, b_to, rows


def _columns(tables: dict, section: str, fields: dict[str, str], ranges: dict, what: str,
             known: set, check: Callable[[str, dict], None] | None = None
             ) -> dict[str, list]:
    """Every field of every ``[section.<name>]`` table (checked, in range, on a known bus,
    then ``check(name, table)``), as one list per field."""
    cols: dict[str, list] = {f: [] for f in fields}
    for name, tab in tables.items():
        if not isinstance(tab, dict):
            raise ParamError(f"{section}.{name}", f"expected a table of {what} fields")
        for field in tab:
            if field not in fields:
                raise ParamError(f"{section}.{name}.{field}",
                                 f"unknown {what} field; {closest(field, fields)}")
        for field, kind in fields.items():
            key = f"{section}.{name}.{field}"
            value = _get(tab, field, key, kind)
            if field in ranges:
                _check_range(float(value), key, ranges[field])
            cols[field].append(value)
        if tab["bus"] not in known:
            raise ParamError(f"{section}.{name}.bus", f"unknown bus {tab['bus']}")
        if check is not None:
            check(name, tab)
    return cols


def _check_unit(name: str, tab: dict) -> None:
    if tab["pmin_mw"] > tab["pmax_mw"]:
        raise ParamError(f"units.{name}.pmin_mw",
                         f"Pmin {tab['pmin_mw']} > Pmax {tab['pmax_mw']}")
    if tab["init_on"] and not tab["pmin_mw"] <= tab["init_p_mw"] <= tab["pmax_mw"]:
        raise ParamError(f"units.{name}.init_p_mw",
                         "an initially online unit needs Pmin <= init_p_mw <= Pmax")
    if not tab["init_on"] and tab["init_p_mw"] != 0:
        raise ParamError(f"units.{name}.init_p_mw", "must be 0 for an initially offline unit")


def _units(units_tab: dict, known: set) -> Units:
    cols = _columns(units_tab, "units", UNIT_FIELDS, _UNIT_RANGES, "unit", known, _check_unit)
    arr = {f: np.asarray(v, dtype={"f": np.float64, "i": np.int64, "b": bool}[UNIT_FIELDS[f]])
           for f, v in cols.items()}
    return Units(name=tuple(units_tab), **arr)


def _wind(wind_tab: dict, known: set) -> WindFarms:
    cols = _columns(wind_tab, "wind", WIND_FIELDS, _WIND_RANGES, "wind-farm", known)
    return WindFarms(
        name=tuple(wind_tab),
        bus=np.asarray(cols["bus"], dtype=np.int64),
        capacity_mw=np.asarray(cols["capacity_mw"], dtype=np.float64),
        synthetic_h_s=np.asarray(cols["synthetic_h_s"], dtype=np.float64),
        droop_r_pu=np.asarray(cols["droop_r_pu"], dtype=np.float64),
    )


def _check_connected(net: Network) -> None:
    index = {b: i for i, b in enumerate(net.bus.tolist())}
    parent = list(range(len(net.bus)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in zip(net.branch_from.tolist(), net.branch_to.tolist()):
        parent[find(index[a])] = find(index[b])
    roots = {find(i) for i in range(len(net.bus))}
    if len(roots) > 1:
        raise ParamError("network.branches.rows", "the network is not connected")
