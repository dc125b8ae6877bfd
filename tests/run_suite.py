"""``make test``: the whole suite as two pytest sessions side by side, one per core.

* **cell**: every test whose simulated devices keep real time (the whole cell in
  ``cellctl sim serve``/``sim up`` with the daemon, the servo streamer and the panel in
  a browser; the drivers' and the cell's tests against simulated devices in-process),
  and every test that creates or removes the system's users and groups: one test at
  a time, as they were written for.
* **rest**: every other test (vision, calibration, kinematics, configuration, the
  ledger, the CLI, the fuzzers) and the doctests: work for the CPU, no clock to keep.

pytest-xdist's schedulers would spread those modules over its workers, so two
cell tests could run at once and one could remove the groups another relies on:
two fixed sessions instead, each a plain pytest run with its own temporary folder.
The rest session runs at nice 10: it takes the CPU time the cell session leaves
idle, so the cell tests keep the machine as a serial run gave it to them.
Arguments go to both sessions (as does ``PYTEST_ADDOPTS``); each line of output
carries its session's name.  Exit code: the cell session's when it failed, else the
other's (pytest's codes: 0 passed, 1 failures, 2 interrupted, ...).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: The rest session's nice level (the cell session keeps the default).
REST_NICE = 10
#: The cell session's paths; the rest session ignores them.
CELL = ("tests/sim_backends", "tests/drivers", "tests/cellctl/daemon", "tests/cellctl/hmi", "tests/cellctl/plant",
        "tests/cellctl/cell", "tests/cellctl/motion", "tests/cellctl/supervisor",
        "tests/cellctl/calibration/test_calibrate_run_on_cell.py")


def commands(args: list[str]) -> dict[str, list[str]]:
    """The two pytest command lines.

    >>> sorted(commands(["-x"]))
    ['cell', 'rest']
    >>> commands([])["rest"][3:5]
    ['--ignore=tests/sim_backends', '--ignore=tests/drivers']
    """
    pytest = [sys.executable, "-m", "pytest"]
    return {"cell": [*pytest, *CELL, *args], "rest": [*pytest, *(f"--ignore={p}" for p in CELL), *args]}


def _relay(name: str, stream, lock: threading.Lock, tail: list[str]) -> None:
    for line in iter(stream.readline, ""):
        with lock:
            sys.stdout.write(f"[{name}] {line}")
            sys.stdout.flush()
        tail.append(line.rstrip("\n"))
        del tail[:-3]


def main(args: list[str]) -> int:
    began = time.monotonic()
    lock = threading.Lock()
    runs: dict[str, tuple[subprocess.Popen, threading.Thread, list[str]]] = {}
    try:
        for name, command in commands(args).items():
            niceness = REST_NICE if name == "rest" else 0
            process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True, bufsize=1, preexec_fn=(lambda: os.nice(niceness)) if niceness else None)
            tail: list[str] = []
            relay = threading.Thread(target=_relay, args=(name, process.stdout, lock, tail), daemon=True)
            relay.start()
            runs[name] = (process, relay, tail)
        codes = {}
        for name, (process, relay, _) in runs.items():
            codes[name] = process.wait()
            relay.join()
    except KeyboardInterrupt:
        codes = {"cell": 2}
    finally:
        for process, _, _ in runs.values():
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(30)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
    print(f"\nthe suite in two sessions, {time.monotonic() - began:.0f} s in all:")
    for name, (_, _, tail) in runs.items():
        print(f"  {name}: exit {codes.get(name, '?')}: {tail[-1] if tail else ''}")
    return next((code for code in (codes.get("cell", 0), codes.get("rest", 0)) if code), 0)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
