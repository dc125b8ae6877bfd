"""The operator's day on the simulated cell, recorded for docs/operator.md.

Starts ``cellctl sim serve`` and ``cellctl daemon`` on it (each in its own
process, the real protocols; the arm file with absolute encoders on every
joint, so homing reads the positions and the day stays short), runs the
operator's commands one after the other and writes each command, its output
and its exit code to ``docs/operator_day.txt``; ``status --watch`` during a
continuous jog is captured from a tmux pane into ``docs/operator_watch.txt``.

    .venv/bin/python bench/operator_day.py [--out docs]
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]

DAY = [
    "status",
    "mode maintenance",
    "home --all --timeout 60",
    "status",
    "jog joint W1 30",
    "jog joint W1 30",
    "jog joint W1 30",
    "jog joint W1 20",
    "jog joint W1 -30",
    "jog joint S2 --continuous 3 --for 1",
    "jog cart z 20",
    "teach observation",
    "jog joint S1 -5",
    "teach observation",
    "io",
    "jog joint J9 5",
    "jog joint S1 45",
    "abort",
    "clear",
    "jog joint S1 5",
    "reset",
    "jog joint S1 5",
    "items",
    "mode production",
    "status --json",
]


def cellctl(args: str, socket: Path, env: dict[str, str]) -> tuple[str, int]:
    result = subprocess.run([sys.executable, "-m", "cellctl", *shlex.split(args)], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=120)
    return (result.stdout + result.stderr).rstrip(), result.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs")
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))
    from sim_backends.harness.configs import absolute_encoder_cell, daemon_config, run_config
    from sim_backends.harness.processes import SimProcess
    from sim_backends.run import RunOptions

    folder = Path(tempfile.mkdtemp(prefix="cellctl-day-"))
    socket = folder / "control.sock"
    env = {**os.environ, "CELLCTL_SOCKET": str(socket), "COLUMNS": "100"}
    sim = SimProcess(run_config(RunOptions(config=absolute_encoder_cell(folder, REPO / "config"), speed=1.0), folder), 1.0,
                     folder / "sim-serve.log")
    daemon = None
    try:
        config = daemon_config(folder / "cell.run.yaml", sim.urls, folder)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "cellctl", "daemon", "--config", str(config), "--socket", str(socket),
             "--audit", str(folder / "audit.jsonl"), "--ledger", str(folder / "ledger.sqlite"),
             "--plant-speed", "1.0"], cwd=REPO, stdout=open(folder / "daemon.log", "wb"), stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 180
        while cellctl("status --json", socket, env)[1] != 0:
            if time.monotonic() > deadline or daemon.poll() is not None:
                raise SystemExit(f"the daemon did not come up; see {folder / 'daemon.log'}")
            time.sleep(1.0)
        lines = [f"# recorded by bench/operator_day.py on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
                 "CELLCTL_SOCKET points at the daemon", ""]
        for step in DAY:
            if step.startswith("jog joint S2 --continuous"):
                watch(socket, env, args.out / "operator_watch.txt")
            out, code = cellctl(step, socket, env)
            if step == "status --json":  # the keys an operator's script reads, not the whole object
                import json

                status = json.loads(out.splitlines()[-1])
                out = json.dumps({k: status.get(k) for k in ("state", "unit_mode", "homed", "joints_deg",
                                                              "tool_pose", "inputs", "cycle")}, indent=1)
            lines += [f"$ cellctl {step}", out.replace(str(folder), "/tmp/cellctl-day"), f"[exit {code}]", ""]
        (args.out / "operator_day.txt").write_text("\n".join(lines) + "\n")
        print(f"wrote {args.out / 'operator_day.txt'} and {args.out / 'operator_watch.txt'}")
    finally:
        if daemon is not None:
            daemon.terminate()
            daemon.wait(60)
        sim.close()
        shutil.rmtree(folder, ignore_errors=True)


def watch(socket: Path, env: dict[str, str], out: Path) -> None:
    """``cellctl status --watch`` in a detached tmux pane while S2 jogs; the pane's text to ``out``."""
    if shutil.which("tmux") is None:
        return
    session = f"cellctl-watch-{os.getpid()}"
    command = f"{shlex.quote(sys.executable)} -m cellctl status --watch --interval 0.2 --socket {shlex.quote(str(socket))}"
    subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "100", "-y", "40", command], check=True,
                   cwd=REPO, env=env)
    try:
        time.sleep(4.0)  # the watch is up (a cold Python start on a loaded machine)
        jog = subprocess.Popen([sys.executable, "-m", "cellctl", "jog", "joint", "S2", "--continuous", "3", "--for",
                                "3"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2.5)
        text = subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True,
                              check=True).stdout
        jog.wait(30)
        out.write_text(text.rstrip() + "\n")
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], check=False)


if __name__ == "__main__":
    main()
