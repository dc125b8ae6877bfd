"""The real daemon process, driven through the real CLI, watched through a
fake NOTIFY_SOCKET."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import time

from cellctl.ledger import Ledger


def _json(result) -> dict:
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_ready_status_watchdog_and_a_production_run_then_sigterm(daemon):
    assert "PackML Stopped (2)" in daemon.ready["STATUS"]
    daemon.notify.poll(1.6)  # WatchdogSec 1 s: a ping every 0.5 s while the loop lives
    assert daemon.notify.count("WATCHDOG") >= 2

    steps = [("reset", "Idle"), ("start", "Execute"), ("hold", "Held"), ("unhold", "Execute")]
    for command, state in steps:
        done = _json(daemon.cli(command, "--json"))
        assert (done["outcome"], done["state"], done["target"]) == ("done", state, state)
        assert isinstance(done["serial"], int)
    status = _json(daemon.cli("status", "--json"))
    assert status["state"] == "Execute" and status["state_current"] == 6
    assert "Hold" in status["valid_commands"]
    # Every PackML transition reached systemd as STATUS=.
    statuses = daemon.notify.statuses()
    for state in ("Resetting", "Idle", "Starting", "Execute", "Holding", "Held", "Unholding"):
        assert any(f"PackML {state} (" in s for s in statuses), (state, statuses)

    # SIGTERM while producing: controlled stop (Stop -> Stopping -> Stopped), exit 0.
    daemon.process.send_signal(signal.SIGTERM)
    assert daemon.process.wait(20) == 0, daemon.log_text()
    daemon.notify.poll(0.2)
    assert daemon.notify.count("STOPPING") == 1
    with Ledger.open(daemon.ledger_path, readonly=True) as ledger:
        last = ledger.transitions(limit=2)
    assert [(t["from_name"], t["to_name"]) for t in last] == [("Execute", "Stopping"), ("Stopping", "Stopped")]
    assert not daemon.socket_path.exists()  # removed on the way out


def test_a_hung_supervisor_loop_stops_the_watchdog_pings(daemon):
    daemon.notify.poll(1.2)
    assert daemon.notify.count("WATCHDOG") >= 1
    os.kill(daemon.process.pid, signal.SIGUSR1)  # test hook: the loop hangs
    daemon.notify.poll(1.0)  # at most one ping from a beat just before the hang
    since = time.monotonic()
    daemon.notify.poll(2.0)
    assert daemon.notify.count("WATCHDOG", since=since) == 0
    # The API still answers, and the hung loop no longer completes acting states.
    assert _json(daemon.cli("status", "--json"))["state"] == "Stopped"
    stuck = daemon.cli("reset", "--json", "--timeout", "1")
    assert stuck.returncode == 1 and "timeout" in stuck.stderr
    assert "watchdog pings withheld" in daemon.log_text()
    assert daemon.stop() == 0


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    """The CLI in this process (fast); the subprocess tests cover ``python -m cellctl``."""
    from cellctl.cli import main

    try:
        main(list(args))
        code = 0
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def test_refusals_and_bad_arguments_are_one_line_errors(shared_daemon, capsys, monkeypatch):
    refused = shared_daemon.cli("start")
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines() == [
        "cellctl: error: Start refused in state Stopped; valid commands there: Reset, Abort"]
    socket = str(shared_daemon.socket_path)
    code, _, err = run_cli(capsys, "jog", "joint", "S1", "-5", "--socket", socket)
    assert code == 1 and "refused in unit mode Production" in err
    for args, text in [(("mode", "fly"), "not one of production"),
                       (("io", "--force", "valve_1=2"), "expected NAME=0 or NAME=1"),
                       (("jog", "joint", "S1", "abc"), "'abc' is not a number"),
                       (("jog", "cart", "x", "500"), "within ±100 mm"),
                       (("home", "--joint", "S1", "--all"), "exactly one of --joint NAME and --all")]:
        code, _, err = run_cli(capsys, *args, "--socket", socket)
        assert code == 2, (args, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and text in err, (args, err)
    absent = str(shared_daemon.folder / "absent.sock")
    gone = shared_daemon.cli("status", env_socket=absent)
    assert gone.returncode == 3 and f"no daemon at {absent}" in gone.stderr
    monkeypatch.setenv("CELLCTL_SOCKET", socket)
    code, out, _ = run_cli(capsys, "status", "--json")
    assert code == 0 and json.loads(out)["state"] == "Stopped"


def test_the_socket_file_is_0660(shared_daemon):
    mode = shared_daemon.socket_path.stat().st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o660


def test_every_command_goes_to_the_audit_log_with_its_caller(shared_daemon):
    shared_daemon.cli("abort")
    shared_daemon.cli("unhold")  # refused: not valid in Aborted
    entries = [json.loads(line) for line in shared_daemon.audit_path.read_text().splitlines()]
    assert entries, "audit log is empty"
    for entry in entries:
        assert {"time", "uid", "user", "pid", "command", "serial", "outcome"} <= set(entry)
    abort = [e for e in entries if e["command"].get("cmd") == "abort"][-1]
    assert abort["outcome"] == "accepted" and abort["serial"] >= 1 and abort["uid"] == os.getuid()
    unhold = [e for e in entries if e["command"].get("cmd") == "unhold"][-1]
    assert unhold["outcome"] == "refused" and "Unhold refused in state Abort" in unhold["reason"]
    assert unhold["pid"] != abort["pid"]  # each CLI call is its own process


def test_watch_logs_and_items(shared_daemon, capsys):
    from cellctl.daemon.client import ControlClient
    from tests.cellctl.daemon.conftest import PYTHON, REPO

    watch = subprocess.Popen([PYTHON, "-m", "cellctl", "status", "--watch", "--json", "--interval", "0.2",
                              "--socket", str(shared_daemon.socket_path)],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        first, second = json.loads(watch.stdout.readline()), json.loads(watch.stdout.readline())
    finally:
        watch.terminate()
        watch.wait(10)
        watch.stdout.close()
    assert first["state"] == second["state"] and second["in_state_s"] > first["in_state_s"]

    code, out, _ = run_cli(capsys, "logs", "-n", "1000", "--json", "--socket", str(shared_daemon.socket_path))
    events = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and any(e["event"] == "daemon ready" for e in events)

    with ControlClient(shared_daemon.socket_path) as client:
        assert client.call({"cmd": "items", "limit": 10})["items"] == []  # an empty ledger
        late = client.request({"cmd": "wait", "serial": 999_999, "timeout_s": 0.1})
    assert late == {"ok": False, "code": "refused", "error": "unknown serial 999999"}


def test_metrics_of_the_running_daemon(shared_daemon):
    import urllib.request

    shared_daemon.cli("status")  # one request at least
    url = shared_daemon.metrics_url()
    assert url.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(url, timeout=5) as response:
        text = response.read().decode()
    assert 'cellctl_api_requests_total{cmd="status",outcome="accepted"}' in text
    assert "cellctl_recognition_seconds_bucket" in text and "cellctl_driver_errors" in text


def test_a_bad_configuration_is_one_line_and_exit_2(tmp_path):
    from tests.cellctl.daemon.conftest import PYTHON, REPO

    bad = tmp_path / "cell.yaml"
    bad.write_text("conveyor: {backend: warp}\n")
    result = subprocess.run([PYTHON, "-m", "cellctl", "daemon", "--dry-run", "--config", str(bad), "--socket",
                             str(tmp_path / "s.sock"), "--audit", str(tmp_path / "audit.jsonl"), "--no-ledger"],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"cellctl: error: {bad}: conveyor.backend: Input should be 'modbus-tcp', 'modbus-rtu' or 'sim' (got 'warp')"]
    assert not (tmp_path / "s.sock").exists()
