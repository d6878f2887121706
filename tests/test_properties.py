"""Property tests of the study loader: valid studies round-trip; any mutation of a valid study
is either valid or one clean FscucError — never another exception."""
from __future__ import annotations

import json
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fscuc.errors import FscucError
from fscuc.plugins import load_registry
from fscuc.study import Study, load_study

TINY = (Path(__file__).parent / "data" / "tiny.toml").read_text()
REGISTRY = load_registry()
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


losses = st.one_of(
    st.sampled_from(["mae", "mse"]),
    st.builds(lambda cp, cm: {"name": "linlin", "c_plus": cp, "c_minus": cm},
              st.floats(0.1, 10), st.floats(0.1, 10)),
    st.builds(lambda cp, cm: {"name": "quadquad", "c_plus": cp, "c_minus": cm},
              st.floats(0.1, 10), st.floats(0.1, 10)),
    st.builds(lambda t: {"name": "pinball", "tau": t}, st.floats(0.01, 0.99)),
)
predictors = st.lists(
    st.fixed_dictionaries({
        "hidden": st.lists(st.integers(1, 64), min_size=1, max_size=3),
        "loss": losses,
        "feature_set": st.sampled_from(["paper", "paper+context"]),
    }), min_size=1, max_size=4)


@SETTINGS
@given(seed=st.integers(0, 2**31), samples=st.integers(200, 5000),
       limit=st.floats(48.0, 49.9), preds=predictors, time_limit=st.floats(1, 1000),
       formulation=st.sampled_from(["tight", "paper"]),
       criterion=st.sampled_from(["largest-unit", "every-online-unit"]))
def test_valid_studies_round_trip(tmp_path_factory, seed, samples, limit, preds, time_limit,
                                  formulation, criterion):
    lines = ["[study]", 'name = "prop"', f"seed = {seed}", f"limit_hz = {limit!r}",
             "[dataset]", f"samples = {samples}"]
    for i, p in enumerate(preds):
        lines += ["[[predictors]]", f'name = "p{i}"', 'predictor = "mlp"',
                  *[f"{k} = {toml_value(v)}" for k, v in p.items()]]
    lines += ["[uc]", f"time_limit_s = {time_limit!r}", f'formulation = "{formulation}"',
              f'criterion = "{criterion}"']
    path = tmp_path_factory.mktemp("p") / "s.toml"
    path.write_text("\n".join(lines) + "\n")
    study = load_study(path, REGISTRY)
    assert (study.seed, study.samples, study.limit_hz) == (seed, samples, limit)
    assert [p.name for p in study.predictors] == [f"p{i}" for i in range(len(preds))]
    for spec, p in zip(study.predictors, preds):
        assert spec.predictor.params["hidden"] == p["hidden"]
        assert spec.feature_set == p["feature_set"]
        loss = p["loss"] if isinstance(p["loss"], str) else p["loss"]["name"]
        assert spec.loss.name == loss
        if isinstance(p["loss"], dict):
            for k, v in p["loss"].items():
                if k != "name":
                    assert spec.loss.params[k] == v
    assert all(c.uc["time_limit_s"] == time_limit and c.uc["formulation"] == formulation and
               c.uc["criterion"] == criterion for c in study.cases)
    # Loading is deterministic: the same text gives the same study hash.
    assert load_study(path, REGISTRY).hash == study.hash


junk_values = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False),
                        st.text(max_size=8), st.booleans(),
                        st.lists(st.integers(-3, 3), max_size=3),
                        st.just([]), st.just({}))


@SETTINGS
@given(data=st.data())
def test_mutations_are_valid_or_clean_errors(tmp_path_factory, data):
    lines = TINY.splitlines()
    assignments = [i for i, ln in enumerate(lines) if "=" in ln and not ln.startswith("#")]
    kind = data.draw(st.sampled_from(["value", "delete", "key", "garbage"]))
    i = data.draw(st.sampled_from(assignments))
    if kind == "value":
        key = lines[i].split("=")[0].strip()
        lines[i] = f"{key} = {toml_value(data.draw(junk_values))}"
    elif kind == "delete":
        del lines[i]
    elif kind == "key":
        value = lines[i].split("=", 1)[1]
        lines[i] = f"{data.draw(st.from_regex(r'[a-z_]{1,10}', fullmatch=True))} ={value}"
    else:
        lines.insert(i, data.draw(st.text(max_size=20)))
    path = tmp_path_factory.mktemp("m") / "s.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        study = load_study(path, REGISTRY)
    except FscucError as exc:
        msg = str(exc)
        assert str(path) in msg and "\n" not in msg.strip()
    else:
        assert isinstance(study, Study)
