"""Everything a report shows, read from the store alone (nothing is re-run)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fscuc.store import Store, security_costs


@dataclass
class ReportData:
    study: dict[str, Any]
    run: dict[str, Any] | None
    dataset: dict[str, Any] | None
    models: list[dict[str, Any]]
    cases: list[dict[str, Any]]
    schedules: dict[str, dict[str, np.ndarray]]  # case -> {"u", "p", "pmax"}
    fidelity: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    missing: list[str] = field(default_factory=list)
    baseline_case: str | None = None
    #: closed-loop rounds' retrained predictors ('CASE#r'): not predictors of the study
    round_models: list[dict[str, Any]] = field(default_factory=list)
    #: whether the study re-simulates its schedules (else risk is the false-secure rate)
    validated: bool = False
    #: ``fscuc security-cost`` of the study: the newest per (simulator, criterion)
    security_costs: list[dict[str, Any]] = field(default_factory=list)


def _rows(con, sql: str, params: list) -> list[dict[str, Any]]:
    cur = con.execute(sql, params)
    cols = [d[0] for d in cur.description]
    return [dict(zip(cols, r)) for r in cur.fetchall()]


def resolve_study(db_path: str, ref: str | None) -> str | None:
    """A study hash from a hash, a study name, a study file, or None (the latest run)."""
    with Store(db_path).reader() as con:
        if ref is None:
            row = con.execute("SELECT study_hash FROM runs ORDER BY started_at DESC LIMIT 1"
                              ).fetchone()
            return row[0] if row else None
        row = con.execute("SELECT study_hash FROM studies WHERE study_hash = ? OR name = ? OR "
                          "path = ? OR path LIKE '%' || ? ORDER BY created_at DESC LIMIT 1",
                          [ref, ref, ref, ref.lstrip("./")]).fetchone()
        return row[0] if row else None


def collect(db_path: str, study_hash: str) -> ReportData:
    import tomllib

    with Store(db_path).reader() as con:
        study = _rows(con, "SELECT * FROM studies WHERE study_hash = ?", [study_hash])[0]
        run = (_rows(con, "SELECT * FROM runs WHERE study_hash = ? ORDER BY started_at DESC "
                          "LIMIT 1", [study_hash]) or [None])[0]
        # A slot's key is its current result; a failed, skipped or pending slot has none, so
        # nothing below reads a result an earlier run (or plugin version) stored.
        items = _rows(con, "SELECT * FROM study_items WHERE study_hash = ? ORDER BY rowid",
                      [study_hash])
        keys = {(r["stage"], r["item"]): r["key"] for r in items}
        missing = [_missing(r) for r in sorted(items, key=lambda r: (r["stage"], r["item"]))
                   if r["key"] is None and r.get("status") not in ("failed", "unneeded")]
        limit = study["limit_hz"]

        dataset = None
        ds_key = keys.get(("dataset", "dataset"))
        if ds_key:
            dataset = _rows(con, "SELECT d.*, (SELECT avg((nadir_hz < ?)::INT) FROM samples s "
                                 "WHERE s.dataset_key = d.dataset_key AND converged) AS "
                                 "share_below, (SELECT min(nadir_hz) FROM samples s WHERE "
                                 "s.dataset_key = d.dataset_key AND converged) AS min_nadir, "
                                 "(SELECT max(nadir_hz) FROM samples s WHERE s.dataset_key = "
                                 "d.dataset_key AND converged) AS max_nadir "
                                 "FROM datasets d WHERE dataset_key = ?", [limit, ds_key])[0]

        all_models = []
        for (stage, item), key in sorted(keys.items()):
            if stage != "model" or key is None:
                continue
            m = _rows(con, "SELECT m.*, t.mae_hz, t.rmse_hz, t.r2, t.conservative_share, "
                           "t.max_over_prediction_hz, t.false_secure_rate, t.false_alarm_rate, "
                           "t.n AS n_test FROM models m LEFT JOIN metrics t ON "
                           "t.model_key = m.model_key AND t.split = 'test' WHERE m.model_key = ?",
                      [key])[0]
            m["item"] = item
            all_models.append(m)
        model_by_key = {m["model_key"]: m for m in all_models}
        # a round's model has its loop slot's item ('CASE#r')
        round_items = {i["item"] for i in items if i["stage"] == "loop"}
        models = [m for m in all_models if m["item"] not in round_items]

        cases, schedules = [], {}
        for name in [i["item"] for i in items
                     if i["stage"] == "solve" and i["item"] not in round_items]:
            if keys.get(("solve", name)) is None:
                continue
            c, sched = _case(con, items, keys, name, model_by_key)
            cases.append(c)
            if sched is not None:
                schedules[name] = sched
        fidelity = []
        for (stage, item), key in sorted(keys.items()):
            if stage == "fidelity" and key:
                fidelity += _rows(con, "SELECT 'dataset points' AS points, * FROM fidelity "
                                       "WHERE fidelity_key = ?", [key])
        # Schedules checked with two simulators: the same hours and trips, compared.
        fidelity += _schedule_fidelity(con, [c for c in cases if len(c["validations"]) > 1])
        failures = _failures(con, items, study_hash, run)
        bounds = security_costs.latest_for_study(con, study_hash)
    try:
        rep = tomllib.loads(study["toml"]).get("report", {})
    except Exception:
        rep = {}
    baseline = rep.get("baseline_case")
    if baseline is None:
        baseline = next((c["item"] for c in cases if c["model_key"] is None), None)
    return ReportData(study=study, run=run, dataset=dataset, models=models, cases=cases,
                      schedules=schedules, fidelity=fidelity, failures=failures,
                      missing=missing, baseline_case=baseline,
                      round_models=[m for m in all_models if m["item"] in round_items],
                      validated=any(r["stage"] == "validation" for r in items),
                      security_costs=bounds)


def _round_of(item: str) -> tuple[str, int]:
    """``('b', 2)`` of a round's solve or loop item ``'b#2'``; ``('b', 0)`` of the case
    itself (a case name has no '#'; a predictor's may)."""
    name, sep, r = item.partition("#")
    return name, int(r) if sep else 0


def _case(con, items: list[dict[str, Any]], keys: dict, name: str, model_by_key: dict
          ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A case as its final round (the highest with a solve result; 0 without a loop), with
    every round up to it in ``rounds``, every loop row by round in ``loops`` (None: not
    computed), and the final round's schedule."""
    solved, loops = {}, {}
    for i in items:
        if i["stage"] not in ("solve", "loop") or _round_of(i["item"])[0] != name:
            continue
        r, key = _round_of(i["item"])[1], keys.get((i["stage"], i["item"]))
        if i["stage"] == "solve" and key:
            solved[r] = (i["item"], key)
        elif i["stage"] == "loop":
            row = _rows(con, "SELECT * FROM loop_rounds WHERE loop_key = ?", [key])[0] \
                if key else None
            if row is not None:  # what the check aimed at (the limit plus this)
                row["target_margin_hz"] = json.loads(row.pop("params") or "{}").get(
                    "target_margin_hz", 0.0)
            loops[r] = row
    per_round = {r: _solve_result(con, keys, item, key, model_by_key)
                 for r, (item, key) in sorted(solved.items())}
    rounds = []
    for r, cr in per_round.items():
        m = model_by_key.get(cr["model_key"])
        settings = json.loads(cr["settings"]) if cr.get("settings") else {}
        rounds.append({"round": r, "item": cr["item"], "loop": loops.get(r),
                       "train_s": m["train_s"] if m else None,
                       "backoff_hz": settings.get("backoff_hz"),
                       "pinned_hours": [p["hour"] for p in settings.get("pinned") or []],
                       **{k: cr[k] for k in ("objective", "gap", "wall_s", "status",
                                             "validations")}})
    final = max(per_round)
    c = per_round[final]
    check = next((row for row in loops.values() if row and row["converged"]), None)
    # A round's model is the case's predictor retrained: named as the predictor.
    c.update(item=name, round=final, predictor_name=per_round[0]["predictor_name"],
             rounds_planned=len(loops), loop_check=check, loop_converged=check is not None,
             rounds=rounds, loops=loops)
    sch = con.execute("SELECT hour, unit, commitment, dispatch_mw FROM schedules WHERE "
                      "solve_key = ? ORDER BY hour, unit", [c["solve_key"]]).fetchnumpy()
    if not len(sch["hour"]):
        return c, None
    t_n, g_n = int(sch["hour"].max()) + 1, int(sch["unit"].max()) + 1
    vals = c["validations"]  # the grid marks the first simulator's violating hours
    bad = [h["hour"] for h in vals[0]["hourly"] if h["violation"]] if vals else []
    return c, {"u": np.asarray(sch["commitment"]).reshape(t_n, g_n),
               "p": np.asarray(sch["dispatch_mw"], dtype=float).reshape(t_n, g_n),
               "violation": np.isin(np.arange(t_n), bad),
               "simulator": vals[0]["simulator"] if vals else None,
               "label": name + (f" (round {final})" if loops else "")}


def _solve_result(con, keys: dict, item: str, key: str, model_by_key: dict) -> dict[str, Any]:
    """One stored solve with its predictor, validations and per-hour summaries."""
    c = _rows(con, "SELECT * FROM solves WHERE solve_key = ?", [key])[0]
    c["item"] = item
    m = model_by_key.get(c["model_key"])
    c["predictor_name"] = m["item"] if m else "none"
    c["false_secure_rate"] = m["false_secure_rate"] if m else None
    vals = []
    for (stage, vitem), vkey in keys.items():
        if stage == "validation" and vitem.rsplit("@", 1)[0] == item and vkey:
            vals += _validation(con, vkey)
    c["validations"] = sorted(vals, key=lambda v: v["simulator"])
    ke = c.get("kinetic_energy_mws")
    c["mean_ke_gws"] = float(np.mean(ke)) / 1e3 if ke else None
    hours = _rows(con, "SELECT hour, shed_mw, predicted FROM solve_hours WHERE "
                       "solve_key = ? ORDER BY hour", [key])
    c["shed_mwh"] = float(sum(h["shed_mw"] or 0 for h in hours))
    # an offline unit's entry (every-online-unit) is NULL or NaN; v == v: not NaN
    preds = [min(v for v in h["predicted"] if v is not None and v == v) for h in hours
             if h["predicted"] and any(v is not None and v == v for v in h["predicted"])]
    # Only a nadir is meaningful to show; a score (logit, kinetic-energy surplus) is not.
    nadir_model = m is not None and m["output"] == "nadir_hz"
    c["min_predicted"] = min(preds) if preds and nadir_model else None
    return c


def _missing(slot: dict[str, Any]) -> str:
    """A slot without a result, and why when the runner said (skipped: which input)."""
    text = f"{slot['stage']} {slot['item']!r}"
    if slot.get("status") == "skipped" and slot.get("error"):
        text += f" (skipped: {slot['error']})"
    return text


def _failures(con, items: list[dict[str, Any]], study_hash: str, run: dict[str, Any] | None
              ) -> list[dict[str, Any]]:
    """The failed slots: each item's latest attempt, with the plugin and its error (the
    ``failures`` table keeps every attempt).  A store from before slots had a status: the
    latest run's failures."""
    if items and "status" not in items[0]:
        return _rows(con, "SELECT stage, item, plugin, error, failed_at FROM failures WHERE "
                          "study_hash = ? AND run_id = ?",
                     [study_hash, run["run_id"] if run else ""])
    from fscuc.store.records import RUN_STAGE

    return [{"stage": RUN_STAGE.get(r["stage"], r["stage"]), "item": r["item"],
             "plugin": r["plugin"], "error": r["error"], "run_id": r["run_id"]}
            for r in items if r["status"] == "failed"]


def _validation(con, key: str) -> list[dict[str, Any]]:
    """A validation with its hours: ``n_hours`` simulated, ``unchecked_hours`` with a trip
    the simulator did not converge on (neither secure nor a violation), ``near_tie_trips``
    (largest-unit): trips of units within ``tie_mw`` of the hour's largest, beyond it."""
    rows = _rows(con, "SELECT v.*, (SELECT count(DISTINCT hour) FROM validation_checks c "
                      "WHERE c.validation_key = v.validation_key) AS n_hours, "
                      "(SELECT count(DISTINCT hour) FROM validation_checks c WHERE "
                      "c.validation_key = v.validation_key AND NOT coalesce(c.converged, false))"
                      " AS unchecked_hours, (SELECT count(*) - count(DISTINCT hour) FROM "
                      "validation_checks c WHERE c.validation_key = v.validation_key AND "
                      "v.criterion = 'largest-unit') AS near_tie_trips "
                      "FROM validations v WHERE validation_key = ?", [key])
    for v in rows:
        v["n_unconverged"] = v["n_unconverged"] or 0
        # Per hour: the lowest converged nadir (None: no trip converged), any violation.
        v["hourly"] = _rows(con, "SELECT hour, min(nadir_hz) FILTER (WHERE converged) AS "
                                 "nadir_hz, bool_or(coalesce(violation, false)) AS violation "
                                 "FROM validation_checks WHERE validation_key = ? GROUP BY "
                                 "hour ORDER BY hour", [key])
    return rows


def _schedule_fidelity(con, cases: list[dict[str, Any]]) -> list[dict[str, Any]]:
    from fscuc.store.records import fidelity_stats

    pairs: dict[tuple[str, str], list] = {}
    for c in cases:
        ref, *others = c["validations"]
        for v in others:
            r = con.execute(
                "SELECT a.nadir_hz, b.nadir_hz, a.converged AND b.converged FROM "
                "validation_checks a JOIN validation_checks b USING (hour, tripped) WHERE "
                "a.validation_key = ? AND b.validation_key = ?",
                [v["validation_key"], ref["validation_key"]]).fetchall()
            pairs.setdefault((v["simulator"], ref["simulator"]), []).extend(r)
    out = []
    for (sim, refname), rows in pairs.items():
        a = np.array([r[0] if r[0] is not None else np.nan for r in rows], dtype=float)
        b = np.array([r[1] if r[1] is not None else np.nan for r in rows], dtype=float)
        ok = np.array([bool(r[2]) for r in rows]) & np.isfinite(a) & np.isfinite(b)
        out.append({"points": "schedule hours", "simulator": sim, "reference": refname,
                    "n_points": len(rows), "n_both_converged": int(ok.sum()),
                    **fidelity_stats(a, b, ok)})
    return out


def pareto(points: list[tuple[float, float | None]]) -> list[bool]:
    """Non-dominated flags for (cost, risk) pairs, both minimised.  A point of unknown risk
    (None) is on no front and dominates nothing: unknown is not safe."""
    known = [(c, r) for c, r in points if r is not None]
    flags = []
    for c, r in points:
        dominated = r is None or any((c2 <= c and r2 <= r) and (c2 < c or r2 < r)
                                     for c2, r2 in known)
        flags.append(not dominated)
    return flags


def risk(d: ReportData, c: dict[str, Any]) -> tuple[float | None, str]:
    """A case's risk for the trade-off and how to show it.  Re-simulated: its violations
    with every unchecked trip counted as one (an upper bound: unchecked is never secure);
    not re-simulated although the study validates: unknown (None).  A study without
    validation: the predictor's false-secure rate (0 without a predictor)."""
    fs = c["false_secure_rate"]
    if not d.validated:
        return float(fs or 0.0), "-"
    if not c["validations"]:
        return None, "unchecked (no validation)"
    v = c["validations"][0]
    n_un = v["n_unconverged"]
    text = str(v["violations"]) + (f" + {n_un} unchecked" if n_un else "")
    return float(v["violations"] + n_un), text


def plugin_versions(run: dict[str, Any] | None) -> str:
    if not run or not run.get("plugin_versions"):
        return "-"
    return ", ".join(f"{k} {v}" for k, v in sorted(run["plugin_versions"].items()))


def fmt(v: Any, spec: str = ".4g", none: str = "-") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return none
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def settings(c: dict[str, Any]) -> dict[str, Any]:
    try:
        return json.loads(c.get("settings") or "{}")
    except Exception:
        return {}
