"""Studies: TOML loading, validation against the plugins, sweeps and hashing.

A study is validated completely before anything runs: every error names the file, the dotted
key (``predictors[2].loss.c_plus``), the line where it can be found, and what is allowed.
A component reference is either a plugin name (``simulator = "swing"``) or a table with a
``name`` and the component's own parameters (``loss = {name = "linlin", c_plus = 5}``).

Every section is declared once with :mod:`fscuc.config` where its meaning lives (the study's
own sections here; ``[uc]`` in :mod:`fscuc.milp.settings`, ``[uc.day]``, ``[dataset.sampler]``,
``margin`` and ``[closed_loop]`` in their modules) and read by :meth:`_Reader.read`; the
README's study reference is generated from the same declarations (``python -m fscuc.config``).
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
from fscuc.closedloop import TIE_MW
from fscuc.config import Derived, Key, Many, Ref, Required, Scope, Section, Table, \
    read_layers, within
from fscuc.errors import FscucError, ParamError, PluginError, StudyError
from fscuc.loop import LOOP, check_loop_params
from fscuc.margins import MARGIN, check_margin_params, min_calibration_samples
from fscuc.milp.backoff import length_problem
from fscuc.milp.settings import UC, check_uc_settings
from fscuc.plugins import Registry
from fscuc.system.case import SYSTEM, load_system
from fscuc.system.day import DAY, check_day_params
from fscuc.system.features import FEATURE_SET
from fscuc.system.sampler import CONTINGENCY_MODES, SAMPLER, check_sampler_params
from fscuc.types import System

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
        return unique_labels(self.validation_simulators)

    def predictor(self, name: str) -> PredictorSpec:
        return next(p for p in self.predictors if p.name == name)


def unique_labels(refs: list[ComponentRef]) -> list[str]:
    """The components' names, ``NAME#2``, ``NAME#3``… where a name repeats."""
    out: list[str] = []
    for ref in refs:
        label, i = ref.name, 2
        while label in out:
            label, i = f"{ref.name}#{i}", i + 1
        out.append(label)
    return out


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


# -- the study file's sections, declared -----------------------------------------------------

MIN_TRAIN = 20
NO_PREDICTOR = "none"
PREDICTOR_NAME = "every predictor needs a unique name"
CASE_NAME = "every case needs a name"
OVER = "a sweep needs a non-empty table of parameter lists, e.g. over = {hidden = [[2], [4], [8]]}"


def _predictor_name(name: str) -> str:
    if not name:
        raise ParamError("name", PREDICTOR_NAME)
    if name == NO_PREDICTOR:
        raise ParamError("name", f"duplicate or reserved predictor name {name!r}")
    return name


def _case_name(name: str) -> str:
    if not name:
        raise ParamError("name", CASE_NAME)
    if "#" in name or "@" in name:
        raise ParamError("name", f"case name {name!r} contains '#' or '@' (they name "
                                 f"closed-loop rounds and validations)")
    return name


def _study_name(name: str) -> str:
    if not name:
        raise ParamError("name", "expected a non-empty string")
    return name


STUDY = Section("study", "What the study is called, its seed and its frequency limit.", (
    Key("name", "str", Derived("the file's name without `.toml`", lambda v: v["stem"]),
        "names the study in the store and the report", check=_study_name),
    Key("seed", "int", 0, "seeds every draw: the same study and seed give the same dataset, "
        "models and schedules", range=(0, None)),
    Key("limit_hz", "num", Derived("nominal − 0.8 Hz", lambda v: v["f_nominal_hz"] - 0.8),
        "the frequency-nadir limit (Hz)",
        range=(0, Derived("nominal", lambda v: v["f_nominal_hz"])), lo_open=True,
        hi_open=True),
    Key("description", "str", "", "free text, shown in the report"),
))



def _split(table: dict[str, Any]) -> dict[str, float]:
    split = SPLIT.read(table)
    if abs(sum(split.values()) - 1) > 1e-9:
        raise ParamError("", f"shares must sum to 1, got {sum(split.values()):g}")
    return split


SPLIT = Section("dataset.split", "Shares of the dataset's points; they must sum to 1.", (
    Key("train", "num", 0.6, "training", range=(0, 1)),
    Key("val", "num", 0.15, "validation (early stopping, model selection)", range=(0, 1)),
    Key("calibration", "num", 0.1, "calibration of conformal margins", range=(0, 1)),
    Key("test", "num", 0.15, "test (the report's metrics)", range=(0, 1)),
))

DATASET = Section("dataset", "The labelled operating points the predictors learn from.", (
    Key("samples", "int", 400, "operating points drawn", range=(1, None)),
    Key("simulator", Ref("simulator"), "swing", "labels each point with its frequency nadir"),
    Key("contingencies", CONTINGENCY_MODES, "largest",
        "the trip of each point: the unit with the largest output (eq. 3), or every online "
        "unit in turn"),
    Key("sampler", Table(SAMPLER, check_sampler_params), {}, "how the points are drawn"),
    Key("split", Table(SPLIT, _split), {}, "how the points are split"),
))

PREDICTOR = Section("predictors", "A predictor trained on the dataset; a case names it to "
                    "embed it into its UC.", (
    Key("name", "str", Required(PREDICTOR_NAME), "unique, not `\"none\"`",
        check=_predictor_name),
    Key("predictor", Ref("predictor", rest=True), Required(), "the predictor plugin"),
    Key("loss", Ref("loss"), "mse", "the training loss (only for predictors that train with "
        "one)"),
    FEATURE_SET,
    Key("margin", Table(MARGIN, check_margin_params), {}, "a security margin on the "
        "predictor's bound"),
), rest="a parameter of the predictor plugin (`mlp`: `hidden`, `epochs`, `shape`, …; "
        "`fscuc plugins`)", form="array")


def _over(over: Any) -> dict[str, list]:
    if not isinstance(over, dict) or not over:
        raise ParamError("over", OVER)
    for k, values in over.items():
        if not isinstance(values, list) or not values:
            raise ParamError(f"over.{k}", "expected a non-empty list of values")
    return over


SWEEP = Section("sweeps", "Expands into one predictor per combination of the lists in `over`, "
                "named `NAME[key=value,…]`.", (
    Key("name", "str", "", "the predictors' name prefix (empty: `sweep<i>`, i the sweep's "
        "position)"),
    Key("over", "any", Required(OVER), "the lists to combine, e.g. `{hidden = [[2], [4]]}`; "
        "a dotted key (`\"loss.c_plus\"`) sets a parameter of a component table", check=_over,
        values="a non-empty table of non-empty lists"),
), rest="as in `[[predictors]]`, the same for every predictor of the sweep", form="array")

UC_TABLE = Section("uc", UC.description, (
    Key("backend", Ref("backend"), "cbc", "the MILP backend"),
    Key("day", Table(DAY, check_day_params), {}, "the UC horizon"),
    *UC.keys,
))

CASE = Section("cases", "A UC solve.  Without `[[cases]]`: `no-frequency-constraint` "
               "(predictor `\"none\"`) and one case per predictor, named after it.", (
    Key("name", "str", Required(CASE_NAME), "unique, without `#` or `@` (they name "
        "closed-loop rounds and validations)", check=_case_name),
    Key("predictor", Derived("a `[[predictors]]` name or `\"none\"`",
                             lambda v: (NO_PREDICTOR, *v["predictors"])), NO_PREDICTOR,
        "the frequency constraint (`\"none\"`: none)"),
    Key("description", "str", "", "free text, shown in the report"),
    Key("uc", Table(UC, check_uc_settings), {}, "overrides of single `[uc]` keys (not "
        "`backend`, `day`)"),
    # read laid over [uc]'s (see _case): without either, [uc]'s default
    Key("backend", Ref("backend"),
        Derived("`[uc] backend`", lambda v: UC_TABLE.key("backend").default),
        "the case's MILP backend"),
    Key("closed_loop", Table(LOOP, check_loop_params), {}, "overrides of single "
        "`[closed_loop]` keys"),
), form="array")


def _default_cases(predictors: list[str]) -> list[dict[str, str]]:
    return [{"name": "no-frequency-constraint", "predictor": NO_PREDICTOR},
            *({"name": p, "predictor": p} for p in predictors)]


def _as_table(ref: ComponentRef) -> dict[str, Any]:
    return {"name": ref.name, **ref.params}


VALIDATION = Section("validation", "The re-simulation of every committed schedule, hour by "
                     "hour, exactly as scheduled.", (
    Key("enabled", "bool", True, "re-simulate the schedules"),
    Key("simulators", Many(Ref("simulator")),
        Derived("the dataset's simulator", lambda v: [_as_table(v["simulator"])]),
        "each re-simulates every schedule; with two or more, their results are compared"),
    Key("dataset_points", "int", 0, "dataset points every other simulator re-simulates "
        "(fidelity; 0: none)", range=(0, Derived("`dataset.samples`", lambda v: v["samples"]))),
    Key("tie_mw", "num", TIE_MW, "largest-unit schedules also trip every online unit within "
        "this of the hour's largest output (near ties, MW)", range=(0.0, 1e4)),
))

REPORT = Section("report", "What `fscuc report` shows (it reads the stored study text).", (
    Key("baseline_case", Derived("a case name", lambda v: tuple(v["cases"])),
        Derived("the first case without a predictor", lambda v: None),
        "the case the others' costs are compared with", optional=True),
    Key("title", "any", None, "accepted, not shown yet", optional=True, values="any value"),
    Key("pareto_x", "any", None, "accepted, not used yet", optional=True, values="any value"),
))

#: The study file: its keys are its sections (the reference's overview, unknown sections).
STUDY_FILE = Section("", "A study is one TOML file; every section is optional.  Sections:", (
    Key("study", Table(STUDY), {}, "name, seed, frequency limit"),
    Key("system", Table(SYSTEM), {"case": "ieee39-wind"}, "the power system"),
    Key("dataset", Table(DATASET), {}, "the labelled operating points"),
    Key("predictors", Many(Table(PREDICTOR)), [], "the predictors to train"),
    Key("sweeps", Many(Table(SWEEP)), [], "predictors by combination"),
    Key("uc", Table(UC_TABLE), {}, "the UC MILP of every case"),
    Key("cases", Many(Table(CASE)), Derived("one without a predictor and one per predictor",
                                            lambda v: _default_cases(v["predictors"])),
        "the UC solves"),
    Key("validation", Table(VALIDATION), {}, "re-simulation of the schedules"),
    Key("closed_loop", Table(LOOP), {}, "closed-loop rounds of the learned cases"),
    Key("report", Table(REPORT), {}, "the report"),
))
SECTIONS = STUDY_FILE.names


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


class _PluginBug(ParamError):
    """A plugin's own code raised while checking its parameters: not bad input, so it is
    blamed on the plugin (its file and line), at the study key that named it."""

    def __init__(self, exc: Exception, entry, method: str):
        super().__init__("", blame.describe(exc, entry, during=method))
        self.original = exc


class _Reader:
    """A study file being read: each table with its declaration (:meth:`read`), every error
    named by file, dotted key and line, component references resolved by the registry."""

    def __init__(self, path: Path, text: str, raw: dict[str, Any], registry: Registry):
        self.path, self.text, self.raw, self.registry = path, text, raw, registry
        #: what derived defaults, bounds and choices read (see the declarations)
        self.known: dict[str, Any] = {"stem": path.stem}
        self.scope = Scope(self.known, self.resolve)
        #: a closed loop's default check simulators: the study's validation simulators
        self.loop_checks: list = []

    def fail(self, key: str | None, message: str) -> StudyError:
        return StudyError(str(self.path), key, message, _line_of(self.text, key) if key else None)

    def located(self, exc: ParamError) -> FscucError:
        """``exc`` (its key from the file's top) as the error the user sees."""
        where = self.fail(exc.key or None, exc.message)
        return PluginError(str(where), original=exc.original) if isinstance(exc, _PluginBug) \
            else where

    def table(self, value: Any, at: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(at, f"expected a table, got {type(value).__name__} {value!r}")
        return value

    def array(self, name: str, value: Any) -> list[tuple[str, Any]]:
        """The tables of ``[[name]]`` with their keys (``predictors[2]``)."""
        if not isinstance(value, list):
            raise self.fail(name, f"expected an array of tables ([[{name}]])")
        return [(f"{name}[{i}]", v) for i, v in enumerate(value, start=1)]

    def read(self, section: Section, value: Any, at: str, only: tuple[str, ...] | None = None
             ) -> dict[str, Any]:
        """The one generic reader: ``value`` (the table at ``at``) read by its declaration."""
        table = self.table(value, at)
        try:
            return section.read(table, only, scope=self.scope)
        except ParamError as exc:
            raise self.located(within(at, exc)) from None

    def layered(self, read, layers: list[tuple[str, dict[str, Any]]]) -> Any:
        """:func:`fscuc.config.read_layers`, located in the file."""
        try:
            return read_layers(read, layers)
        except ParamError as exc:
            raise self.located(exc) from None

    def resolve(self, kind: str, value: Any) -> ComponentRef:
        """A component reference: a plugin name, or a table with a name and the component's
        own parameters; ParamError keys are relative to the reference."""
        if isinstance(value, ComponentRef):
            return value  # resolved before (the closed loop's default is the dataset's)
        if isinstance(value, str):
            name, params = value, {}
        elif isinstance(value, dict):
            params = dict(value)
            name = params.pop("name", None)
            if not isinstance(name, str):
                raise ParamError("name", f"name the {kind} plugin; allowed: "
                                         f"{', '.join(self.registry.names(kind))}")
        else:
            raise ParamError("", f"expected a {kind} name or table, got {value!r}")
        try:
            entry = self.registry.entry(kind, name)
        except FscucError as exc:
            raise ParamError("", str(exc)) from None
        try:
            return ComponentRef(name, entry.component.check_params(params))
        except ParamError:
            raise
        except FscucError as exc:  # a plugin's own one-line error: add where in the study
            raise ParamError("", str(exc)) from None
        except Exception as exc:  # a bug in the plugin, not in the study or in fscuc
            raise _PluginBug(exc, entry, "check_params") from exc


def _parse(path: Path) -> tuple[str, dict[str, Any]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise StudyError(str(path), None, "no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(str(path), None, f"cannot read: {exc}") from None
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
    return text, raw


def _sets_anything(table: dict) -> bool:
    """Whether parsed TOML holds any value other than (nested) empty tables: a study that
    sets nothing would silently run all the defaults, which is never what was meant."""
    return any(_sets_anything(v) if isinstance(v, dict) else True for v in table.values())


# -- the sections, in reading order ----------------------------------------------------------

def _system(r: _Reader) -> tuple[dict[str, Any], System]:
    table = r.table(r.raw.get("system", STUDY_FILE.key("system").default), "system")
    try:
        system = load_system(copy.deepcopy(table), r.path.parent)
    except ParamError as exc:
        raise r.located(within("system", exc)) from None
    r.known["f_nominal_hz"] = system.f_nominal_hz
    return table, system


def _dataset(r: _Reader) -> dict[str, Any]:
    ds = r.read(DATASET, r.raw.get("dataset", {}), "dataset")
    split, n = ds["split"], ds["samples"]
    if split["train"] * n < MIN_TRAIN or split["test"] * n < 5 or split["val"] * n < 5:
        raise r.fail("dataset.samples",
                     f"{n} samples are too few to split {split} (need >= {MIN_TRAIN} "
                     f"training and >= 5 validation and test samples)")
    r.known.update(samples=n, simulator=ds["simulator"])
    return ds


def _predictors(r: _Reader, ds: dict[str, Any]) -> list[PredictorSpec]:
    entries = r.array("predictors", r.raw.get("predictors", []))
    for i, (at, sw) in enumerate(r.array("sweeps", r.raw.get("sweeps", [])), start=1):
        entries += [(at, e) for e in _sweep(r, sw, at, i)]
    specs: list[PredictorSpec] = []
    for at, entry in entries:
        specs.append(_predictor(r, entry, at, ds, specs))
    r.known["predictors"] = [p.name for p in specs]
    return specs


def _sweep(r: _Reader, value: Any, at: str, i: int) -> list[dict[str, Any]]:
    """A sweep's predictor tables, one per combination of its lists."""
    sw = r.read(SWEEP, value, at)
    prefix, over = sw["name"] or f"sweep{i}", sw["over"]
    template = {k: v for k, v in value.items() if k not in SWEEP.names}
    out = []
    for combo in itertools.product(*over.values()):
        entry = copy.deepcopy(template)
        label = []
        for k, v in zip(over, combo):
            target, leaf = entry, k
            if "." in k:  # e.g. "loss.c_plus": into a component table
                head, leaf = k.split(".", 1)
                sub = entry.get(head, {})
                target = entry[head] = {"name": sub} if isinstance(sub, str) else dict(sub)
            target[leaf] = v
            label.append(f"{k}={json.dumps(v, separators=(',', ''))}")
        entry["name"] = f"{prefix}[{','.join(label)}]"
        out.append(entry)
    return out


def _predictor(r: _Reader, value: Any, at: str, ds: dict[str, Any],
               before: list[PredictorSpec]) -> PredictorSpec:
    v = r.read(PREDICTOR, value, at, only=("name", "predictor", "feature_set", "margin"))
    if any(p.name == v["name"] for p in before):
        raise r.fail(f"{at}.name", f"duplicate or reserved predictor name {v['name']!r}")
    margin = v["margin"]
    if margin["kind"] == "conformal":
        need = min_calibration_samples(margin["coverage"])
        have = int(ds["split"]["calibration"] * ds["samples"])
        if have < need:
            raise r.fail(f"{at}.margin.coverage",
                         f"a {margin['coverage']:g} conformal margin needs >= {need} "
                         f"calibration samples, the split gives about {have}; raise "
                         f"dataset.samples or dataset.split.calibration")
    plugin = v["predictor"].name
    if r.registry.get("predictor", plugin).uses_loss:
        loss = r.read(PREDICTOR, value, at, only=("loss",))["loss"]
    elif "loss" in value:
        raise r.fail(f"{at}.loss", f"predictor {plugin!r} does not train with a loss; "
                                   f"remove the key")
    else:
        loss = None
    return PredictorSpec(v["name"], v["predictor"], loss, v["feature_set"], margin)


@dataclass(frozen=True)
class _Under:
    """The study-level tables every case is laid over."""

    uc: dict[str, Any]  # [uc] without backend and day
    backend: dict[str, Any]  # [uc] backend, if given
    closed_loop: dict[str, Any]
    cli: list[tuple[str, dict[str, Any]]]  # --time-limit, over everything


def _cases(r: _Reader, specs: list[PredictorSpec], time_limit_s: float | None
           ) -> tuple[dict[str, Any], list[CaseSpec]]:
    uc = r.table(r.raw.get("uc", {}), "uc")
    day = r.read(UC_TABLE, uc, "uc", only=("day",))["day"]
    under = _Under({k: v for k, v in uc.items() if k not in ("backend", "day")},
                   _pick(uc, "backend"), r.table(r.raw.get("closed_loop", {}), "closed_loop"),
                   [] if time_limit_s is None else [("uc", {"time_limit_s": time_limit_s})])
    value = r.raw.get("cases", STUDY_FILE.key("cases").default.of(r.known))
    if not isinstance(value, list) or not value:
        raise r.fail("cases", "expected a non-empty array of tables ([[cases]])")
    cases: list[CaseSpec] = []
    for at, c in r.array("cases", value):
        cases.append(_case(r, c, at, under, specs, cases, day["hours"]))
    r.known["cases"] = [c.name for c in cases]
    return day, cases


def _pick(table: dict[str, Any], key: str) -> dict[str, Any]:
    return {key: table[key]} if key in table else {}


def _case(r: _Reader, value: Any, at: str, under: _Under, specs: list[PredictorSpec],
          before: list[CaseSpec], hours: int) -> CaseSpec:
    v = r.read(CASE, value, at, only=("name", "predictor", "description"))
    name, pred = v["name"], v["predictor"]
    if any(c.name == name for c in before):
        raise r.fail(f"{at}.name", f"duplicate case name {name!r}")
    uc = r.layered(check_uc_settings, [("uc", under.uc),
                                       (f"{at}.uc", r.table(value.get("uc", {}), f"{at}.uc")),
                                       *under.cli])
    backend = r.layered(lambda t: CASE.key("backend").read(t, r.scope),
                        [("uc", under.backend), (at, _pick(value, "backend"))])
    _check_near_ties(r, at, value, uc, next((p for p in specs if p.name == pred), None))
    wrong = length_problem(uc.get("backoff_hz") or [], hours)  # before anything is computed
    if wrong:
        where = f"{at}.uc.backoff_hz" if "backoff_hz" in value.get("uc", {}) else "uc.backoff_hz"
        raise r.fail(where, wrong)
    loop = _closed_loop(r, value, at, under.closed_loop, pred)
    return CaseSpec(name, None if pred == NO_PREDICTOR else pred, uc, backend,
                    v["description"], loop)


def _check_pins(r: _Reader, system, day_params: dict, cases: list[CaseSpec]) -> None:
    """``[uc] pinned`` against the system and the day (lengths, hours, unit limits), before
    anything is computed."""
    from fscuc.milp.pins import fit_problem, pins_of
    from fscuc.system.day import make_day

    day = None
    for i, case in enumerate(cases):
        if not case.uc.get("pinned"):
            continue
        day = day or make_day(system, day_params)
        why = fit_problem(pins_of(case.uc["pinned"]), system, day)
        if why:
            raw = r.raw["cases"][i].get("uc", {}) if isinstance(r.raw.get("cases"), list) \
                else {}
            where = f"cases[{i + 1}].uc" if "pinned" in raw else "uc"
            raise r.fail(f"{where}.{why.split(':')[0]}", why.split(": ", 1)[1])


def _check_near_ties(r: _Reader, at: str, case: dict, uc: dict, spec) -> None:
    """``tie_mw`` > 0 (secure near-tie trips) works with check-lazy only so far."""
    if uc.get("tie_mw", 0.0) <= 0 or spec is None or uc["criterion"] != "largest-unit":
        return
    from fscuc.milp.lazy import secures_near_ties  # loads the solver: only when asked

    if not secures_near_ties(uc["formulation"], spec.feature_set):
        where = f"{at}.uc.tie_mw" if "tie_mw" in case.get("uc", {}) else "uc.tie_mw"
        raise r.fail(where, f"securing near ties is not yet supported for predictor "
                            f"{spec.name!r} (feature_set {spec.feature_set!r}, formulation "
                            f"{uc['formulation']!r}); allowed: formulation 'check' with "
                            f"feature_set 'headroom' or 'paper+context', or tie_mw = 0")


def _closed_loop(r: _Reader, case: dict, at: str, study_loop: dict[str, Any], pred: str
                 ) -> dict[str, Any]:
    """The case's closed-loop settings: ``[closed_loop]`` with its ``closed_loop`` table over
    it; the simulator labelling the added points defaults to the dataset's."""
    table = r.table(case.get("closed_loop", {}), f"{at}.closed_loop")
    if table.get("rounds", 0) and pred == NO_PREDICTOR:
        raise r.fail(f"{at}.closed_loop.rounds", "a closed loop retrains the case's "
                                                 "predictor; this case has none")
    layers = [("closed_loop", study_loop), (f"{at}.closed_loop", table)]
    out = r.layered(check_loop_params, layers)
    if not out["rounds"]:
        return {}  # no loop: the case's key (and so its stored results) is as before
    sim = r.layered(lambda t: LOOP.key("simulator").read(t, r.scope), layers)
    given = r.layered(lambda t: LOOP.key("check_simulators").read(t, r.scope), layers)
    if given is None:  # a loop stops only when every simulator its schedules face agrees
        given = r.loop_checks
    others = []  # besides the loop's simulator, each once
    for ref in given or []:
        if ref != sim and ref not in others:
            others.append(ref)
    return {**out, "simulator": {"name": sim.name, "params": sim.params},
            "check_simulators": [{"name": c.name, "params": c.params} for c in others]}


def load_study(path: str | Path, registry: Registry, *, time_limit_s: float | None = None
               ) -> Study:
    """Read and validate a study; raise :class:`StudyError` on the first problem."""
    path = Path(path)
    r = _Reader(path, *_parse(path), registry)
    try:
        STUDY_FILE.read(r.raw, only=())
    except ParamError as exc:
        raise r.located(exc) from None
    system_table, system = _system(r)
    st = r.read(STUDY, r.raw.get("study", {}), "study")
    ds = _dataset(r)
    predictors = _predictors(r, ds)
    va = r.read(VALIDATION, r.raw.get("validation", {}), "validation")
    # a closed loop is checked by every validation simulator unless it says otherwise
    r.loop_checks = list(va["simulators"]) if va["enabled"] else []
    day, cases = _cases(r, predictors, time_limit_s)
    _check_pins(r, system, day, cases)
    report = r.raw.get("report", {})
    r.read(REPORT, report, "report")
    return Study(path=path, text=r.text, name=st["name"], seed=st["seed"],
                 limit_hz=st["limit_hz"], description=st["description"],
                 system_params=system_table, system=system, samples=ds["samples"],
                 contingencies=ds["contingencies"], simulator=ds["simulator"],
                 sampler=ds["sampler"], split=ds["split"], predictors=predictors, day=day,
                 cases=cases, validation_enabled=va["enabled"],
                 validation_simulators=va["simulators"], report=report,
                 fidelity_points=va["dataset_points"], tie_mw=va["tie_mw"])
