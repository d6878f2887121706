"""The bad-input catalogue: one line naming file and key, exit status 2, store untouched."""
from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from fscuc.cli import main
from fscuc.store import Store

TINY = (Path(__file__).parent / "data" / "tiny.toml").read_text()


def _sub(old: str, new: str, count: int = 1):
    def mutate(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, count)
    return mutate


def _append(extra: str):
    return lambda text: text + "\n" + extra + "\n"


# (id, mutation of tiny.toml, substrings the one-line error must contain)
CATALOGUE = [
    ("toml-syntax", _sub("samples = 160", "samples = = 160"), ["TOML syntax error", ":11"]),
    ("unknown-section", _sub("[dataset]", "[datasett]"), ["datasett", "did you mean 'dataset'"]),
    ("unknown-key", _sub("samples = 160", "sample = 160"),
     ["dataset.sample", "did you mean 'samples'"]),
    ("wrong-type", _sub("samples = 160", 'samples = "many"'), ["dataset.samples", "integer"]),
    ("samples-zero", _sub("samples = 160", "samples = 0"), ["dataset.samples", "range"]),
    ("samples-negative", _sub("samples = 160", "samples = -5"), ["dataset.samples", "range"]),
    ("samples-too-few-to-split", _sub("samples = 160", "samples = 12"),
     ["dataset.samples", "too few"]),
    ("limit-at-nominal", _sub("limit_hz = 49.2", "limit_hz = 50.0"), ["study.limit_hz", "range"]),
    ("limit-above-nominal", _sub("limit_hz = 49.2", "limit_hz = 51"), ["study.limit_hz"]),
    ("seed-negative", _sub("seed = 3", "seed = -1"), ["study.seed", "range"]),
    ("unknown-simulator", _sub('simulator = "swing"', 'simulator = "swimg"'),
     ["dataset.simulator", "did you mean 'swing'"]),
    ("unknown-predictor-plugin", _sub('predictor = "mlp"', 'predictor = "mlpp"'),
     ["predictors[1].predictor", ":16:", "did you mean 'mlp'"]),
    ("unknown-loss", _sub('loss = "mae"', 'loss = "maee"'), ["predictors[1].loss", "mae"]),
    ("linlin-cplus-zero", _sub('loss = "mae"', 'loss = {name = "linlin", c_plus = 0}'),
     ["predictors[1].loss.c_plus"]),
    ("linlin-cplus-negative", _sub('loss = "mae"', 'loss = {name = "linlin", c_plus = -1}'),
     ["predictors[1].loss.c_plus"]),
    ("pinball-tau-out", _sub('loss = "mae"', 'loss = {name = "pinball", tau = 1.5}'),
     ["predictors[1].loss.tau"]),
    ("loss-without-name", _sub('loss = "mae"', "loss = {c_plus = 5}"),
     ["predictors[1].loss.name"]),
    ("hidden-empty", _sub("hidden = [4]", "hidden = []"), ["predictors[1].hidden"]),
    ("hidden-zero", _sub("hidden = [4]", "hidden = [0]"), ["predictors[1].hidden"]),
    ("unknown-predictor-param", _sub("epochs = 40", "epoch = 40"),
     ["predictors[1].epoch", "epochs"]),
    ("feature-set", _sub("epochs = 40", 'epochs = 40\nfeature_set = "paper+wind"'),
     ["predictors[1].feature_set", "paper+context"]),
    ("margin-kind", _sub("epochs = 40", 'epochs = 40\nmargin = {kind = "magic"}'),
     ["predictors[1].margin"]),
    ("margin-coverage", _sub("epochs = 40",
                             'epochs = 40\nmargin = {kind = "conformal", coverage = 1.5}'),
     ["predictors[1].margin.coverage"]),
    ("loss-on-classifier", _sub('predictor = "inertia-floor"',
                                'predictor = "inertia-floor"\nloss = "mae"'),
     ["predictors[2].loss"]),
    ("duplicate-predictor", _sub('name = "floor"\npredictor = "inertia-floor"',
                                 'name = "mlp-mae"\npredictor = "inertia-floor"'),
     ["predictors[2].name", "duplicate"]),
    ("empty-sweep", _append('[[sweeps]]\nname = "s"\npredictor = "mlp"\nover = {hidden = []}'),
     ["sweeps[1].over.hidden", "non-empty"]),
    ("sweep-without-over", _append('[[sweeps]]\nname = "s"\npredictor = "mlp"'),
     ["sweeps[1].over"]),
    ("duplicate-case", _sub('name = "b"', 'name = "a"'), ["cases[2].name", "duplicate"]),
    ("case-unknown-predictor", _sub('predictor = "mlp-mae"\n\n[[cases]]',
                                    'predictor = "mlp-maee"\n\n[[cases]]'),
     ["cases[2].predictor", "did you mean 'mlp-mae'"]),
    ("case-unknown-key", _sub('name = "a"', 'name = "a"\nsolver = "x"'), ["cases[1].solver"]),
    ("uc-unknown-key", _sub("time_limit_s = 20", "time_limt_s = 20"),
     ["uc.time_limt_s", "time_limit_s"]),
    ("uc-negative-time", _sub("time_limit_s = 20", "time_limit_s = -1"), ["uc.time_limit_s"]),
    ("unknown-backend", _sub('backend = "cbc"', 'backend = "gurobi"'),
     ["uc.backend", "cbc", "highs"]),
    ("unknown-case", _sub('case = "ieee39-wind"', 'case = "ieee39"'),
     ["system.case", "ieee39-wind"]),
    ("missing-case-file", _sub('case = "ieee39-wind"', 'case_file = "no-such-case.toml"'),
     ["system.case_file", "no-such-case.toml"]),
    ("pmin-above-pmax", _append("[system.units.G1]\npmin_mw = 5000"), ["system.units.G1"]),
    ("negative-cost", _append("[system.units.G1]\ncost_per_mwh = -1"),
     ["system.units.G1.cost_per_mwh"]),
    ("unknown-unit", _append("[system.units.G99]\nh_s = 3"), ["system.units.G99"]),
    ("contingencies", _sub("samples = 160", 'samples = 160\ncontingencies = "all"'),
     ["dataset.contingencies", "every-online-unit"]),
    ("split-sum", _sub("samples = 160", "samples = 160\nsplit = {train = 0.9, val = 0.2, "
                                        "calibration = 0.0, test = 0.1}"),
     ["dataset.split", "sum to 1"]),
    ("day-unknown-key", _sub("hours = 6", "hour = 6"), ["uc.day.hour", "hours"]),
    ("day-hours-range", _sub("hours = 6", "hours = 0"), ["uc.day.hours"]),
    ("validation-simulator", _append('[validation]\nsimulators = ["nope"]'),
     ["validation.simulators[1]", "swing"]),
    ("report-baseline", _append('[report]\nbaseline_case = "zz"'),
     ["report.baseline_case", "zz"]),
    # where a key's value comes from a layer, a list or a nested table, the key says so
    ("case-uc-override", _sub('name = "b"\npredictor = "mlp-mae"',
                              'name = "b"\npredictor = "mlp-mae"\nuc = { mip_gap = 3 }'),
     ["cases[2].uc.mip_gap", "range"]),
    ("case-loop-margin", _sub('name = "b"\npredictor = "mlp-mae"',
                              'name = "b"\npredictor = "mlp-mae"\nclosed_loop = { rounds = 1, '
                              'margin = {kind = "conformal", coverage = 2} }'),
     ["cases[2].closed_loop.margin.coverage", "range"]),
    ("case-backoff-length", _sub('name = "b"\npredictor = "mlp-mae"',
                                 'name = "b"\npredictor = "mlp-mae"\n'
                                 'uc = { backoff_hz = [0.1, 0.2] }'),
     ["cases[2].uc.backoff_hz", "2 values for a day of 6 hours"]),
    ("uc-backoff-negative", _sub("time_limit_s = 20", "time_limit_s = 20\nbackoff_hz = [-1]"),
     ["uc.backoff_hz", "[0, 10] Hz"]),
    ("uc-pinned-not-a-table", _sub("time_limit_s = 20", "time_limit_s = 20\npinned = [3]"),
     ["uc.pinned[1]", "expected a table"]),
    ("case-pinned-beyond-day", _sub('name = "b"\npredictor = "mlp-mae"',
                                    'name = "b"\npredictor = "mlp-mae"\nuc = { pinned = [{'
                                    'hour = 9, commitment = [1], dispatch_mw = [5.0], '
                                    'wind_mw = [0.0]}] }'),
     ["cases[2].uc.pinned[1].hour", "beyond the day's 6 hours"]),
    ("loop-simulator", _append('[closed_loop]\nrounds = 1\nsimulator = "swimg"'),
     ["closed_loop.simulator", "did you mean 'swing'"]),
    ("validation-simulator-param",
     _append('[validation]\nsimulators = ["swing", {name = "swing", dtt = 1}]'),
     ["validation.simulators[2].dtt", "dt_s"]),
    ("sampler-interval",
     _sub("samples = 160", "samples = 160\nsampler = { load_mw = [7000, 3000] }"),
     ["dataset.sampler.load_mw", "min 7000.0 > max 3000.0"]),
    ("margin-not-a-table", _sub("epochs = 40", "epochs = 40\nmargin = 0.1"),
     ["predictors[1].margin", "expected a table"]),
    ("margin-without-kind", _sub("epochs = 40", "epochs = 40\nmargin = {hz = 0.1}"),
     ["predictors[1].margin.kind", "required", "conformal"]),
    ("day-hours-not-load", _sub("hours = 6", "hours = 3\nload_mw = [4000, 5000]"),
     ["uc.day.hours", "load_mw has 2 values"]),
    ("case-without-name", _sub('name = "a"\n', ""), ["cases[1].name", "every case needs a name"]),
    ("description-type", _sub("seed = 3", "seed = 3\ndescription = 5"),
     ["study.description", "expected a string"]),
    ("section-not-a-table", lambda text: "validation = 3\n" + text,
     ["validation", "expected a table"]),
]


@pytest.fixture()
def store_file(tmp_path) -> Path:
    """An existing store with content, whose bytes must not change."""
    path = tmp_path / "keep.duckdb"
    store = Store(path)
    store.open_for_run()
    with store.transaction() as con:
        con.execute("INSERT INTO studies (study_hash, name) VALUES ('x', 'kept')")
    store.close()
    return path


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _run(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code, capsys.readouterr().err


@pytest.mark.parametrize("mutate,expected", [c[1:] for c in CATALOGUE],
                         ids=[c[0] for c in CATALOGUE])
@pytest.mark.parametrize("command", ["validate", "run"])
def test_bad_study(command, mutate, expected, tmp_path, store_file, capsys):
    study = tmp_path / "study.toml"
    study.write_text(mutate(TINY))
    before = _digest(store_file)
    argv = [command, str(study)] + (["--db", str(store_file)] if command == "run" else [])
    code, err = _run(argv, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(study) in lines[0]
    assert "Traceback" not in err
    for part in expected:
        assert part in lines[0], lines[0]
    assert _digest(store_file) == before


def test_toml_error_names_the_line(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(TINY.replace("samples = 160", "samples = = 160"))
    code, err = _run(["validate", str(study)], capsys)
    line = next(i for i, t in enumerate(TINY.splitlines(), 1) if "samples = 160" in t)
    assert code == 2 and re.search(rf":{line}\b", err)


def test_case_file_with_missing_columns(tmp_path, capsys):
    from fscuc.system.case import CASES_DIR

    text = (CASES_DIR / "ieee39-wind.toml").read_text()
    broken = re.sub(r"(?m)^h_s\s*=.*$", "", text, count=1)
    assert broken != text
    (tmp_path / "mycase.toml").write_text(broken)
    study = tmp_path / "s.toml"
    study.write_text(TINY.replace('case = "ieee39-wind"', 'case_file = "mycase.toml"'))
    code, err = _run(["validate", str(study)], capsys)
    assert code == 2 and "h_s" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv,expected", [
    (["run", "--jobs", "0", "S"], "--jobs"),
    (["run", "--time-limit", "-3", "S"], "--time-limit"),
    (["run", "--executor", "nowhere", "S"], "nowhere"),
    (["run", "--bogus", "S"], "--bogus"),
    (["report", "--db", "DB", "nosuchstudy"], "nosuchstudy"),
    (["sql", "SELEC 1", "--db", "DB"], "sql"),
    (["sql", "DELETE FROM studies", "--db", "DB"], "read-only"),
])
def test_bad_flags(argv, expected, tmp_path, store_file, capsys):
    study = tmp_path / "s.toml"
    study.write_text(TINY)
    argv = [str(study) if a == "S" else str(store_file) if a == "DB" else a for a in argv]
    before = _digest(store_file)
    code, err = _run(argv, capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and expected in err, err
    assert _digest(store_file) == before


def test_store_not_duckdb(tmp_path, capsys):
    junk = tmp_path / "junk.duckdb"
    junk.write_bytes(b"this is not a database" * 100)
    before = _digest(junk)
    study = tmp_path / "s.toml"
    study.write_text(TINY)
    for argv in (["run", str(study), "--db", str(junk)], ["sql", "SELECT 1", "--db", str(junk)]):
        code, err = _run(argv, capsys)
        assert code == 2 and "not a DuckDB database" in err and str(junk) in err, err
    assert _digest(junk) == before


def test_store_from_newer_version(store_file, tmp_path, capsys):
    import duckdb

    con = duckdb.connect(str(store_file))
    con.execute("INSERT INTO schema_migrations (step, name) VALUES (999, '0999_future')")
    con.close()
    before = _digest(store_file)
    study = tmp_path / "s.toml"
    study.write_text(TINY)
    code, err = _run(["run", str(study), "--db", str(store_file)], capsys)
    assert code == 2 and "newer fscuc" in err, err
    assert _digest(store_file) == before


EMPTY = ("empty study: no settings, only comments or empty tables (a study needs at least one "
         'key, e.g. [study] name = "my-study"; the rest has defaults)')


@pytest.mark.parametrize("text", ["", "# only a comment\n\n", "[study]\n[dataset]\n[uc.day]\n"],
                         ids=["empty", "comments", "empty-tables"])
def test_empty_study_is_an_error(text, tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(text)
    code, err = _run(["validate", str(study)], capsys)
    assert code == 2 and err == f"fscuc: error: {study}: {EMPTY}\n"


def test_one_key_is_a_study_of_defaults(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nname = "x"\n')
    main(["validate", str(study)])
    assert "ok — study 'x'" in capsys.readouterr().out
