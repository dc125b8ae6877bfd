"""The simulated hardware's threads at SCHED_FIFO (sim_backends/realtime.py)."""

from __future__ import annotations

import os
import threading

import pytest

from sim_backends.realtime import enter_hardware_thread


def _in_a_thread(priority: int) -> tuple[str, int, int]:
    seen: list = []

    def body() -> None:
        seen.append((enter_hardware_thread(priority), os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(5.0)
    return seen[0]


def test_priority_zero_leaves_the_thread_alone():
    assert _in_a_thread(0) == ("SCHED_OTHER", os.SCHED_OTHER, 0)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (or RLIMIT_RTPRIO) here")
def test_a_hardware_thread_gets_sched_fifo_for_itself_only():
    assert _in_a_thread(80) == ("SCHED_FIFO 80", os.SCHED_FIFO, 80)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the calling thread is untouched
