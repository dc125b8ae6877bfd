"""A socket group that does not exist is said, not passed over in silence:
the socket keeps the daemon's own group and only its user and root can connect."""

from __future__ import annotations

import grp
import json
import os
import stat

from cellctl.daemon.socketfile import bind_unix_socket


def _events(captured: str) -> list[dict]:
    """The JSON log lines (cellctl.logs on stderr)."""
    return [json.loads(line) for line in captured.splitlines() if line.startswith("{")]


def test_a_missing_group_is_warned_about_and_the_socket_keeps_its_own_group(tmp_path, capfd):
    path = tmp_path / "control.sock"
    bind_unix_socket(path, "cellctl-no-such-group").close()
    warnings = [e for e in _events(capfd.readouterr().err) if e["event"] == "socket group does not exist"]
    assert len(warnings) == 1 and warnings[0]["level"] == "warning"
    assert warnings[0]["group"] == "cellctl-no-such-group" and warnings[0]["socket"] == str(path)
    assert "groupadd cellctl-no-such-group" in warnings[0]["consequence"]
    info = os.stat(path)
    assert info.st_gid == os.getegid() and stat.S_IMODE(info.st_mode) == 0o660


def test_an_existing_group_gives_no_warning(tmp_path, capfd):
    own = grp.getgrgid(os.getegid()).gr_name
    bind_unix_socket(tmp_path / "control.sock", own).close()
    assert not [e for e in _events(capfd.readouterr().err) if e["event"] == "socket group does not exist"]
