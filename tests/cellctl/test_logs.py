"""The daemon's structlog set-up renders the drivers' stdlib records too."""

from __future__ import annotations

import io
import json
import logging

from cellctl import logs
from drivers.logs import get_logger


def test_a_driver_record_is_a_json_line_with_its_fields():
    stream = io.StringIO()
    try:
        logs.configure("info", json=True, stream=stream)
        log = get_logger("drivers.modbus_transport", device="conveyor")
        log.warning("modbus_failed", request="read input registers 0..4", error="no answer")
        log.debug("not shown at info")
        logs.get_logger("daemon").info("daemon ready", pid=7)
    finally:
        logs.configure("warning")
    lines = [json.loads(line) for line in stream.getvalue().splitlines()]
    assert [line["event"] for line in lines] == ["modbus_failed", "daemon ready"]
    record = lines[0]
    assert record["level"] == "warning" and record["component"] == "drivers.modbus_transport"
    assert record["device"] == "conveyor" and record["error"] == "no answer" and "timestamp" in record


def test_configure_again_replaces_its_handler():
    stream = io.StringIO()
    try:
        logs.configure("info", json=True, stream=io.StringIO())
        logs.configure("info", json=True, stream=stream)
        ours = [h for h in logging.getLogger().handlers if h.get_name() == "cellctl"]
        assert len(ours) == 1
        get_logger("drivers.servo.link").info("servo link up", joints=["S1"])
    finally:
        logs.configure("warning")
    assert json.loads(stream.getvalue())["joints"] == ["S1"]
