"""The real-time loop against the stand-in on 127.0.0.1: timing, NRMSE against ``track``.

Runs ``fieldplan platform serve`` and ``fieldplan execute`` as two processes (as on a rig),
then compares the plant's true path (the stand-in's ``--record``) with ``fieldplan track``
on the same plant and seed::

    python benchmarks/bench_platform.py PLAN.json [--fault "--drop 0.05"] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plan")
    ap.add_argument("--fault", default="", help="serve options, e.g. '--stall 200'")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from fieldplan.cli.track import settings_from_args
    from fieldplan.plan import load_plan
    from fieldplan.scenario import scenario_from_dict
    from fieldplan.tracking import track
    from fieldplan.tracking.run import nrmse

    with tempfile.TemporaryDirectory() as tmp:
        truth, run = Path(tmp) / "truth.json", Path(tmp) / "run.json"
        server = subprocess.Popen(
            [sys.executable, "-m", "fieldplan", "platform", "serve", "--listen", "127.0.0.1:0",
             args.plan, "--seed", str(args.seed), "--record", str(truth), "--timeout", "60",
             *shlex.split(args.fault)],
            stderr=subprocess.PIPE, text=True,
        )
        assert server.stderr is not None
        port = server.stderr.readline().rsplit(":", 1)[1].strip()
        res = subprocess.run(
            [sys.executable, "-m", "fieldplan", "execute", args.plan, "--platform",
             f"127.0.0.1:{port}", "-o", str(run)],
            capture_output=True, text=True, timeout=300, check=False,
        )
        server.wait(60)
        print(res.stdout, end="")
        doc = json.loads(run.read_text())
        rec = json.loads(truth.read_text())
    plan = load_plan(args.plan)
    sc = scenario_from_dict(plan.scenario)
    ns = argparse.Namespace(mismatch=[], no_mismatch=False, ideal=False, noise=None, delay=None,
                            delay_compensation=None, lqr="force", filter_time=None,
                            mode="feedback", no_observer=False, allocator="daqp")
    ref = track(plan, settings_from_args(ns), seed=args.seed)
    states = np.asarray(rec["states"])
    print(f"exit {res.returncode}; stand-in: {rec['end']}, {sum(rec['on_time'])}/"
          f"{len(rec['on_time'])} commands on time, out of bounds {rec['out_of_bounds']}, "
          f"contacts {rec['contacts']}")
    if len(states) == plan.states.shape[0]:
        a = nrmse(plan.states, states, sc.platform.size).mean()
        print(f"true NRMSE: stand-in {100 * a:.3f} %, fieldplan track {100 * ref.nrmse.mean():.3f}"
              f" % (ratio {a / ref.nrmse.mean():.3f}); same commands in "
              f"{int(np.sum(np.all(np.isclose(rec['applied'], ref.commands), axis=1)))} steps")
    else:
        print(f"stopped at step {doc['stop_step']}: {doc['reason']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
