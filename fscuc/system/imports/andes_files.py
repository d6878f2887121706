"""PSS/E RAW (+ DYR) and ANDES workbooks (.xlsx), read by ANDES' own parsers.

``andes.load(..., setup=True)`` parses the files and converts every impedance to the system
base (a transformer's winding-base X included); input values (``.vin``) stay on their device
bases, so machine data are read from them on the machine MVA base.  ANDES names: ``M = 2H``,
``Sn`` the machine base; a DYR's records are kept by ANDES in ``System.dyr_dict``, which also
tells models ANDES maps onto others (GENSAL is read as a GENROU).
"""
from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np

from fscuc.errors import FscucError
from fscuc.system.imports.governors import ieeeg1_form, tgov1_form
from fscuc.system.imports.grid import Branch, Generator, Grid

#: Largest Pmax a source can mean as a limit: PSS/E writes PT = 9999 for "no limit", ANDES
#: defaults pmax to 999 pu.
NO_LIMIT_MW = 9999.0
MACHINES = ("GENROU", "GENCLS")
GOVERNORS = {"TGOV1": tgov1_form, "TGOV1N": tgov1_form, "TGOV1DB": tgov1_form,
             "IEEEG1": ieeeg1_form}
NEEDS = "reading PSS/E and ANDES files needs ANDES: pip install 'fscuc[andes]'"


def import_andes():
    """ANDES, imported on first use (an optional dependency) with its logging silenced: a
    parse failure is reported as one line by the caller, not as ANDES' log."""
    try:
        import andes  # noqa: PLC0415 - lazy: fscuc imports without ANDES
    except ImportError:
        raise FscucError(NEEDS) from None
    andes.config_logger(stream_level=logging.CRITICAL + 1)
    logging.getLogger("andes").setLevel(logging.CRITICAL + 1)
    return andes


def andes_system(primary: Path, dyr: Path | None):
    """The ANDES System of the files, set up; a failure names the file that caused it."""
    andes = import_andes()
    what = ("a PSS/E RAW file (v32-v34)" if primary.suffix.lower() == ".raw"
            else "an ANDES workbook (one sheet per model)")

    def load(add):
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")  # pandas/openpyxl deprecations inside ANDES
            try:
                return andes.load(str(primary), addfile=str(add) if add else None, setup=True,
                                  no_output=True, default_config=True), None
            except Exception as exc:  # noqa: BLE001 - any parser failure is bad input here
                return None, f"{type(exc).__name__}: {exc}".strip().splitlines()[0]

    ss, err = load(dyr)
    if ss is not None and ss.Bus.n > 0:
        return ss
    if dyr is not None:
        alone, _ = load(None)
        if alone is not None and alone.Bus.n > 0:
            raise FscucError(f"{dyr}: ANDES cannot read it as the PSS/E DYR file of "
                             f"{primary.name}" + (f" ({err})" if err else ""))
    raise FscucError(f"{primary}: ANDES cannot read it as {what}"
                     + (f" ({err})" if err else ""))


def read_andes(primary: Path, dyr: Path | None) -> Grid:
    """The Grid of a .raw (+ .dyr) or an ANDES .xlsx."""
    ss = andes_system(primary, dyr)
    raw = primary.suffix.lower() == ".raw"
    tag = "[R]" if raw else "[X]"
    sources = {tag: f"{primary} (" + ("PSS/E RAW" if raw else "ANDES workbook")
               + f", read by ANDES {version()})"}
    if dyr is not None:
        sources["[D]"] = f"{dyr} (PSS/E DYR, read by ANDES with the RAW file)"
    mva = float(ss.config.mva)
    if not all(float(b).is_integer() for b in ss.Bus.idx.v):
        raise FscucError(f"{primary}: bus ids must be integers for a case file, "
                         f"got {ss.Bus.idx.v[:3]}...")
    f_hz, f_src = _frequency(ss, primary, raw)
    grid = Grid(
        name=primary.stem, sources=sources, base_mva=mva,
        base_source=f"{tag} " + ("case identification SBASE" if raw else "System mva"),
        f_nominal_hz=f_hz, f_source=f_src,
        buses=[int(b) for b, u in zip(ss.Bus.idx.v, ss.Bus.u.v) if u],
        bus_source=f"{tag} " + ("bus data I" if raw else "Bus.idx"),
        loads_mw=_loads(ss), load_source=f"{tag} " + (
            "load data PL + IP·V + YP·V² (ANDES PQ p0 at the case voltage) x SBASE, "
            "in-service loads summed per bus" if raw
            else "PQ.p0 x base_mva, in-service loads summed per bus"),
        branches=_branches(ss), branch_source=f"{tag} " + (
            "branch data I, J, X, RATEA and transformer data I, J, X1-2, RATA1 (X on the "
            "system base: ANDES converts winding bases; a three-winding transformer is its "
            "star of three branches); in service only"
            if raw else "Line.bus1, bus2, x (on the system base), rate_a; u = 1 only"),
        generators=[])
    dynamic = dyr is not None or any(m.n for m in ss.groups["SynGen"].models.values())
    grid.generators = _generators(ss, mva, tag, dynamic)
    return grid


def version() -> str:
    import andes  # noqa: PLC0415 - only called after import_andes()

    return str(andes.__version__)


def _frequency(ss, primary: Path, raw: bool) -> tuple[float | None, str]:
    if raw:  # ANDES falls back to 60 Hz silently: only a BASFRQ in the header counts
        head = primary.read_text(errors="replace").splitlines()[0].split("/")[0].split(",")
        if len(head) >= 6 and head[5].strip():
            return float(ss.config.freq), "[R] case identification BASFRQ"
        return None, "the RAW header has no BASFRQ"
    fn = {float(v) for name in MACHINES for v in getattr(ss, name).fn.vin}
    if len(fn) == 1:
        return fn.pop(), "[X] GENROU/GENCLS fn"
    return None, "the workbook's machines give no single fn"


def _loads(ss) -> dict[int, float]:
    out: dict[int, float] = {}
    for bus, p0, u in zip(ss.PQ.bus.v, ss.PQ.p0.vin, ss.PQ.u.v):
        if u:
            out[int(bus)] = out.get(int(bus), 0.0) + float(p0) * float(ss.config.mva)
    return out


def _branches(ss) -> list[Branch]:
    line = ss.Line
    out = []
    for i in range(line.n):
        if not line.u.v[i]:
            continue
        a, b = int(line.bus1.v[i]), int(line.bus2.v[i])
        rate = float(line.rate_a.vin[i])
        out.append(Branch(a, b, float(line.x.v[i]), rate if rate > 0 else None,
                          f"{'transformer' if line.trans.v[i] else 'line'} {a}-{b}"))
    return out


def _static_gens(ss) -> list[tuple[object, int]]:
    """(model, uid) of every PV and Slack, in source order (ANDES numbers RAW generators in
    file order across PV and Slack; workbooks keep PV rows, then Slack rows)."""
    gens = [(m, i) for m in (ss.PV, ss.Slack) for i in range(m.n)]
    ids = [m.idx.v[i] for m, i in gens]
    if all(isinstance(v, (int, float, np.integer, np.floating)) for v in ids):
        gens.sort(key=lambda mi: float(mi[0].idx.v[mi[1]]))
    return gens


def _attached(ss, group: str, key: str) -> dict:
    """{parent idx: (model, uid)} of the devices of a group (machines by their static gen,
    governors by their machine, converters by their static gen); the first one wins."""
    out: dict = {}
    for name, model in ss.groups[group].models.items():
        for i in range(model.n):
            out.setdefault(getattr(model, key).v[i], (name, model, i))
    return out


def _dyr_models(ss) -> dict[tuple[int, str], set[str]]:
    """The DYR model names per (bus, machine id), as the file has them (ANDES keeps them in
    ``System.dyr_dict``; it reads e.g. a GENSAL into a GENROU)."""
    out: dict[tuple[int, str], set[str]] = {}
    for name, df in (getattr(ss, "dyr_dict", None) or {}).items():
        if len(df.columns) < 2:
            continue
        for bus, mid in zip(df.iloc[:, 0], df.iloc[:, 1]):
            with contextlib.suppress(TypeError, ValueError):
                out.setdefault((int(bus), _machine_id(mid)), set()).add(str(name))
    return out


def _machine_id(value) -> str:
    text = str(value).strip().strip("'").strip()
    with contextlib.suppress(ValueError):
        return str(int(float(text)))
    return text


def _generators(ss, mva: float, tag: str, dynamic: bool) -> list[Generator]:
    machines = _attached(ss, "SynGen", "gen")
    governors = _attached(ss, "TurbineGov", "syn")
    converters = _attached(ss, "RenGen", "gen") if "RenGen" in ss.groups else {}
    dyr = _dyr_models(ss)
    d = "[D]" if tag == "[R]" else "[X]"
    out = []
    for model, i in _static_gens(ss):
        idx = model.idx.v[i]
        g = Generator(idx=str(idx), bus=int(model.bus.v[i]), in_service=bool(model.u.v[i]),
                      p0_mw=float(model.p0.vin[i]) * mva, dynamic_data=dynamic)
        g.sources["p0_mw"] = f"{tag} " + ("generator PG" if tag == "[R]"
                                          else f"{model.class_name}.p0 x base_mva")
        g.models = tuple(sorted(dyr.get((g.bus, _machine_id(model.subidx.v[i])), ())))
        wmod = getattr(model, "wmod", None)
        g.wind = bool(wmod is not None and wmod.v[i]) or idx in converters
        _static_limits(g, model, i, mva, tag)
        if idx in machines:
            _machine(g, machines[idx], tag, d)
            syn = machines[idx][1].idx.v[machines[idx][2]]
            if syn in governors:
                _governor(g, governors[syn], machines[idx], d)
        out.append(g)
    return out


def _static_limits(g: Generator, model, i: int, mva: float, tag: str) -> None:
    raw = tag == "[R]"
    g.put("mva", model.Sn.v[i], f"{tag} " + ("generator MBASE" if raw
                                              else f"{model.class_name}.Sn"))
    pmax, pmin = float(model.pmax.vin[i]) * mva, float(model.pmin.vin[i]) * mva
    col = ("PT", "PB") if raw else ("pmax", "pmin")  # the reasons name no PV/Slack table
    table = "generator " if raw else f"{model.class_name}."
    unit = "" if raw else " x base_mva"
    if pmax <= 0:
        g.skip = f"{col[0]} = {pmax:g} MW: no active power (a condenser)"
    elif pmax < NO_LIMIT_MW:
        g.put("pmax_mw", pmax, f"{tag} {table}{col[0]}{unit}")
    else:
        g.missing["pmax_mw"] = f"{col[0]} = {pmax:g} MW, no limit"
    if 0 < pmin < g.values.get("pmax_mw", 0.0):
        g.put("pmin_mw", pmin, f"{tag} {table}{col[1]}{unit}")
    else:
        g.missing["pmin_mw"] = f"{col[1]} = {pmin:g} MW"


def _machine(g: Generator, found, tag: str, d: str) -> None:
    name, model, i = found
    g.models = tuple(sorted(set(g.models) | {name}))
    raw = tag == "[R]"
    if not raw:
        g.put("mva", model.Sn.vin[i], f"{d} {name}.Sn")
    if model.M.vin[i] > 0:
        g.put("h_s", float(model.M.vin[i]) / 2.0,
              f"{d} {name} H" if raw else f"{d} {name}.M / 2")
    else:
        g.missing["h_s"] = f"{name} M = {model.M.vin[i]:g}"
    if model.xd1.vin[i] <= 0:
        g.missing["xd1_pu"] = f"{name} xd1 = {model.xd1.vin[i]:g}"
    elif name == "GENCLS" and raw:  # a DYR's GENCLS has no x'd: ANDES takes the RAW's ZX
        g.put("xd1_pu", model.xd1.vin[i], "[R] generator ZX (ANDES' GENCLS xd1)")
    else:
        g.put("xd1_pu", model.xd1.vin[i], f"{d} {name} X'd" if raw else f"{d} {name}.xd1")


def _governor(g: Generator, found, machine, d: str) -> None:
    name, model, i = found
    g.models = tuple(sorted(set(g.models) | {name}))
    if name not in GOVERNORS:
        g.missing["governor"] = f"governor model {name} is not mapped"
        return
    tn = float(model.Tn.vin[i]) if "Tn" in model.params else 0.0
    base = tn if tn > 0 else float(machine[1].Sn.vin[machine[2]])
    gov = GOVERNORS[name](name, model, i, base, d)
    if gov is None:
        g.missing["governor"] = f"{name} has no usable droop or time constants"
    g.governor = gov
