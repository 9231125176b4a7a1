"""Real-time scheduling of a control loop's process (``--realtime``).

On a machine shared with other work, an ordinary process that waits for a frame is put back
on a core only when the scheduler gets to it, and another process (the platform's own, a
compile, a test run) can hold that core for a whole time slice of a few milliseconds: the
loop's compute and its deadline then include someone else's work. A process under the
``SCHED_FIFO`` policy runs as soon as its frame arrives and until it waits again. The loops
of ``fieldplan execute`` and ``fieldplan platform serve`` sleep most of each period, so they
take little from the other work (Linux also caps all real-time processes together at 95 %
of each second by default, ``/proc/sys/kernel/sched_rt_runtime_us``).

Needs the right to do it (root, or ``CAP_SYS_NICE``, or an ``rtprio`` limit); without it,
:func:`set_realtime` says so and the loop runs at the ordinary priority.
"""

from __future__ import annotations

import os

#: Priorities (1..99) of the two loops: the controller above the stand-in platform, so that
#: the platform's physics never delays a command being computed on the same core.
EXECUTE_PRIORITY = 20
SERVE_PRIORITY = 10


def set_realtime(priority: int) -> str:
    """Put this process under ``SCHED_FIFO`` at ``priority``; a line that says what was done.

    Never raises: where the system has no such policy or refuses it, the line says so and
    nothing changes.
    """
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return "real-time scheduling: not available on this system, ordinary priority"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError) as exc:
        return f"real-time scheduling: refused ({exc}), ordinary priority"
    return f"real-time scheduling: SCHED_FIFO, priority {int(priority)}"
