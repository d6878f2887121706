"""``fscuc case import``: ANDES' shipped grids become case files that load, keep their sources'
numbers, list what they assume, and bad files are one clean line with nothing written.

ANDES is needed (``pip install 'fscuc[andes]'``, in the test environment): it is imported
lazily by the importer, on the first test that reads a grid.
"""
from __future__ import annotations

import importlib.util
import re
import sys
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from fscuc.cli import main
from fscuc.system.case import CASES_DIR, load_system
from fscuc.system.imports import defaults
from fscuc.system.imports.andes_files import NEEDS, andes_system
from fscuc.system.imports.importer import import_case, read_grid

_SPEC = importlib.util.find_spec("andes")  # located, not imported: the importer does that
if _SPEC is None or _SPEC.origin is None:  # not a skip: the test environment has ANDES
    raise ImportError("tests/test_case_import.py needs ANDES: pip install 'fscuc[andes]'")
ANDES_CASES = Path(_SPEC.origin).parent / "cases"
RAW39 = ANDES_CASES / "ieee39" / "ieee39.raw"
FULL39 = ANDES_CASES / "ieee39" / "ieee39_full.xlsx"
WECC = (ANDES_CASES / "wecc" / "wecc.raw", ANDES_CASES / "wecc" / "wecc_full.dyr")
NPCC = (ANDES_CASES / "npcc" / "npcc.raw", ANDES_CASES / "npcc" / "npcc_full.dyr")
CASE118 = ANDES_CASES / "matpower" / "case118.m"


@pytest.fixture(scope="module")
def shipped():
    return load_system({"case": "ieee39-wind"})


@pytest.fixture(scope="module")
def shipped_toml():
    with open(CASES_DIR / "ieee39-wind.toml", "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Each ANDES grid imported once: name -> (System, Completed, case text)."""
    out = {}
    root = tmp_path_factory.mktemp("imports")
    for name, files in (("raw39", [RAW39]), ("full39", [FULL39]), ("wecc", list(WECC)),
                        ("npcc", list(NPCC)), ("case118", [CASE118])):
        path = root / f"{name}.toml"
        system, done = import_case([str(f) for f in files], path)
        out[name] = (system, done, path.read_text())
    return out


def _pairs(net) -> Counter:
    """Branches as a multiset of (lower bus, higher bus, x): orientation is irrelevant to the
    DC network."""
    return Counter((min(a, b), max(a, b), round(x, 12)) for a, b, x in zip(
        net.branch_from.tolist(), net.branch_to.tolist(), net.branch_x_pu.tolist()))


def _raw_ratings(path: Path) -> Counter:
    """RATEA of every branch and RATA1 of every two-winding transformer, read from the RAW
    text directly (independently of ANDES): (lower bus, higher bus, rating) multiset."""
    lines = path.read_text().splitlines()
    start = lambda text: next(i for i, ln in enumerate(lines) if text in ln) + 1  # noqa: E731
    out: Counter = Counter()
    i = start("BEGIN BRANCH DATA")
    while not lines[i].startswith("0 "):
        f = lines[i].split(",")
        out[(min(int(f[0]), int(f[1])), max(int(f[0]), int(f[1])), float(f[6]))] += 1
        i += 1
    i = start("BEGIN TRANSFORMER DATA")
    while not lines[i].startswith("0 "):
        f, rate = lines[i].split(","), float(lines[i + 2].split(",")[3])
        out[(min(int(f[0]), int(f[1])), max(int(f[0]), int(f[1])), rate)] += 1
        i += 4
    return out


# -- 1. ieee39: the shipped case's numbers, where the sources are the same -------------------


def test_ieee39_raw_gives_the_shipped_network(imported, shipped, shipped_toml):
    system, done, text = imported["raw39"]
    net, ref = system.network, shipped.network
    assert net.bus.tolist() == ref.bus.tolist() == list(range(1, 40))
    assert net.base_mva == ref.base_mva == 100.0
    # Same 46 branches (lines and transformers) with the same reactances, to the last digit.
    assert _pairs(net) == _pairs(ref)
    # Ratings are RATEA/RATA1 of the RAW file; the shipped ones are MATPOWER's rateA, which
    # differ on every branch (2-30: RAW 380 MVA, MATPOWER 900 MW).
    got = Counter((min(a, b), max(a, b), r) for a, b, r in zip(
        net.branch_from.tolist(), net.branch_to.tolist(), net.branch_rating_mw.tolist()))
    assert got == _raw_ratings(RAW39)
    # Loads: ANDES' ieee39 loads equal MATPOWER's (the shipped case's source) at 13 buses;
    # these differ in the data themselves (RAW MW vs MATPOWER MW; absent = no load):
    differ = {1: (None, 97.6), 3: (600.0, 322.0), 4: (450.0, 500.0), 9: (None, 6.5),
              12: (120.0, 8.53), 16: (329.4, 329.0), 31: (80.0, 9.2), 39: (400.0, 1104.0)}
    case = tomllib.loads(text)["network"]
    mine = dict(zip(case["load_bus"], case["load_pd_mw"]))
    theirs = dict(zip(shipped_toml["network"]["load_bus"], shipped_toml["network"]["load_pd_mw"]))
    same = {b for b in mine.keys() | theirs.keys() if b not in differ}
    assert len(same) == 13 and all(mine[b] == theirs[b] for b in same)
    assert {b: (mine.get(b), theirs.get(b)) for b in differ} == differ
    # Wind: the RAW's four 900 MW generators with WMOD = 2 are the shipped wind farms.
    assert sorted(system.wind.bus.tolist()) == sorted(shipped.wind.bus.tolist()) == [2, 10, 20, 25]
    assert system.wind.capacity_mw.tolist() == [900.0] * 4
    assert system.f_nominal_hz == 60.0  # RAW BASFRQ; the shipped case is 50 Hz (the paper)


def test_ieee39_units_match_the_shipped_ones_from_the_same_sources(imported, shipped):
    raw, full = imported["raw39"][0].units, imported["full39"][0].units
    ref = shipped.units
    assert raw.name == full.name == ref.name == tuple(f"G{i}" for i in range(1, 11))
    assert raw.bus.tolist() == full.bus.tolist() == ref.bus.tolist() == list(range(30, 40))
    # MVA [R] Mbase: equal but G1, whose 275 MVA the shipped case replaced by 1040 / 0.9.
    assert raw.mva[1:].tolist() == ref.mva[1:].tolist() and raw.mva[0] == 275.0
    # H = M / 2 and x'd of ieee39_full's GENROUs ([P] in the shipped header): equal but G10's
    # H, the external-system equivalent (M = 100 on 1199 MVA) the shipped case sets to 4.5 s.
    assert full.h_s[:9].tolist() == ref.h_s[:9].tolist() and full.h_s[9] == 50.0
    assert full.xd1_pu.tolist() == ref.xd1_pu.tolist()
    assert full.mva[1:].tolist() == ref.mva[1:].tolist() and full.mva[0] == 1040.0
    # Pmax: the shipped case's are MATPOWER's; ieee39_full's PV pmax agrees at G1, G8-G10 and
    # not at G2-G7, the RAW's PT nowhere (e.g. G1 250 MW, G9 1531 MW).
    same = [0, 7, 8, 9]
    assert full.pmax_mw[same].tolist() == ref.pmax_mw[same].tolist()
    assert full.pmax_mw[1:7].tolist() == [650.0, 750.0, 682.0, 550.0, 697.0, 595.0]
    assert ref.pmax_mw[1:7].tolist() == [646.0, 725.0, 652.0, 508.0, 687.0, 580.0]
    assert not np.any(raw.pmax_mw == ref.pmax_mw)
    # Governors: ieee39_full's TGOV1N turbine lead-lag is the shipped one; its valve (0.05 s),
    # droop (0.05 on the MVA, not on the MW rating) and VMAX (1.05 of the MVA) are what the
    # shipped header modified.
    assert full.gov_t2_s.tolist() == ref.gov_t2_s.tolist() == [1.0] * 10
    assert full.gov_t3_s.tolist() == ref.gov_t3_s.tolist() == [2.1] * 10
    assert full.gov_t1_s.tolist() == [0.05] * 10 and ref.gov_t1_s.tolist() == [0.5] * 10
    np.testing.assert_allclose(full.gov_r_pu, 0.05 * full.pmax_mw / full.mva, rtol=1e-9)
    vmax = np.array([1.01] + [1.05] * 9)
    np.testing.assert_allclose(full.gov_pmax_pu, vmax * full.mva / full.pmax_mw, rtol=1e-9)


def test_matpower_reader_keeps_a_case39_layout_exactly(tmp_path, shipped, shipped_toml):
    """The shipped network written as a MATPOWER case (its [M] layout: bus, gen, branch
    matrices) imports back to the same buses, branches, load shares and Pmax."""
    net = shipped_toml["network"]
    pd = dict(zip(net["load_bus"], net["load_pd_mw"]))
    bus = "\n".join(f"{b} {3 if b == 31 else 1} {pd.get(b, 0)} 0 0 0 1 1 0 345 1 1.06 0.94;"
                    for b in net["bus"])
    u = shipped.units
    gen = "\n".join(f"{b} {0.5 * p} 0 300 -300 1 100 1 {p} 0 0 0 0 0 0 0 0 0 0 0 0;"
                    for b, p in zip(u.bus.tolist(), u.pmax_mw.tolist()))
    br = "\n".join(f"{a} {b} 0.001 {x} 0 {r} {r} {r} 0 0 1 -360 360;"
                   for a, b, x, r in net["branches"]["rows"])
    path = tmp_path / "case39.m"
    path.write_text(f"function mpc = case39\nmpc.version = '2';\nmpc.baseMVA = 100;\n"
                    f"mpc.bus = [\n{bus}\n];\nmpc.gen = [\n{gen}\n];\n"
                    f"mpc.branch = [\n{br}\n];\n")
    system, done = import_case([str(path)], tmp_path / "out.toml")
    got, ref = system.network, shipped.network
    assert got.bus.tolist() == ref.bus.tolist()
    key = lambda n: sorted(zip(n.branch_from.tolist(), n.branch_to.tolist(),  # noqa: E731
                               n.branch_x_pu.tolist(), n.branch_rating_mw.tolist()))
    assert key(got) == key(ref)
    assert got.load_share.tolist() == ref.load_share.tolist()
    assert system.units.pmax_mw.tolist() == u.pmax_mw.tolist()
    # MATPOWER's MBASE (100) is below Pmax: the MVA is Pmax / 0.9, as the shipped G1's.
    assert system.units.mva[0] == pytest.approx(u.mva[0], abs=0.1)
    assert system.f_nominal_hz == defaults.F_NOMINAL_HZ


# -- 2. larger grids: they load, with the counts of their data -----------------------------


def _kron(buses: list[int], rows, keep: list[int]) -> np.ndarray:
    """The DC susceptance matrix of ``rows`` (a, b, x) reduced onto the buses ``keep``."""
    at = {b: i for i, b in enumerate(buses)}
    lap = np.zeros((len(buses), len(buses)))
    for a, b, x in rows:
        i, j = at[a], at[b]
        lap[[i, j], [i, j]] += 1.0 / x
        lap[i, j] -= 1.0 / x
        lap[j, i] -= 1.0 / x
    k = [at[b] for b in keep]
    e = [i for i in range(len(buses)) if i not in set(k)]
    if not e:
        return lap[np.ix_(k, k)]
    return lap[np.ix_(k, k)] - lap[np.ix_(k, e)] @ np.linalg.solve(lap[np.ix_(e, e)],
                                                                   lap[np.ix_(e, k)])


def test_wecc_raw_dyr(imported):
    system, done, text = imported["wecc"]
    grid = read_grid(*WECC)
    assert len(grid.buses) == 179 and len(grid.generators) == 29
    assert all({"GENROU", "IEEEG1"} <= set(g.models) for g in grid.generators)
    # 45 series capacitors (x < 0) are folded into their lines through the 48 passive
    # compensation buses between them: 179 - 48 buses remain, the DC network unchanged.
    assert len(system.network.bus) == 131 and system.units.count == 29
    assert sum("folded" in c for c in done.grid.changes) == 48
    ss = andes_system(*WECC)
    rows = [(int(a), int(b), float(x)) for a, b, x in zip(ss.Line.bus1.v, ss.Line.bus2.v,
                                                          ss.Line.x.v)]
    net = system.network
    keep = net.bus.tolist()
    mine = _kron(keep, zip(net.branch_from.tolist(), net.branch_to.tolist(),
                           net.branch_x_pu.tolist()), keep)
    np.testing.assert_allclose(mine, _kron([int(b) for b in ss.Bus.idx.v], rows, keep),
                               atol=1e-6 * np.abs(mine).max())
    # Machine and governor data from the DYR; no wind farm (the loader takes none).
    assert len(system.wind.name) == 0
    assert text.count("# [D] GENROU H") == 29 and text.count("# [D] IEEEG1 1/K") == 29
    assert np.all(system.units.h_s == [g.values["h_s"] for g in grid.generators])


def test_npcc_raw_dyr(imported):
    system, done, text = imported["npcc"]
    grid = read_grid(*NPCC)
    models = Counter(m for g in grid.generators for m in g.models)
    assert len(grid.buses) == 140 and len(grid.generators) == 48
    assert (models["GENROU"], models["GENCLS"], models["TGOV1"]) == (27, 21, 29)
    assert len(system.network.bus) == 140 and system.units.count == 48
    assert text.count("# [D] TGOV1 R") == 29
    # The 19 machines with no governor in the DYR keep none (no primary response).
    assert np.sum(system.units.gov_r_pu == defaults.NO_GOVERNOR_R_PU) == 19


def test_matpower_case118(imported):
    system, done, text = imported["case118"]
    assert len(system.network.bus) == 118 and len(system.network.branch_from) == 186
    assert system.units.count == 54 and len(system.wind.name) == 0
    assert text.count("# [M] mpc.gencost c1 + c2 x PMAX") == 54  # its own energy costs
    assert "# [M] mpc.gen PMAX" in text


def test_every_filled_value_is_listed_as_an_assumption(imported):
    """Each "[A]" value's field and unit appear in the header's assumptions block."""
    for system, done, text in imported.values():
        listed = {(f, n) for (f, _), names in done.assumptions.items() for n in names}
        data = tomllib.loads(text)
        for section in ("units", "wind"):
            for name, tab in data.get(section, {}).items():
                for line in text.split(f"[{section}.{name}]")[1].split("\n\n")[0].splitlines():
                    if "# [A]" in line:
                        assert (line.split("=")[0].strip(), name) in listed, (name, line)
        assert "# Assumptions (field: rule -- where):" in text


# -- 3. bad files ----------------------------------------------------------------------------


def _run(argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code, capsys.readouterr().err


def _files(tmp_path: Path) -> dict[str, Path]:
    made = {"garbage.raw": "hello\n", "garbage.m": "hello\n", "garbage.xlsx": "not a zip\n",
            "garbage.dyr": "1 'GENROU' 1 x y /\n", "grid.txt": "x\n",
            "islands.m": ("function mpc = islands\nmpc.baseMVA = 100;\nmpc.bus = [\n"
                          "1 3 50 0 0 0 1 1 0 345 1 1.1 0.9;\n2 1 50 0 0 0 1 1 0 345 1 1.1 0.9;\n"
                          "3 1 50 0 0 0 1 1 0 345 1 1.1 0.9;\n4 1 50 0 0 0 1 1 0 345 1 1.1 0.9;\n"
                          "];\nmpc.gen = [\n1 100 0 50 -50 1 100 1 200 0;\n];\n"
                          "mpc.branch = [\n1 2 0 0.1 0 0 0 0 0 0 1;\n3 4 0 0.1 0 0 0 0 0 0 1;\n"
                          "];\n")}
    for name, text in made.items():
        (tmp_path / name).write_text(text)
    return {name: tmp_path / name for name in made}


BAD = [  # (files, the file the error names, what it says)
    (["missing.raw"], "missing.raw", "no such file"),
    (["grid.txt"], "grid.txt", "unknown format '.txt'; allowed: one grid file (.raw"),
    (["garbage.raw"], "garbage.raw", "cannot read it as a PSS/E RAW file"),
    (["garbage.m"], "garbage.m", "cannot read it as a MATPOWER case"),
    (["garbage.xlsx"], "garbage.xlsx", "cannot read it as an ANDES workbook"),
    (["garbage.dyr"], "garbage.dyr", "a .dyr needs its .raw"),
    ([str(RAW39), "garbage.dyr"], "garbage.dyr", "as the PSS/E DYR file of ieee39.raw"),
    ([str(FULL39), str(WECC[1])], "wecc_full.dyr", "a .dyr goes with a .raw"),
    ([str(RAW39), str(CASE118)], "case118.m", "one file too many"),
    (["islands.m"], "islands.m", "does not load: network.branches.rows: the network is not "
                                 "connected"),
]


@pytest.mark.parametrize("files, named, says", BAD, ids=[b[1] + ":" + b[2][:12] for b in BAD])
def test_bad_files_are_one_line_exit_2_and_write_nothing(files, named, says, tmp_path,
                                                         capsys, monkeypatch):
    _files(tmp_path)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out" / "case.toml"
    out.parent.mkdir()
    code, err = _run(["case", "import", *files, "-o", str(out)], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert named in lines[0] and says in lines[0], err
    assert list(out.parent.iterdir()) == []  # no case, no temporary file


def test_without_andes_the_error_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "andes", None)  # import andes raises ImportError
    code, err = _run(["case", "import", str(RAW39), "-o", str(tmp_path / "c.toml")], capsys)
    assert code == 2 and err.strip() == f"fscuc: error: {NEEDS}"
    code, err = _run(["case", "import", str(RAW39), "-o", str(tmp_path / "no" / "c.toml")],
                     capsys)
    assert code == 2 and "c.toml: no such directory" in err
    assert list(tmp_path.iterdir()) == []


def test_an_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "case.toml"
    out.write_text("mine\n")
    code, err = _run(["case", "import", str(CASE118), "-o", str(out)], capsys)
    assert code == 2 and "case.toml: already exists; give --force" in err
    assert out.read_text() == "mine\n"
    main(["case", "import", str(CASE118), "-o", str(out), "--force", "--name", "ieee118"])
    assert re.search(r"wrote .*case.toml: 118 buses, 186 branches, 54 units",
                     capsys.readouterr().out)
    assert load_system({"case_file": "case.toml"}, tmp_path).name == "ieee118"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case.toml"]
