"""The audit log under concurrent writers, and the metrics endpoint."""

from __future__ import annotations

import json
import threading
import urllib.request

from cellctl.daemon.audit import AuditLog
from cellctl.daemon.metrics import Metrics
from cellctl.supervisor.packml import PackMLMachine


def test_concurrent_records_stay_whole_lines(tmp_path):
    log = AuditLog(tmp_path / "audit" / "audit.jsonl")
    garbage = b"\xff\xfe garbage" * 100
    try:
        def writer(n: int) -> None:
            for i in range(50):
                log.record(command={"cmd": "status", "n": n, "i": i}, outcome="accepted", uid=n, user=f"u{n}", pid=i)

        threads = [threading.Thread(target=writer, args=(n,)) for n in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        log.record(command=garbage, outcome="refused", code="invalid", reason="not JSON",
                   uid=0, user="root", pid=1)
    finally:
        log.close()
    lines = (tmp_path / "audit" / "audit.jsonl").read_text().splitlines()
    entries = [json.loads(line) for line in lines]
    assert len(entries) == 201
    assert sorted((e["command"]["n"], e["command"]["i"]) for e in entries[:-1]) == [
        (n, i) for n in range(4) for i in range(50)]
    raw = entries[-1]["command"]
    assert raw["bytes"] == len(garbage) and raw["raw"].startswith("\\xff\\xfe garbage") and len(raw["raw"]) < 400 and entries[-1]["code"] == "invalid"
    assert ((tmp_path / "audit" / "audit.jsonl").stat().st_mode & 0o777) == 0o640


def test_metrics_endpoint_on_localhost_shows_the_packml_state():
    metrics = Metrics()
    machine = PackMLMachine()
    machine.add_listener(metrics.on_transition)
    port = metrics.serve(0)
    try:
        machine.command("reset")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as response:
            text = response.read().decode()
    finally:
        metrics.close()
    assert "cellctl_packml_state 15.0" in text  # Resetting
    assert "cellctl_packml_transitions_total 1.0" in text
    assert metrics._server is None


def test_metrics_serves_only_get_metrics_on_loopback():
    import urllib.error

    import pytest

    from cellctl.errors import ConfigError

    metrics = Metrics()
    with pytest.raises(ConfigError, match="not a loopback address"):
        metrics.serve(0, addr="0.0.0.0")
    port = metrics.serve(0)
    try:
        assert metrics._server.socket.getsockname()[0] == "127.0.0.1"
        assert metrics._server.request_queue_size >= 128
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics?x=1", timeout=5) as response:
            assert response.status == 200 and "cellctl_packml_state" in response.read().decode()
        codes = {}
        for path, method in (("/", "GET"), ("/debug", "GET"), ("/metricsx", "GET"), ("/metrics", "POST")):
            request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method=method,
                                             data=b"x" if method == "POST" else None)
            try:
                urllib.request.urlopen(request, timeout=5)
                codes[path, method] = 200
            except urllib.error.HTTPError as err:
                codes[path, method] = err.code
    finally:
        metrics.close()
    assert codes == {("/", "GET"): 404, ("/debug", "GET"): 404, ("/metricsx", "GET"): 404, ("/metrics", "POST"): 405}


def test_a_flood_of_refusals_from_one_user_is_counted_not_written(tmp_path):
    from cellctl.daemon.audit import REFUSAL_BURST

    path = tmp_path / "audit.jsonl"
    log = AuditLog(path)
    try:
        for i in range(2000):
            log.record(command={"cmd": "reset"}, outcome="refused", code="denied", reason="permission denied",
                       uid=1234, user="viewer", pid=i)
        log.record(command={"cmd": "reset"}, outcome="refused", code="denied", reason="permission denied",
                   uid=1235, user="other", pid=1)  # another user's refusal is not held back
        log.record(command={"cmd": "estop"}, outcome="accepted", serial=7, uid=1234, user="viewer", pid=1)
    finally:
        log.close()  # writes the summary of what was held back
    entries = [json.loads(line) for line in path.read_text().splitlines()]
    written = [e for e in entries if e["outcome"] == "refused" and e["uid"] == 1234]
    summary = [e for e in entries if e["outcome"] == "suppressed"]
    assert REFUSAL_BURST <= len(written) < REFUSAL_BURST + 10
    assert len(summary) == 1 and summary[0]["uid"] == 1234 and summary[0]["user"] == "viewer"
    assert summary[0]["count"] + len(written) == 2000 and summary[0]["codes"] == {"denied": summary[0]["count"]}
    assert any(e["uid"] == 1235 for e in entries)
    assert any(e["outcome"] == "accepted" and e["serial"] == 7 for e in entries)
    assert path.stat().st_size < 20_000


def test_the_audit_log_rotates_by_size_and_keeps_n_files(tmp_path):
    path = tmp_path / "audit.jsonl"
    log = AuditLog(path, rotate_bytes=4096, keep=3)
    try:
        for i in range(400):
            log.record(command={"cmd": "estop", "i": i}, outcome="accepted", serial=i, uid=0, user="root", pid=1)
    finally:
        log.close()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["audit.jsonl", "audit.jsonl.1", "audit.jsonl.2", "audit.jsonl.3"]
    assert all((tmp_path / n).stat().st_size <= 4096 for n in names)
    last = json.loads(path.read_text().splitlines()[-1])
    assert last["command"]["i"] == 399  # the newest entries stay in the live file
    assert all(((tmp_path / n).stat().st_mode & 0o777) == 0o640 for n in names)


def test_a_failed_audit_write_raises_and_reports_it():
    import errno

    import pytest

    from cellctl.daemon.audit import AuditWriteError

    log = AuditLog("/dev/full")  # every write: ENOSPC
    seen = []
    log.on_error = lambda what, err: seen.append((what, err.errno))
    try:
        with pytest.raises(AuditWriteError, match="audit log /dev/full: cannot write: No space left on device"):
            log.record(command={"cmd": "start"}, outcome="requested", uid=0, user="root", pid=1)
    finally:
        log.close()
    assert seen == [("audit log /dev/full", errno.ENOSPC)]
