"""``fscuc security-cost``: a lower bound of the cheapest frequency-secure day, checked on a
stand-in physics whose cheapest secure day is known exactly (secure iff every tripped output
is at most S MW: the UC with every unit capped at S)."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import duckdb
import numpy as np
import pytest

from fscuc import security_cost as sc
from fscuc.cli import main
from fscuc.errors import FscucError
from fscuc.milp.settings import UCSettings
from fscuc.milp.uc import build_uc
from fscuc.store import Store
from fscuc.types import Day
from fscuc_mip.plugin import CbcBackend
from test_milp_exact import small_day, small_system
from test_securable import lost_power_simulator

QUICK = Path(__file__).parent.parent / "studies" / "quick.toml"
CAP_MW = 185.0


def capped(system, cap):
    un = system.units
    return dataclasses.replace(system, units=dataclasses.replace(
        un, pmax_mw=np.minimum(np.asarray(un.pmax_mw, float), cap)))


def optimum(system, day, cfg) -> float:
    be = CbcBackend()
    m = be.new_model("exact")
    build_uc(m, system, day, cfg)
    res = be.optimize(m, time_limit_s=60, mip_gap=1e-9, threads=1)
    assert res["status"] == "optimal"
    return res["objective"]


def run(criterion, cfg, hours=6):
    system, day = small_system(), small_day(hours)
    sim = lost_power_simulator(CAP_MW)
    res = sc.security_cost(system, day, simulate=lambda pts: sim(system, pts),
                           target_hz=49.2, criterion=criterion, tie_mw=1.0, settings=cfg,
                           backend=CbcBackend(), limit_s=60)
    return system, day, res


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_the_bound_lies_between_the_plain_day_and_the_cheapest_secure_day(criterion):
    cfg = UCSettings.of({"threads": 1})
    system, day, res = run(criterion, cfg)
    plain = optimum(system, day, cfg)
    secure = optimum(capped(system, CAP_MW), day, cfg)  # the exact cheapest secure day
    assert res.baseline == pytest.approx(plain, abs=1e-6)
    assert res.day.status == "optimal" and not res.day.other_hours
    assert plain < res.day.bound <= secure + 1e-6
    # not a trivial bound: measured 97 % (largest-unit) and 99 % of the way
    assert res.day.bound - plain >= 0.9 * (secure - plain)
    assert res.extra_frac == pytest.approx(res.day.bound / plain - 1)


@pytest.mark.parametrize("criterion", ["largest-unit", "every-online-unit"])
def test_each_hours_cheapest_secure_point_is_the_exact_one(criterion):
    """Hour by hour, the search's cheapest secure point against the exact one (the capped
    one-hour UC over every commitment): never below it (every candidate was simulated
    secure), and above it by at most the bisections' tolerance."""
    cfg = UCSettings.of({"threads": 1})
    system, day, res = run(criterion, cfg)
    one = cfg.replace(min_up_down=False, ramps=False, initial_state=False, shedding=False)
    for hs in res.hours:
        t = hs.hour
        hour = Day(np.asarray(day.load_mw)[t:t + 1], np.asarray(day.wind_mw)[t:t + 1], "h")
        exact = optimum(capped(system, CAP_MW), hour, one)
        assert exact - 1e-6 <= hs.best <= exact + 10.0, (t, hs.best, exact)
        for cand in hs.candidates:  # every candidate is secure: every output within the cap
            assert max(cand.dispatch_mw) <= CAP_MW + 1e-6
            assert cand.nadir_hz >= 49.2
        # searched up to the first commitment whose merit bound is past best + slack
        assert hs._next == len(hs._order) or hs._order[hs._next][0] >= hs.best + hs.slack
        assert all(b < hs.best + hs.slack for b, _ in hs._order[:hs._next])


def test_a_larger_first_slack_gives_the_same_bound():
    """The slack only decides how far each hour is searched; once no hour's optimum takes
    the "any other commitment" option the bound no longer depends on it."""
    cfg = UCSettings.of({"threads": 1})
    system, day = small_system(), small_day(6)
    sim = lost_power_simulator(CAP_MW)
    kw = dict(simulate=lambda pts: sim(system, pts), target_hz=49.2,
              criterion="largest-unit", tie_mw=1.0, settings=cfg, backend=CbcBackend())
    small = sc.security_cost(system, day, slack=50.0, **kw)
    large = sc.security_cost(system, day, slack=20000.0, **kw)
    assert small.rounds > 1  # 50 $/h was too little somewhere: that hour was searched again
    assert small.day.bound == pytest.approx(large.day.bound, abs=1e-3)
    for hs in small.hours:  # an extended search also took the commitments passed over before
        assert all(b in hs._searched for b, c in hs._lp.items()
                   if c is not None and c < hs.best + hs.slack)


def test_too_many_units_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(sc, "MAX_UNITS", 3)
    with pytest.raises(FscucError, match="2\\^4"):
        run("largest-unit", UCSettings.of({"threads": 1}), hours=2)


def test_the_command_stores_reuses_and_recomputes(tmp_path, monkeypatch, capsys):
    """The CLI around :func:`security_cost` (the search itself replaced by a small
    system's result): stored with the study hash, plugin versions and seed; a second call
    reads it; --recompute computes again."""
    _, _, res = run("largest-unit", UCSettings.of({"threads": 1}))
    calls = []

    def fake(*args, **kwargs):
        calls.append(kwargs["criterion"])
        return res
    monkeypatch.setattr(sc, "security_cost", fake)
    db = tmp_path / "s.duckdb"
    main(["security-cost", str(QUICK), "--db", str(db), "--json"])
    first = json.loads(capsys.readouterr().out)
    assert calls == ["largest-unit"]
    assert first["bound"] == pytest.approx(res.day.bound) and len(first["hours"]) == 6
    main(["security-cost", str(QUICK), "--db", str(db)])
    out = capsys.readouterr().out
    assert calls == ["largest-unit"] and "a secure day costs at least" in out
    main(["security-cost", str(QUICK), "--db", str(db), "--recompute", "--json"])
    capsys.readouterr()
    assert len(calls) == 2
    con = duckdb.connect(str(db), read_only=True)
    row = con.execute("SELECT s.name, c.seed, c.simulator, c.plugin_versions['simulator:swing'],"
                      " c.other_hours FROM security_costs c JOIN studies s USING (study_hash)"
                      ).fetchall()
    assert len(row) == 1 and row[0][0] == "quick" and row[0][1] == 20261214
    assert row[0][2] == "swing" and row[0][3] and row[0][4] == []
    hours = con.execute("SELECT hour, cheapest_secure, commitment FROM security_cost_hours "
                        "ORDER BY hour").fetchall()
    assert [h[0] for h in hours] == list(range(6))
    assert hours[2][1] == pytest.approx(res.hours[2].best)
    con.close()


@pytest.mark.parametrize("argv, words", [
    (["--case", "nope"], ["--case", "nope", "a-no-constraint"]),
    (["--simulator", "nope"], ["--simulator", "nope"]),
    (["--slack", "0"], ["--slack"]),
])
def test_bad_flags_are_one_line_and_exit_2(argv, words, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["security-cost", str(QUICK), "--db", str(tmp_path / "s.duckdb"), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert all(w in err for w in words), err
    assert not (tmp_path / "s.duckdb").exists()  # nothing written


def test_the_report_states_what_security_costs_at_least(tmp_path, monkeypatch, capsys):
    tiny = Path(__file__).parent / "data" / "tiny.toml"
    db = tmp_path / "t.duckdb"
    main(["run", str(tiny), "--db", str(db), "--quiet"])
    _, _, res = run("largest-unit", UCSettings.of({"threads": 1}))  # 6 hours, as tiny's day
    monkeypatch.setattr(sc, "security_cost", lambda *a, **k: res)
    main(["security-cost", str(tiny), "--db", str(db)])
    capsys.readouterr()
    main(["report", "tiny", "--db", str(db)])
    out = " ".join(capsys.readouterr().out.split())
    assert f"security costs at least {100 * res.extra_frac:+.2f} % over the no-constraint " \
           f"day, ${res.day.bound:,.0f} by swing (largest-unit, 49.2 Hz" in out
    with Store(db).reader() as con:
        cases = con.execute("SELECT s.item, s.objective, v.violation_hours FROM current_solves "
                            "s JOIN current_validations v ON v.item = s.item || '@swing' "
                            "ORDER BY s.item").fetchall()
    assert cases
    for item, obj, hours in cases:  # each case's cost over the bound, with its violations
        assert f"{item} {100 * (obj - res.day.bound) / res.baseline:+.2f} ({hours} h)" in out
    assert "below the security-cost bound" not in out  # every case costs more than it


def test_a_secure_case_below_the_bound_is_called_a_contradiction(tmp_path, monkeypatch,
                                                                 capsys):
    """The bound is only a search: a case the same simulator finds secure at less than it
    shows that the search missed something, and the report says so."""
    tiny = Path(__file__).parent / "data" / "tiny.toml"
    db = tmp_path / "t.duckdb"
    main(["run", str(tiny), "--db", str(db), "--quiet"])
    _, _, res = run("largest-unit", UCSettings.of({"threads": 1}))
    high = dataclasses.replace(res, day=dataclasses.replace(res.day, bound=1e9))
    monkeypatch.setattr(sc, "security_cost", lambda *a, **k: high)
    main(["security-cost", str(tiny), "--db", str(db)])
    capsys.readouterr()
    main(["report", "tiny", "--db", str(db)])
    out = " ".join(capsys.readouterr().out.split())
    # no tiny case is secure by swing; the report reads the store alone, so one is made so
    assert "below the security-cost bound" not in out
    con = duckdb.connect(str(db))
    (key,) = con.execute("SELECT validation_key FROM current_validations WHERE item = "
                         "'a@swing'").fetchone()
    con.execute("UPDATE validation_checks SET violation = false WHERE validation_key = ?", [key])
    con.execute("UPDATE validations SET violation_hours = 0, violations = 0 WHERE "
                "validation_key = ?", [key])
    con.close()
    main(["report", "tiny", "--db", str(db)])
    out = " ".join(capsys.readouterr().out.split())
    assert "case 'a' is secure by swing at" in out
    assert out.count("below the security-cost bound") == 1
