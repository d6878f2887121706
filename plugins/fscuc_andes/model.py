"""One ANDES run per operating point: build the case, solve the power flow, trip, label.

Everything here runs inside a worker process (or in-process for ``processes = 1``) and imports
ANDES lazily, so the plugin itself imports without it.

The full-order model is an ANDES case -- ``ieee39/ieee39_full`` (GENROU + TGOV1N + IEEEX1 +
IEEEST) for ieee39-wind, ``wecc/wecc_full`` (GENROU + IEEEG1 + four exciter and two
stabiliser models) for wecc179-wind, chosen by :mod:`fscuc_andes.bases` -- with the fscuc
:class:`~fscuc.types.System` written over it, so that ``swing`` and ``andes`` simulate the same
units:

* 50 Hz (or ``system.f_nominal_hz``): ``System.freq`` and ``fn`` of every GENROU, BusFreq and
  Shunt (the device data are 60 Hz; BusFreq reports per unit of its own ``fn``).
* Each unit is the GENROU at the unit's bus: ``Sn = mva``, ``M = 2H`` (machine base),
  ``xd1``, and its TGOV1N gets ``R, T1, T2, T3`` with ``Tn = pmax_mw`` (droop on the MW rating)
  and ``VMAX = gov_pmax_pu, VMIN = 0`` (output limited to the rating); an IEEEG1 keeps its own
  turbine and takes the droop and limit (:func:`_ieeeg1`).  GENROU ``D`` stays 0:
  the case's ``d_pu`` stands in for damper windings, which GENROU models itself, and ANDES'
  ``D`` would act on absolute speed (an extra governor) rather than on speed relative to the COI.
* Static generators are rebuilt per point: a PV per online unit, and the Slack on the online,
  not-tripped unit with the most headroom (so AC losses are not added to the lost unit and the
  slack stays under its governor limit).  Offline units: ``u = 0`` on GENROU and its generator
  (on wecc, the generator stays at P = 0 holding its voltage: ``Base.hold_voltage_offline``).
* Wind farms are static PV injections (no inertia, no droop; ``synthetic_h_s``/``droop_r_pu``
  are not modelled), their voltage set-point moved to where they carry no reactive power
  before the trip (:func:`_power_flow`).  The calibration runs showed REGCA1/REECA1 diverging
  on most points, static PV on none.
* Load: ``load_mw`` spread over buses by ``network.load_share`` at each bus's own power
  factor (ieee39: MATPOWER's, :data:`fscuc_andes.bases.LOAD_QD_OVER_PD`; wecc: the file's),
  constant power in voltage on ieee39 (``PQ.p2p = 1``), constant impedance on wecc; wecc's
  net injections (HVDC terminals) stay as they are.  With ``load_damping`` the loads become
  ANDES ``FLoad`` with the frequency sensitivity of ``system.load_damping_pu`` on ``load_mw``
  (the same 1 %/1 % the swing model uses).
* A BusFreq on every bus; the trip is the case's ``Toggle`` on the unit's GENROU (never on its
  PV/Slack) at ``t_trip_s``.
"""
from __future__ import annotations

import dataclasses

import logging
import math
import sys
import time
import warnings
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np

from fscuc.system.imports.governors import ieeeg1_form
from fscuc.types import System
from fscuc_andes.bases import Base, base_of

#: Reactive capability of a wind farm's static PV, share of its rating (0.95 power factor).
WIND_Q_SHARE = 0.33

LABEL_KEYS = ("nadir_hz", "coi_nadir_hz", "rocof_hz_s", "qss_hz", "t_nadir_s")


class WallClockExceeded(BaseException):
    """Raised from the TDS step callback; a BaseException so ANDES cannot swallow it."""


class CaseMismatch(ValueError):
    """The fscuc System does not fit an ANDES case (a unit bus with no GENROU, ...)."""


def _andes():
    import andes  # noqa: PLC0415 - lazy on purpose: the plugin must import without ANDES

    # ANDES logs every failed step at ERROR; a failed sample is data here, not an error.
    andes.config_logger(stream_level=logging.CRITICAL + 1)
    logging.getLogger("andes").setLevel(logging.CRITICAL + 1)
    return andes


#: Per process: "pycode" (ANDES' generated model code), "rows" {case file: device rows},
#: "loaded" {case file: the System andes.load gave, not yet used}, "failed" (no fast path).
_CACHE: dict[str, Any] = {}


def _load(file: str):
    """``andes.load`` of a case (not set up), its device rows and the generated code cached."""
    andes = _andes()
    with warnings.catch_warnings():  # pandas deprecations inside ANDES' workbook reader
        warnings.simplefilter("ignore")
        ss = andes.load(andes.get_case(file), setup=False, no_output=True, default_config=True)
    pycode = sys.modules.get("pycode")
    if pycode is not None:
        _CACHE.setdefault("pycode", pycode)
    _CACHE.setdefault("rows", {})[file] = {name: m.as_df(vin=True).to_dict(orient="records")
                                           for name, m in ss.models.items() if m.n}
    return ss


def _fresh_system(file: str):
    """A new ANDES System of a case, not set up (a System cannot be reused across samples).

    ``andes.load`` re-parses the workbook (0.25 s for ieee39, 1.3 s for wecc) and recompiles
    the generated model code (0.2 s where .pyc files are not written) for every System.  The
    first call per process and case does that and keeps the device rows and the loaded code
    module; later calls add those rows to an empty System (0.2 s instead of 0.5-0.9 s on
    ieee39).  If that fast path fails (it uses ``codegen._expand_pycode``, not public API),
    every call uses ``andes.load``.
    """
    loaded = _CACHE.setdefault("loaded", {})
    if file in loaded:
        return loaded.pop(file)
    rows = _CACHE.get("rows", {}).get(file)
    if rows is not None and "pycode" in _CACHE and "failed" not in _CACHE:
        andes = _andes()
        try:
            ss = andes.System(no_undill=True, no_output=True, default_config=True)
            ss.codegen._expand_pycode(_CACHE["pycode"])
            ss.with_calls = True
            for model, model_rows in rows.items():
                for row in model_rows:
                    ss.add(model, dict(row))  # add() consumes its dict
            return ss
        except Exception:  # noqa: BLE001 - private ANDES API: fall back to the public one
            _CACHE["failed"] = True
    return _load(file)


def _signature(file: str) -> tuple[set, set]:
    """(bus ids, GENROU buses) of a case, for :func:`fscuc_andes.bases.base_of`."""
    rows = _CACHE.get("rows", {}).get(file)
    if rows is None:
        _CACHE.setdefault("loaded", {})[file] = _load(file)
        rows = _CACHE["rows"][file]
    return ({r["idx"] for r in rows.get("Bus", [])},
            {r["bus"] for r in rows.get("GENROU", [])})


def _base(system: System) -> Base:
    base = base_of(system, _signature)
    if base is None:
        raise CaseMismatch("no ANDES case has every bus of the System and a GENROU at each "
                           "unit's bus (known: ieee39/ieee39_full, wecc/wecc_full)")
    return base


def _set(model, name: str, uid: int, value) -> None:
    """Write a parameter of a device before ``setup`` (input values, device base)."""
    getattr(model, name).v[uid] = value


def _uid(model, name: str) -> dict:
    return {v: i for i, v in enumerate(getattr(model, name).v)}


def build_case(system: System, point: Mapping[str, Any], params: Mapping[str, Any]):
    """Return ``(ss, genrou)``: an ANDES System (set up, power flow not yet run) for one
    operating point, and the GENROU uid of each unit.

    :param point: ``commitment`` [G], ``dispatch_mw`` [G], ``wind_mw`` [W], ``load_mw``,
        ``tripped`` (unit index, or -1 for no trip).
    :raises CaseMismatch: when the System cannot be mapped onto the ANDES case.
    """
    base = _base(system)
    if params.get("load_voltage_exponent") is not None:
        base = dataclasses.replace(base, load_ap=float(params["load_voltage_exponent"]))
    ss = _fresh_system(base.file)
    units = system.units
    f0 = float(system.f_nominal_hz)
    commitment = np.asarray(point["commitment"]) > 0
    dispatch = np.asarray(point["dispatch_mw"], dtype=np.float64)
    tripped = int(point["tripped"])

    ss.config.freq = f0
    for model in (ss.GENROU, ss.BusFreq, ss.Shunt):
        for i in range(model.n):
            _set(model, "fn", i, f0)
    genrou = _genrou_of_units(ss, units, base)
    _write_units(ss, units, genrou, commitment, dispatch, base,
                 slack=_slack_unit(units, commitment, dispatch, tripped))
    _add_wind(ss, system.wind, np.asarray(point["wind_mw"], dtype=np.float64))
    injected = _spread_load(ss, system.network, float(point["load_mw"]), base)
    _add_frequency_devices(ss, system, params, f0, float(point["load_mw"]), injected,
                           base.load_ap)
    # -- the trip ------------------------------------------------------------------------------
    if ss.Toggle.n == 0:  # ieee39_full has one to reuse, wecc_full none
        ss.add("Toggle", dict(idx="FSCUC_TRIP", name="FSCUC_TRIP", u=0, model="GENROU",
                              dev=ss.GENROU.idx.v[0], t=float(params["t_trip_s"])))
    if 0 <= tripped < units.count:
        _set(ss.Toggle, "u", 0, 1)
        _set(ss.Toggle, "model", 0, "GENROU")
        _set(ss.Toggle, "dev", 0, ss.GENROU.idx.v[genrou[tripped]])
        _set(ss.Toggle, "t", 0, float(params["t_trip_s"]))
    else:
        _set(ss.Toggle, "u", 0, 0)

    ss.setup()
    return ss, np.asarray(genrou)


def _genrou_of_units(ss, units, base: Base) -> list[int]:
    """The GENROU uid at each unit's terminal bus."""
    gen_of_bus = _uid(ss.GENROU, "bus")
    genrou = []
    for g in range(units.count):
        j = gen_of_bus.get(int(units.bus[g]))
        if j is None:
            raise CaseMismatch(f"unit {units.name[g]} at bus {units.bus[g]} has no GENROU in "
                               f"{base.file}")
        genrou.append(j)
    return genrou


def _slack_unit(units, commitment: np.ndarray, dispatch: np.ndarray, tripped: int) -> int:
    """The online, not-tripped unit with the most headroom."""
    headroom = np.where(commitment, units.pmax_mw - dispatch, -np.inf)
    if 0 <= tripped < units.count:
        headroom[tripped] = -np.inf
    if not np.isfinite(headroom).any():
        raise CaseMismatch("no online unit is left to hold the slack")
    return int(np.argmax(headroom))


def _write_units(ss, units, genrou: list[int], commitment: np.ndarray, dispatch: np.ndarray,
                 case: Base, *, slack: int) -> None:
    """Units onto GENROU and the case's governors by terminal bus: the old static generators
    off, one new PV (the Slack for ``slack``) per unit, linked from its GENROU."""
    base = float(ss.config.mva)
    gov = getattr(ss, case.governor)
    gov_of_syn = _uid(gov, "syn")
    unmapped = set(range(ss.GENROU.n)) - set(genrou)
    static_data: dict[int, dict] = {}
    for model in (ss.PV, ss.Slack):
        for i in range(model.n):
            static_data[model.idx.v[i]] = {k: getattr(model, k).v[i]
                                           for k in ("Vn", "v0", "qmax", "qmin", "ra", "xs")}
            _set(model, "u", i, 0)
    for j in unmapped:
        _set(ss.GENROU, "u", j, 0)
    for g, j in enumerate(genrou):
        old = static_data[ss.GENROU.gen.v[j]]
        sg = dict(idx=f"SG_{units.name[g]}", name=f"SG_{units.name[g]}",
                  u=int(commitment[g] or case.hold_voltage_offline), bus=int(units.bus[g]),
                  Sn=float(units.mva[g]),
                  Vn=old["Vn"], p0=dispatch[g] / base, q0=0.0, v0=old["v0"],
                  pmax=units.pmax_mw[g] / base, pmin=0.0, qmax=old["qmax"],
                  qmin=old["qmin"], ra=old["ra"], xs=old["xs"])
        # ss.add consumes its dict: pass copies
        ss.add("Slack", dict(sg, a0=0.0)) if g == slack else ss.add("PV", dict(sg))
        _set(ss.GENROU, "gen", j, sg["idx"])
        _set(ss.GENROU, "u", j, int(commitment[g]))
        _set(ss.GENROU, "Sn", j, float(units.mva[g]))
        _set(ss.GENROU, "M", j, 2.0 * float(units.h_s[g]))
        _set(ss.GENROU, "D", j, 0.0)
        _set(ss.GENROU, "xd1", j, float(units.xd1_pu[g]))
        k = gov_of_syn.get(ss.GENROU.idx.v[j])
        if k is not None:
            GOVERNORS[case.governor](gov, k, units, g, base)


def _tgov1n(gov, k: int, units, g: int, base_mva: float) -> None:
    """The case's TGOV1 form as it is, droop and limit on the MW rating (Tn = Pmax)."""
    _set(gov, "Tn", k, float(units.pmax_mw[g]))
    _set(gov, "R", k, float(units.gov_r_pu[g]))
    _set(gov, "T1", k, float(units.gov_t1_s[g]))
    _set(gov, "T2", k, float(units.gov_t2_s[g]))
    _set(gov, "T3", k, float(units.gov_t3_s[g]))
    _set(gov, "VMAX", k, float(units.gov_pmax_pu[g]))
    _set(gov, "VMIN", k, 0.0)


class _Inputs:
    """A model's parameter values before setup under the ``.vin`` name ``ieeeg1_form`` reads."""

    def __init__(self, model):
        self.model = model

    def __getattr__(self, name):
        return SimpleNamespace(vin=getattr(self.model, name).v)


def _ieeeg1(gov, k: int, units, g: int, base_mva: float) -> None:
    """The full-order IEEEG1 keeps its time constants and stage fractions (the case's TGOV1
    form must be their reduction, else the two simulators would model different turbines)
    and takes the case's droop and output limit on the MW rating (Tn = Pmax).

    The valve rate limits UO/UC are per unit of the governor base per second (PSS/E), but
    ANDES converts K and PMAX to the system base and not UO/UC (no ``power=True``): as
    shipped, wecc_full's UO = 1 would open every valve at 100 MW/s, a 2-GW unit's at 5 % of its
    rating per second (measured: a 4.1-GW trip's nadir 0.64 Hz deeper, 48.33 against 48.97
    Hz).  They are written in system pu: the source's rate times its base over base_mva."""
    pmax, mva = float(units.pmax_mw[g]), float(units.mva[g])
    src = float(gov.Tn.v[k]) or mva  # the source's governor base (Tn, else the machine's)
    red = ieeeg1_form("IEEEG1", _Inputs(gov), k, src, "")
    case = (float(units.gov_t1_s[g]), float(units.gov_t2_s[g]), float(units.gov_t3_s[g]))
    own = None if red is None else (red.t1_s, red.t2_s, red.t3_s)
    if own is None or not np.allclose(case, own, rtol=1e-6):
        raise CaseMismatch(f"unit {units.name[g]}: gov_t1_s, gov_t2_s, gov_t3_s = {case} are "
                           f"not the reduction {own} of its IEEEG1, which andes keeps")
    for name in ("UO", "UC"):
        _set(gov, name, k, float(getattr(gov, name).v[k]) * src / base_mva)
    _set(gov, "Tn", k, pmax)
    _set(gov, "K", k, 1.0 / float(units.gov_r_pu[g]))
    _set(gov, "PMAX", k, float(units.gov_pmax_pu[g]))
    _set(gov, "PMIN", k, 0.0)


GOVERNORS = {"TGOV1N": _tgov1n, "IEEEG1": _ieeeg1}


def _add_wind(ss, wind, wind_mw: np.ndarray) -> None:
    """Wind farms: static PV, no inertia."""
    base = float(ss.config.mva)
    bus_uid = _uid(ss.Bus, "idx")
    for w in range(len(wind.name)):
        b = int(wind.bus[w])
        cap = float(wind.capacity_mw[w])
        ss.add("PV", dict(idx=f"WIND_{wind.name[w]}", name=f"WIND_{wind.name[w]}", bus=b,
                          Sn=cap, Vn=ss.Bus.Vn.v[bus_uid[b]], p0=wind_mw[w] / base, q0=0.0,
                          v0=1.0, pmax=cap / base, pmin=0.0, qmax=WIND_Q_SHARE * cap / base,
                          qmin=-WIND_Q_SHARE * cap / base))


def _spread_load(ss, net, load_mw: float, case: Base) -> float:
    """Load over the buses by share, at each bus's own power factor (the case's table, else
    the file's PQ); with ``case.keep_injections`` the file's injections stay as they are and
    the loads carry them too.  Returns the MW injected that way."""
    base = float(ss.config.mva)
    bus_uid = _uid(ss.Bus, "idx")
    pq_of_bus = _uid(ss.PQ, "bus")  # one PQ per bus in ieee39_full and wecc_full
    n_pq = ss.PQ.n
    ratio, mean = _load_q(ss, case)
    kept = {i for i in range(n_pq) if case.keep_injections and ss.PQ.p0.v[i] < 0}
    injected = -sum(float(ss.PQ.p0.v[i]) for i in kept) * base
    load_bus_mw = (load_mw + injected) * np.asarray(net.load_share, dtype=np.float64)
    used = set(kept)
    for b, p_mw in zip(net.bus, load_bus_mw):
        b = int(b)
        q_mvar = ratio.get(b, mean) * p_mw
        i = pq_of_bus.get(b)
        if i in kept:
            continue
        if i is not None:
            used.add(i)
            _set(ss.PQ, "p0", i, p_mw / base)
            _set(ss.PQ, "q0", i, q_mvar / base)
        elif p_mw > 0:
            ss.add("PQ", dict(idx=f"PQ_bus{b}", name=f"PQ_bus{b}", bus=b,
                              Vn=ss.Bus.Vn.v[bus_uid[b]], p0=p_mw / base, q0=q_mvar / base))
    for i in set(range(n_pq)) - used:
        _set(ss.PQ, "u", i, 0)
    z = case.load_ap / 2.0  # constant power (0) or constant impedance (2)
    ss.PQ.config.p2p, ss.PQ.config.p2i, ss.PQ.config.p2z = 1.0 - z, 0.0, z
    return injected


def _load_q(ss, case: Base) -> tuple[Mapping[int, float], float]:
    """Q/P by bus and the ratio elsewhere: the case's table, else the file's positive loads."""
    if case.q_over_p is not None:
        return case.q_over_p, float(case.q_ratio_mean)
    pos = [(int(b), float(p), float(q)) for b, p, q in zip(ss.PQ.bus.v, ss.PQ.p0.v, ss.PQ.q0.v)
           if p > 0]
    mean = sum(q for _, _, q in pos) / sum(p for _, p, _ in pos)
    return {b: q / p for b, p, q in pos}, mean


def _add_frequency_devices(ss, system: System, params: Mapping[str, Any], f0: float,
                           load_mw: float, injected_mw: float, ap: float) -> None:
    """A BusFreq on every bus; frequency-dependent loads (FLoad) with ``load_damping``, their
    exponent scaled so the relief in MW per Hz is the case's on ``load_mw`` although the loads
    also carry ``injected_mw`` (the injections themselves stay constant)."""
    have = set(ss.BusFreq.bus.v)
    for b in ss.Bus.idx.v:
        if b not in have:
            ss.add("BusFreq", dict(idx=f"BF_{b}", name=f"BF_{b}", bus=b, Tf=0.02, Tw=0.02,
                                   fn=f0))
    if params["load_damping"] and system.load_damping_pu:
        bp = float(system.load_damping_pu)
        if injected_mw:
            bp *= load_mw / (load_mw + injected_mw)
        for i in range(ss.PQ.n):
            if ss.PQ.u.v[i] and ss.PQ.p0.v[i] >= 0:
                ss.add("FLoad", dict(idx=f"FL_{ss.PQ.idx.v[i]}", pq=ss.PQ.idx.v[i],
                                     kp=100.0, kq=100.0, ap=ap, aq=2.0, bp=bp, bq=0.0))


def _unconverged(reason: str, wall_s: float, t_end: float = math.nan) -> dict:
    out = {k: math.nan for k in LABEL_KEYS}
    out.update(nadir_bus=-1, converged=False, wall_s=wall_s, reason=reason, t_end_s=t_end)
    return out


def simulate_point(system: System, point: Mapping[str, Any],
                   params: Mapping[str, Any]) -> dict:
    """Simulate one operating point; never raises (a failure is ``converged=False``)."""
    start = time.perf_counter()
    deadline = start + float(params["timeout_s"])
    try:
        return _simulate(system, point, params, start, deadline)
    except WallClockExceeded:
        return _unconverged("timeout", time.perf_counter() - start)
    except CaseMismatch as exc:
        return _unconverged(f"case: {exc}", time.perf_counter() - start)
    except Exception as exc:  # noqa: BLE001 - any solver failure is an unconverged sample
        return _unconverged(f"{type(exc).__name__}: {exc}", time.perf_counter() - start)


def _simulate(system, point, params, start, deadline) -> dict:
    tripped = int(point["tripped"])
    commitment = np.asarray(point["commitment"]) > 0
    if 0 <= tripped < len(commitment) and not commitment[tripped]:
        return _unconverged("tripped unit is offline", time.perf_counter() - start)
    ss, genrou = build_case(system, point, params)
    if time.perf_counter() > deadline:
        raise WallClockExceeded
    if not _power_flow(ss, system):
        return _unconverged("power flow", time.perf_counter() - start)

    f0 = float(system.f_nominal_hz)
    t_trip = float(params["t_trip_s"])
    tstep = float(params["tstep_s"])
    t_end = float(params["t_end_s"])

    def guard(_t, _system):
        if time.perf_counter() > deadline:
            raise WallClockExceeded

    tds = ss.TDS
    tds.config.tstep = tstep
    tds.config.criteria = 0  # ANDES' angle check counts the tripped machine; ours does not
    tds.config.no_tqdm = 1
    tds.callpert = guard

    # Machines that stay: online and not tripped; COI weights M·Sn (kinetic energy, M = 2H).
    stay = np.zeros(ss.GENROU.n, dtype=bool)
    stay[genrou[commitment]] = True
    if 0 <= tripped < len(commitment):
        stay[genrou[tripped]] = False
    weight = np.asarray(ss.GENROU.M.v) * stay  # system base already includes Sn
    bus_f = np.asarray(ss.BusFreq.bus.v)
    bus_keep = np.ones(len(bus_f), dtype=bool)
    if 0 <= tripped < len(commitment):
        bus_keep &= bus_f != system.units.bus[tripped]

    # Run to t_trip + min_after_trip_s, then on in steps while the frequency still falls.
    tf = t_end
    if params["stop_after_nadir"]:
        tf = min(t_end, t_trip + float(params["min_after_trip_s"]))
    while True:
        tds.config.tf = _on_grid(tf, tstep)
        tds.run(no_summary=True)
        if tds.busted:
            return _unconverged(f"tds: {tds.err_msg}", time.perf_counter() - start,
                                float(ss.dae.t))
        res = _labels(ss, f0, t_trip, weight, bus_f, bus_keep, params, tripped >= 0)
        if res["reason"]:
            return _unconverged(res["reason"], time.perf_counter() - start, float(ss.dae.t))
        if tf >= t_end - 1e-9 or (params["stop_after_nadir"] and res["nadir_passed"]):
            break
        tf = min(t_end, tf + float(params["extend_s"]))
    res.pop("nadir_passed")
    if params["qss"] == "equilibrium":
        res["qss_hz"] = f0 * (1.0 + equilibrium_w(ss, system, point, genrou, stay, params))
    res.update(converged=True, wall_s=time.perf_counter() - start, t_end_s=float(ss.dae.t))
    return res


def equilibrium_w(ss, system, point, genrou, stay, params) -> float:
    """Settled speed deviation (pu) after the trip, from the static balance of the model.

    Each remaining governor gives ``min(Tn/R · x, VMAX·Tn − Pm0)`` for a speed drop ``x``
    (TGOV1N is a pure droop in steady state), loads relieve ``D_load · P_load · x``; solve
    ``sum = P_lost`` (monotone, so bisection).  ``Pm0`` is the machine's power-flow output (the
    slack carries the AC losses); voltage and loss changes after the trip are neglected.
    """
    units = system.units
    tripped = int(point["tripped"])
    if not 0 <= tripped < units.count:
        return 0.0
    base = float(ss.config.mva)
    pm0 = np.asarray(ss.GENROU.tm0.v) * base  # initial mechanical power, MW
    p_lost = float(pm0[genrou[tripped]])
    j = genrou
    on = stay[j]
    k = np.where(on, units.pmax_mw / units.gov_r_pu, 0.0)
    head = np.where(on, np.maximum(units.gov_pmax_pu * units.pmax_mw - pm0[j], 0.0), 0.0)
    lin = system.load_damping_pu * float(point["load_mw"]) if params["load_damping"] else 0.0

    def relief(x):
        return np.minimum(k * x, head).sum() + lin * x

    lo, hi = 0.0, 1.0
    if relief(hi) < p_lost:
        return -hi  # cannot settle within 100 % speed drop; the run says what happens
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if relief(mid) < p_lost else (lo, mid)
    return -0.5 * (lo + hi)


def _power_flow(ss, system: System, iterations: int = 2) -> bool:
    """Solve the power flow with each wind farm's voltage set-point at its bus's own voltage.

    A wind PV held at a fixed 1.0 pu fights the neighbouring generators' set-points (up to
    600 Mvar absorbed at bus 10).  Newton steps on the set-points, with dQ/dV from one
    perturbed power flow per farm (farms 2 and 25 are strongly coupled, so the full matrix),
    bring every farm's reactive output to about zero: unity power factor before the trip,
    voltage support after it.  About 8 power flows of ~10 ms each.
    """
    ss.PFlow.run()
    idx = [f"WIND_{name}" for name in system.wind.name]
    if not ss.PFlow.converged or not idx:
        return bool(ss.PFlow.converged)

    def q_at(v):
        ss.PV.set("v0", idx, v)
        ss.PFlow.run()
        return np.asarray(ss.PV.get("q", idx), dtype=np.float64) if ss.PFlow.converged else None

    v = np.asarray(ss.PV.get("v0", idx), dtype=np.float64)
    q = np.asarray(ss.PV.get("q", idx), dtype=np.float64)
    step = 0.005
    jac = np.empty((len(idx), len(idx)))
    for k in range(len(idx)):
        qk = q_at(v + step * np.eye(len(idx))[k])
        if qk is None:
            return q_at(v) is not None  # keep the plain solution
        jac[:, k] = (qk - q) / step
    for _ in range(iterations):
        try:
            v_new = np.clip(v - np.linalg.solve(jac, q), 0.9, 1.1)
        except np.linalg.LinAlgError:
            break
        q_new = q_at(v_new)
        if q_new is None:
            break
        v, q = v_new, q_new
    else:
        return True  # the last power flow solved is the one at v
    return q_at(v) is not None


def _on_grid(t: float, tstep: float) -> float:
    """ANDES reports success only if the run ends exactly on tf: keep tf on the step grid."""
    return round(t / tstep) * tstep


def _labels(ss, f0, t_trip, weight, bus_f, bus_keep, params, has_trip) -> dict:
    ts = ss.dae.ts
    ts.unpack()
    t = np.asarray(ts.t)
    f_bus = ts.y[:, ss.BusFreq.f.a] * f0  # BusFreq is per unit of its own fn (= f0)
    omega = ts.x[:, ss.GENROU.omega.a]
    delta = ts.x[:, ss.GENROU.delta.a]
    f_coi = (omega @ weight) / weight.sum() * f0
    out = {"reason": ""}
    if not (np.isfinite(f_bus).all() and np.isfinite(f_coi).all()):
        out["reason"] = "non-finite state"
        return out
    if np.abs(f_coi - f0).max() > float(params["diverged_hz"]):
        out["reason"] = "frequency outside the divergence band"
        return out
    stay = weight > 0
    if stay.sum() > 1:
        d = delta[:, stay] - delta[:1, stay]  # angle swings from the pre-trip state
        spread = np.degrees(d.max(axis=1) - d.min(axis=1))
        if spread.max() > float(params["out_of_step_deg"]):
            out["reason"] = "loss of synchronism"
            return out

    # The label: minimum over buses after the trip; the tripped unit's bus is left out, and
    # the first spike_s after the trip too (every bus angle jumps when the machine drops out,
    # and the BusFreq derivative shows that jump as a one-step spike on neighbouring buses).
    after = t >= t_trip
    window = t > t_trip + float(params["spike_s"])
    fb = np.where(window[:, None] & bus_keep[None, :], f_bus, np.inf)
    k, j = np.unravel_index(np.argmin(fb), fb.shape)
    out["nadir_hz"] = float(fb[k, j])
    out["nadir_bus"] = int(bus_f[j])
    out["t_nadir_s"] = float(t[k] - t_trip) if has_trip else 0.0
    coi_after = f_coi[after]
    out["coi_nadir_hz"] = float(coi_after.min())
    # RoCoF: COI slope over the first rocof_window_s (the ANDES steps are too coarse and the
    # electrical transient too fast for an instantaneous derivative).
    w = float(params["rocof_window_s"])
    out["rocof_hz_s"] = float((np.interp(t_trip + w, t, f_coi) - f0) / w)
    out["qss_hz"] = float(f_coi[-1])  # replaced by the equilibrium when qss = "equilibrium"
    # Nadir passed: the bus minimum is at least hold_s old and the COI is rising again.
    t_last = float(t[-1])
    tail = t >= t_last - 0.25
    rising = bool(f_coi[tail][-1] >= f_coi[tail][0])
    out["nadir_passed"] = bool(t[k] <= t_last - float(params["hold_s"]) and rising)
    return out
