"""Scenario files: the examples load, and every bad input gives one line naming file and key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fieldplan.errors import InputError
from fieldplan.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))

GOOD = """
name = "t"
[platform]
preset = "magman"
[field]
model = "monopole"
[[objects]]
radius = 0.005
mass = 0.00419
start = [0.0, 0.0]
goal = [0.1, 0.1]
[[objects]]
radius = 0.005
mass = 0.00419
start = [0.1, 0.0]
goal = [0.0, 0.1]
[plan]
horizon = 1.0
sample_time = 0.01
"""


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_examples_load(path):
    s = load_scenario(path)
    assert s.n_objects >= 1
    assert s.plan.n_knots >= 3


def test_knot_count_is_floor_t_over_h_plus_one(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD.replace("horizon = 1.0", "horizon = 2.0"))
    assert load_scenario(f).plan.n_knots == 201
    f.write_text(GOOD.replace("horizon = 1.0", "horizon = 0.995"))
    assert load_scenario(f).plan.n_knots == 100


def test_round_trip_through_dict(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD)
    s = load_scenario(f)
    again = scenario_from_dict(s.to_dict(), source=str(f))
    assert again.objects == s.objects
    assert again.plan == s.plan
    assert again.platform == s.platform


def _mutate(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


BAD = {
    "not toml": ("name = [", None, "TOML"),
    "missing start": (_mutate("start = [0.0, 0.0]\n", ""), "objects[0].start", "missing"),
    "missing horizon": (_mutate("horizon = 1.0\n", ""), "plan.horizon", "missing"),
    "missing plan": (GOOD.split("[plan]")[0], "plan", "missing"),
    "unknown key": (
        _mutate(
            "mass = 0.00419\nstart = [0.0, 0.0]",
            "mass = 0.00419\ncolour = 'red'\nstart = [0.0, 0.0]",
        ),
        "objects[0].colour",
        "unknown",
    ),
    "unknown top key": ("extra = 1\n" + GOOD, "extra", "unknown"),
    "wrong type": (_mutate("radius = 0.005", "radius = 'big'"), "objects[0].radius", "number"),
    "wrong vector": (
        _mutate("start = [0.0, 0.0]", "start = [0.0]"),
        "objects[0].start",
        "list of 2",
    ),
    "bool as number": (_mutate("horizon = 1.0", "horizon = true"), "plan.horizon", "number"),
    "zero radius": (_mutate("radius = 0.005", "radius = 0.0"), "objects[0].radius", "positive"),
    "negative mass": (_mutate("mass = 0.00419", "mass = -1.0"), "objects[0].mass", "positive"),
    "zero pitch": (
        _mutate('preset = "magman"', 'preset = "magman"\npitch = 0'),
        "platform.pitch",
        "positive",
    ),
    "negative horizon": (_mutate("horizon = 1.0", "horizon = -2.0"), "plan.horizon", "positive"),
    "zero sample time": (
        _mutate("sample_time = 0.01", "sample_time = 0.0"),
        "plan.sample_time",
        "positive",
    ),
    "reversed bounds": (
        _mutate('preset = "magman"', 'preset = "magman"\ncommand_bounds = [1.0, 0.0]'),
        "platform.command_bounds",
        "below",
    ),
    "no objects": (
        "\n".join(ln for ln in GOOD.split("[[objects]]")[0].splitlines())
        + "\n[plan]\nhorizon = 1.0\n",
        "objects",
        "no objects",
    ),
    "start outside": (
        _mutate("start = [0.0, 0.0]", "start = [0.5, 0.0]"),
        "objects[0].start",
        "outside",
    ),
    "goal outside": (
        _mutate("goal = [0.1, 0.1]", "goal = [0.1, -0.01]"),
        "objects[0].goal",
        "outside",
    ),
    "starts too close": (
        _mutate("start = [0.1, 0.0]", "start = [0.008, 0.0]"),
        "objects[1].start",
        "closer",
    ),
    "goals too close": (
        _mutate("goal = [0.0, 0.1]", "goal = [0.1, 0.105]"),
        "objects[1].goal",
        "closer",
    ),
    "unknown field": (_mutate('model = "monopole"', 'model = "dipole"'), "field.model", "unknown"),
    "bad integrator": (
        _mutate("sample_time = 0.01", "sample_time = 0.01\nintegrator = 'rk5'"),
        "plan.integrator",
        "one of",
    ),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_names_file_key_and_problem(tmp_path, name):
    text, key, words = BAD[name]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(InputError) as info:
        load_scenario(f)
    msg = str(info.value)
    assert str(f) in msg
    if key is not None:
        assert info.value.key == key, msg
    assert words.lower() in msg.lower(), msg
    assert "\n" not in msg


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")


@pytest.mark.parametrize("name", ["not toml", "zero radius", "starts too close"])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, name):
    f = tmp_path / "bad.toml"
    f.write_text(BAD[name][0])
    out = tmp_path / "p.json"
    for argv in (["check", str(f)], ["plan", str(f), "-o", str(out)]):
        r = subprocess.run(
            [sys.executable, "-m", "fieldplan", *argv], capture_output=True, text=True, timeout=120
        )
        assert r.returncode == 2, r.stderr
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, r.stderr
        assert str(f) in lines[0]
        assert "Traceback" not in r.stderr
        assert not out.exists()
