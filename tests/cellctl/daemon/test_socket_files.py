"""Socket files that cannot be raced (:mod:`cellctl.daemon.socketfile`): who
may control the directory, and the mode and owner of the finished socket."""

from __future__ import annotations

import grp
import os
import socket
import stat

import pytest

from cellctl.daemon.socketfile import SOCKET_MODE, bind_unix_socket, check_socket_dir
from cellctl.errors import ConfigError

NOBODY = 65534
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="giving a directory to another uid needs root")


def _bind(path, group=None):
    listener = bind_unix_socket(path, group)
    listener.close()


@needs_root
def test_a_directory_another_user_owns_is_refused(tmp_path):
    folder = tmp_path / "theirs"
    folder.mkdir(mode=0o755)
    os.chown(folder, NOBODY, NOBODY)
    with pytest.raises(ConfigError, match=rf"socket directory {folder}: owned by .*not by root or"):
        _bind(folder / "control.sock")
    assert list(folder.iterdir()) == []


@needs_root
def test_a_sticky_world_writable_directory_is_refused_unless_it_is_ours(tmp_path):
    theirs = tmp_path / "shared"
    theirs.mkdir()
    theirs.chmod(0o1777)
    os.chown(theirs, NOBODY, NOBODY)
    with pytest.raises(ConfigError, match="owned by"):
        check_socket_dir(theirs)
    ours = tmp_path / "ours"
    ours.mkdir()
    ours.chmod(0o1777)
    check_socket_dir(ours)  # sticky and ours: another user cannot rename our socket away


def test_a_directory_others_may_write_is_refused(tmp_path):
    folder = tmp_path / "open"
    folder.mkdir()
    folder.chmod(0o777)
    with pytest.raises(ConfigError, match=rf"socket directory {folder}: writable by other users \(mode 0777\)"):
        _bind(folder / "control.sock")
    folder.chmod(0o775)
    with pytest.raises(ConfigError, match="writable by other users"):
        check_socket_dir(folder)


def test_a_symlinked_directory_and_a_non_socket_file_are_refused(tmp_path):
    real = tmp_path / "real"
    real.mkdir(mode=0o755)
    link = tmp_path / "link"
    link.symlink_to(real)
    with pytest.raises(ConfigError, match="is a symbolic link"):
        check_socket_dir(link)
    (real / "control.sock").write_text("not a socket")
    with pytest.raises(ConfigError, match="exists and is not a socket"):
        _bind(real / "control.sock")


def test_the_socket_is_0660_in_the_view_group_with_nothing_left_behind(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir(mode=0o755)
    group = next((g.gr_name for g in grp.getgrall() if g.gr_gid != os.getegid()), None)
    listener = bind_unix_socket(folder / "control.sock", group)
    try:
        info = os.lstat(folder / "control.sock")
        assert stat.S_ISSOCK(info.st_mode) and stat.S_IMODE(info.st_mode) == SOCKET_MODE == 0o660
        assert info.st_uid == os.geteuid()
        if os.geteuid() == 0 and group is not None:
            assert info.st_gid == grp.getgrnam(group).gr_gid
        assert sorted(p.name for p in folder.iterdir()) == ["control.sock"]  # the private bind folder is gone
        client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        client.connect(str(folder / "control.sock"))  # it is the listening socket, renamed into place
        client.close()
        # A second daemon on the same path is refused; the first one's socket stays.
        with pytest.raises(ConfigError, match="another daemon is already listening there"):
            _bind(folder / "control.sock")
    finally:
        listener.close()
    # Nobody listens now: a stale socket is replaced.
    _bind(folder / "control.sock")
    assert stat.S_ISSOCK(os.lstat(folder / "control.sock").st_mode)
