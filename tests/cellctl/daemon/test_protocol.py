"""Request parsing: every input is a model or a one-line RequestError."""

from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.daemon.access import COMMAND_LEVEL, MODE_LEVEL, Level, level_from_groups, required_level
from cellctl.daemon.protocol import MAX_REQUEST_BYTES, PACKML_COMMANDS, RequestError, parse_request


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=500) | st.text(max_size=300).map(str.encode))
def test_any_bytes_parse_or_raise_request_error(data):
    try:
        request = parse_request(data)
    except RequestError as err:
        assert "\n" not in str(err) and str(err)
    else:
        assert request.cmd in COMMAND_LEVEL or request.cmd == "mode"


def test_each_valid_request_parses_to_its_command():
    samples = [{"cmd": name} for name in PACKML_COMMANDS] + [
        {"cmd": "status"}, {"cmd": "estop"}, {"cmd": "io"}, {"cmd": "items", "limit": 5},
        {"cmd": "logs", "lines": 10}, {"cmd": "wait", "serial": 3, "timeout_s": 1},
        {"cmd": "mode", "mode": "manual"}, {"cmd": "home"}, {"cmd": "home", "joint": "W2"},
        {"cmd": "jog_joint", "joint": "S1", "step_deg": -5}, {"cmd": "jog_joint", "joint": "E1", "speed_deg_s": 2.5},
        {"cmd": "jog_cart", "axis": "rz", "step": -10, "frame": "hand"},
        {"cmd": "force_output", "name": "valve_1", "on": True},
        {"cmd": "exchange_boxes", "note": "set 4 shipped to the post office"},
        {"cmd": "item", "item": "item-0123abcd"}, {"cmd": "events", "limit": 20},
        {"cmd": "picture", "item": "item-0123abcd", "kind": "overlay"},
    ]
    for sample in samples:
        request = parse_request(json.dumps(sample))
        assert request.model_dump(exclude_defaults=True) == sample


def test_refusals_name_the_problem():
    cases = {
        b'{"cmd": "force_output", "name": "valve_1", "on": 1}': "force_output.on: Input should be a valid boolean",
        b'{"cmd": "jog_joint", "joint": "S1", "step_deg": 1, "speed_deg_s": 1}': "exactly one of step_deg",
        b'{"cmd": "jog_cart", "axis": "rz", "step": 45}': "within ±30 deg",
        b'{"cmd": "wait", "serial": 0}': "wait.serial: Input should be greater than or equal to 1",
        b'{"cmd": "status", "extra": 1}': "status.extra: Extra inputs are not permitted",
        b'{"cmd": "teleport"}': "unknown cmd 'teleport'",
        b'{"mode": "manual"}': "missing cmd",
        b'{"cmd": "picture", "item": "item-1", "kind": "raw"}': "picture.kind: Input should be 'entry' or 'overlay'",
        b'{"cmd": "events", "limit": 100000}': "events.limit: Input should be less than or equal to 500",
        b'{"cmd": "item", "item": "../ledger"}': "item.item: String should match pattern",
    }
    for line, text in cases.items():
        try:
            parse_request(line)
        except RequestError as err:
            assert text in str(err), (line, str(err))
        else:
            raise AssertionError(f"{line!r} was accepted")


def test_the_size_limit_is_checked_before_parsing():
    line = json.dumps({"cmd": "status", "pad": "x" * MAX_REQUEST_BYTES}).encode()
    try:
        parse_request(line)
    except RequestError as err:
        assert str(err).startswith("request too large")
    else:
        raise AssertionError("oversized request accepted")


def test_higher_groups_include_the_lower_ones_rights():
    assert level_from_groups({"cellctl-maint"}) is Level.MAINT
    assert level_from_groups({"cellctl-view", "cellctl-operator"}) is Level.OPERATOR
    assert level_from_groups({"wheel", "dialout"}) is Level.NONE
    assert COMMAND_LEVEL["estop"] is Level.VIEW  # stopping is always allowed
    assert {c for c, lvl in COMMAND_LEVEL.items() if lvl is Level.MAINT} == {"home", "jog_joint", "jog_cart",
                                                                             "force_output", "teach",
                                                                             "calibrate_run", "calibrate_install"}
    assert MODE_LEVEL == {"production": Level.OPERATOR, "maintenance": Level.MAINT, "manual": Level.MAINT}
    assert required_level(parse_request(b'{"cmd": "mode", "mode": "maintenance"}')) is Level.MAINT
