"""Studies: TOML loading, validation against the plugins, sweeps and hashing.

A study is validated completely before anything runs: every error names the file, the dotted
key (``predictors[2].loss.c_plus``), the line where it can be found, and what is allowed.
A component reference is either a plugin name (``simulator = "swing"``) or a table with a
``name`` and the component's own parameters (``loss = {name = "linlin", c_plus = 5}``).
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fscuc import blame
from fscuc.errors import FscucError, ParamError, PluginError, StudyError, closest
from fscuc.plugins import Entry, Registry
from fscuc.types import System

SECTIONS = ("study", "system", "dataset", "predictors", "sweeps", "uc", "cases", "validation",
            "closed_loop", "report")
STUDY_KEYS = ("name", "seed", "limit_hz", "description")
DATASET_KEYS = ("samples", "simulator", "contingencies", "sampler", "split")
PREDICTOR_HOST_KEYS = ("name", "predictor", "loss", "feature_set", "margin")
SWEEP_KEYS = ("over",)
UC_HOST_KEYS = ("backend", "day")
CASE_KEYS = ("name", "predictor", "uc", "backend", "description", "closed_loop")
VALIDATION_KEYS = ("enabled", "simulators", "dataset_points", "tie_mw")
REPORT_KEYS = ("title", "baseline_case", "pareto_x")
CONTINGENCIES = ("largest", "every-online-unit")
DEFAULT_SPLIT = {"train": 0.6, "val": 0.15, "calibration": 0.1, "test": 0.15}
MIN_TRAIN = 20
NO_PREDICTOR = "none"


@dataclass
class ComponentRef:
    name: str
    params: dict[str, Any]


@dataclass
class PredictorSpec:
    name: str
    predictor: ComponentRef
    loss: ComponentRef | None
    feature_set: str
    margin: dict[str, Any]


@dataclass
class CaseSpec:
    name: str
    predictor: str | None  # a PredictorSpec name, None = no frequency constraint
    uc: dict[str, Any]
    backend: ComponentRef
    description: str = ""
    #: ``[closed_loop]`` with the case's overrides (:func:`fscuc.loop.check_loop_params`) and
    #: ``simulator`` as ``{"name", "params"}``; ``rounds = 0``: no closed loop
    closed_loop: dict[str, Any] = field(default_factory=dict)

    @property
    def rounds(self) -> int:
        return int(self.closed_loop.get("rounds", 0)) if self.predictor else 0


@dataclass
class Study:
    path: Path
    text: str
    name: str
    seed: int
    limit_hz: float
    description: str
    system_params: dict[str, Any]
    system: System
    samples: int
    contingencies: str
    simulator: ComponentRef
    sampler: dict[str, Any]
    split: dict[str, float]
    predictors: list[PredictorSpec]
    day: dict[str, Any]
    cases: list[CaseSpec]
    validation_enabled: bool
    validation_simulators: list[ComponentRef]
    report: dict[str, Any] = field(default_factory=dict)
    #: dataset points re-simulated by every other validation simulator (fidelity), 0 = none
    fidelity_points: int = 0
    #: largest-unit validation also trips every online unit within this of the largest (MW)
    tie_mw: float = 1.0

    def normalised(self) -> dict[str, Any]:
        """Everything that decides results, in canonical form (the study hash covers it)."""
        d = {
            "name": self.name, "seed": self.seed, "limit_hz": self.limit_hz,
            "system": self.system_params, "samples": self.samples,
            "contingencies": self.contingencies, "simulator": asdict(self.simulator),
            "sampler": self.sampler, "split": self.split,
            "predictors": [asdict(p) for p in self.predictors], "day": self.day,
            # a case without a closed loop hashes as before the loop existed
            "cases": [{k: v for k, v in asdict(c).items() if k != "closed_loop" or v}
                      for c in self.cases],
            "validation": [asdict(s) for s in self.validation_simulators]
            if self.validation_enabled else [],
            "fidelity_points": self.fidelity_points,
            "tie_mw": self.tie_mw,
        }
        return d

    @property
    def hash(self) -> str:
        return content_hash(self.normalised())

    @property
    def validation_labels(self) -> list[str]:
        """Item labels of the validation simulators, unique even when a name repeats."""
        out = []
        for ref in self.validation_simulators:
            label, i = ref.name, 2
            while label in out:
                label, i = f"{ref.name}#{i}", i + 1
            out.append(label)
        return out

    def predictor(self, name: str) -> PredictorSpec:
        return next(p for p in self.predictors if p.name == name)


def canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_jsonable)


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not hashable as JSON: {type(obj).__name__}")


def content_hash(obj: Any) -> str:
    return hashlib.sha256(canonical(obj).encode()).hexdigest()[:16]


# -- locating keys in the text, for error messages -----------------------------------------

def _line_of(text: str, key: str) -> int | None:
    """Best-effort line of a dotted key (``predictors[1].loss.c_plus``) in the TOML text."""
    parts = [p for p in re.split(r"[.\[\]]+", key) if p and not p.isdigit()]
    if not parts:
        return None
    m = re.match(r"(\w+)\[(\d+)\]", key)
    lines = text.splitlines()
    start = 0
    if parts[0] in SECTIONS:
        section = parts[0]
        headers = [i for i, ln in enumerate(lines)
                   if re.match(rf"\s*\[\[?\s*{re.escape(section)}\s*[\].]", ln)]
        if m and m.group(1) == section:
            idx = int(m.group(2)) - 1
            arr = [i for i in headers if re.match(rf"\s*\[\[\s*{re.escape(section)}\s*\]\]",
                                                   lines[i])]
            if 0 <= idx < len(arr):
                headers = [arr[idx]]
        if headers:
            start = headers[0]
        if len(parts) == 1:
            return start + 1 if headers else None
    last = parts[-1]
    pat = re.compile(rf'(^|[\s{{,.])"?{re.escape(last)}"?\s*=')
    for i in range(start, len(lines)):
        if pat.search(lines[i]):
            return i + 1
    return start + 1 if start else None


class _Ctx:
    def __init__(self, path: Path, text: str):
        self.path, self.text = path, text

    def fail(self, key: str | None, message: str) -> StudyError:
        return StudyError(str(self.path), key, message, _line_of(self.text, key) if key else None)

    def plugin_bug(self, key: str, exc: Exception, entry: Entry, method: str) -> PluginError:
        """A plugin's own code raised (not a ParamError): blame it, at its file and line."""
        where = self.fail(key, blame.describe(exc, entry, during=method))
        return PluginError(str(where), original=exc)

    def param(self, prefix: str, exc: ParamError) -> StudyError:
        key = f"{prefix}.{exc.key}" if prefix else exc.key
        return self.fail(key, exc.message)

    def table(self, value: Any, key: str) -> dict:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {type(value).__name__} {value!r}")
        return value

    def keys(self, table: dict, allowed: tuple[str, ...], prefix: str) -> None:
        for k in table:
            if k not in allowed:
                raise self.fail(f"{prefix}.{k}" if prefix else k,
                                f"unknown key; {closest(k, allowed)}")


def _ref(ctx: _Ctx, value: Any, key: str, registry: Registry, kind: str) -> ComponentRef:
    if isinstance(value, str):
        name, params = value, {}
    elif isinstance(value, dict):
        params = dict(value)
        name = params.pop("name", None)
        if not isinstance(name, str):
            raise ctx.fail(f"{key}.name", f"a {kind} table needs a name; allowed: "
                                          f"{', '.join(registry.names(kind))}")
    else:
        raise ctx.fail(key, f"expected a {kind} name or table, got {value!r}")
    try:
        entry = registry.entry(kind, name)
    except FscucError as exc:
        raise ctx.fail(key, str(exc)) from None
    try:
        params = entry.component.check_params(params)
    except ParamError as exc:
        raise ctx.param(key, exc) from None
    except FscucError as exc:  # a plugin's own one-line error: add where in the study
        raise ctx.fail(key, str(exc)) from None
    except Exception as exc:  # a bug in the plugin, not in the study or in fscuc
        raise ctx.plugin_bug(key, exc, entry, "check_params") from exc
    return ComponentRef(name, params)


def _check_near_ties(ctx: _Ctx, key: str, case: dict, uc: dict, spec) -> None:
    """``tie_mw`` > 0 (secure near-tie trips) works with check-lazy only so far."""
    from fscuc.milp.lazy import secures_near_ties

    if uc.get("tie_mw", 0.0) <= 0 or spec is None or uc["criterion"] != "largest-unit":
        return
    if not secures_near_ties(uc["formulation"], spec.feature_set):
        where = f"{key}.uc.tie_mw" if "tie_mw" in case.get("uc", {}) else "uc.tie_mw"
        raise ctx.fail(where, f"securing near ties is not yet supported for predictor "
                              f"{spec.name!r} (feature_set {spec.feature_set!r}, formulation "
                              f"{uc['formulation']!r}); allowed: formulation 'check' with "
                              f"feature_set 'headroom' or 'paper+context', or tie_mw = 0")


def _closed_loop(ctx: _Ctx, study_table: dict, case_table: dict, case_key: str,
                 registry: Registry, dataset_simulator: ComponentRef) -> dict[str, Any]:
    """The case's closed-loop settings: ``[closed_loop]`` with its ``closed_loop`` table over
    it; the simulator labelling the added points defaults to the dataset's."""
    from fscuc.loop import KEYS, check_loop_params

    merged = {**study_table, **case_table}
    for table, prefix in ((study_table, "closed_loop"), (case_table, f"{case_key}.closed_loop")):
        ctx.keys(table, KEYS, prefix)
    sim_v = merged.pop("simulator", None)
    try:
        out = check_loop_params(merged)
    except ParamError as exc:
        where = f"{case_key}.closed_loop" if exc.key in case_table else "closed_loop"
        raise ctx.param(where, exc) from None
    if not out["rounds"]:
        return {}  # no loop: the case's key (and so its stored results) is as before
    if sim_v is None:
        sim = dataset_simulator
    else:
        where = (f"{case_key}.closed_loop.simulator" if "simulator" in case_table
                 else "closed_loop.simulator")
        sim = _ref(ctx, sim_v, where, registry, "simulator")
    out["simulator"] = {"name": sim.name, "params": sim.params}
    return out


def _number(ctx: _Ctx, table: dict, key: str, prefix: str, default: Any, **kw: Any) -> Any:
    from fscuc.errors import number

    try:
        return number(table, key, default, **kw)
    except ParamError as exc:
        raise ctx.param(prefix, exc) from None


def _expand_sweeps(ctx: _Ctx, sweeps: Any) -> list[tuple[str, dict]]:
    if not isinstance(sweeps, list):
        raise ctx.fail("sweeps", "expected an array of tables ([[sweeps]])")
    out = []
    for i, sw in enumerate(sweeps, start=1):
        key = f"sweeps[{i}]"
        sw = dict(ctx.table(sw, key))
        over = sw.pop("over", None)
        if not isinstance(over, dict) or not over:
            raise ctx.fail(f"{key}.over", "a sweep needs a non-empty table of parameter lists, "
                                          "e.g. over = {hidden = [[2], [4], [8]]}")
        for k, values in over.items():
            if not isinstance(values, list) or not values:
                raise ctx.fail(f"{key}.over.{k}", "expected a non-empty list of values")
        prefix = sw.pop("name", None) or f"sweep{i}"
        names = list(over)
        for combo in itertools.product(*(over[k] for k in names)):
            entry = copy.deepcopy(sw)
            label = []
            for k, v in zip(names, combo):
                target, leaf = entry, k
                if "." in k:  # e.g. "loss.c_plus": into a component table
                    head, leaf = k.split(".", 1)
                    sub = entry.get(head, {})
                    sub = {"name": sub} if isinstance(sub, str) else dict(sub)
                    entry[head] = sub
                    target = sub
                target[leaf] = v
                label.append(f"{k}={json.dumps(v, separators=(',', ''))}")
            entry["name"] = f"{prefix}[{','.join(label)}]"
            out.append((key, entry))
    return out


def _sets_anything(table: dict) -> bool:
    """Whether parsed TOML holds any value other than (nested) empty tables: a study that
    sets nothing would silently run all the defaults, which is never what was meant."""
    return any(_sets_anything(v) if isinstance(v, dict) else True for v in table.values())


def load_study(path: str | Path, registry: Registry, *, time_limit_s: float | None = None
               ) -> Study:
    """Read and validate a study; raise :class:`StudyError` on the first problem."""
    from fscuc.margins import check_margin_params
    from fscuc.milp.solve import check_uc_settings
    from fscuc.system.case import load_system
    from fscuc.system.day import check_day_params
    from fscuc.system.features import FEATURE_SETS
    from fscuc.system.sampler import check_sampler_params

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise StudyError(str(path), None, "no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(str(path), None, f"cannot read: {exc}") from None
    ctx = _Ctx(path, text)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"line (\d+)", msg)
        raise StudyError(str(path), None, f"TOML syntax error: {msg}",
                         int(m.group(1)) if m else None) from None
    if not _sets_anything(raw):
        raise StudyError(str(path), None, "empty study: no settings, only comments or empty "
                                          "tables (a study needs at least one key, e.g. "
                                          "[study] name = \"my-study\"; the rest has defaults)")
    ctx.keys(raw, SECTIONS, "")

    # [study]
    st = ctx.table(raw.get("study", {}), "study")
    ctx.keys(st, STUDY_KEYS, "study")
    name = st.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ctx.fail("study.name", "expected a non-empty string")
    seed = _number(ctx, st, "seed", "study", 0, lo=0, integer=True)
    system_table = ctx.table(raw.get("system", {"case": "ieee39-wind"}), "system")
    try:
        system = load_system(copy.deepcopy(system_table), path.parent)
    except ParamError as exc:
        raise ctx.param("system", exc) from None
    f0 = system.f_nominal_hz
    limit_hz = _number(ctx, st, "limit_hz", "study", f0 - 0.8, lo=0, hi=f0, lo_open=True,
                       hi_open=True)
    description = str(st.get("description", ""))

    # [dataset]
    ds = ctx.table(raw.get("dataset", {}), "dataset")
    ctx.keys(ds, DATASET_KEYS, "dataset")
    samples = _number(ctx, ds, "samples", "dataset", 400, lo=1, integer=True)
    contingencies = ds.get("contingencies", "largest")
    if contingencies not in CONTINGENCIES:
        raise ctx.fail("dataset.contingencies",
                       f"{contingencies!r} is not allowed; {closest(str(contingencies), CONTINGENCIES)}")
    simulator = _ref(ctx, ds.get("simulator", "swing"), "dataset.simulator", registry,
                     "simulator")
    try:
        sampler = check_sampler_params(copy.deepcopy(ctx.table(ds.get("sampler", {}),
                                                               "dataset.sampler")))
    except ParamError as exc:
        raise ctx.param("dataset.sampler", exc) from None
    split_t = ctx.table(ds.get("split", DEFAULT_SPLIT), "dataset.split")
    ctx.keys(split_t, tuple(DEFAULT_SPLIT), "dataset.split")
    split = {k: _number(ctx, split_t, k, "dataset.split", DEFAULT_SPLIT[k] if k not in split_t
                        else None, lo=0, hi=1) for k in DEFAULT_SPLIT}
    if abs(sum(split.values()) - 1) > 1e-9:
        raise ctx.fail("dataset.split", f"shares must sum to 1, got {sum(split.values()):g}")
    if split["train"] * samples < MIN_TRAIN or split["test"] * samples < 5 or \
            split["val"] * samples < 5:
        raise ctx.fail("dataset.samples",
                       f"{samples} samples are too few to split {split} (need >= {MIN_TRAIN} "
                       f"training and >= 5 validation and test samples)")

    # [[predictors]] and [[sweeps]]
    preds_raw = raw.get("predictors", [])
    if not isinstance(preds_raw, list):
        raise ctx.fail("predictors", "expected an array of tables ([[predictors]])")
    entries = [(f"predictors[{i}]", p) for i, p in enumerate(preds_raw, start=1)]
    if "sweeps" in raw:
        entries += _expand_sweeps(ctx, raw["sweeps"])
    predictors: list[PredictorSpec] = []
    for key, entry in entries:
        entry = dict(ctx.table(entry, key))
        pname = entry.pop("name", None)
        if not isinstance(pname, str) or not pname:
            raise ctx.fail(f"{key}.name", "every predictor needs a unique name")
        if pname == NO_PREDICTOR or any(p.name == pname for p in predictors):
            raise ctx.fail(f"{key}.name", f"duplicate or reserved predictor name {pname!r}")
        plugin = entry.pop("predictor", None)
        if not isinstance(plugin, str):
            raise ctx.fail(f"{key}.predictor", f"name the predictor plugin; allowed: "
                                               f"{', '.join(registry.names('predictor'))}")
        loss_v = entry.pop("loss", None)
        feature_set = entry.pop("feature_set", "paper")
        if feature_set not in FEATURE_SETS:
            raise ctx.fail(f"{key}.feature_set",
                           f"{feature_set!r} is not allowed; {closest(str(feature_set), FEATURE_SETS)}")
        try:
            margin = check_margin_params(copy.deepcopy(entry.pop("margin", {}) or {}))
        except ParamError as exc:
            raise ctx.param(f"{key}.margin", exc) from None
        if margin.get("kind") == "conformal":
            from fscuc.margins import min_calibration_samples

            need = min_calibration_samples(margin["coverage"])
            have = int(split["calibration"] * samples)
            if have < need:
                raise ctx.fail(f"{key}.margin.coverage",
                               f"a {margin['coverage']:g} conformal margin needs >= {need} "
                               f"calibration samples, the split gives about {have}; raise "
                               f"dataset.samples or dataset.split.calibration")
        pref = _ref(ctx, {"name": plugin, **entry}, key, registry, "predictor")
        comp = registry.get("predictor", plugin)
        if comp.uses_loss:
            loss = _ref(ctx, loss_v if loss_v is not None else "mse", f"{key}.loss", registry,
                        "loss")
        elif loss_v is not None:
            raise ctx.fail(f"{key}.loss", f"predictor {plugin!r} does not train with a loss; "
                                          f"remove the key")
        else:
            loss = None
        predictors.append(PredictorSpec(pname, pref, loss, feature_set, margin))

    # [uc] and [[cases]]
    uc_raw = dict(ctx.table(raw.get("uc", {}), "uc"))
    day_t = ctx.table(uc_raw.pop("day", {}), "uc.day")
    try:
        day = check_day_params(copy.deepcopy(day_t))
    except ParamError as exc:
        raise ctx.param("uc.day", exc) from None
    backend_v = uc_raw.pop("backend", "cbc")
    if time_limit_s is not None:
        uc_raw["time_limit_s"] = time_limit_s
    loop_raw = ctx.table(raw.get("closed_loop", {}), "closed_loop")
    cases_raw = raw.get("cases")
    if cases_raw is None:
        cases_raw = [{"name": "no-frequency-constraint", "predictor": NO_PREDICTOR}] + \
            [{"name": p.name, "predictor": p.name} for p in predictors]
    if not isinstance(cases_raw, list) or not cases_raw:
        raise ctx.fail("cases", "expected a non-empty array of tables ([[cases]])")
    cases: list[CaseSpec] = []
    pnames = [p.name for p in predictors]
    for i, c in enumerate(cases_raw, start=1):
        key = f"cases[{i}]"
        c = ctx.table(c, key)
        ctx.keys(c, CASE_KEYS, key)
        cname = c.get("name")
        if not isinstance(cname, str) or not cname:
            raise ctx.fail(f"{key}.name", "every case needs a name")
        if any(x.name == cname for x in cases):
            raise ctx.fail(f"{key}.name", f"duplicate case name {cname!r}")
        pred = c.get("predictor", NO_PREDICTOR)
        if pred != NO_PREDICTOR and pred not in pnames:
            raise ctx.fail(f"{key}.predictor",
                           f"no predictor named {pred!r}; {closest(str(pred), [NO_PREDICTOR, *pnames])}")
        uc_case = {**uc_raw, **ctx.table(c.get("uc", {}), f"{key}.uc")}
        if time_limit_s is not None:
            uc_case["time_limit_s"] = time_limit_s
        try:
            uc = check_uc_settings(copy.deepcopy(uc_case))
        except ParamError as exc:
            where = f"{key}.uc" if exc.key in c.get("uc", {}) else "uc"
            raise ctx.param(where, exc) from None
        backend = _ref(ctx, c.get("backend", backend_v), f"{key}.backend" if "backend" in c
                       else "uc.backend", registry, "backend")
        _check_near_ties(ctx, key, c, uc, next((p for p in predictors if p.name == pred), None))
        if "#" in cname or "@" in cname:
            raise ctx.fail(f"{key}.name", f"case name {cname!r} contains '#' or '@' (they "
                                          f"name closed-loop rounds and validations)")
        loop_case = ctx.table(c.get("closed_loop", {}), f"{key}.closed_loop")
        if loop_case.get("rounds", 0) and pred == NO_PREDICTOR:
            raise ctx.fail(f"{key}.closed_loop.rounds", "a closed loop retrains the case's "
                                                        "predictor; this case has none")
        cases.append(CaseSpec(cname, None if pred == NO_PREDICTOR else pred, uc, backend,
                              str(c.get("description", "")),
                              _closed_loop(ctx, loop_raw, loop_case, key, registry,
                                           simulator)))

    # [validation]
    va = ctx.table(raw.get("validation", {}), "validation")
    ctx.keys(va, VALIDATION_KEYS, "validation")
    enabled = va.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ctx.fail("validation.enabled", f"expected true or false, got {enabled!r}")
    sims_raw = va.get("simulators", [{"name": simulator.name, **simulator.params}])
    if not isinstance(sims_raw, list) or not sims_raw:
        raise ctx.fail("validation.simulators", "expected a non-empty list of simulators")
    vsims = [_ref(ctx, s, f"validation.simulators[{i}]", registry, "simulator")
             for i, s in enumerate(sims_raw, start=1)]

    fidelity_points = _number(ctx, va, "dataset_points", "validation", 0, lo=0, hi=samples,
                              integer=True)
    from fscuc.closedloop import TIE_MW
    tie_mw = _number(ctx, va, "tie_mw", "validation", TIE_MW, lo=0.0, hi=1e4)

    rep = ctx.table(raw.get("report", {}), "report")
    ctx.keys(rep, REPORT_KEYS, "report")
    if "baseline_case" in rep and rep["baseline_case"] not in [c.name for c in cases]:
        raise ctx.fail("report.baseline_case",
                       f"no case named {rep['baseline_case']!r}; "
                       f"{closest(str(rep['baseline_case']), [c.name for c in cases])}")

    return Study(path=path, text=text, name=name, seed=seed, limit_hz=limit_hz,
                 description=description, system_params=system_table, system=system,
                 samples=samples, contingencies=contingencies, simulator=simulator,
                 sampler=sampler, split=split, predictors=predictors, day=day, cases=cases,
                 validation_enabled=enabled, validation_simulators=vsims, report=rep,
                 fidelity_points=fidelity_points, tie_mw=tie_mw)
