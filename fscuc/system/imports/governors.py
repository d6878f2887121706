"""Source turbine-governors in the case format's TGOV1 form (droop R, valve lag T1, turbine
lead T2 / lag T3, output limit VMAX), still on the governor's own base.

TGOV1-type models map one to one.  IEEEG1 (a steam turbine with up to four stages) is reduced
so the response keeps its mean delay: the governor lead-lag, valve servo and steam chest
become one lag ``T1 - T2 + T3 + T4``; the turbine stages become a lead-lag whose lag is the
cumulative delay ``T5 + T6 + T7`` up to the last stage that carries power and whose lead
makes the mean delay of the stage fractions ``K1..K8`` equal.
"""
from __future__ import annotations

from fscuc.system.imports.grid import Governor


def tgov1_form(name: str, model, i: int, base_mva: float, tag: str) -> Governor | None:
    """TGOV1, TGOV1N, TGOV1DB: the parameters as they are (``.vin``: on the governor base)."""
    r, t1, t2, t3, vmax = (float(getattr(model, p).vin[i]) for p in ("R", "T1", "T2", "T3",
                                                                     "VMAX"))
    if r <= 0 or t1 <= 0 or t3 <= 0 or t2 < 0 or vmax <= 0:
        return None
    col = (lambda p: f"{tag} {name} {p}") if tag == "[D]" else (lambda p: f"{tag} {name}.{p}")
    return Governor(name, base_mva, r, t1, t2, t3, vmax,
                    {"r_pu": col("R"), "t1_s": col("T1"), "t2_s": col("T2"),
                     "t3_s": col("T3"), "vmax_pu": col("VMAX")})


def ieeeg1_form(name: str, model, i: int, base_mva: float, tag: str) -> Governor | None:
    """IEEEG1 reduced to the TGOV1 form with the same mean delay (module docstring)."""
    v = {p: float(getattr(model, p).vin[i]) for p in (
        "K", "T1", "T2", "T3", "T4", "T5", "T6", "T7", "PMAX",
        "K1", "K2", "K3", "K4", "K5", "K6", "K7", "K8")}
    total = sum(v[f"K{k}"] for k in range(1, 9))
    if v["K"] <= 0 or total <= 0 or v["PMAX"] <= 0:
        return None
    share = [(v[f"K{2 * s + 1}"] + v[f"K{2 * s + 2}"]) / total for s in range(4)]
    delay = [0.0, v["T5"], v["T5"] + v["T6"], v["T5"] + v["T6"] + v["T7"]]
    lag = max((dl for sh, dl in zip(share, delay) if sh > 0), default=0.0)
    mean = sum(sh * dl for sh, dl in zip(share, delay))
    t1 = max(v["T1"] - v["T2"], 0.0) + v["T3"] + v["T4"]
    if t1 <= 0:
        return None
    sep = " " if tag == "[D]" else "."
    if lag > 0:
        t2, t3 = lag - mean, lag
        turbine = f"{tag} {name}{sep}K1..K8, T5..T7 (lead-lag of the same mean delay)"
    else:  # no stage after the steam chest carries power: a flat turbine (lead = lag)
        t2 = t3 = 1.0
        turbine = f"{tag} {name}{sep}T5..T7 carry no power: lead = lag (no reheat)"
    return Governor(name, base_mva, 1.0 / v["K"], t1, t2, t3, v["PMAX"], {
        "r_pu": f"{tag} {name}{sep}1/K",
        "t1_s": f"{tag} {name}{sep}T1 - T2 + T3 + T4 (one lag)",
        "t2_s": turbine, "t3_s": turbine, "vmax_pu": f"{tag} {name}{sep}PMAX"})
