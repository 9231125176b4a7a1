"""What this process may use of the machine: its cores, and whether a second one is free.

The riccati method's compiled parts take a second thread, and the rrt initializer a forked
process, only where :func:`cores` counts two and (for the threads) :func:`second_core`
finds no other such call running; ``$FIELDPLAN_THREADS = 1`` keeps everything on one.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator


def cores() -> int:
    """The cores this process may run on (``$FIELDPLAN_THREADS = 1``: one, so that the
    compiled parts use one thread)."""
    if os.environ.get("FIELDPLAN_THREADS", "").strip() == "1":
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


#: Calls that may take a second thread, running now in this process, under its lock.
_running = [0]
_running_lock = threading.Lock()


@contextlib.contextmanager
def second_core() -> Iterator[bool]:
    """``with second_core() as free:`` whether the call inside may take a second thread:
    the process may run on two cores and no other such call runs in it at the time (e.g.
    the second start of :mod:`fieldplan.starts`, which takes the second core)."""
    with _running_lock:
        _running[0] += 1
        alone = _running[0] == 1
    try:
        yield alone and cores() >= 2
    finally:
        with _running_lock:
            _running[0] -= 1


__all__ = ["cores", "second_core"]
