"""A socket group that does not exist is said, not passed over in silence:
the socket keeps the daemon's own group and only its user and root can connect."""

from __future__ import annotations

import grp
import os
import stat

import pytest

import cellctl.logs
from cellctl.daemon.socketfile import bind_unix_socket


@pytest.fixture
def warnings(monkeypatch):
    """What the socket code logs as warnings: (event, fields)."""
    seen: list[tuple[str, dict]] = []

    class Recorder:
        def warning(self, event, **fields):
            seen.append((event, fields))

    monkeypatch.setattr(cellctl.logs, "get_logger", lambda name, **context: Recorder())
    return seen


def test_a_missing_group_is_warned_about_and_the_socket_keeps_its_own_group(tmp_path, warnings):
    path = tmp_path / "control.sock"
    bind_unix_socket(path, "cellctl-no-such-group").close()
    assert [event for event, _ in warnings] == ["socket group does not exist"]
    fields = warnings[0][1]
    assert fields["group"] == "cellctl-no-such-group" and fields["socket"] == str(path)
    assert "groupadd cellctl-no-such-group" in fields["consequence"]
    info = os.stat(path)
    assert info.st_gid == os.getegid() and stat.S_IMODE(info.st_mode) == 0o660


def test_an_existing_group_gives_no_warning(tmp_path, warnings):
    own = grp.getgrgid(os.getegid()).gr_name
    bind_unix_socket(tmp_path / "control.sock", own).close()
    assert warnings == []
