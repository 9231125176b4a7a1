"""Calibration, shown: a plan made with the calibrated scenario against one made with the
nominal scenario, tracked on the same plant with the same seeds.

1. plan the nominal scenario (``fieldplan plan``, linear start);
2. record one run of it on the plant (``fieldplan track``: c +5 %, b +2 %, damping 0.01 N s/m,
   rolling 0.002, camera noise 0.2 mm, one sample of delay; no per-ball spread, so that one
   c, b is the truth) and calibrate (``fieldplan calibrate --per-object no``);
3. plan the calibrated scenario; track both plans on the same plant (for the calibrated plan
   the mismatch is the plant's constants over the calibrated ones) with the same seeds;
4. calibrate each of ``--repeats`` runs of the nominal plan (seeds 0..K-1) on its own: the
   error against the truth at each window length (20, 40, 80 samples, then the 80-sample
   windows joined: the result), its spread over the seeds beside the stated standard
   deviation::

    python benchmarks/bench_calibration.py [--scenario examples/rearrange8.toml] [--runs 8]
        [--repeats 4] [--out out/calibration]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

PLANT = {"c": 0.05, "b": 0.02, "c_spread": 0.0}  # on the CLI's default damping and rolling


def cli(*argv: str) -> str:
    """Run ``fieldplan ARGV``; its stdout (stops with the stderr on a failure)."""
    res = subprocess.run([sys.executable, "-m", "fieldplan", *argv], capture_output=True,
                         text=True, check=False)
    if res.returncode != 0:
        raise SystemExit(f"fieldplan {' '.join(argv)}: exit {res.returncode}\n{res.stderr}")
    return res.stdout


def mismatch(c: float, b: float) -> str:
    return f"c={c:.6f},b={b:.6f},c_spread=0"


def track_nrmse(plan: Path, out: Path, spec: str, runs: int, extra: list[str]
                ) -> tuple[np.ndarray, int]:
    """Mean NRMSE of each run (seeds 0..runs-1) and the contacts of all runs."""
    cli("track", str(plan), "-o", str(out), "--mismatch", spec, "--runs", str(runs), *extra)
    doc = json.loads(out.read_text())
    ens = doc.get("ensemble")
    if not ens:
        return np.atleast_1d(np.mean(doc["nrmse"])), int(doc["contacts"])
    return np.asarray(ens["nrmse"], dtype=float).mean(axis=1), int(sum(ens["contacts"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="examples/rearrange8.toml")
    ap.add_argument("--runs", type=int, default=8, help="tracking seeds per comparison")
    ap.add_argument("--repeats", type=int, default=4, help="runs for the repeated calibration")
    ap.add_argument("--out", default="out/calibration")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    nominal, calibrated = out / "nominal.json", out / "calibrated.json"
    cal_toml = out / "calibrated.toml"
    if not nominal.exists():
        cli("plan", args.scenario, "-o", str(nominal), "--init", "linear", "--quiet")
    record = out / "record.json"
    cli("track", str(nominal), "-o", str(record), "--mismatch", mismatch(PLANT["c"], PLANT["b"]),
        "--seed", "0")
    print(cli("calibrate", str(record), args.scenario, "-o", str(cal_toml), "--per-object", "no"),
          flush=True)
    from fieldplan.scenario import load_scenario

    sc0, sc1 = load_scenario(args.scenario), load_scenario(cal_toml)
    c_true, b_true = sc0.field.c * (1 + PLANT["c"]), sc0.field.b * (1 + PLANT["b"])
    print(f"one run: c {sc1.field.c / sc0.field.c - 1:+.2%}, b {sc1.field.b / sc0.field.b - 1:+.2%}"
          f" (truth +5.00 %, +2.00 %)")
    cli("plan", str(cal_toml), "-o", str(calibrated), "--init", "linear", "--quiet")
    spec_nom = mismatch(PLANT["c"], PLANT["b"])
    spec_cal = mismatch(c_true / sc1.field.c - 1, b_true / sc1.field.b - 1)
    for label, extra in (("observer", []), ("no observer (eq. 29 alone)", ["--no-observer"])):
        a, ca = track_nrmse(nominal, out / "track_nominal.json", spec_nom, args.runs, extra)
        b, cb = track_nrmse(calibrated, out / "track_calibrated.json", spec_cal, args.runs, extra)
        print(f"{label}: mean NRMSE over {args.runs} seeds: nominal plan {100 * a.mean():.3f} %"
              f" ({ca} contacts), calibrated plan {100 * b.mean():.3f} % ({cb} contacts); "
              f"calibrated better in {int(np.sum(b < a))} of {len(a)} seeds", flush=True)
        print(f"  fieldplan track {nominal} --mismatch {spec_nom} --runs {args.runs} "
              + " ".join(extra))
        print(f"  fieldplan track {calibrated} --mismatch {spec_cal} --runs {args.runs} "
              + " ".join(extra))
    # one calibration per seed: the spread over seeds against the stated uncertainty; the
    # first window length (20 samples) alone is the fit as it was before the longer windows
    from fieldplan.platform.calibration import calibrate, recorded_run

    rows = []
    for seed in range(args.repeats):
        path = out / f"repeat{seed}.json"
        cli("track", str(nominal), "-o", str(path), "--mismatch", spec_nom, "--seed", str(seed))
        run = recorded_run(json.loads(path.read_text()), str(path))
        stages: dict[Any, Any] = {}
        fit = calibrate(run, sc0, per_object="no",
                        progress=lambda w, f: stages.setdefault(f"{w} joined" if f.joined
                                                                else w, f))
        for w, f in sorted(stages.items(), key=lambda kv: (int(str(kv[0]).split()[0]),
                                                           str(kv[0]))):
            ec = f.c[0] / c_true - 1
            eb = f.b[0] / b_true - 1
            print(f"seed {seed}, windows of {w}: c {ec:+.2%} of the truth "
                  f"(+- {f.c_std[0] / c_true:.2%}), b {eb:+.2%} "
                  f"(+- {f.b_std[0] / b_true:.2%}), damping {f.damping:.4f} N s/m, "
                  f"rolling {f.rolling:.5f} +- {f.rolling_std:.5f}, "
                  f"rms {1e3 * f.rms:.3f} mm", flush=True)
            rows.append((seed, w, ec, eb))
        del fit
    for w in sorted({r[1] for r in rows}, key=lambda w: (int(str(w).split()[0]), str(w))):
        ec = np.array([r[2] for r in rows if r[1] == w])
        eb = np.array([r[3] for r in rows if r[1] == w])
        print(f"windows of {w}, {len(ec)} seeds: c {ec.mean():+.2%} of the truth (spread "
              f"{ec.std(ddof=1) if len(ec) > 1 else 0:.2%}, worst {ec[np.argmax(abs(ec))]:+.2%}), "
              f"b {eb.mean():+.2%} (spread {eb.std(ddof=1) if len(eb) > 1 else 0:.2%}, worst "
              f"{eb[np.argmax(abs(eb))]:+.2%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
