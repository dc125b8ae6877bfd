"""The read requests the operator panel's pages use, on the real daemon (``--dry-run``):
``events`` (state changes beside the audit log's commands), ``item`` and ``picture``."""

from __future__ import annotations

import getpass

from cellctl.daemon.client import ControlClient


def test_events_name_the_command_and_who_sent_it(daemon):
    assert daemon.cli("reset", "--timeout", "10").returncode == 0
    with ControlClient(daemon.socket_path) as client:
        assert not client.request({"cmd": "clear"})["ok"]  # not valid in Idle: refused, and audited
        reply = client.call({"cmd": "events", "limit": 50})
    moves = [(t["from_name"], t["to_name"], t["command"], t["source"]) for t in reply["transitions"]]
    assert ("Stopped", "Resetting", "Reset", "api") in moves and moves[-1][1] == "Idle", moves
    user = getpass.getuser()
    reset = [a for a in reply["actions"] if a["cmd"] == "reset"]
    assert reset and reset[-1]["outcome"] == "accepted" and reset[-1]["user"] == user, reply["actions"]
    assert all(a["outcome"] in ("accepted", "refused") for a in reply["actions"])  # no "requested" twins
    refused = [a for a in reply["actions"] if a["outcome"] == "refused"]
    assert refused and refused[-1]["cmd"] == "clear" and refused[-1]["reason"], reply["actions"]
    # The audit log's own lines say the same.
    assert f'"user":"{user}"' in daemon.audit_path.read_text()


def test_item_and_picture_are_refused_with_the_reason(daemon):
    with ControlClient(daemon.socket_path) as client:
        unknown = client.request({"cmd": "item", "item": "item-0000"})
        picture = client.request({"cmd": "picture", "item": "item-0000", "kind": "entry"})
        bad = client.request({"cmd": "picture", "item": "item-0000", "kind": "left"})
    assert unknown["code"] == "refused" and "unknown item 'item-0000'" in unknown["error"], unknown
    assert picture["code"] == "refused" and "without the pick cycle" in picture["error"], picture
    assert bad["code"] == "invalid" and "picture.kind" in bad["error"], bad
