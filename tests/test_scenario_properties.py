"""Property-based tests of the scenario reader and validator.

Whatever the document, :func:`scenario_from_dict` and :func:`load_scenario` either return a
usable :class:`Scenario` or raise :class:`InputError` whose message is one line naming the
source, never another exception. The documents are arbitrary TOML values, structurally
plausible scenario tables with arbitrary values, mutated valid scenarios (a key dropped, a
value of another type, numbers set to 0 / negative / huge / non-finite, unknown keys, lists
of another length) and arbitrary text and bytes; the command line ``fieldplan check`` turns
the same kind of file into one line on stderr and exit code 2.

Inputs that broke the contract once (integers too large for a float, a horizon that
overflows the knot count, a line break inside an unknown key, a workspace derived from grid
and pitch that is infinite) are kept as regression cases.
"""

from __future__ import annotations

import copy
import datetime as dt
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldplan.errors import InputError
from fieldplan.generate import GenerateSettings, generate_scenario, to_toml
from fieldplan.scenario import Scenario, load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
SOURCE = "fuzzed-scenario.toml"
#: ``FIELDPLAN_PROPERTY_EXAMPLES=5000`` for a longer hunt.
PROPS = settings(max_examples=int(os.environ.get("FIELDPLAN_PROPERTY_EXAMPLES", "200")),
                 deadline=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# --------------------------------------------------------------------------------------
# The contract


#: What ``str.splitlines`` breaks lines at.
_LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


def _breaks_line(text: str) -> bool:
    return any(ch in text for ch in _LINE_BREAKS)


def check_contract(read: Any, source: str) -> Scenario | None:
    """Call ``read()``; it must return a usable Scenario or raise a one-line InputError
    naming ``source``. Returns the scenario (None after an InputError)."""
    try:
        scenario = read()
    except InputError as exc:
        msg = str(exc)
        assert not _breaks_line(msg), f"message of more than one line: {msg!r}"
        assert source in msg, f"message does not name {source!r}: {msg!r}"
        assert exc.source == source
        assert msg.strip() == msg and exc.problem
        return None
    # outside the try: an InputError here is a failure too (what loaded must load again)
    _check_usable(scenario, source)
    return scenario


def _check_usable(s: Scenario, source: str) -> None:
    """A scenario that loads can be used: sizes, knots, bounds, and it round-trips."""
    assert isinstance(s, Scenario)
    assert s.source == source
    assert s.n_objects >= 1 and s.dim in (2, 3)
    assert s.plan.n_knots >= 2
    lo, hi = s.center_bounds()
    assert lo.shape == hi.shape == (s.n_objects, s.dim)
    again = scenario_from_dict(s.to_dict(), source=source)
    assert again.objects == s.objects and again.plan == s.plan
    assert again.platform == s.platform


# --------------------------------------------------------------------------------------
# Strategies

_NUMBERS = st.one_of(
    st.integers(),  # unbounded: tomllib reads integers of any size
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 0.0, -0.0, -1, -1.0, 1e-300, 1e308, -1e308, 2**63 - 1, 10**30]),
)
#: Field models that name a module: only these (random text never holds a ':'), so that the
#: tests never import an arbitrary module (the reader imports a plugin field's module).
_PLUGINS = ["no_such_module_fp:Field", "fieldplan.model.fields:NoSuchField", "math:pi",
            "fieldplan.scenario:Scenario", "fieldplan.model.dep:DielectrophoresisField", ":",
            "a:", ":b", "fieldplan..x:Y"]
_TEXT = st.text(max_size=12).filter(lambda t: ":" not in t)
_WORDS = st.sampled_from(
    ["free", "magman", "monopole", "dielectrophoresis", "rk4", "euler", "force", "command",
     "rrt", "linear", "fast", "baseline", "rolling", "point", "drag", "overdamped", "disc",
     "sphere", "box", ".", "..", "/"] + _PLUGINS
)
_SCALARS = st.one_of(
    st.booleans(),
    _NUMBERS,
    _TEXT,
    _WORDS,
    st.datetimes(min_value=dt.datetime(1, 1, 1), max_value=dt.datetime(9999, 12, 31)),
    st.dates(),
    st.times(),
)
_KEYS = st.one_of(
    st.sampled_from(["name", "platform", "field", "objects", "plan", "obstacles", "preset",
                     "grid", "pitch", "origin", "workspace", "command_bounds", "actuators",
                     "model", "c", "b", "path", "voltage", "electrode_size", "height",
                     "permittivity", "clausius_mossotti", "gamma", "radius", "mass", "start",
                     "goal", "start_velocity", "goal_velocity", "goal_tolerance", "rolling",
                     "body", "drag", "shape", "center", "lower", "upper", "horizon",
                     "sample_time", "knots", "max_horizon", "time_weight", "integrator",
                     "hold", "safety_margin", "init", "seed", "method", "max_iter",
                     "time_limit", "tolerance"]),
    st.text(max_size=8),
)
toml_values = st.recursive(
    _SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(_KEYS, inner, max_size=4),
    ),
    max_leaves=24,
)
arbitrary_docs = st.dictionaries(_KEYS, toml_values, max_size=6)

_VEC = st.lists(_NUMBERS, min_size=0, max_size=4)
_GOOD_VEC = st.lists(st.floats(0.0, 0.175), min_size=2, max_size=3)


def _table(fields: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    """Tables with some of ``fields``, each drawn from its strategy."""
    return st.fixed_dictionaries({}, optional=fields)


_PLATFORM = _table({
    "preset": st.one_of(st.just("magman"), _TEXT, _NUMBERS),
    "grid": st.one_of(st.lists(st.integers(-2, 12), min_size=0, max_size=3), toml_values),
    "actuators": st.one_of(st.lists(st.one_of(_GOOD_VEC, _VEC), max_size=4), toml_values),
    "pitch": _NUMBERS,
    "origin": _VEC,
    "workspace": st.one_of(st.lists(st.one_of(_GOOD_VEC, _VEC), max_size=3), toml_values),
    "command_bounds": st.one_of(st.just([-1.0, 1.0]), _VEC),
})
_FIELD = _table({
    "model": st.one_of(st.sampled_from(["monopole", "dielectrophoresis", *_PLUGINS]), _TEXT,
                       _NUMBERS),
    "c": _NUMBERS, "b": _NUMBERS, "path": st.one_of(_TEXT, _NUMBERS),
    "voltage": _NUMBERS, "electrode_size": _NUMBERS, "height": _NUMBERS,
    "permittivity": _NUMBERS, "clausius_mossotti": _NUMBERS, "stiffness": _NUMBERS,
})
_OBJECT = _table({
    "radius": st.one_of(st.just(0.005), _NUMBERS),
    "mass": st.one_of(st.just(0.00419), _NUMBERS),
    "start": st.one_of(_GOOD_VEC, _VEC, toml_values),
    "goal": st.one_of(_GOOD_VEC, _VEC, toml_values),
    "start_velocity": _VEC, "goal_velocity": _VEC,
    "goal_tolerance": _NUMBERS, "c": _NUMBERS, "b": _NUMBERS,
    "rolling": st.one_of(st.booleans(), _NUMBERS), "name": toml_values,
    "body": st.one_of(st.sampled_from(["rolling", "point", "drag", "overdamped"]), _TEXT),
    "drag": _NUMBERS,
    "field": st.one_of(st.dictionaries(st.sampled_from(["gamma", "clausius_mossotti", "x"]),
                                       _NUMBERS, max_size=2), toml_values),
})
_OBSTACLE = _table({
    "shape": st.one_of(st.sampled_from(["disc", "sphere", "box"]), _TEXT),
    "center": st.one_of(_GOOD_VEC, _VEC), "radius": _NUMBERS,
    "lower": st.one_of(_GOOD_VEC, _VEC), "upper": st.one_of(_GOOD_VEC, _VEC),
})
_PLAN = _table({
    "horizon": st.one_of(st.just(1.0), st.just("free"), _NUMBERS, _TEXT),
    "sample_time": st.one_of(st.just(0.01), _NUMBERS),
    "knots": st.one_of(st.integers(-3, 300), _NUMBERS),
    "max_horizon": _NUMBERS, "time_weight": _NUMBERS,
    "integrator": st.sampled_from(["rk4", "euler", "rk5", ""]),
    "hold": st.sampled_from(["force", "command", "torque"]),
    "safety_margin": _NUMBERS,
    "init": st.sampled_from(["rrt", "linear", "magic"]),
    "seed": st.one_of(st.integers(), _NUMBERS),
    "method": st.sampled_from(["fast", "baseline", "slow"]),
    "max_iter": st.one_of(st.integers(-5, 10**6), _NUMBERS),
    "time_limit": _NUMBERS, "tolerance": _NUMBERS,
})
schema_docs = _table({
    "name": st.one_of(_TEXT, _NUMBERS),
    "platform": st.one_of(_PLATFORM, toml_values),
    "field": st.one_of(_FIELD, toml_values),
    "objects": st.one_of(st.lists(_OBJECT, min_size=0, max_size=3), toml_values),
    "obstacles": st.one_of(st.lists(_OBSTACLE, max_size=2), toml_values),
    "plan": st.one_of(_PLAN, toml_values),
})


def _loads_as_a_dict(doc: dict[str, Any]) -> bool:
    try:
        scenario_from_dict(doc, source=SOURCE)
    except InputError:  # e.g. a plugin field whose module sits beside its file only
        return False
    return True


def _base_docs() -> list[dict[str, Any]]:
    """The examples that load from their content alone, and generated scenarios."""
    docs = []
    for p in EXAMPLES:
        d = tomllib.loads(p.read_text())
        if ":" in str(d.get("field", {}).get("model", "")):  # a plugin beside the example
            d["field"]["path"] = str(p.parent)
        docs.append(d)
    docs = [d for d in docs if _loads_as_a_dict(d)]
    docs += [
        generate_scenario(GenerateSettings(objects=3, grid=(5, 6), kind=kind, seed=1,
                                           radius_range=(0.004, 0.007)))
        for kind in ("random", "swap", "rotation", "corner")
    ]
    return docs


BASE_DOCS = _base_docs()
#: The examples that need their file's folder (a plugin field's module beside them); the
#: file tests copy those modules beside the files they write.
FILE_ONLY_DOCS = [d for d in (tomllib.loads(p.read_text()) for p in EXAMPLES)
                  if not _loads_as_a_dict(d)]
PLUGIN_MODULES = sorted((ROOT / "examples").glob("*.py"))


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key / index path inside a document."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        doc = doc[p]
    return doc


_ODD_NUMBERS = [0, 0.0, -0.0, -1, -1e-9, -1e308, 1e308, 1.7976931348623157e308, 5e-324,
                math.inf, -math.inf, math.nan, 2**63 - 1, -(2**63), 10**30, 10**400]
_OTHER_TYPES = ["text", "", True, False, 3, 2.5, [], [1.0], [1.0, 2.0, 3.0], [[0.0, 0.0]],
                {"x": 1}, {}, dt.date(2024, 1, 1), dt.datetime(2024, 1, 1, 12, 0)]


@st.composite
def mutated_docs(draw: st.DrawFn, bases: list[dict[str, Any]] = BASE_DOCS) -> dict[str, Any]:
    """A valid scenario (one of ``bases``) with one to three mutations."""
    doc = copy.deepcopy(draw(st.sampled_from(bases)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _get(doc, path[:-1]), path[-1]
        value = parent[key]
        op = draw(st.sampled_from(["drop", "type", "number", "unknown", "length", "arbitrary"]))
        if op == "drop":
            del parent[key]
        elif op == "type":
            parent[key] = copy.deepcopy(draw(st.sampled_from(_OTHER_TYPES)))
        elif op == "number":
            parent[key] = draw(st.sampled_from(_ODD_NUMBERS))
        elif op == "unknown":
            table = value if isinstance(value, dict) else parent
            if isinstance(table, dict):
                table[draw(st.text(min_size=1, max_size=8))] = draw(_SCALARS)
        elif op == "length":
            if isinstance(value, list):
                if value and draw(st.booleans()):
                    value.pop(draw(st.integers(0, len(value) - 1)))
                else:
                    value.append(copy.deepcopy(value[0]) if value else 0.0)
            else:
                parent[key] = [value, value]
        else:
            parent[key] = draw(toml_values)
    return doc


# --------------------------------------------------------------------------------------
# Properties of the reader (dict in)


@PROPS
@given(arbitrary_docs)
def test_arbitrary_documents_load_or_fail_in_one_line(doc):
    check_contract(lambda: scenario_from_dict(doc, source=SOURCE), SOURCE)


@PROPS
@given(schema_docs)
def test_scenario_shaped_documents_load_or_fail_in_one_line(doc):
    check_contract(lambda: scenario_from_dict(doc, source=SOURCE), SOURCE)


@PROPS
@given(mutated_docs())
def test_mutated_scenarios_load_or_fail_in_one_line(doc):
    check_contract(lambda: scenario_from_dict(doc, source=SOURCE), SOURCE)


@PROPS
@given(st.one_of(toml_values, st.lists(toml_values, max_size=3)))
def test_a_document_that_is_not_a_table_fails_in_one_line(doc):
    check_contract(lambda: scenario_from_dict(doc, source=SOURCE), SOURCE)


def test_the_unmutated_base_documents_load():
    assert len(BASE_DOCS) >= 8
    for doc in BASE_DOCS:
        assert check_contract(lambda doc=doc: scenario_from_dict(doc, source=SOURCE), SOURCE)


# --------------------------------------------------------------------------------------
# Properties of the file reader (text in)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz")
    for module in PLUGIN_MODULES:
        (path / module.name).write_text(module.read_text())
    return path


def test_the_examples_that_need_their_folder_load_from_a_file(folder):
    for i, doc in enumerate(FILE_ONLY_DOCS):
        path = folder / f"example{i}.toml"
        path.write_text(to_toml(doc))
        assert check_contract(lambda path=path: load_scenario(path), str(path))


def _write_and_load(folder: Path, name: str, data: bytes) -> Scenario | None:
    path = folder / name
    path.write_bytes(data)
    return check_contract(lambda: load_scenario(path), str(path))


@PROPS
@given(mutated_docs(bases=BASE_DOCS + FILE_ONLY_DOCS))
def test_mutated_scenario_files_load_or_fail_in_one_line(folder, doc):
    try:
        text = to_toml(doc)
    except (TypeError, ValueError):  # e.g. a value TOML cannot hold
        return
    assert tomllib.loads(text) is not None
    _write_and_load(folder, "mutated.toml", text.encode())


@PROPS
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200)))
def test_arbitrary_text_and_bytes_load_or_fail_in_one_line(folder, data):
    _write_and_load(folder, "noise.toml", data.encode() if isinstance(data, str) else data)


@PROPS
@given(mutated_docs(bases=BASE_DOCS + FILE_ONLY_DOCS), st.integers(0, 10**6),
       st.sampled_from(["", "x", "]", "=", "\n[", '"']))
def test_damaged_scenario_text_loads_or_fails_in_one_line(folder, doc, at, junk):
    try:
        text = to_toml(doc)
    except (TypeError, ValueError):
        return
    at %= len(text) + 1
    _write_and_load(folder, "damaged.toml", (text[:at] + junk + text[at + 1:]).encode())


def test_a_missing_file_and_a_folder_fail_in_one_line(folder):
    for path in (folder / "no-such.toml", folder):
        assert check_contract(lambda path=path: load_scenario(path), str(path)) is None
        with pytest.raises(InputError):
            load_scenario(path)


# --------------------------------------------------------------------------------------
# Inputs that broke the contract once (regression cases)

_GOOD = generate_scenario(GenerateSettings(objects=2, grid=(4, 4), seed=3))


def _with(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(_GOOD)
    _get(doc, path[:-1])[path[-1]] = value
    return doc


BREAKS = {
    "integer-too-large-for-float": _with(("objects", 0, "radius"), 10**400),
    "n_knots-overflow": _with(("plan", "horizon"), 1e308),
    "line-break-in-key": _with(("plan", "a\nb"), 1),
    # the "is too large" message of an integer setting formats it as a float
    "integer-setting-too-large-for-float": _with(("plan", "max_iter"), 10**400),
    # no preset and no workspace: the workspace derived from grid and pitch is infinite
    "infinite-default-workspace": {
        **_with(("platform",), {"grid": [8, 8], "pitch": 1e308}),
        "field": {"model": "monopole", "c": 2.07525e-10, "b": 0.0166},
    },
}


def _strict(doc: dict[str, Any]) -> None:
    try:
        s = scenario_from_dict(doc, source=SOURCE)
    except InputError as exc:
        assert not _breaks_line(str(exc)) and SOURCE in str(exc)
        return
    _check_usable(s, SOURCE)


@pytest.mark.parametrize("name", sorted(BREAKS))
def test_former_break_is_fixed(name):
    _strict(BREAKS[name])


# --------------------------------------------------------------------------------------
# The command line: one line on stderr, exit code 2, no traceback


def _check(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fieldplan", "check", str(path)],
                          capture_output=True, text=True, timeout=120)


CLI_CASES = {
    "negative-radius": _with(("objects", 0, "radius"), -0.005),
    "nan-mass": _with(("objects", 1, "mass"), math.nan),
    "three-component-start": _with(("objects", 0, "start"), [0.01, 0.02, 0.03]),
    "grid-as-text": _with(("platform", "grid"), "8x8"),
    "unknown-plan-key": _with(("plan", "horizn"), 2.0),
    "zero-sample-time": _with(("plan", "sample_time"), 0.0),
    "objects-not-tables": _with(("objects",), [1, 2]),
    "huge-pitch-and-no-field": {**_with(("platform", "pitch"), 1e308), "field": 3},
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_check_reports_a_bad_file_in_one_line_with_exit_code_2(tmp_path, case):
    path = tmp_path / f"{case}.toml"
    path.write_text(to_toml(CLI_CASES[case]))
    res = _check(path)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip("\n").split("\n")
    assert len(lines) == 1 and str(path) in lines[0], res.stderr


def test_check_reports_a_file_that_is_not_toml_in_one_line(tmp_path):
    path = tmp_path / "junk.toml"
    path.write_bytes(b"[platform\nradius = = 3\n\xff")
    res = _check(path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip("\n").split("\n")) == 1


def test_check_accepts_a_generated_file(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(to_toml(_GOOD))
    res = _check(path)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""


@pytest.mark.parametrize("name", ["integer-too-large-for-float", "n_knots-overflow",
                                  "integer-setting-too-large-for-float"])
def test_check_on_a_former_break_gives_one_line(tmp_path, name):
    path = tmp_path / f"{name}.toml"
    path.write_text(to_toml(BREAKS[name]))
    res = _check(path)
    assert "Traceback" not in res.stderr and res.returncode == 2
    assert len(res.stderr.strip("\n").split("\n")) == 1 and str(path) in res.stderr
