"""MATPOWER case files (.m), parsed by ANDES' ``andes.io.matpower.m2mpc``.

The mpc arrays are read directly rather than through an ANDES System: ANDES' conversion
drops MBASE, the ramp columns and ``gencost``.  Columns are MATPOWER's (``caseformat``):
bus PD, TYPE (4 = isolated); gen PG, MBASE, STATUS, PMAX, PMIN, RAMP_AGC (MW/min), RAMP_30
(MW per 30 min); branch X (pu on baseMVA), RATE_A, STATUS; gencost MODEL 2 (polynomial).
"""
from __future__ import annotations

import contextlib
import io
import warnings
from pathlib import Path

import numpy as np

from fscuc.errors import FscucError
from fscuc.system.imports.andes_files import import_andes, version
from fscuc.system.imports.grid import Branch, Generator, Grid

GEN_COLUMNS = 10  # bus .. PMIN: the columns every MATPOWER gen row has


def read_mpc(path: Path) -> dict:
    import_andes()  # a clean error without ANDES, and its logging silenced
    from andes.io.matpower import m2mpc  # noqa: PLC0415 - ANDES is imported lazily

    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        try:
            mpc = m2mpc(str(path))
        except Exception as exc:  # noqa: BLE001 - any parser failure is bad input here
            msg = f"{type(exc).__name__}: {exc}".strip().splitlines()[0]
            raise FscucError(f"{path}: ANDES cannot read it as a MATPOWER case "
                             f"({msg})") from None
    for key, cols in (("bus", 3), ("gen", GEN_COLUMNS), ("branch", 11)):
        arr = mpc.get(key)
        if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.shape[1] < cols:
            raise FscucError(f"{path}: ANDES cannot read it as a MATPOWER case (no mpc.{key} "
                             f"matrix of at least {cols} columns)")
    return mpc


def read_matpower(path: Path) -> Grid:
    """The Grid of a MATPOWER case."""
    mpc = read_mpc(path)
    base = float(mpc["baseMVA"])
    bus = mpc["bus"]
    live = [int(b) for b, t in zip(bus[:, 0], bus[:, 1]) if int(t) != 4]
    loads: dict[int, float] = {}
    for b, t, pd in zip(bus[:, 0], bus[:, 1], bus[:, 2]):
        if int(t) != 4 and pd != 0:
            loads[int(b)] = loads.get(int(b), 0.0) + float(pd)
    branches = [Branch(int(r[0]), int(r[1]), float(r[3]), float(r[5]) if r[5] > 0 else None,
                       f"{'line' if r[8] == 0 or (r[8] == 1 and r[9] == 0) else 'transformer'}"
                       f" {int(r[0])}-{int(r[1])}")
                for r in mpc["branch"] if r[10] > 0]
    return Grid(
        name=path.stem, sources={"[M]": f"{path} (MATPOWER, read by ANDES {version()} "
                                        "andes.io.matpower.m2mpc)"},
        base_mva=base, base_source="[M] mpc.baseMVA",
        f_nominal_hz=None, f_source="MATPOWER has no frequency",
        buses=live, bus_source="[M] mpc.bus BUS_I (TYPE 4, isolated, dropped)",
        loads_mw=loads, load_source="[M] mpc.bus PD, summed per bus",
        branches=branches, branch_source="[M] mpc.branch F_BUS, T_BUS, BR_X (pu on baseMVA), "
                                         "RATE_A; BR_STATUS = 1 only",
        generators=_generators(mpc))


def _generators(mpc: dict) -> list[Generator]:
    gen = mpc["gen"]
    cost = mpc.get("gencost")
    out = []
    for k, r in enumerate(gen):
        g = Generator(idx=f"gen row {k + 1}", bus=int(r[0]), in_service=r[7] > 0,
                      p0_mw=float(r[1]))
        g.sources["p0_mw"] = "[M] mpc.gen PG"
        g.put("mva", r[6], "[M] mpc.gen MBASE")
        if r[8] > 0:
            g.put("pmax_mw", r[8], "[M] mpc.gen PMAX")
        else:
            g.skip = f"PMAX = {r[8]:g} MW: no active power (a condenser)"
        if 0 < r[9] < r[8]:
            g.put("pmin_mw", r[9], "[M] mpc.gen PMIN")
        else:
            g.missing["pmin_mw"] = f"PMIN = {r[9]:g}"
        if len(r) > 16 and r[16] > 0:
            g.put("ramp_mw_per_h", 60.0 * r[16], "[M] mpc.gen RAMP_AGC x 60 min")
        elif len(r) > 18 and r[18] > 0:
            g.put("ramp_mw_per_h", 2.0 * r[18], "[M] mpc.gen RAMP_30 x 2")
        if isinstance(cost, np.ndarray) and cost.ndim == 2 and k < len(cost):
            _costs(g, cost[k])
        out.append(g)
    return out


def _costs(g: Generator, row: np.ndarray) -> None:
    """gencost MODEL 2 (polynomial, up to quadratic): the energy cost is the secant slope over
    [0, Pmax], c1 + c2 Pmax (the UC's energy cost is linear); c0 is the no-load cost and
    STARTUP the start-up cost.  OPF cases write 0 where they carry no UC data, so a 0
    no-load or start-up cost is read as missing."""
    n = int(row[3]) if len(row) > 3 else 0
    if int(row[0]) != 2 or not 1 <= n <= 3 or len(row) < 4 + n:
        g.missing["cost_per_mwh"] = "gencost is not a polynomial of degree <= 2"
        return
    coef = [0.0] * (3 - n) + [float(c) for c in row[4:4 + n]]  # c2, c1, c0
    pmax = g.values.get("pmax_mw")
    if pmax is not None and coef[1] + coef[0] * pmax >= 0:
        g.put("cost_per_mwh", coef[1] + coef[0] * pmax, "[M] mpc.gencost c1 + c2 x PMAX")
    if coef[2] > 0:
        g.put("cost_noload_per_h", coef[2], "[M] mpc.gencost c0")
    else:
        g.missing["cost_noload_per_h"] = "gencost c0 = 0"
    if row[1] > 0:
        g.put("cost_startup", row[1], "[M] mpc.gencost STARTUP")
    else:
        g.missing["cost_startup"] = "gencost STARTUP = 0"
