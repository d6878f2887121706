"""The closed loop (``[closed_loop]``): rounds of re-simulation, retraining and re-solving."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import fscuc
from fscuc import loop
from fscuc.closedloop import secured_trips
from fscuc.errors import StudyError
from fscuc.plugins import load_registry
from fscuc.report import render_markdown, resolve_study
from fscuc.runner import Runner, run_study
from fscuc.store import Store
from fscuc.study import load_study
from fscuc.system.sampler import check_points
from fscuc.types import Layer, OperatingPoints, TrainedModel

TINY = Path(__file__).parent / "data" / "tiny.toml"
OPTIMISM_HZ = 0.2


class Optimistic:
    """Least squares on the features, then 0.2 Hz added: calls insecure hours secure."""
    name, version, uses_loss = "optimistic", "1.0", False

    def check_params(self, params):
        return dict(params)

    def fit(self, x_train, y_train, x_val, y_val, *, params, loss, limit_hz, system, seed,
            progress=None):
        a = np.column_stack([x_train, np.ones(len(x_train))])
        coef, *_ = np.linalg.lstsq(a, y_train, rcond=None)
        return TrainedModel(predictor=self.name, output="nadir_hz", bound=limit_hz,
                            layers=[Layer(coef[None, :-1].astype(np.float64),
                                          np.array([coef[-1] + OPTIMISM_HZ]))],
                            feature_set="paper", params={}, info={})


class Pessimist:
    """swing, with every nadir ``offset_hz`` (0.05) lower: a stricter second simulator."""
    name, version = "pessimist", "1.0"

    def check_params(self, params):
        return {"offset_hz": float(params.get("offset_hz", 0.05))}

    def simulate(self, system, points, params, progress=None):
        import dataclasses

        from fscuc_swing.plugin import SwingSimulator

        labels = SwingSimulator().simulate(system, points, {})
        return dataclasses.replace(labels, nadir_hz=labels.nadir_hz -
                                   self.check_params(params)["offset_hz"])


class _Plugin:
    @fscuc.hookimpl
    def fscuc_register_predictors(self, register):
        register(Optimistic())

    @fscuc.hookimpl
    def fscuc_register_simulators(self, register):
        register(Pessimist())


def _registry():
    return load_registry(extra={"optimistic-test": _Plugin()})


def _study(tmp_path: Path, rounds: int = 3, margin: bool = True) -> Path:
    text = TINY.read_text().replace('[uc]\n', '''[[predictors]]
name = "opt"
predictor = "optimistic"

[uc]
''').replace('time_limit_s = 20', 'time_limit_s = 30')
    loop_table = f"rounds = {rounds}, neighbours = 6"
    if margin:
        loop_table += ', margin = {kind = "conformal", coverage = 0.95}'
    text += f'''
[[cases]]
name = "opt"
predictor = "opt"
closed_loop = {{ {loop_table} }}
'''
    path = tmp_path / "loop.toml"
    path.write_text(text)
    return path


def _rows(db: Path, sql: str, params=()):
    with Store(db).reader() as con:
        return con.execute(sql, list(params)).fetchall()


def _violation_hours(db: Path, item: str) -> int:
    return _rows(db, "SELECT v.violation_hours + coalesce((SELECT count(DISTINCT hour) FROM "
                     "validation_checks c WHERE c.validation_key = v.validation_key AND NOT "
                     "c.converged), 0) FROM current_validations v WHERE item = ?",
                 [f"{item}@swing"])[0][0]


def _run_loop(tmp_path: Path, reg, rounds: int, keys: str, name: str) -> tuple[Path, Path]:
    """The optimistic case's loop with ``neighbours = 0`` and ``keys``, run: its study and
    store, checked to have run and to have started insecure."""
    path = _study(tmp_path, rounds=rounds, margin=False)
    path.write_text(path.read_text().replace("neighbours = 6", f"neighbours = 0, {keys}"))
    db = tmp_path / f"{name}.duckdb"
    summary = run_study(load_study(path, reg), reg, db)
    assert not summary.failed
    assert _violation_hours(db, "opt") > 0
    return path, db


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loop")
    reg = _registry()
    study = load_study(_study(tmp), reg)
    db = tmp / "loop.duckdb"
    summary = run_study(study, reg, db)
    return study, db, summary


def test_an_optimistic_predictor_ends_secure_after_its_rounds(loop_run):
    study, db, summary = loop_run
    assert not summary.failed
    assert _violation_hours(db, "opt") > 0  # round 0 really is optimistic
    rounds = _rows(db, "SELECT round, converged, n_points, violation_hours FROM "
                       "current_loop_rounds WHERE case_name = 'opt' ORDER BY round")
    assert rounds[0][:2] == (1, False) and rounds[0][2] > 0
    # the loop stopped on a round whose check of the previous schedule found nothing ...
    last, converged, n_points, viol = rounds[-1]
    assert converged and n_points == 0 and viol == 0
    final = f"opt#{last - 1}"
    # ... and that schedule's validation agrees: 0 violation hours, near ties included
    assert _violation_hours(db, final) == 0
    # rounds after the stop are not computed, and not reported missing
    status = dict(_rows(db, "SELECT stage || ':' || item, status FROM study_items"))
    for later in range(last, 4):
        assert status[f"solve:opt#{later}"] == "unneeded"
    # every round's model saw the points added so far, margin calibrated on them
    n_added = _rows(db, "SELECT m.n FROM metrics m JOIN current_models c USING (model_key) "
                        "WHERE c.item = 'opt#1' AND m.split = 'added'")[0][0]
    assert n_added == rounds[0][2]


def test_an_interrupted_loop_resumes_at_its_round(loop_run, tmp_path, monkeypatch):
    study, db_full, _ = loop_run
    last = _rows(db_full, "SELECT max(round) FROM current_loop_rounds")[0][0]
    assert last >= 2, "the loop must retrain at least once for this test to mean something"
    reg = _registry()
    db = tmp_path / "interrupted.duckdb"
    real = Runner._solve

    def interrupt_round_1(self, todo, added):  # after round 1's points and model are stored
        if any(item.endswith("#1") for item, *_ in todo):
            raise KeyboardInterrupt
        return real(self, todo, added)

    monkeypatch.setattr(Runner, "_solve", interrupt_round_1)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, reg, db)
    monkeypatch.setattr(Runner, "_solve", real)
    summary = run_study(study, reg, db)
    assert {"dataset:dataset", "solve:opt", "loop:opt#1", "model:opt#1"} <= set(summary.reused)
    assert "solve:opt#1" in summary.computed and "model:opt#1" not in summary.computed
    assert _rows(db, "SELECT max(round) FROM current_loop_rounds")[0][0] == last
    q = ("SELECT item, objective, status FROM current_solves WHERE item LIKE 'opt%' "
         "ORDER BY item")
    full, resumed = _rows(db_full, q), _rows(db, q)
    assert [r[0] for r in resumed] == [r[0] for r in full]
    for a, b in zip(full, resumed):
        assert b[2] == a[2] == "optimal"
        assert b[1] == pytest.approx(a[1], rel=1e-9)


def test_neighbours_are_valid_points_with_the_criterions_trips(fscuc_system, fscuc_points):
    base = OperatingPoints(fscuc_points.commitment[:5], fscuc_points.dispatch_mw[:5],
                           fscuc_points.wind_mw[:5], fscuc_points.load_mw[:5],
                           fscuc_points.tripped[:5], None)
    rng = np.random.default_rng(0)
    for crit in ("largest-unit", "every-online-unit"):
        pts, hour, kind = loop.neighbour_points(fscuc_system, base, np.arange(5), 12, 0.5,
                                                crit, 1.0, rng)
        check_points(fscuc_system, pts)  # balanced, within limits, tripped unit online
        assert set(kind) == {1, 2}  # redispatched and switched commitments both drawn
        # the same synchronous output and wind as the hour they perturb
        np.testing.assert_allclose(pts.dispatch_mw.sum(axis=1),
                                   base.dispatch_mw[hour].sum(axis=1), atol=1e-6)
        np.testing.assert_array_equal(pts.wind_mw, base.wind_mw[hour])
        rows, units = secured_trips(pts.commitment, pts.dispatch_mw, crit,
                                    1.0 if crit == "largest-unit" else None)
        # every point's own trips are among what the criterion secures for it
        assert len(rows) >= len(np.unique(pts.group))
        switched = kind == 2
        assert np.any(np.abs(pts.commitment[switched] - base.commitment[hour[switched]]).sum(
            axis=1) == 1)


def test_hours_of_interest_are_near_or_below_the_limit_or_unchecked():
    from fscuc.types import Labels

    nadir = np.array([49.5, 49.25, 49.1, 49.9, np.nan])
    n = len(nadir)
    labels = Labels(nadir, nadir, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, int),
                    np.array([True, True, True, True, False]), np.zeros(n))
    hours = loop.hours_of_interest(np.array([0, 1, 2, 3, 4]), labels, 49.2, 0.1, 6)
    assert list(hours) == [1, 2, 4]


@pytest.mark.parametrize("table, key", [
    ('closed_loop = { rounds = -1 }', "rounds"),
    ('closed_loop = { rounds = 2, neighbour = 3 }', "neighbour"),
    ('closed_loop = { rounds = 2, margin = 0.1 }', "margin"),
    ('closed_loop = { rounds = 2, simulator = "swang" }', "simulator"),
])
def test_bad_closed_loop_settings_are_one_line_errors(tmp_path, table, key):
    text = TINY.read_text().replace('name = "b"\npredictor = "mlp-mae"',
                                    f'name = "b"\npredictor = "mlp-mae"\n{table}')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(StudyError) as err:
        load_study(path, load_registry())
    assert key in str(err.value) and "closed_loop" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_loop_needs_a_predictor_and_case_names_keep_their_separators(tmp_path):
    reg = load_registry()
    for old, new, key in (('name = "a"\npredictor = "none"',
                           'name = "a"\npredictor = "none"\nclosed_loop = { rounds = 1 }',
                           "cases[1].closed_loop.rounds"),
                          ('name = "a"', 'name = "a#1"', "cases[1].name")):
        path = tmp_path / "bad.toml"
        path.write_text(TINY.read_text().replace(old, new, 1))
        with pytest.raises(StudyError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load_study(path, reg)


def test_a_case_without_a_loop_keeps_its_keys(tmp_path):
    """Adding [closed_loop] defaults with rounds = 0 changes no stored result's key."""
    from fscuc.runner import plan

    reg = load_registry()
    path = tmp_path / "same.toml"
    path.write_text(TINY.read_text() + "\n[closed_loop]\nneighbours = 3\n")
    a, b = load_study(TINY, reg), load_study(path, reg)
    assert plan(a, reg).keys == plan(b, reg).keys and a.hash == b.hash


def test_a_rounds_check_counts_the_schedules_trips(loop_run):
    _, db, _ = loop_run
    for n_checks, item in _rows(db, "SELECT n_checks, item FROM current_loop_rounds"):
        r = int(item.split("#")[1])
        prev = "opt" if r == 1 else f"opt#{r - 1}"
        assert n_checks == _rows(db, "SELECT n_checks FROM current_validations WHERE item = ?",
                                 [f"{prev}@swing"])[0][0]


def test_next_backoff_raises_violating_hours_by_their_shortfall():
    hour = np.array([0, 0, 1, 2, 3])
    nadir = np.array([49.25, 49.15, 49.30, np.nan, 49.10])
    conv = np.array([True, True, True, False, True])
    pred = np.array([49.30, 49.24, 49.35, 49.30, 49.21])
    prev = np.array([0.0, 0.0, 0.0, 0.02])
    out = loop.next_backoff(prev, hour, nadir, conv, 49.2, 0.01)
    # hour 0: its worst trip 0.05 Hz short; 1 secure; 2 unchecked: the step; 3: its own too
    assert out == pytest.approx([0.06, 0.0, 0.01, 0.02 + 0.10 + 0.01])
    # with the misleading predictions: above the prediction that let the trip through
    out = loop.next_backoff(prev, hour, nadir, conv, 49.2, 0.01, pred, 49.2)
    assert out == pytest.approx([0.04 + 0.05 + 0.01, 0.0, 0.01, max(0.13, 0.01 + 0.10 + 0.01)])
    assert (out >= prev).all() and prev[3] == 0.02  # never lower, input untouched


def test_backoff_without_retraining_secures_an_optimistic_predictor(tmp_path):
    """``backoff = true, retrain = false``: the model stays the same; each round raises the
    hours its check of the previous schedule found violated (or unconverged), never lowers
    one, records the back-off in the round's solve settings, and the loop ends with a
    schedule that re-simulates secure.  With ``target_margin_hz`` the check counts every
    hour below the limit plus the margin."""
    reg = _registry()
    path, db = _run_loop(tmp_path, reg, 5, "backoff = true, retrain = false", "bo")
    text = _study(tmp_path, rounds=5, margin=False).read_text()  # the loop table unset
    rounds = _rows(db, "SELECT round, converged, violation_hours FROM current_loop_rounds "
                       "WHERE case_name = 'opt' ORDER BY round")
    last, converged, viol = rounds[-1]
    assert converged and viol == 0 and _violation_hours(db, f"opt#{last - 1}") == 0
    models = {k for (k,) in _rows(db, "SELECT DISTINCT model_key FROM current_solves "
                                      "WHERE item LIKE 'opt%'")}
    assert len(models) == 1  # not retrained
    prev = np.zeros(6)
    (prev_bound,) = _rows(db, "SELECT best_bound FROM current_solves WHERE item = 'opt'")[0]
    for r in range(1, last):
        settings, bound = _rows(db, "SELECT settings, best_bound FROM current_solves "
                                    "WHERE item = ?", [f"opt#{r}"])[0]
        backoff = np.array(json.loads(settings)["backoff_hz"])
        assert backoff.shape == (6,) and (backoff >= prev).all() and backoff.max() > 0
        prev = backoff
        # the round only raised bounds: the round before's proven bound is its floor
        assert prev_bound is not None
        assert json.loads(settings)["bound_floor"] == pytest.approx(prev_bound, rel=1e-12)
        assert bound >= prev_bound * (1 - 1e-12)
        prev_bound = bound
    # the report's per-round table shows each round's back-off
    md = render_markdown(str(db), resolve_study(str(db), None))
    assert "back-off" in md and re.search(r"\| \d h, max \d\.\d{3} Hz \|", md)

    # the same round-0 schedule checked against the limit plus a margin: every hour whose
    # worst re-simulated trip is below 49.2 + 0.15 Hz counts (validation: the limit alone)
    path.write_text(text.replace("rounds = 5, neighbours = 6", "rounds = 1, neighbours = 0, "
                                 "backoff = true, retrain = false, target_margin_hz = 0.15"))
    assert not run_study(load_study(path, reg), reg, db).failed
    worst = dict(_rows(db, "SELECT c.hour, min(c.nadir_hz) FROM validation_checks c JOIN "
                           "current_validations v USING (validation_key) WHERE v.item = "
                           "'opt@swing' GROUP BY c.hour"))
    (viol,) = _rows(db, "SELECT violation_hours FROM current_loop_rounds WHERE item = 'opt#1' "
                        "AND study_hash = ?", [resolve_study(str(db), None)])[0]
    assert viol == sum(w < 49.2 + 0.15 for w in worst.values()) > _violation_hours(db, "opt")


def test_worst_labels_take_the_lowest_nadir_and_converge_only_together():
    from fscuc.types import Labels

    def lab(nadir, conv):
        n = len(nadir)
        return Labels(np.array(nadir, float), *(np.zeros(n) for _ in range(4)),
                      np.zeros(n, np.int64), np.array(conv), np.zeros(n), simulator="s")

    a = lab([49.3, 49.1, np.nan, 49.4], [True, True, False, True])
    b = lab([49.25, 49.2, 49.3, np.nan], [True, True, True, False])
    w = loop.worst_labels([a, b])
    assert list(w.converged) == [True, True, False, False]
    assert w.nadir_hz[:2] == pytest.approx([49.25, 49.1])
    assert loop.worst_labels([a]) is a


def test_check_simulators_besides_the_loops_own_keep_its_keys_when_the_same(tmp_path):
    """``check_simulators`` naming only the loop's simulator changes no key; another one
    changes the loop's keys (and so its rounds' solves), not round 0's."""
    from fscuc.runner import plan

    reg = _registry()
    base = _study(tmp_path, rounds=2, margin=False)
    text = base.read_text()
    keys = {}
    for name, extra in (("none", ""), ("own", ', check_simulators = ["swing"]'),
                        ("other", ', check_simulators = ["pessimist", "swing"]')):
        path = tmp_path / f"{name}.toml"
        path.write_text(text.replace("neighbours = 6", "neighbours = 6" + extra))
        study = load_study(path, reg)
        keys[name] = plan(study, reg).keys
        if name == "other":
            assert [c["name"] for c in study.cases[-1].closed_loop["check_simulators"]] == \
                ["pessimist"]
    assert keys["own"] == keys["none"]
    assert keys["other"][("solve", "opt")] == keys["none"][("solve", "opt")]
    assert keys["other"][("loop", "opt#1")] != keys["none"][("loop", "opt#1")]


STRICT = '{ name = "pessimist", offset_hz = 0.01 }'


def test_a_loop_checked_by_a_stricter_simulator_backs_off_what_either_finds(tmp_path):
    """``check_simulators``: a round's check of the schedule counts a trip violated when
    either simulator finds it below the limit (the other's results stored in
    ``loop_checks``, read back trip by trip as the worse of the two), and the back-off
    raises an hour only the stricter one found short."""
    reg = _registry()
    path = _study(tmp_path, rounds=1, margin=False)
    path.write_text(path.read_text().replace(
        "neighbours = 6", 'neighbours = 0, backoff = true, retrain = false, '
                          f'check_simulators = [{STRICT}]')
        + f'\n[validation]\nsimulators = ["swing", {STRICT}]\n')
    db = tmp_path / "cs.duckdb"
    summary = run_study(load_study(path, reg), reg, db)
    assert not summary.failed
    [(key, converged, viol, n_checks, checkers)] = _rows(
        db, "SELECT loop_key, converged, violation_hours, n_checks, check_simulators FROM "
            "current_loop_rounds WHERE item = 'opt#1'")
    assert checkers == ["swing", "pessimist"] and not converged

    def worst(*sims):
        return dict(_rows(db, "SELECT c.hour, min(c.nadir_hz) FROM validation_checks c JOIN "
                              "current_validations v USING (validation_key) WHERE v.item IN "
                              f"({', '.join('?' * len(sims))}) GROUP BY c.hour",
                          [f"opt@{s}" for s in sims]))

    both, swing = worst("swing", "pessimist"), worst("swing")
    assert viol == sum(w < 49.2 for w in both.values())
    only_strict = [t for t in both if both[t] < 49.2 <= swing[t]]
    assert only_strict  # the round-0 schedule passes swing in an hour the check fails
    (n,) = _rows(db, "SELECT count(*) FROM loop_checks WHERE loop_key = ? AND "
                     "simulator = 'pessimist'", [key])[0]
    assert n == n_checks
    from fscuc.store import records

    with Store(db).reader() as con:
        hour, nadir, conv, _ = records.read_loop_checks(con, key)
    assert conv.all()
    assert {t: nadir[hour == t].min() for t in np.unique(hour)} == pytest.approx(both, abs=1e-9)
    (settings,) = _rows(db, "SELECT settings FROM current_solves WHERE item = 'opt#1'")[0]
    backoff = np.array(json.loads(settings)["backoff_hz"])
    for t, w in both.items():  # at least each hour's worse shortfall plus the step
        assert backoff[t] >= (49.2 - w + 0.01 - 1e-9 if w < 49.2 else 0.0)
    assert all(backoff[t] > 0 for t in only_strict)


def test_a_rounds_check_reads_the_validation_of_the_same_schedule(tmp_path, monkeypatch):
    """The validation of round r's schedule simulated exactly the trips round r + 1's check
    needs: the check reads them by the same simulator and parameters (swing here), and
    simulates only what no validation ran (the stricter simulator's other offset)."""
    calls = []
    simulate = Runner._simulate

    def recording(self, ref, points, stage, label):
        calls.append(label)
        return simulate(self, ref, points, stage, label)

    monkeypatch.setattr(Runner, "_simulate", recording)
    reg = _registry()
    path = _study(tmp_path, rounds=1, margin=False)
    path.write_text(path.read_text().replace(
        "neighbours = 6", 'neighbours = 0, check_simulators = [{ name = "pessimist", '
                          'offset_hz = 0.02 }]') + f'\n[validation]\nsimulators = ["swing", '
                                                   f'{STRICT}]\n')
    db = tmp_path / "rv.duckdb"
    assert not run_study(load_study(path, reg), reg, db).failed
    checks = [c for c in calls if "the schedule" in c]
    assert checks == ["closed loop opt#1: checking the schedule (pessimist)"], checks
    [(key,)] = _rows(db, "SELECT loop_key FROM current_loop_rounds WHERE item = 'opt#1'")
    own = dict(_rows(db, "SELECT hour * 100 + tripped, nadir_hz FROM loop_points WHERE "
                         "loop_key = ? AND kind = 'schedule'", [key]))
    val = dict(_rows(db, "SELECT c.hour * 100 + c.tripped, c.nadir_hz FROM validation_checks "
                         "c JOIN current_validations v USING (validation_key) WHERE v.item = "
                         "'opt@swing'"))
    assert own == val
    strict = dict(_rows(db, "SELECT hour * 100 + tripped, nadir_hz FROM loop_checks WHERE "
                            "loop_key = ?", [key]))
    assert strict == pytest.approx({k: v - 0.02 for k, v in val.items()}, abs=1e-9)


def test_pinned_hours_are_redispatched_by_simulation_and_kept(tmp_path):
    """``pin = true``: a round's check redispatches each violating hour by simulation (its
    commitment kept) and pins the secure point found in the round's solve: the solve's
    schedule holds it exactly, its re-simulation is secure there, the back-off leaves the
    hour alone, no bound floor carries over (a pinned hour may be cheaper than its learned
    constraint allowed), and the loop ends with a secure schedule."""
    _, db = _run_loop(tmp_path, _registry(), 3,
                      "backoff = true, retrain = false, pin = true, pin_units = 3", "pin")
    pins = _rows(db, "SELECT p.hour, p.status, p.start_nadir_hz, p.nadir_hz, p.commitment, "
                     "p.dispatch_mw FROM loop_pins p JOIN current_loop_rounds l USING "
                     "(loop_key) WHERE l.item = 'opt#1' ORDER BY p.hour")
    (n_viol, n_pinned), = _rows(db, "SELECT violation_hours, pinned_hours FROM "
                                    "current_loop_rounds WHERE item = 'opt#1'")
    assert len(pins) == n_viol and n_pinned == sum(p[1] == "secure" for p in pins) > 0
    secure = {p[0]: p for p in pins if p[1] == "secure"}
    for _, _, start, nadir, _, _ in secure.values():
        assert start < 49.2 <= nadir
    # a unit started where no dispatch of the hour's commitment was secure (the tiny day's
    # units sit at their minimum at night): that unit's minimum up time held around it
    (started,) = _rows(db, "SELECT count(*) FROM loop_pins p JOIN current_loop_rounds l USING "
                           "(loop_key) JOIN current_solves s ON s.item = 'opt' JOIN schedules c "
                           "ON c.solve_key = s.solve_key AND c.hour = p.hour WHERE p.status = "
                           "'secure' AND c.commitment < p.commitment[c.unit + 1]")[0]
    assert started > 0
    (settings,) = _rows(db, "SELECT settings FROM current_solves WHERE item = 'opt#1'")[0]
    cfg = json.loads(settings)
    assert [p["hour"] for p in cfg["pinned"]] == sorted(secure)
    assert "bound_floor" not in cfg
    back0 = np.zeros(6)
    for t in secure:
        assert cfg["backoff_hz"][t] == back0[t]
    sched = _rows(db, "SELECT s.hour, s.unit, s.commitment, s.dispatch_mw FROM schedules s "
                      "JOIN current_solves c USING (solve_key) WHERE c.item = 'opt#1'")
    for t, g, u, p in sched:
        if t in secure:
            assert u == secure[t][4][g] and p == pytest.approx(secure[t][5][g], abs=1e-4)
    val = dict(_rows(db, "SELECT c.hour, min(c.nadir_hz) FROM validation_checks c JOIN "
                         "current_validations v USING (validation_key) WHERE v.item = "
                         "'opt#1@swing' GROUP BY c.hour"))
    for t, p in secure.items():
        assert val[t] == pytest.approx(p[3], abs=1e-6)  # the pinned point, simulated again
    last, converged = _rows(db, "SELECT max(round), bool_and(converged OR round < (SELECT "
                                "max(round) FROM current_loop_rounds)) FROM "
                                "current_loop_rounds")[0]
    assert converged and _violation_hours(db, f"opt#{last - 1}") == 0
    md = render_markdown(str(db), resolve_study(str(db), None))
    assert re.search(rf"\| {len(secure)} h \|", md)
