"""One contract test suite for the ForceField protocol, run against every implementation:
the built-in monopole (2D and 3D) and dielectrophoresis (2D and 3D) fields and the example
plugin (``examples/plugin_field.py``).

Each field is built from a small scenario, as ``fieldplan`` builds it. The checks: shapes,
numeric against symbolic force, CasADi derivatives against central finite differences of
the numeric force, command bounds, units (``force_scale`` is the peak force of one actuator
at full command) and the declared degree in the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from fieldplan.errors import InputError
from fieldplan.model import ForceField, build_model
from fieldplan.model.fields import field_class
from fieldplan.scenario import scenario_from_dict

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: Relative agreement of the numeric and the symbolic force.
SYM_RTOL = 1e-10
#: Agreement of CasADi derivatives with central differences, relative to the largest entry.
FD_RTOL = 1e-5
#: Relative step of the central differences (of the pitch for positions, of the command).
FD_STEP = 1e-5


def _ball(start: list[float], goal: list[float], **extra: Any) -> dict[str, Any]:
    return {"radius": 0.005, "mass": 0.00419, "start": start, "goal": goal, **extra}


def _bead(start: list[float], goal: list[float], **extra: Any) -> dict[str, Any]:
    return {"radius": 5e-6, "mass": 5.5e-13, "body": "overdamped", "drag": 9.42e-8,
            "start": start, "goal": goal, **extra}


def _scenario(kind: str):  # type: ignore[no-untyped-def]
    plan = {"horizon": 1.0, "sample_time": 0.1, "init": "linear", "safety_margin": 1e-6}
    if kind == "monopole":
        doc = {"platform": {"grid": [3, 3], "pitch": 0.025},
               "field": {"model": "monopole", "c": 2.07525e-10, "b": 0.0166},
               "objects": [_ball([0.0, 0.0], [0.05, 0.05]),
                           _ball([0.05, 0.0], [0.0, 0.05], c=3e-10, b=0.015)]}
    elif kind == "monopole3d":
        doc = {"platform": {"actuators": [[x, y, z] for x in (0.0, 0.025) for y in (0.0, 0.025)
                                          for z in (0.0, 0.06)],
                            "workspace": [[-0.01, -0.01, 0.01], [0.035, 0.035, 0.05]]},
               "field": {"model": "monopole", "c": 2.07525e-10, "b": 0.0166},
               "objects": [_ball([0.0, 0.0, 0.02], [0.025, 0.025, 0.04])]}
    elif kind == "dielectrophoresis":
        doc = {"platform": {"grid": [3, 3], "pitch": 100e-6, "command_bounds": [-1.0, 1.0]},
               "field": {"model": "dielectrophoresis"},
               "objects": [_bead([0.0, 0.0], [1e-4, 1e-4]),
                           _bead([1e-4, 0.0], [0.0, 1e-4],
                                 field={"clausius_mossotti": 0.3})]}
    elif kind == "dielectrophoresis3d":
        doc = {"platform": {"actuators": [[x, y, 0.0] for x in (0.0, 1e-4) for y in (0.0, 1e-4)],
                            "workspace": [[-5e-5, -5e-5, 1e-5], [1.5e-4, 1.5e-4, 8e-5]],
                            "command_bounds": [-2.0, 2.0]},
               "field": {"model": "dielectrophoresis", "voltage": 2.0, "height": 25e-6},
               "objects": [_bead([0.0, 0.0, 3e-5], [1e-4, 1e-4, 5e-5],
                                 field={"gamma": -1e-25})]}
    elif kind == "plugin":
        doc = {"platform": {"grid": [3, 3], "pitch": 0.025},
               "field": {"model": "plugin_field:SpringField", "stiffness": 0.3, "reach": 0.02},
               "objects": [_ball([0.0, 0.0], [0.05, 0.05])]}
    else:
        raise AssertionError(kind)
    doc["plan"] = plan
    # the plugin's module is found in the scenario file's folder
    return scenario_from_dict(doc, source=str(EXAMPLES / f"contract_{kind}.toml"))


KINDS = ["monopole", "monopole3d", "dielectrophoresis", "dielectrophoresis3d", "plugin"]


@pytest.fixture(scope="module", params=KINDS)
def case(request):  # type: ignore[no-untyped-def]
    s = _scenario(request.param)
    return s, build_model(s).field


def _samples(s, field, count: int = 6, seed: int = 1):  # type: ignore[no-untyped-def]
    """Positions inside the workspace and commands inside the bounds."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(s.platform.workspace_lower), np.asarray(s.platform.workspace_upper)
    act = field.actuators
    for _ in range(count):
        yield rng.uniform(lo, hi), rng.uniform(act.lower, act.upper, act.count)


def _sym_functions(field, j: int):  # type: ignore[no-untyped-def]
    p = ca.SX.sym("p", field.dim)
    v = ca.SX.sym("v", field.actuators.count)
    f = field.force_sym(j, p, v)
    return (ca.Function("F", [p, v], [f]),
            ca.Function("J", [p, v], [ca.jacobian(f, p), ca.jacobian(f, v)]))


def test_protocol_attributes(case):
    s, field = case
    assert isinstance(field, ForceField)
    assert field.dim == s.dim
    assert isinstance(field.name, str) and field.name
    assert isinstance(field.description, str) and "\n" not in field.description
    assert isinstance(field.linear_in_command, bool)


def test_shapes(case):
    s, field = case
    d, a = field.dim, field.actuators.count
    fn, _ = _sym_functions(field, 0)
    for p, v in _samples(s, field, 2):
        assert field.force(0, p, v).shape == (d,)
        assert field.force_sym(0, ca.DM(p), ca.DM(v)).shape == (d, 1)
        assert fn(p, v).shape == (d, 1)
        if field.linear_in_command:
            assert field.gains(0, p).shape == (a, d)
            np.testing.assert_allclose(field.gains(0, p).T @ v, field.force(0, p, v),
                                       rtol=1e-12, atol=0)
        else:
            with pytest.raises(NotImplementedError):
                field.gains(0, p)


def test_numeric_and_symbolic_agree(case):
    s, field = case
    for j in range(s.n_objects):
        fn, _ = _sym_functions(field, j)
        for p, v in _samples(s, field):
            num = field.force(j, p, v)
            sym = np.asarray(fn(p, v)).ravel()
            scale = max(np.max(np.abs(num)), 1e-30)
            np.testing.assert_allclose(sym, num, rtol=0, atol=SYM_RTOL * scale)


def test_casadi_derivatives_match_finite_differences(case):
    s, field = case
    hp = FD_STEP * s.platform.pitch
    hv = FD_STEP * (field.actuators.upper - field.actuators.lower)
    for j in range(s.n_objects):
        _, jac = _sym_functions(field, j)
        for p, v in _samples(s, field, 4):
            jp, jv = (np.asarray(x) for x in jac(p, v))
            fd_p = np.column_stack([
                (field.force(j, p + hp * e, v) - field.force(j, p - hp * e, v)) / (2 * hp)
                for e in np.eye(field.dim)])
            fd_v = np.column_stack([
                (field.force(j, p, v + hv * e) - field.force(j, p, v - hv * e)) / (2 * hv)
                for e in np.eye(field.actuators.count)])
            for exact, fd in ((jp, fd_p), (jv, fd_v)):
                tol = FD_RTOL * max(np.max(np.abs(exact)), 1e-30)
                np.testing.assert_allclose(exact, fd, rtol=0, atol=tol)


def test_command_bounds_come_from_the_scenario(case):
    s, field = case
    assert (field.actuators.lower, field.actuators.upper) == s.platform.command_bounds


def test_force_scale_is_the_peak_single_actuator_force(case):
    """``force_scale(j)`` against the largest force of actuator 0 at full command, found on
    a fine grid around it (at the field's own height in 3D)."""
    s, field = case
    act = field.actuators
    vmax = max(abs(act.lower), abs(act.upper))
    v = np.zeros(act.count)
    v[0] = vmax if abs(act.upper) >= abs(act.lower) else -vmax
    x0 = act.positions[0]
    span = 2.0 * s.platform.pitch
    offsets = np.linspace(-span, span, 161)
    for j in range(s.n_objects):
        best = 0.0
        for dx in offsets:
            for dy in offsets:
                p = np.array(x0, dtype=float)
                p[0] += dx
                p[1] += dy
                if field.dim == 3:  # the height at which force_scale is stated
                    p[2] = getattr(field, "height", 0.0) + x0[2]
                best = max(best, float(np.linalg.norm(field.force(j, p, v))))
        scale = field.force_scale(j)
        assert scale > 0
        assert 0.9 * scale <= best <= 1.01 * scale, (best, scale)


def test_degree_in_the_command_is_as_declared(case):
    """``F(2v) = 2 F(v)`` for a linear field, ``4 F(v)`` for the quadratic DEP field."""
    s, field = case
    factor = 2.0 if field.linear_in_command else 4.0
    for j in range(s.n_objects):
        for p, v in _samples(s, field, 3):
            v = v / 2.0
            f1, f2 = field.force(j, p, v), field.force(j, p, 2.0 * v)
            np.testing.assert_allclose(f2, factor * f1, rtol=1e-10,
                                       atol=1e-12 * np.max(np.abs(f2)))


# ------------------------------------------------------------------ loading field models


def test_field_class_unimportable_module():
    with pytest.raises(ValueError, match="cannot import module 'no_such_module_xyz'") as exc:
        field_class("no_such_module_xyz:Field")
    assert "\n" not in str(exc.value)


def test_field_class_missing_class():
    with pytest.raises(ValueError, match="has no class 'NoSuchField'") as exc:
        field_class("fieldplan.model.dep:NoSuchField")
    assert "\n" not in str(exc.value)


def test_builtin_names_resolve():
    from fieldplan.model.dep import DielectrophoresisField
    from fieldplan.model.fields import MonopoleField

    assert field_class("monopole") is MonopoleField
    assert field_class("dielectrophoresis") is DielectrophoresisField


# ------------------------------------------------------------------ DEP parameters


def _dep_doc(field: dict[str, Any] | None = None, bounds: list[float] | None = None,
             obj_field: dict[str, Any] | None = None) -> dict[str, Any]:
    obj = _bead([0.0, 0.0], [1e-4, 1e-4])
    if obj_field is not None:
        obj["field"] = obj_field
    return {"platform": {"grid": [2, 2], "pitch": 100e-6,
                         "command_bounds": bounds or [-1.0, 1.0]},
            "field": {"model": "dielectrophoresis", **(field or {})},
            "objects": [obj], "plan": {"horizon": 1.0, "sample_time": 0.1, "safety_margin": 1e-6}}


@pytest.mark.parametrize(("kwargs", "key"), [
    ({"field": {"voltage": -1.0}}, "field.voltage"),
    ({"field": {"electrode_size": 0.0}}, "field.electrode_size"),
    ({"field": {"height": "high"}}, "field.height"),
    ({"field": {"clausius_mossotti": 1.5}}, "field.clausius_mossotti"),
    ({"field": {"volts": 1.0}}, "field.volts"),
    ({"bounds": [0.0, 1.0]}, "platform.command_bounds"),
    ({"obj_field": {"gamma": -1e-25, "clausius_mossotti": -0.4}}, "objects[0].field.gamma"),
    ({"obj_field": {"radius": 1.0}}, "objects[0].field.radius"),
    ({"obj_field": {"clausius_mossotti": -0.7}}, "objects[0].field.clausius_mossotti"),
])
def test_dep_rejects_bad_parameters_naming_the_key(kwargs, key):
    with pytest.raises((InputError, ValueError), match=key.replace("[", r"\[").replace("]", r"\]")):
        scenario_from_dict(_dep_doc(**kwargs))


def test_dep_gamma_from_radius_and_clausius_mossotti():
    from fieldplan.model.dep import EPS0

    s = scenario_from_dict(_dep_doc(field={"permittivity": 80.0, "clausius_mossotti": -0.4}))
    field = build_model(s).field
    expected = 2 * np.pi * EPS0 * 80.0 * (5e-6) ** 3 * -0.4
    np.testing.assert_allclose(field.gamma, [expected], rtol=1e-12)


def test_dep_is_negative_dep_by_default():
    """nDEP: above the electrode axis (h > a / sqrt 2) the bead is pushed outwards."""
    s = scenario_from_dict(_dep_doc(field={"height": 40e-6}))
    field = build_model(s).field
    v = np.array([1.0, 0.0, 0.0, 0.0])
    f = field.force(0, np.array([10e-6, 0.0]), v)
    assert f[0] > 0 and abs(f[1]) < 1e-12 * abs(f[0])
