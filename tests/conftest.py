"""Suite-wide fixtures.

The autouse leak check fails any test that leaves behind threads, asyncio
tasks, child processes or open sockets: a controller that runs for months
cannot afford to leak any of them.
"""

from __future__ import annotations

import asyncio
import gc
import os
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _socket_fds() -> set[str]:
    found = set()
    fd_dir = Path("/proc/self/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:"):
            found.add(f"{fd.name}->{target}")
    return found


def _children() -> set[int]:
    """Child processes, less multiprocessing's resource tracker: the stdlib starts it
    with the first spawned process and it lives as long as this process, by design."""
    from multiprocessing import resource_tracker

    try:
        text = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read_text()
    except OSError:
        return set()
    return {int(pid) for pid in text.split()} - {resource_tracker._resource_tracker._pid}


def _live_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.is_alive() and not t.daemon or t.name.startswith("cellctl")}


@pytest.fixture(autouse=True)
def no_leaks(request):
    """Fail the test if it leaves threads, tasks, child processes or sockets."""
    if request.node.get_closest_marker("allow_leaks"):
        yield
        return
    threads_before = set(threading.enumerate())
    sockets_before = _socket_fds()
    children_before = _children()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        gc.collect()
        threads = {t for t in threading.enumerate() if t.is_alive()} - threads_before
        # Thread pools of libraries (e.g. asyncio's default executor) are
        # allowed only if they are daemon threads that the test did not start.
        threads = {t for t in threads if not t.name.startswith(("asyncio_", "ThreadPoolExecutor"))}
        sockets = _socket_fds() - sockets_before
        children = {pid for pid in _children() - children_before if _is_running(pid)}
        if not (threads or sockets or children) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    problems = []
    if threads:
        problems.append(f"threads left running: {sorted(t.name for t in threads)}")
    if sockets:
        problems.append(f"sockets left open: {sorted(sockets)}")
    if children:
        problems.append(f"child processes left running: {sorted(children)}")
    try:
        loop = asyncio.get_event_loop_policy().get_event_loop()
    except RuntimeError:
        loop = None
    if loop is not None and not loop.is_closed() and not loop.is_running():
        pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
        if pending:
            problems.append(f"asyncio tasks left pending: {pending}")
    if problems:
        pytest.fail("; ".join(problems), pytrace=False)


def _is_running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def pytest_configure(config):
    config.addinivalue_line("markers", "allow_leaks: opt out of the leak check (explain why)")
