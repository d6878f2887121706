"""Declared settings (``fscuc.config``): the generic reader, and the README's study reference,
which must be exactly what the declarations generate."""
from __future__ import annotations

from pathlib import Path

import pytest

from fscuc.config import (BEGIN, END, Derived, Key, Many, Ref, Required, Scope, Section, Table,
                          main, read_layers, reference, sections_of, splice, within)
from fscuc.errors import ParamError
from fscuc.study import STUDY_FILE

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_reference_is_what_the_declarations_generate():
    text = README.read_text()
    assert splice(text, reference(STUDY_FILE)) == text, (
        "the study reference in README.md is out of date: run `python -m fscuc.config`")


def test_the_generator_writes_and_checks(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{BEGIN}\nstale\n{END}\n\nafter\n")
    assert main(["--check", str(readme)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert main([str(readme)]) == 0 and main(["--check", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# title\n") and text.endswith(f"{END}\n\nafter\n")
    assert "### `[dataset.sampler]`" in text and "stale" not in text
    with pytest.raises(ValueError, match="markers"):
        splice("no markers", "body")


def test_every_section_and_key_is_described():
    sections = sections_of(STUDY_FILE)
    headings = [s.heading for s in sections]
    assert len(headings) == len(set(headings))
    for name in STUDY_FILE.names:
        assert any(h.strip("`[]") == name for h in headings), name
    for s in sections:
        assert s.description, s.name
        for k in s.keys:
            assert k.description and "see text" not in k.allowed(), (s.name, k.name)


def test_every_default_is_a_valid_value():
    """Reading an empty table gives the declared defaults (none fails its own checks)."""
    scope = Scope({"stem": "s", "f_nominal_hz": 50.0, "samples": 100, "predictors": ["p"],
                   "cases": ["a"]})
    for s in sections_of(STUDY_FILE):
        keys = [k.name for k in s.keys if not isinstance(k.default, Required)
                and not isinstance(k.kind, (Ref, Many)) and k.name != "backend"]
        s.read({}, only=keys, scope=scope)


SAMPLER = Section("sampler", "a nested table", (
    Key("load_mw", "interval", [1.0, 2.0], "a range", range=(0.0, None)),
))
SECTION = Section("s", "a test section", (
    Key("name", "str", Required("every thing needs a name"), "its name"),
    Key("limit", "num", Derived("nominal - 1", lambda v: v["nominal"] - 1), "a limit",
        range=(0, Derived("nominal", lambda v: v["nominal"])), hi_open=True),
    Key("pick", Derived("a known name", lambda v: tuple(v["names"])), "a", "one of them"),
    Key("sampler", Table(SAMPLER), {}, "nested"),
    Key("sims", Many(Ref("simulator")), ["swing"], "a list of components"),
))


def _resolve(kind: str, value):
    name = value if isinstance(value, str) else value.get("name")
    if not isinstance(name, str):
        raise ParamError("name", f"name the {kind} plugin")
    if name != "swing":
        raise ParamError("", f"unknown {kind} {name!r}")
    if isinstance(value, dict) and set(value) - {"name", "dt_s"}:
        raise ParamError(sorted(set(value) - {"name", "dt_s"})[0], "unknown key")
    return (kind, name)


SCOPE = Scope({"nominal": 50.0, "names": ["a", "b"]}, _resolve)


def test_derived_defaults_bounds_and_choices_and_nested_kinds():
    out = SECTION.read({"name": "x", "sampler": {"load_mw": 3}}, scope=SCOPE)
    assert out == {"name": "x", "limit": 49.0, "pick": "a", "sampler": {"load_mw": [3.0, 3.0]},
                   "sims": [("simulator", "swing")]}
    assert SECTION.read({"name": "x", "limit": 49.5, "pick": "b", "sims": ["swing", {
        "name": "swing", "dt_s": 0.01}]}, scope=SCOPE)["limit"] == 49.5


@pytest.mark.parametrize("table, key, words", [
    ({}, "name", "every thing needs a name"),
    ({"name": 3}, "name", "expected a string"),
    ({"name": "x", "limit": 50}, "limit", "allowed [0, 50.0)"),
    ({"name": "x", "pick": "c"}, "pick", "allowed: a, b"),
    ({"name": "x", "sampler": 4}, "sampler", "expected a table"),
    ({"name": "x", "sampler": {"load_mw": [2, 1]}}, "sampler.load_mw", "min 2.0 > max 1.0"),
    ({"name": "x", "sampler": {"lod_mw": 1}}, "sampler.lod_mw", "did you mean 'load_mw'"),
    ({"name": "x", "sims": []}, "sims", "non-empty list of simulators"),
    ({"name": "x", "sims": ["swing", "andes"]}, "sims[2]", "unknown simulator 'andes'"),
    ({"name": "x", "sims": [{"dt_s": 1}]}, "sims[1].name", "name the simulator plugin"),
    ({"name": "x", "sims": [{"name": "swing", "dtt": 1}]}, "sims[1].dtt", "unknown key"),
    ({"name": "x", "nmae": 1}, "nmae", "did you mean 'name'"),
])
def test_errors_name_the_key_relative_to_the_table(table, key, words):
    with pytest.raises(ParamError) as exc:
        SECTION.read(table, scope=SCOPE)
    assert exc.value.key == key and words in exc.value.message


def test_a_rest_component_takes_the_undeclared_keys():
    entry = Section("predictors", "", (
        Key("name", "str", Required(), "its name"),
        Key("predictor", Ref("simulator", rest=True), Required(), "the plugin"),
    ), rest="the plugin's parameters", form="array")
    assert entry.read({"name": "p", "predictor": "swing", "dt_s": 1}, scope=SCOPE) == {
        "name": "p", "predictor": ("simulator", "swing")}
    for table, key in (({"name": "p"}, "predictor"), ({"name": "p", "predictor": "x"},
                                                       "predictor"),
                       ({"name": "p", "predictor": "swing", "dtt": 1}, "dtt")):
        with pytest.raises(ParamError) as exc:
            entry.read(table, scope=SCOPE)
        assert exc.value.key == key
    assert "Any other key: the plugin's parameters" in entry.markdown()
    assert entry.heading == "`[[predictors]]`"
    with pytest.raises(TypeError):
        Section("bad", "", (Key("p", Ref("x", rest=True), None, ""),))


def test_layers_name_the_layer_a_key_came_from():
    read = SAMPLER.read
    layers = [("study.sampler", {"load_mw": [1, 2]}), ("cases[2].sampler", {})]
    assert read_layers(read, layers) == {"load_mw": [1.0, 2.0]}
    for over, key in (({"load_mw": [3, 1]}, "cases[2].sampler.load_mw"),
                      ({"lod": 1}, "cases[2].sampler.lod")):
        with pytest.raises(ParamError) as exc:
            read_layers(read, [layers[0], ("cases[2].sampler", over)])
        assert exc.value.key == key
    with pytest.raises(ParamError) as exc:
        read_layers(read, [("study.sampler", {"load_mw": "x"}), ("cases[2].sampler", {})])
    assert exc.value.key == "study.sampler.load_mw"


def test_within_keeps_the_error_class():
    class Special(ParamError):
        pass

    err = Special("c_plus", "out of range")
    err.original = KeyError("x")
    out = within("predictors[1].loss", err)
    assert type(out) is Special and out.original is err.original
    assert str(out) == "predictors[1].loss.c_plus: out of range"
    assert within("simulators", ParamError("[2]", "m")).key == "simulators[2]"
    assert within("dataset.split", ParamError("", "m")).key == "dataset.split"


def test_markdown_states_default_allowed_and_meaning():
    md = SECTION.markdown()
    assert "| `limit` | nominal - 1 | a number in [0, nominal) | a limit |" in md
    assert "| `name` | required | a string | its name |" in md
    assert "a table: `[sampler]`" in md and "`[1, 2]`" in SAMPLER.markdown()


def test_the_reference_writer_answers_help_and_bad_arguments_without_a_traceback(tmp_path,
                                                                                 capsys):
    from fscuc.config import main

    assert main(["--help"]) == 0 and "[--check] [FILE]" in capsys.readouterr().out
    assert main(["--bogus"]) == 2 and "'--bogus'" in capsys.readouterr().err
    missing = tmp_path / "missing.md"
    assert main([str(missing)]) == 2 and str(missing) in capsys.readouterr().err
    assert main([str(missing), "fscuc.nothing:ROOT"]) == 2
