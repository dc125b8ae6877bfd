"""Real-time scheduling for the simulated hardware's threads.

The simulated drives (``cellctl-sim-servo``) and the plant (``cellctl-sim-plant``)
stand for hardware, which never waits for a busy CPU.  In ``cellctl sim serve``
they share one process and interpreter with the camera renderer, so on a loaded
machine they could fall behind the set-points the servo streamer sends at its
SCHED_FIFO priority, and trip the following error (0x8611) that a real drive
would not.  With ``sim.hardware_priority`` > 0 each of those threads asks for
SCHED_FIFO at that priority for itself (Linux: ``sched_setscheduler`` with pid 0
is the calling thread), and the process's switch interval is shortened so that a
rendering thread hands over the interpreter within half a millisecond.  Where
the process may not (no root, no RLIMIT_RTPRIO) the threads stay as they are.
"""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger(__name__)

#: Seconds a thread may hold the interpreter while a hardware thread waits for it.
SWITCH_INTERVAL_S = 0.0005


def prepare_process(priority: int) -> None:
    """In the simulator's main thread, before the hardware threads start."""
    if priority > 0:
        sys.setswitchinterval(SWITCH_INTERVAL_S)


def enter_hardware_thread(priority: int) -> str:
    """At the top of a hardware thread: SCHED_FIFO ``priority`` for this thread; what it got."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        log.info("simulated hardware thread stays SCHED_OTHER: %s", err.strerror)
        return f"SCHED_OTHER (SCHED_FIFO refused: {err.strerror})"
    return f"SCHED_FIFO {priority}"
