"""``fieldplan view`` without a browser: the page's data, its self-containment, bad input.

The browser tests are in ``test_viewer_browser.py``. Plans are synthetic (no solver), runs
come from the simulated platform.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fieldplan.cli import main
from fieldplan.scenario import load_scenario
from fieldplan.tracking.problems import demo_scenario, synthetic_plan
from fieldplan.tracking.run import Ensemble
from fieldplan.tracking.settings import TrackSettings
from fieldplan.tracking.tracker import track
from fieldplan.viewer import build_html, load_view
from fieldplan.viewer.data import clearance_series, unpack

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A four-ball plan, a run of it with a 3-run envelope, and a single-ball plan."""
    d = tmp_path_factory.mktemp("view")
    plan = synthetic_plan(demo_scenario("four"))
    plan.save(d / "four.json")
    runs = [track(plan, TrackSettings(), seed=s) for s in range(3)]
    runs[0].with_ensemble(Ensemble.of(runs)).save(d / "four_run.json")
    single = synthetic_plan(demo_scenario("single"))
    single.save(d / "single.json")
    track(single, TrackSettings(), seed=0).save(d / "single_run.json")
    return d


def _page_data(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="fieldplan-data">(.*?)</script>', html, re.S)
    assert m, "the page has no data element"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_page_holds_the_plan_and_run(files):
    doc = load_view(files / "four.json", files / "four_run.json")
    plan = json.loads((files / "four.json").read_text())
    states = np.array(plan["states"])
    pos = unpack(doc["plan"]["pos"])
    assert pos.shape == (states.shape[0], 4, 2)
    assert np.allclose(pos, states[..., 0::2], atol=1e-7)  # float32 of metres
    assert np.allclose(unpack(doc["times"]), plan["times"], atol=1e-7)
    assert np.allclose(unpack(doc["plan"]["cmd"]), plan["commands"], atol=1e-6)
    assert doc["meta"]["dim"] == 2 and doc["meta"]["objects"] == 4
    assert doc["meta"]["actuators"] == 64
    run = doc["run"]
    assert run["ensemble"]["runs"] == 3
    low, high = unpack(run["ensemble"]["low"]), unpack(run["ensemble"]["high"])
    assert low.shape == high.shape == (states.shape[0], 4)
    assert np.all(low <= high + 1e-9)
    rundoc = json.loads((files / "four_run.json").read_text())
    assert np.allclose(unpack(run["cmd"]), rundoc["commands"], atol=1e-6)
    assert run["saturated"] == [i for i, s in enumerate(rundoc["saturated"]) if s]
    # the page's closest-pair series agrees with a plain loop over the pairs
    p = states[..., 0::2]
    r = np.array([o["radius"] for o in plan["objects"]])
    brute = np.array(
        [
            min(np.linalg.norm(p[n, a] - p[n, b]) - r[a] - r[b] for a in range(4) for b in range(a))
            for n in range(len(p))
        ]
    )
    assert np.allclose(unpack(doc["plan"]["clearance"]), brute, atol=1e-7)


def test_clearance_series_of_one_object_has_no_pair():
    c, pairs = clearance_series(np.zeros((3, 1, 2)), np.array([0.005]))
    assert np.all(np.isinf(c)) and np.all(pairs == -1)


def test_cli_writes_one_self_contained_page(files, capsys):
    out = files / "four.html"
    assert (
        main(["view", str(files / "four.json"), str(files / "four_run.json"), "-o", str(out)]) == 0
    )
    html = out.read_text(encoding="utf-8")
    assert "wrote" in capsys.readouterr().err
    # nothing to fetch: no src/href attributes, no URL to load, a CSP that forbids requests
    assert not re.search(r"\s(src|href)\s*=", html, re.I)
    assert "default-src 'none'" in html
    assert "http://" not in html and "https://" not in html
    assert html.count("<script") == 2  # the data and the inlined viewer
    assert "fieldplanViewer" in html  # the inlined script
    data = _page_data(html)
    assert data["format"] == "fieldplan.view/1" and data["run"] is not None


def test_default_output_beside_the_plan(files):
    assert main(["view", str(files / "single.json")]) == 0
    assert (files / "single.html").is_file()


@pytest.mark.parametrize(
    "example", ["levitation3d.toml", "hex_sparse.toml", "goal_disc.toml", "obstacles.toml"]
)
def test_every_layout_dimension_goal_disc_and_obstacle(example, tmp_path):
    sc = load_scenario(EXAMPLES / example)
    plan = synthetic_plan(sc)
    plan.save(tmp_path / "p.json")
    doc = load_view(tmp_path / "p.json")
    dim = plan.actuators.shape[1]
    assert doc["meta"]["dim"] == dim
    assert unpack(doc["actuators"]).shape == plan.actuators.shape
    if example == "goal_disc.toml":
        tols = [o.goal_tolerance for o in sc.objects]
        assert [o["goalTolerance"] for o in doc["objects"]] == pytest.approx(tols)
        assert max(tols) > 0
    if example == "obstacles.toml":
        assert {o["shape"] for o in doc["obstacles"]} == {"disc", "box"}
    build_html(doc)


def test_replans_are_shown(files, tmp_path):
    doc = json.loads((files / "four_run.json").read_text())
    doc["replans"] = [0.5, {"time": 0.25}]
    (tmp_path / "r.json").write_text(json.dumps(doc))
    view = load_view(files / "four.json", tmp_path / "r.json")
    assert view["run"]["replans"] == [0.25, 0.5]


def _edit(src: Path, dst: Path, change) -> Path:
    doc = json.loads(src.read_text())
    change(doc)
    dst.write_text(json.dumps(doc))
    return dst


def _set(key, value):
    return lambda d: d.__setitem__(key, value)


def _drop(key):
    return lambda d: d.pop(key)


def _first_start_moved(d):
    d["reference"][0][0][0] += 0.02


def _nan_state(d):
    d["states"][3][1][0] = float("nan")


BAD_PLANS = {
    "not json": None,
    "no states": _drop("states"),
    "states not a grid": _set("states", [[1.0, 2.0], [3.0]]),
    "forces of another shape": lambda d: d.__setitem__("forces", d["forces"][:-2]),
    "a value that is NaN": _nan_state,
    "commands of fewer actuators": lambda d: d.__setitem__(
        "commands", [row[:-1] for row in d["commands"]]
    ),
    "wrong format": _set("format", "something/1"),
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_bad_plan_is_one_line_and_exit_2(case, files, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    if BAD_PLANS[case] is None:
        bad.write_text('{"format": "fieldplan.plan/1", "states": [')
    else:
        _edit(files / "four.json", bad, BAD_PLANS[case])
    out = tmp_path / "view.html"
    out.write_text("earlier page")
    assert main(["view", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fieldplan: error: ")
    assert str(bad) in err
    assert "Traceback" not in err
    assert out.read_text() == "earlier page"  # nothing written over it


BAD_RUNS = {
    "a run of another plan (other objects)": "single_run",
    "a plan given as the run": "plan",
    "a run whose start is elsewhere": _first_start_moved,
    "a run on other actuators": lambda d: d["actuators"][0].__setitem__(0, 1.0),
    "a run of other radii": lambda d: d["radii"].__setitem__(0, 0.02),
    "a run on another time grid": lambda d: d.__setitem__("times", [2 * t for t in d["times"]]),
    "a run with one command row too few": lambda d: d.__setitem__("commands", d["commands"][1:]),
    "a contact of an object that is not there": lambda d: d.__setitem__(
        "contact_events", [{"time": 0.1, "pair": [0, 9], "speed": 0.1}]
    ),
    "replans not a list": _set("replans", "soon"),
    "a replan after the end": _set("replans", [0.5, 7.0]),
    "a replan that is not a time": _set("replans", [{"when": 0.5}]),
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_bad_or_mismatched_run_is_one_line_and_exit_2(case, files, tmp_path, capsys):
    change = BAD_RUNS[case]
    if change == "single_run":
        bad = files / "single_run.json"
    elif change == "plan":
        bad = files / "single.json"
    else:
        bad = _edit(files / "four_run.json", tmp_path / "bad_run.json", change)
    out = tmp_path / "view.html"
    assert main(["view", str(files / "four.json"), str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fieldplan: error: ")
    assert str(bad) in err
    assert not out.exists()


def test_bad_output_name_is_one_line_and_exit_2(files, tmp_path, capsys):
    assert main(["view", str(files / "four.json"), "-o", str(tmp_path / "v.png")]) == 2
    assert main(["view", str(files / "four.json"), "-o", str(tmp_path / "no" / "v.html")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and ".html" in err[0] and "does not exist" in err[1]


def test_viewer_does_not_import_the_solver(files, tmp_path):
    code = (
        "import sys\n"
        "from fieldplan.cli import main\n"
        f"assert main(['view', {str(files / 'four.json')!r}, {str(files / 'four_run.json')!r},"
        f" '-o', {str(tmp_path / 'v.html')!r}]) == 0\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[:2] in (['fieldplan', 'solve'],"
        " ['fieldplan', 'fast'], ['fieldplan', 'fast_solve'], ['fieldplan', 'transcription'],"
        " ['fieldplan', 'solvers'], ['fieldplan', 'initializers']) or m.startswith('ompl'))\n"
        "print(bad)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
