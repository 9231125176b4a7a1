"""The RRT initializer: wall time of ``get_initializer("rrt").positions`` in two source trees.

Times ``get_initializer("rrt").positions(scenario, N, seed)`` (the scenario's own ``N`` and
seed) for the main job (``examples/rearrange8.toml``) and for two generated scenarios
(``fieldplan generate --objects 5 --seed 3`` and ``--objects 8 --kind swap --seed 4``), each in
a fresh subprocess per source tree: the current tree and, with ``--before REV``, the tree of a
git revision (exported with ``git archive`` to a temporary directory). Prints the median of
``--repeat`` runs per tree, the time of the first call in each process (which includes
importing the initializer), and whether the positions of the two trees are bit-identical
(else their largest difference).

Usage::

    python benchmarks/bench_rrt.py [--before 18d514f] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

# Run inside the child process: time the initializer, save the positions.
CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from fieldplan.initializers import get_initializer
from fieldplan.scenario import load_scenario
import numpy as np
scenario_path, out_path, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
sc = load_scenario(scenario_path)
n, seed = sc.plan.n_knots, sc.plan.seed
times = []
for k in range(repeat):
    t = time.perf_counter()
    pos = get_initializer("rrt").positions(sc, n, seed)
    times.append(time.perf_counter() - t)
    if k == 0:
        first = time.perf_counter() - t0
np.save(out_path, pos)
print(json.dumps({"times": times, "first": first, "n": n, "m": pos.shape[1]}))
"""


def scenarios(workdir: Path) -> dict[str, Path]:
    """The main job and the two generated scenarios (written into ``workdir``)."""
    out = {"rearrange8": ROOT / "examples" / "rearrange8.toml"}
    for name, args in (
        ("random5-s3", ["--objects", "5", "--seed", "3"]),
        ("swap8-s4", ["--objects", "8", "--kind", "swap", "--seed", "4"]),
    ):
        path = workdir / f"{name}.toml"
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
        subprocess.run(
            [sys.executable, "-m", "fieldplan", "generate", *args, "-o", str(path)],
            check=True, env=env, capture_output=True,
        )
        out[name] = path
    return out


def run_tree(src: Path, scenario: Path, out: Path, repeat: int) -> dict:
    """Time the initializer with the package from ``src`` in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(src), "MPLBACKEND": "Agg",
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [sys.executable, "-c", CHILD, str(scenario), str(out), str(repeat)],
        check=True, env=env, capture_output=True, text=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def export_revision(rev: str, dest: Path) -> Path:
    """``src`` of git revision ``rev`` unpacked under ``dest``."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default=None, help="git revision to compare with")
    parser.add_argument("--repeat", type=int, default=5, help="runs per tree (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        trees = {"new": ROOT / "src"}
        if args.before:
            (work / "old").mkdir()
            trees = {"old": export_revision(args.before, work / "old"), **trees}
        header = "scenario          M    N " + "".join(
            f"{name + ' median':>12}{name + ' first':>11}" for name in trees
        )
        print(header + ("   speedup  identical" if len(trees) == 2 else ""))
        for name, path in scenarios(work).items():
            res, pos = {}, {}
            for tree, src in trees.items():
                out = work / f"{name}-{tree}.npy"
                res[tree] = run_tree(src, path, out, args.repeat)
                pos[tree] = np.load(out)
            first = next(iter(res.values()))
            line = f"{name:<16}{first['m']:>3}{first['n']:>5} "
            for tree in trees:
                line += f"{np.median(res[tree]['times']):>11.3f}s{res[tree]['first']:>10.3f}s"
            if len(trees) == 2:
                old, new = pos["old"], pos["new"]
                speed = np.median(res["old"]["times"]) / np.median(res["new"]["times"])
                if old.shape == new.shape and np.array_equal(old, new):
                    same = "yes"
                elif old.shape == new.shape:
                    same = f"no (max |diff| {np.max(np.abs(old - new)):.2e} m)"
                else:
                    same = f"no (shapes {old.shape} vs {new.shape})"
                line += f"{speed:>9.2f}x  {same}"
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
