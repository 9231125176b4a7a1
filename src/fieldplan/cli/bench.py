"""``fieldplan bench``: run the benchmark suite of ``benchmarks/`` (kept out of the tests)."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path
from typing import Any

from ..errors import InputError

SUITES = {
    "planning": "bench_planning.py",
    "allocation": "bench_allocation.py",
    "replan": "bench_replan.py",
}


def register(sub: Any) -> None:
    """Add ``bench`` to the subcommands."""
    b = sub.add_parser(
        "bench",
        help="run a benchmark suite (planning, allocation or replan); see benchmarks/README.md",
        description="Run a benchmark suite from the source tree's benchmarks/ folder. "
        "Arguments after the suite name go to the suite (try: fieldplan bench planning --help).",
    )
    b.add_argument("suite", choices=sorted(SUITES))
    b.add_argument("args", nargs=argparse.REMAINDER)
    b.set_defaults(func=cmd_bench)


def _folder() -> Path:
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent / "benchmarks"
        if (cand / SUITES["planning"]).exists():
            return cand
    raise InputError("benchmarks", None, "not found: run fieldplan bench from a source checkout")


def cmd_bench(args: argparse.Namespace) -> int:
    """Load the suite's script and call its ``main(argv)``."""
    path = _folder() / SUITES[args.suite]
    if not path.exists():
        raise InputError(str(path), None, "benchmark script missing")
    spec = importlib.util.spec_from_file_location(f"fieldplan_bench_{args.suite}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(list(args.args))
    return 0
