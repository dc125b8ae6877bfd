"""Must-show 4 of the operator panel: 20 browser sessions on the overview vs none.

    .venv/bin/python bench/hmi_load.py [--minutes 10] [--sessions 20] [--speed 1] [--no-doc]

``cellctl sim up --feed N`` (the cell in production: reset, start, items put on the
belt as the running cell takes them) with ``cellctl hmi`` on its socket; then the
same measurement twice, ``--minutes`` each: ``without`` (the panel up, no browser)
and ``with`` (one headless Debian chromium, /usr/bin/chromium through Playwright,
with ``--sessions`` contexts, each on the overview with its own EventSource).

Figures of each phase:

* the daemon: what it exposes under ``sim up`` -- a ``status`` round trip on its
  control socket every 0.5 s from here (p50 / p99 / max: the supervisor thread and the
  API share the interpreter), its CPU share (/proc), the PackML state all along and the
  items finished;
* the servo streamer: its cycles and overruns (late cycles) from the shared block
  ``<socket>.shm`` (the mean interval: the phase's real time over its cycles), the lines
  its once-a-minute report writes into ``<socket>.log`` (a spawned streamer's log shows
  the event name only: "servo cycle late" when the minute's longest interval exceeded
  two periods, "servo cycle timing" otherwise), and its CPU share;
* the plant's truth: ``following_error_faults`` (frame server ``/truth``);
* the panel's CPU share and that every session still shows the daemon's state.

Not reachable here: ``sim up`` starts the daemon without ``--metrics-port`` (no
``cellctl_api_requests_total``), ``status`` carries no interlock-loop statistics, and the
streamer's interval samples (its ``timing`` request) answer its owner only.  Writes the part of docs/hmi.md between its marker lines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.plant_mqtt import write_block  # noqa: E402
from bench.provenance import source_commit  # noqa: E402

DOC = ROOT / "docs" / "hmi.md"
BEGIN, END = "<!-- hmi_load: begin -->", "<!-- hmi_load: end -->"
CHROMIUM = "/usr/bin/chromium"
STATUS_EVERY_S = 0.5


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))] if ordered else float("nan")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and its threads (/proc/PID/stat)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class StatusProbe:
    """``status`` on the daemon's socket every :data:`STATUS_EVERY_S`: round trips and states."""

    def __init__(self, socket: str) -> None:
        from cellctl.daemon.client import ControlClient
        self.client = ControlClient(socket, timeout_s=10.0)

        self.times: list[float] = []
        self.states: set[str] = set()
        self.errors = 0
        self.last: dict = {}
        self.stopped: dict = {}  # the first status out of Execute: why the cell stopped
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hmi-load-status", daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(STATUS_EVERY_S):
            started = time.perf_counter()
            try:
                self.last = self.client.call({"cmd": "status"})["status"]
            except Exception:  # counted; a fresh connection next time
                self.errors += 1
                self.client.close()
                continue
            self.times.append(time.perf_counter() - started)
            self.states.add(self.last.get("state", "?"))
            if self.last.get("state") != "Execute" and not self.stopped:
                self.stopped = why(self.last)

    def __enter__(self) -> "StatusProbe":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(15)
        self.client.close()


def why(status: dict) -> dict:
    """The state and the reasons the daemon gives for it."""
    return {"state": status.get("state"), "acting_error": status.get("acting_error"),
            "last_error": (status.get("cycle") or {}).get("last_error"), "attention": status.get("attention")}


def production(up) -> dict:
    """The cell in Execute: reset (clear first when Aborted) and start unless it runs; the
    state it was found in and why (empty when it was running)."""
    now = json.loads(up.ok("status", "--json"))
    if now.get("state") == "Execute":
        return {}
    found = why(now)
    if now.get("state") == "Aborted":
        up.ok("clear", timeout_s=120)
    if json.loads(up.ok("status", "--json")).get("state") != "Idle":
        up.ok("reset", timeout_s=120)
    up.ok("start", timeout_s=120)
    return found


def log_lines(log: Path, offset: int) -> tuple[list[str], int]:
    """The lines of the streamer's log written after byte ``offset``, and the new end."""
    try:
        with open(log, "rb") as handle:
            handle.seek(offset)
            text = handle.read().decode(errors="replace")
            return text.splitlines(), handle.tell()
    except OSError:
        return [], offset


def streamer_counters(shm: Path) -> dict[str, float]:
    from drivers.servo.streamer import shared

    block = shared.SharedBlock.attach(str(shm))
    try:
        h = block.header
        return {"cycles": float(h[shared.H_CYCLES]), "overruns": float(h[shared.H_OVERRUNS]),
                "pid": int(h[shared.H_STREAMER_PID])}
    finally:
        block.close()


def measure(name: str, seconds: float, up, panel, shm: Path, log: Path, pages=None) -> dict:
    """One phase: ``seconds`` of production, the figures of the module docstring."""
    faults0 = int(up.frames("/truth").get("following_error_faults", 0))
    counters0 = streamer_counters(shm)
    pids = {"daemon": int(up.up["daemon_pid"]), "streamer": counters0["pid"], "panel": panel.process.pid}
    cpu0 = {k: cpu_s(p) for k, p in pids.items()}
    items0 = items_done(up)
    _, offset = log_lines(log, 0)
    started = time.monotonic()
    with StatusProbe(up.up["socket"]) as probe:
        while time.monotonic() - started < seconds:
            time.sleep(1.0)
    wall = time.monotonic() - started
    lines, _ = log_lines(log, offset)
    counters1 = streamer_counters(shm)
    cpu1 = {k: cpu_s(p) for k, p in pids.items()}
    faults1 = int(up.frames("/truth").get("following_error_faults", 0))
    after = json.loads(up.ok("status", "--json"))
    shown = None
    if pages is not None:
        shown = sum(page.locator("#state").inner_text().strip() == after.get("state") for page in pages)
    return {
        "name": name, "wall_s": wall,
        "status_ms": [t * 1e3 for t in probe.times], "status_errors": probe.errors, "states": sorted(probe.states),
        "late_lines": sum("servo cycle late" in line for line in lines),
        "timing_lines": sum("servo cycle timing" in line for line in lines),
        "warnings": sum(" WARNING " in line or " ERROR " in line for line in lines),
        "cycles": counters1["cycles"] - counters0["cycles"], "overruns": counters1["overruns"] - counters0["overruns"],
        "cpu": {k: 100.0 * (cpu1[k] - cpu0[k]) / wall for k in pids},
        "faults": faults1 - faults0,
        "items": items_done(up) - items0,
        "shown": shown, "stopped": probe.stopped,
    }


def items_done(up) -> int:
    """Items the cell finished (placed, rejected or flagged), from ``cellctl items --json``."""
    rows = [json.loads(line) for line in up.ok("items", "--json").splitlines() if line.strip()]
    return sum(row.get("state") in ("placed", "rejected", "needs_attention") for row in rows)


def row_of(result: dict, period_ms: float) -> list[str]:
    ms = result["status_ms"]
    return [
        f"daemon `status` round trip p50 / p99 / max (ms, {len(ms)} calls, {result['status_errors']} failed)",
        f"{statistics.median(ms):.1f} / {percentile(ms, 0.99):.1f} / {max(ms):.1f}" if ms else "none",
    ], [
        "servo cycles / overruns (shared block) / mean interval (ms)",
        f"{result['cycles']:.0f} / {result['overruns']:.0f} / "
        f"{1e3 * result['wall_s'] / max(result['cycles'], 1):.3f} (period {period_ms:g} ms)",
    ], [
        "streamer log: minutes with a cycle over two periods (\"servo cycle late\") / "
        "timing lines / warnings and errors",
        f"{result['late_lines']} / {result['timing_lines']} / {result['warnings']}",
    ], [
        "plant following-error faults (0x8611, `/truth`)", f"{result['faults']}",
    ], [
        "PackML states seen / items finished", f"{', '.join(result['states'])} / {result['items']}",
    ], [
        "CPU % daemon / streamer / panel", " / ".join(f"{result['cpu'][k]:.1f}" for k in ("daemon", "streamer", "panel")),
    ]


def table(without: dict, with_: dict, period_ms: float) -> list[str]:
    lines = ["| figure | without sessions | with sessions |", "|---|---|---|"]
    for (label, a), (_, b) in zip(row_of(without, period_ms), row_of(with_, period_ms)):
        lines.append(f"| {label} | {a} | {b} |")
    shown = with_["shown"]
    lines.append(f"| sessions showing the daemon's state at the end | - | {shown} |")
    for result in (without, with_):
        if result["stopped"]:
            lines.append(f"| the cell left Execute during `{result['name']}` | "
                         f"{json.dumps(result['stopped'])[:300].replace('|', '/')} | |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="Length of each phase.")
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--speed", type=float, default=1.0, help="sim up --speed K.")
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args()
    if args.minutes <= 0 or args.sessions < 1 or args.speed <= 0:
        parser.error("--minutes and --speed must be > 0, --sessions >= 1")
    from playwright.sync_api import sync_playwright

    from sim_backends.harness.up_session import UpSession
    from tests.cellctl.hmi.conftest import Panel

    seconds = args.minutes * 60.0
    with tempfile.TemporaryDirectory(prefix="cellctl-hmi-load-") as name:
        folder = Path(name)
        up = UpSession(folder / "state", "--speed", f"{args.speed:g}", "--feed", "100000", cwd=ROOT,
                       log=folder / "sim-up.stderr")
        panel = None
        restarted: dict = {}
        try:
            import yaml

            servo = yaml.safe_load(Path(up.up["config"]).read_text())["servo"]
            socket = Path(servo["streamer"]["socket"])
            period_ms = float(servo.get("period_s", servo.get("period", 0.004))) * 1e3
            shm, log = Path(f"{socket}.shm"), Path(f"{socket}.log")
            production(up)
            panel = Panel(Path(up.up["socket"]), folder / "hmi.log")
            time.sleep(10.0)  # the first item under way
            print(f"hmi_load: without sessions, {seconds:g} s", flush=True)
            without = measure("without", seconds, up, panel, shm, log)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                             args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
                try:
                    pages = []
                    for _ in range(args.sessions):
                        page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                        page.set_default_timeout(60_000)
                        page.goto(panel.url + "/")
                        pages.append(page)
                    restarted = production(up)  # the phase is measured in production too
                    if restarted:
                        print(f"hmi_load: the cell had stopped before the second phase: {restarted}", flush=True)
                        time.sleep(10.0)
                    print(f"hmi_load: with {len(pages)} sessions, {seconds:g} s", flush=True)
                    with_ = measure("with", seconds, up, panel, shm, log, pages)
                finally:
                    browser.close()
        finally:
            if panel is not None:
                panel.close()
            up.close()
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = "\n".join([
        BEGIN,
        f"Measured {stamp} on {platform.machine()} ({os.cpu_count()} cores shared with other work, Python "
        f"{platform.python_version()}, load average {load} at the end), commit {source_commit()}, with "
        f"`.venv/bin/python bench/hmi_load.py --minutes {args.minutes:g} --sessions {args.sessions}"
        f" --speed {args.speed:g}`: `cellctl sim up --speed {args.speed:g} --feed` in production, `cellctl hmi` on "
        f"its socket in both phases, {args.minutes:g} min without a browser, then {args.minutes:g} min with "
        f"{args.sessions} Chromium contexts on the overview (each its own EventSource).",
        "",
        *table(without, with_, period_ms),
        "",
        "Not measured here: `sim up` starts the daemon without `--metrics-port`, so its "
        "`cellctl_api_requests_total{cmd=\"status\"}` rate is not reachable, and `status` carries no "
        "interlock-loop statistics; the daemon's `status` round trip and CPU share above are what a "
        "poll per session would raise. The streamer's interval percentiles answer its owner only "
        "(its log shows the event names).",
        *(["", "The cell had stopped between the phases (opening the sessions) and was started again: "
           f"`{json.dumps(restarted)[:300]}`."] if restarted else []),
        END,
    ])
    print(text)
    if not args.no_doc:
        write_block(DOC, BEGIN, END, text)
    ok = with_["shown"] == args.sessions and not restarted and all(
        not r["stopped"] and r["faults"] == 0 and r["status_errors"] == 0 for r in (without, with_))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
