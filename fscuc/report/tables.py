"""The report's tables as plain rows, shared by the terminal and Markdown renderers."""
from __future__ import annotations

from typing import Any

from fscuc.report.data import ReportData, fmt, pareto, risk


def header_lines(d: ReportData) -> list[str]:
    st, run = d.study, d.run
    lines = [f"study {st['name']!r}  hash {st['study_hash']}  seed {st['seed']}  "
             f"limit {st['limit_hz']} Hz  file {st['path']}"]
    if run:
        lines.append(f"run {run['run_id']} ({run['status']}, {run['started_at']:%Y-%m-%d %H:%M}) "
                     f"fscuc {run['fscuc_version']}")
    if d.dataset:
        ds = d.dataset
        lines.append(
            f"dataset {ds['dataset_key']}: {ds['n_samples']} samples of {ds['n_points']} points "
            f"({ds['contingencies']}), {ds['n_converged']} converged, simulator "
            f"{ds['simulator']} {ds['simulator_version']}; nadir {fmt(ds['min_nadir'], '.3f')}–"
            f"{fmt(ds['max_nadir'], '.3f')} Hz, {fmt(100 * (ds['share_below'] or 0), '.1f')} % "
            f"below the limit; {fmt(ds['wall_s'], '.1f')} s")
    for b in d.security_costs:
        if b["bound"] is None:
            continue
        extra = "" if b["extra_frac"] is None else \
            f"{100 * b['extra_frac']:+.2f} % over the no-constraint day, "
        lines.append(f"security costs at least {extra}${b['bound']:,.0f} by {b['simulator']} "
                     f"({b['criterion']}, {b['target_hz']:g} Hz; `fscuc security-cost`, a "
                     f"search of each hour, not a proof)")
        over = [f"{c['item']} {100 * (c['objective'] - b['bound']) / b['baseline']:+.2f} "
                f"({_hours_by(c, b['simulator'])})" for c in d.cases
                if c.get("objective") is not None and b["baseline"]]
        if over:
            lines.append("  each case's cost over it, in % of the no-constraint day "
                         f"(violation hours by {b['simulator']}): " + ", ".join(over))
    return lines


def _validation_by(c: dict[str, Any], simulator: str) -> dict[str, Any] | None:
    """Case ``c``'s validation by ``simulator`` (None: not validated by it)."""
    return next((v for v in c["validations"] if v["simulator"] == simulator), None)


def _hours_by(c: dict[str, Any], simulator: str) -> str:
    v = _validation_by(c, simulator)
    return "not validated" if v is None else f"{v['violation_hours']} h"


def _below_the_bound(d: ReportData) -> list[str]:
    """A case the bound's simulator finds secure (no violation, no unchecked hour, the same
    criterion and limit) that costs less than the bound: the hour search missed cheaper
    secure dispatches, so the bound is not one."""
    out = []
    for b in d.security_costs:
        for c in d.cases:
            v = _validation_by(c, b["simulator"])
            if b["bound"] is None or c.get("objective") is None or v is None or \
                    v["violation_hours"] or v["unchecked_hours"] or \
                    v["criterion"] != b["criterion"] or v["limit_hz"] != b["target_hz"]:
                continue
            if c["objective"] < b["bound"] - 1e-6 * abs(b["bound"]):
                out.append(f"case {c['item']!r} is secure by {b['simulator']} at "
                           f"${c['objective']:,.0f}, below the security-cost bound "
                           f"${b['bound']:,.0f}: the bound's hour search missed a cheaper "
                           f"secure dispatch")
    return out


PREDICTOR_COLUMNS = ["predictor", "type", "loss", "hidden", "margin Hz", "conservative %",
                     "MAE Hz", "R²", "false-secure %", "false-alarm %", "max over Hz",
                     "train s", "params"]


def _loss_label(m: dict[str, Any]) -> str:
    import json

    if not m.get("loss"):
        return "-"
    p = json.loads(m.get("loss_params") or "{}")
    if "c_plus" in p and "c_minus" in p:
        return f"{m['loss']} C+/C-={p['c_plus'] / p['c_minus']:g}"
    if "tau" in p:
        return f"{m['loss']} τ={p['tau']:g}"
    return m["loss"]


def predictor_rows(d: ReportData) -> list[list[str]]:
    rows = []
    for m in d.models:
        pct = lambda v: fmt(None if v is None else 100 * v, ".2f")  # noqa: E731
        rows.append([m["item"], m["predictor"], _loss_label(m),
                     str(list(m["hidden"])) if m["hidden"] is not None else "-",
                     fmt(m["margin_hz"], ".4f"), pct(m["conservative_share"]),
                     fmt(m["mae_hz"], ".4f"), fmt(m["r2"], ".4f"), pct(m["false_secure_rate"]),
                     pct(m["false_alarm_rate"]), fmt(m["max_over_prediction_hz"], ".3f"),
                     fmt(m["train_s"], ".1f"), str(m["n_parameters"])])
    return rows


CASE_COLUMNS = ["case", "round", "predictor", "criterion", "formulation", "status", "UC cost $",
                "vs base", "gap %", "solve s", "1st inc s", "binaries", "folded", "exact err"]
SECURITY_COLUMNS = ["case", "mean KE GW·s", "shed MWh", "min pred", "false-secure %",
                    "coverage %", "viol. hours (sim)", "violations (sim)", "near ties",
                    "min nadir Hz (sim)"]


def _baseline(d: ReportData):
    return next((c for c in d.cases if c["item"] == d.baseline_case), None)


def _vs_base(d: ReportData, objective: float | None) -> str:
    base = _baseline(d)
    if base and base["objective"] and objective is not None:
        return f"{100 * (objective / base['objective'] - 1):+.2f} %"
    return "-"


def _gap(gap: float | None) -> str:
    return fmt(None if gap is None else 100 * gap, ".3f")


def round_cell(c: dict[str, Any]) -> str:
    """``2/3``: the case's results are its closed loop's round 2 of 3 planned."""
    return f"{c['round']}/{c['rounds_planned']}" if c.get("rounds_planned") else "-"


def case_rows(d: ReportData) -> list[list[str]]:
    rows = []
    for c in d.cases:
        crit = c["criterion"] if c["model_key"] else "-"
        form = f"{c['formulation']}/{c['backend']}" if c["model_key"] else c["backend"]
        rows.append([c["item"], round_cell(c), c["predictor_name"], crit, form, c["status"],
                     fmt(c["objective"], ",.0f"), _vs_base(d, c["objective"]), _gap(c["gap"]),
                     fmt(c["wall_s"], ".1f"), fmt(c["first_incumbent_s"], ".1f"),
                     str(c["n_binaries"]), str(c["neurons_folded"]),
                     fmt(c["exactness_err"], ".1e")])
    return rows


# -- closed loops ----------------------------------------------------------------------------

LOOP_COLUMNS = ["round", "added points", "prev MAE Hz", "prev bias Hz", "back-off", "pinned",
                "UC cost $",
                "vs base", "gap %", "solve s", "viol. hours (sim)", "min nadir Hz (sim)",
                "loop s", "train s", "round s"]


def loop_cases(d: ReportData) -> list[dict[str, Any]]:
    return [c for c in d.cases if c.get("rounds_planned")]


def loop_title(c: dict[str, Any]) -> str:
    return (f"Closed loop {c['item']!r} by round (prev MAE/bias: round r-1's model on the "
            f"points added from its schedule, predicted - true; round s = loop + train + solve)")


def _round_s(r: dict[str, Any]) -> float | None:
    parts = [r["loop"]["wall_s"] if r["loop"] else None, r["train_s"], r["wall_s"]]
    parts = [x for x in parts if x is not None]
    return sum(parts) if parts else None


def _join(vals: list[dict[str, Any]], f) -> str:
    return "; ".join(f(v) for v in vals) or "-"


def loop_rows(d: ReportData, c: dict[str, Any]) -> list[list[str]]:
    rows = []
    for r in c["rounds"]:
        lp, vals = r["loop"] or {}, r["validations"]
        rows.append([str(r["round"]), fmt(lp.get("n_points")),
                     fmt(lp.get("prev_mae_hz"), ".4f"), fmt(lp.get("prev_bias_hz"), "+.4f"),
                     _backoff_cell(r.get("backoff_hz")), _pinned_cell(r.get("pinned_hours")),
                     fmt(r["objective"], ",.0f"), _vs_base(d, r["objective"]), _gap(r["gap"]),
                     fmt(r["wall_s"], ".1f"), _join(vals, _hours_cell),
                     _join(vals, lambda v: fmt(v["min_nadir_hz"], ".3f")),
                     fmt(lp.get("wall_s"), ".1f"), fmt(r["train_s"], ".1f"),
                     fmt(_round_s(r), ".1f")])
    return rows


def _backoff_cell(backoff_hz: list[float] | None) -> str:
    """The round's per-hour back-off (``[uc] backoff_hz``): ``3 h, max 0.042 Hz``."""
    b = [x for x in (backoff_hz or []) if x > 0]
    return f"{len(b)} h, max {max(b):.3f} Hz" if b else "-"


def _pinned_cell(hours: list[int] | None) -> str:
    """The round's hours pinned to a simulator-verified point (``[uc] pinned``)."""
    return f"{len(hours)} h" if hours else "-"


def loop_summary(c: dict[str, Any]) -> str:
    """How the case's loop ended, in how many rounds and at what cost in time."""
    k, planned = c["round"], c["rounds_planned"]
    # every round's time, and the checks after the final round (the converged one)
    total = sum(_round_s(r) or 0.0 for r in c["rounds"])
    total += sum(row["wall_s"] or 0.0 for r, row in c["loops"].items() if row and r > k)
    plural = lambda n: f"{n} round{'' if n == 1 else 's'}"  # noqa: E731
    spent = f"{total:.1f} s in all"
    if c["loop_converged"]:
        check = c["loop_check"]
        what = "no violation" if not check.get("target_margin_hz") else \
            f"no trip below the limit + {check['target_margin_hz']:g} Hz"
        by = " and ".join(check.get("check_simulators") or [check["simulator"]])
        return f"converged: round {k}'s schedule has {what} by {by} ({plural(k)}, {spent})"
    after = plural(k) if k == planned else f"{k} of {planned} rounds"
    vals = c["validations"]
    if c["objective"] is None:
        return f"not converged after {after}: round {k} has no schedule ({c['status']}; {spent})"
    if not vals:
        return f"not converged after {after}: round {k}'s schedule is not validated ({spent})"
    if not any(v["violation_hours"] or v["unchecked_hours"] for v in vals):
        sims = ", ".join(v["simulator"] for v in vals)
        return (f"not converged after {after}, but round {k}'s schedule has no violation by "
                f"{sims} (its validation: the loop had no round left to check it; {spent})")
    left = [f"{v['violation_hours']}" for v in vals]
    n = vals[0]["violation_hours"]
    left[0] += " violation hour remains" if n == 1 else " violation hours remain"
    left = [f"{x} ({v['simulator']}{_unchecked(v['unchecked_hours'])})"
            for x, v in zip(left, vals)]
    return f"not converged after {after}: {'; '.join(left)}; {spent}"


def _unchecked(n: int) -> str:
    return f", {n} unchecked" if n else ""


def _hours_cell(v: dict[str, Any]) -> str:
    """Violation hours of the simulated hours, e.g. ``9/24, 3 unchecked (sfr)``: an
    unchecked hour is counted neither way."""
    return (f"{v['violation_hours']}/{v['n_hours']}{_unchecked(v['unchecked_hours'])} "
            f"({v['simulator']})")


def _checks_cell(v: dict[str, Any]) -> str:
    return f"{v['violations']}/{v['n_checks']}{_unchecked(v['n_unconverged'])}"


def security_rows(d: ReportData) -> list[list[str]]:
    rows = []
    for c in d.cases:
        vals = c["validations"]
        join = lambda f: _join(vals, f)  # noqa: E731
        fs = c["false_secure_rate"]
        rows.append([c["item"], fmt(c["mean_ke_gws"], ".1f"), fmt(c["shed_mwh"], ".0f"),
                     fmt(c["min_predicted"], ".3f"), fmt(None if fs is None else 100 * fs, ".2f"),
                     fmt(None if c.get("coverage") is None else 100 * c["coverage"], ".0f"),
                     join(_hours_cell), join(_checks_cell),
                     join(lambda v: str(v.get("near_tie_trips") or 0)
                          if v.get("criterion") == "largest-unit" else "-"),
                     join(lambda v: fmt(v["min_nadir_hz"], ".3f"))])
    return rows


def tradeoff_rows(d: ReportData) -> tuple[list[str], list[list[str]]]:
    """Each case as a point: risk (simulated violations, unchecked counted as violations)
    against cost and solve time; a case of unknown risk is on no Pareto front."""
    pts, rows = [], []
    for c in d.cases:
        if c["objective"] is None:
            continue
        value, text = risk(d, c)
        pts.append((c["objective"], value))
        rows.append([c["item"], fmt(c["objective"], ",.0f"), fmt(c["wall_s"], ".1f"), text,
                     fmt(None if c["false_secure_rate"] is None else 100 * c["false_secure_rate"],
                         ".2f")])
    for row, front in zip(rows, pareto(pts)):
        row.append("★" if front else "")
    return (["case", "UC cost $", "solve s", "simulated violations", "false-secure %",
             "Pareto"], rows)


def contradictions(d: ReportData) -> list[str]:
    """Plain statements where the stored results contradict the paper's claims."""
    out = []
    base = _baseline(d)
    if base and base["validations"]:
        v = base["validations"][0]
        if v["violation_hours"] == 0 and not v["unchecked_hours"]:
            out.append(f"baseline {base['item']!r} has no simulated violation hour: the "
                       "frequency constraint is not binding on this day")
    out += _unchecked_notes(d)
    for c in d.cases:
        if base is None or c is base or c["mean_ke_gws"] is None or base["mean_ke_gws"] is None:
            continue
        if c["mean_ke_gws"] < base["mean_ke_gws"]:
            out.append(f"case {c['item']!r} commits less kinetic energy than the baseline")
    out += _asymmetric_not_safer(d)
    out += _below_the_bound(d)
    return out


def _asymmetry(m: dict[str, Any]) -> float | None:
    """C+/C- of a lin-lin or quad-quad loss (> 1 penalises over-predicting the nadir more),
    1 for MSE and MAE, None for anything else."""
    import json

    if m.get("loss") in ("mse", "mae"):
        return 1.0
    p = json.loads(m.get("loss_params") or "{}")
    if "c_plus" in p and "c_minus" in p and p["c_minus"]:
        return float(p["c_plus"]) / float(p["c_minus"])
    return None


def _unchecked_notes(d: ReportData) -> list[str]:
    """Every case with hours the simulator did not check: not shown as secure anywhere."""
    return [f"case {c['item']!r}: {v['unchecked_hours']} of {v['n_hours']} hour(s) unchecked "
            f"by {v['simulator']} (unconverged): counted neither secure nor violated; its "
            f"violations are a lower bound" for c in d.cases for v in c["validations"]
            if v["unchecked_hours"]]


def _violation_hours(c: dict[str, Any]) -> int | None:
    vals = c.get("validations") or []
    return vals[0]["violation_hours"] if vals else None


def _unchecked_hours(c: dict[str, Any]) -> int:
    vals = c.get("validations") or []
    return vals[0]["unchecked_hours"] if vals else 0


def _asymmetric_not_safer(d: ReportData) -> list[str]:
    """The paper's Fig. 5: an asymmetric loss (C+/C- > 1) gives a schedule with no more
    simulated violation hours than the symmetric one.  Compared only between cases whose
    predictors differ in the loss alone (same plugin, layers and margin)."""
    models = {m["model_key"]: m for m in d.models + d.round_models}
    out = []
    for a in d.cases:
        ma = models.get(a.get("model_key"))
        ra = _asymmetry(ma) if ma else None
        if ra is None or ra <= 1.0 or _violation_hours(a) is None:
            continue
        for s in d.cases:
            ms = models.get(s.get("model_key"))
            if not ms or _asymmetry(ms) != 1.0 or _violation_hours(s) is None:
                continue
            if any(ma.get(k) != ms.get(k) for k in ("predictor", "hidden", "margin_kind")):
                continue
            # s's unchecked hours may be violations: only a sure excess is stated
            if _violation_hours(a) > _violation_hours(s) + _unchecked_hours(s):
                out.append(f"case {a['item']!r} (asymmetric loss, {_loss_label(ma)}) has more "
                           f"simulated violation hours ({_violation_hours(a)}) than "
                           f"{s['item']!r} ({_loss_label(ms)}, {_violation_hours(s)}): the "
                           "paper's Fig. 5 has the asymmetric loss the more secure")
    return out


FIDELITY_COLUMNS = ["points", "simulator", "vs reference", "n", "both converged", "MAE Hz",
                    "bias Hz", "max |err| Hz", "corr"]


def fidelity_rows(d: ReportData) -> list[list[str]]:
    return [[f["points"], f["simulator"], f["reference"], str(f["n_points"]),
             str(f["n_both_converged"]), fmt(f["mae_hz"], ".4f"), fmt(f["bias_hz"], "+.4f"),
             fmt(f["max_abs_err_hz"], ".4f"), fmt(f["corr"], ".3f")] for f in d.fidelity]
