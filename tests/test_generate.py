"""The random scenario generator: valid, deterministic, without overlap, each kind with its
geometry; impossible packings are refused naming --objects; the TOML writer round-trips."""

from __future__ import annotations

import argparse
import datetime as dt
import math
import tomllib
from itertools import combinations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldplan.cli import EXIT_BAD_INPUT, _Parser, robust
from fieldplan.errors import InputError
from fieldplan.generate import (
    KINDS,
    GenerateSettings,
    generate_scenario,
    to_toml,
    workspace,
    write_scenario_toml,
)
from fieldplan.scenario import load_scenario, scenario_from_dict

#: Allowance for the 1 um rounding of generated coordinates, m.
ROUNDING = 2e-6
PROPS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def positions(doc, key):
    return np.array([o[key] for o in doc["objects"]], dtype=float)


def radii(doc):
    return np.array([o["radius"] for o in doc["objects"]])


def assert_well_placed(doc, gen: GenerateSettings):
    """Centers one radius inside the workspace; pairs of starts (and of goals) at least
    radii + margin + slack apart."""
    lo, hi = workspace(gen.grid)
    r = radii(doc)
    for key in ("start", "goal"):
        p = positions(doc, key)
        assert np.all(p >= lo + r[:, None] - 1e-12) and np.all(p <= hi - r[:, None] + 1e-12)
        for a, b in combinations(range(len(p)), 2):
            need = r[a] + r[b] + gen.safety_margin + gen.slack
            assert np.linalg.norm(p[a] - p[b]) >= need - ROUNDING, (key, a, b)


# --------------------------------------------------------------------------------------
# Every generated scenario is valid, or the generator says why not


@PROPS
@given(
    m=st.integers(1, 14),
    nx=st.integers(2, 10),
    ny=st.integers(2, 10),
    kind=st.sampled_from(KINDS),
    seed=st.integers(0, 2**32),
    sizes=st.one_of(st.none(), st.floats(0.002, 0.012),
                    st.tuples(st.floats(0.002, 0.006), st.floats(0.006, 0.012))),
)
def test_generated_scenarios_validate_and_keep_their_distances(m, nx, ny, kind, seed, sizes):
    gen = GenerateSettings(
        objects=m, grid=(nx, ny), seed=seed, kind=kind,
        radius=sizes if isinstance(sizes, float) else None,
        radius_range=sizes if isinstance(sizes, tuple) else None,
    )
    try:
        doc = generate_scenario(gen)
    except InputError as exc:
        assert exc.key == "--objects" and "cannot place" in exc.problem
        assert "\n" not in str(exc)
        return
    s = scenario_from_dict(doc, source="generated")
    assert s.n_objects == m and s.platform.grid == (nx, ny)
    assert s.plan.horizon == gen.horizon and s.plan.sample_time == gen.sample_time
    assert_well_placed(doc, gen)
    if isinstance(sizes, tuple):
        assert np.all((radii(doc) >= sizes[0]) & (radii(doc) <= sizes[1]))
    # a TOML file of it reads back as the same scenario
    again = scenario_from_dict(tomllib.loads(to_toml(doc)), source="generated")
    assert again.objects == s.objects


def test_a_small_platform_takes_a_few_balls_of_every_kind(tmp_path):
    for kind in KINDS:
        gen = GenerateSettings(objects=3, grid=(4, 4), seed=11, kind=kind)
        path = tmp_path / f"{kind}.toml"
        write_scenario_toml(generate_scenario(gen), path, header="test")
        s = load_scenario(path)
        assert s.n_objects == 3
        assert path.read_text().startswith("# test\n")


def test_masses_and_field_constants_scale_with_the_ball_volume():
    doc = generate_scenario(GenerateSettings(objects=6, seed=2, radius_range=(0.004, 0.010)))
    for o in doc["objects"]:
        scale = (o["radius"] / 0.005) ** 3
        assert o["mass"] == pytest.approx(0.00419 * scale, rel=1e-5)
        assert o.get("c", 2.07525e-10) == pytest.approx(2.07525e-10 * scale, rel=1e-5)


# --------------------------------------------------------------------------------------
# Deterministic from the seed


@pytest.mark.parametrize("kind", KINDS)
def test_the_same_seed_gives_the_same_document_and_another_seed_another(kind):
    def make(seed):
        return generate_scenario(GenerateSettings(objects=5, seed=seed, kind=kind,
                                                  radius_range=(0.004, 0.006)))

    assert make(7) == make(7)
    assert to_toml(make(7)) == to_toml(make(7))
    assert positions(make(7), "start").tolist() != positions(make(8), "start").tolist()


# --------------------------------------------------------------------------------------
# The geometry of each kind


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("m", [2, 3, 6])
def test_swap_is_a_row_reversing_along_one_line(seed, m):
    doc = generate_scenario(GenerateSettings(objects=m, seed=seed, kind="swap"))
    p, g = positions(doc, "start"), positions(doc, "goal")
    d = p[-1] - p[0]
    # every start on the line through the end balls (distance below the rounding)
    off = np.abs(d[0] * (p[:, 1] - p[0, 1]) - d[1] * (p[:, 0] - p[0, 0])) / np.linalg.norm(d)
    assert off.max() < 1e-5
    np.testing.assert_allclose(g, p[::-1], atol=1e-12)
    assert np.linalg.norm(g - p, axis=1).min() > 0 or m % 2  # only a middle ball stays


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("m", [2, 3, 5, 8])
def test_rotation_moves_every_ball_to_the_next_place_on_a_circle(seed, m):
    doc = generate_scenario(GenerateSettings(objects=m, seed=seed, kind="rotation"))
    p, g = positions(doc, "start"), positions(doc, "goal")
    np.testing.assert_allclose(g, np.roll(p, -1, axis=0), atol=1e-12)
    # the goals are a permutation of the starts
    assert sorted(map(tuple, g)) == sorted(map(tuple, p))
    center = p.mean(axis=0)
    dist = np.linalg.norm(p - center, axis=1)
    assert np.ptp(dist) < 1e-5 and dist.min() > 0


def _quadrant(p, lo, hi):
    mid = (lo + hi) / 2
    return set(map(tuple, (p > mid).astype(int)))


@pytest.mark.parametrize("seed", range(8))
def test_corner_packs_the_starts_in_one_quadrant_and_the_goals_in_the_opposite(seed):
    gen = GenerateSettings(objects=6, seed=seed, kind="corner")
    doc = generate_scenario(gen)
    lo, hi = workspace(gen.grid)
    qs = _quadrant(positions(doc, "start"), lo, hi)
    qg = _quadrant(positions(doc, "goal"), lo, hi)
    assert len(qs) == 1 and len(qg) == 1
    (a,), (b,) = qs, qg
    assert a[0] != b[0] and a[1] != b[1]
    # packed: each start within about two lattice spacings of another one
    p = positions(doc, "start")
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p))
    assert d.min(axis=1).max() < 2 * (2 * 0.005 + gen.safety_margin + gen.slack) * 1.2


def test_random_starts_and_goals_spread_over_the_workspace():
    gen = GenerateSettings(objects=4, seed=0, kind="random")
    lo, hi = workspace(gen.grid)
    quadrants = set()
    for seed in range(10):
        doc = generate_scenario(GenerateSettings(objects=4, seed=seed, kind="random"))
        quadrants |= _quadrant(positions(doc, "start"), lo, hi)
    assert len(quadrants) == 4


# --------------------------------------------------------------------------------------
# What cannot be placed, or set, is refused with the option's name


@pytest.mark.parametrize("kind", KINDS)
def test_an_impossible_packing_names_objects_with_a_reason(kind):
    with pytest.raises(InputError) as info:
        generate_scenario(GenerateSettings(objects=100, grid=(4, 4), kind=kind))
    exc = info.value
    assert exc.key == "--objects"
    assert "cannot place 100 balls" in exc.problem and "4 x 4 grid" in exc.problem
    assert "\n" not in str(exc)


def test_a_ball_larger_than_the_workspace_is_refused():
    with pytest.raises(InputError, match="larger than the workspace") as info:
        generate_scenario(GenerateSettings(objects=1, grid=(2, 2), radius=0.05))
    assert info.value.key == "--objects"


def test_the_densest_random_packing_is_still_placed():
    # rejection sampling gives up long before this; the lattice fallback does not
    gen = GenerateSettings(objects=40, grid=(4, 4), seed=1)
    doc = generate_scenario(gen)
    assert_well_placed(doc, gen)


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"objects": 0}, "--objects"),
        ({"objects": 2.5}, "--objects"),
        ({"grid": (0, 4)}, "--grid"),
        ({"seed": -1}, "--seed"),
        ({"kind": "spiral"}, "--kind"),
        ({"radius": 0.005, "radius_range": (0.004, 0.006)}, "--radius"),
        ({"radius": -0.005}, "--radius"),
        ({"radius": math.nan}, "--radius"),
        ({"radius_range": (0.006, 0.004)}, "--radius-range"),
        ({"horizon": 0.001}, "--horizon"),
        ({"sample_time": math.inf}, "--sample-time"),
        ({"safety_margin": -0.001}, "--margin"),
    ],
)
def test_bad_settings_name_their_option(changes, key):
    with pytest.raises(InputError) as info:
        GenerateSettings(**{"objects": 2, **changes})
    assert info.value.key == key and "\n" not in str(info.value)


# --------------------------------------------------------------------------------------
# The TOML writer

_keys = st.text(max_size=6)
_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10),
    st.datetimes(min_value=dt.datetime(1, 1, 1), max_value=dt.datetime(9999, 12, 31)),
    st.datetimes(timezones=st.just(dt.UTC)),
    st.dates(),
    st.times(),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(_keys, inner, max_size=3)),
    max_leaves=16,
)


def _same(a, b) -> bool:
    """Equality with NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_keys, _values, max_size=5))
def test_the_toml_writer_round_trips_any_document(doc):
    assert _same(tomllib.loads(to_toml(doc)), doc)


def test_the_toml_writer_refuses_what_toml_cannot_hold():
    for bad in ({"a": None}, {"a": {1, 2}}, {1: 2}):
        with pytest.raises(TypeError):
            to_toml(bad)


# --------------------------------------------------------------------------------------
# The command line (registered on a parser of its own, as the CLI does)


def cli(argv):
    """Run ``fieldplan ARGV`` with ``robust`` registered; InputError -> exit 2."""
    parser = _Parser(prog="fieldplan")
    robust.register(parser.add_subparsers(dest="command", parser_class=_Parser))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"fieldplan: error: {exc}", file=__import__("sys").stderr)
        return EXIT_BAD_INPUT


def test_cli_generate_writes_a_scenario_that_loads(tmp_path, capsys):
    out = tmp_path / "sub" / "rot.toml"
    argv = ["generate", "--objects", "4", "--grid", "6", "5", "--seed", "9", "--kind",
            "rotation", "--radius-range", "0.004", "0.006", "--horizon", "1.5", "-o", str(out)]
    assert cli(argv) == 0
    s = load_scenario(out)
    assert s.n_objects == 4 and s.platform.grid == (6, 5) and s.plan.horizon == 1.5
    text = out.read_text()
    assert text.startswith("# generated by: fieldplan generate --objects 4")
    assert str(out) in capsys.readouterr().out
    # the same command writes the same file
    again = tmp_path / "again.toml"
    assert cli([*argv[:-1], str(again)]) == 0
    assert again.read_text() == text


def test_cli_generate_refuses_too_many_balls_in_one_line(tmp_path, capsys):
    code = cli(["generate", "--objects", "200", "--grid", "4", "4", "-o",
                str(tmp_path / "x.toml")])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT
    assert err.count("\n") == 1 and "--objects" in err and "cannot place 200 balls" in err
    assert not (tmp_path / "x.toml").exists()


def test_cli_generate_refuses_radius_with_radius_range(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        cli(["generate", "--objects", "2", "--radius", "0.005", "--radius-range", "0.004",
             "0.006", "-o", str(tmp_path / "x.toml")])
    assert info.value.code == EXIT_BAD_INPUT
    assert "not allowed with argument" in capsys.readouterr().err


def test_registering_adds_generate_and_sweep():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    robust.register(sub)
    assert {"generate", "sweep"} <= set(sub.choices)
