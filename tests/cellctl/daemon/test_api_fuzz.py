"""The control API of the real daemon, fuzzed: random bytes, random JSON,
known commands with wrong types, oversized lines.  Every one is refused with
a reason (or, by chance, accepted), never an internal error, and the daemon
keeps answering."""

from __future__ import annotations

import json
import socket

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cellctl.daemon.protocol import MAX_REQUEST_BYTES

REFUSAL_CODES = {"invalid", "too_large", "denied", "refused", "error"}
COMMANDS = ["status", "items", "logs", "estop", "io", "wait", "start", "stop", "mode", "home",
            "jog_joint", "jog_cart", "force_output", "reset", "abort", "clear", "item", "events", "picture"]
FIELDS = ["limit", "lines", "serial", "timeout_s", "mode", "joint", "step_deg", "speed_deg_s",
          "axis", "step", "frame", "name", "on", "item", "kind"]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def exchange(path, payload: bytes, replies: int = 1) -> list[dict]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(10)
        sock.connect(str(path))
        sock.sendall(payload)
        with sock.makefile("rb") as reader:
            return [json.loads(reader.readline()) for _ in range(replies)]


def assert_clean(reply: dict) -> None:
    assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool), reply
    if not reply["ok"]:
        assert reply["code"] in REFUSAL_CODES, reply
        assert isinstance(reply["error"], str) and reply["error"] and "Traceback" not in reply["error"], reply


def assert_alive(daemon) -> None:
    assert daemon.process.poll() is None, daemon.log_text()
    [reply] = exchange(daemon.socket_path, b'{"cmd": "status"}\n')
    assert reply["ok"] and "state" in reply["status"]


@FUZZ
@given(st.binary(min_size=1, max_size=2000).map(lambda b: b.replace(b"\n", b"")).filter(lambda b: b.strip()))
def test_random_bytes_are_refused(shared_daemon, payload):
    [reply] = exchange(shared_daemon.socket_path, payload + b"\n")
    assert_clean(reply)
    assert not reply["ok"]


@FUZZ
@given(json_values)
def test_random_json_is_refused(shared_daemon, value):
    [reply] = exchange(shared_daemon.socket_path, json.dumps(value).encode() + b"\n")
    assert_clean(reply)
    assert not reply["ok"]  # no random value has a known "cmd"


@FUZZ
@given(st.sampled_from(COMMANDS), st.dictionaries(st.sampled_from(FIELDS), json_values, min_size=1, max_size=3))
def test_known_commands_with_wrong_fields_are_refused_cleanly(shared_daemon, cmd, fields):
    [reply] = exchange(shared_daemon.socket_path, json.dumps({"cmd": cmd, **fields}).encode() + b"\n")
    assert_clean(reply)


def test_the_daemon_still_answers_after_the_fuzzing(shared_daemon):
    assert_alive(shared_daemon)
    audit = shared_daemon.audit_path.read_text().splitlines()
    assert sum('"outcome":"refused"' in line for line in audit) >= 60


def test_oversized_lines_are_refused_and_the_connection_goes_on(shared_daemon):
    without_newline = b"x" * (MAX_REQUEST_BYTES + 10)
    big_json = json.dumps({"cmd": "status", "pad": "y" * MAX_REQUEST_BYTES}).encode()
    replies = exchange(shared_daemon.socket_path,
                       without_newline + b"\n" + big_json + b"\n" + b'{"cmd": "status"}\n', replies=3)
    assert [r.get("code") for r in replies[:2]] == ["too_large", "too_large"]
    assert all("too large" in r["error"] for r in replies[:2])
    assert replies[2]["ok"] and replies[2]["status"]["state"]


def test_a_bad_line_does_not_end_the_connection(shared_daemon):
    replies = exchange(shared_daemon.socket_path,
                       b'{"cmd": "jog_joint", "joint": "S1", "step_deg": "5"}\nnot json\n{"cmd": "status"}\n',
                       replies=3)
    assert replies[0]["error"] == "invalid request: jog_joint.step_deg: Input should be a valid number (got '5')"
    assert replies[1]["code"] == "invalid" and "not valid JSON" in replies[1]["error"]
    assert replies[2]["ok"]
    assert_alive(shared_daemon)
