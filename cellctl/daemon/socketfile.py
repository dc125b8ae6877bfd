"""Creating the control API's socket files so that no other user can swap them.

Two rules (docs/security.md, "Socket files"):

1. **The directory must be ours.**  The socket's directory, and every
   directory above it, is owned by root or by the daemon's user; the socket's
   own directory is writable by nobody else (a group- or world-writable
   directory is accepted only when it is sticky *and* owned by the daemon's
   user).  Above it, a world-writable directory must be sticky (``/tmp``):
   there another user may not rename our entries away.  Anything else is
   refused at start-up with a :class:`~cellctl.errors.ConfigError` that names
   the directory and its owner.

2. **No path operation outside a private directory.**  ``bind()`` creates the
   socket file in a fresh ``mkdtemp`` directory (mode 0700, ours) inside the
   checked directory, with the umask that gives 0660; group and mode are set
   there -- where nobody else can reach the name, so ``chown``/``chmod``
   cannot be redirected through a swapped symlink -- and ``rename()`` then
   moves the finished socket onto its final name in one step.  (On Linux
   ``fchmod``/``fchown`` on a socket's descriptor change the socket inode, not
   the file ``bind()`` creates; the private directory is the way that works.)

>>> import tempfile, pathlib, stat
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> listener = bind_unix_socket(folder / "x.sock", group=None)
>>> stat.S_IMODE((folder / "x.sock").stat().st_mode) == SOCKET_MODE, sorted(p.name for p in folder.iterdir())
(True, ['x.sock'])
>>> listener.close(); (folder / "x.sock").unlink(); folder.rmdir()
"""

from __future__ import annotations

import errno
import grp
import os
import pwd
import shutil
import socket
import stat
import tempfile
from pathlib import Path

from cellctl.errors import ConfigError

SOCKET_MODE = 0o660
# bind() creates the file with 0777 & ~umask: 0660.
_BIND_UMASK = 0o117


def _owner(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"


def check_socket_dir(folder: Path, *, uid: int | None = None) -> None:
    """Refuse ``folder`` (and its ancestors) unless only root and ``uid`` control it."""
    uid = os.geteuid() if uid is None else uid
    folder = Path(os.path.abspath(folder))
    chain = [folder, *folder.parents]
    for index, directory in enumerate(chain):
        try:
            info = os.lstat(directory)
        except OSError as err:
            raise ConfigError(f"socket directory {directory}: cannot inspect: {err.strerror}") from err
        if stat.S_ISLNK(info.st_mode) and index == 0:
            raise ConfigError(f"socket directory {directory}: is a symbolic link (give the real directory)")
        if stat.S_ISLNK(info.st_mode):
            info = os.stat(directory)  # e.g. /var/run -> /run: judge the target
        if not stat.S_ISDIR(info.st_mode):
            raise ConfigError(f"socket directory {directory}: not a directory")
        if info.st_uid not in (0, uid):
            raise ConfigError(f"socket directory {directory}: owned by {_owner(info.st_uid)}, "
                              f"not by root or {_owner(uid)}; another user could replace the socket")
        others_write = info.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
        sticky = info.st_mode & stat.S_ISVTX
        if index == 0 and others_write and not (sticky and info.st_uid == uid):
            raise ConfigError(f"socket directory {directory}: writable by other users "
                              f"(mode {stat.S_IMODE(info.st_mode):04o}); use a directory only {_owner(uid)} may write")
        if index > 0 and others_write and not sticky:
            raise ConfigError(f"socket directory {folder}: {directory} above it is writable by other users "
                              f"and not sticky (mode {stat.S_IMODE(info.st_mode):04o})")


def _replace_stale(path: Path) -> None:
    """A leftover socket nobody listens on is removed; anything else is refused."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(info.st_mode):
        raise ConfigError(f"control socket {path}: exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    probe.settimeout(1.0)
    try:
        probe.connect(str(path))
    except OSError:
        pass  # stale: the rename below replaces it
    else:
        raise ConfigError(f"control socket {path}: another daemon is already listening there")
    finally:
        probe.close()


def bind_unix_socket(path: str | Path, group: str | None, *, backlog: int = 128) -> socket.socket:
    """A listening AF_UNIX stream socket at ``path``, mode 0660, group ``group``
    (when that group exists; a daemon outside the group keeps its own)."""
    path = Path(os.path.abspath(path))
    folder = path.parent
    try:
        folder.mkdir(mode=0o755, parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"control socket {path}: cannot create its directory: {err.strerror}") from err
    check_socket_dir(folder)
    _replace_stale(path)
    try:
        private = Path(tempfile.mkdtemp(prefix=".cellctl-bind-", dir=folder))
    except OSError as err:
        raise ConfigError(f"control socket {path}: cannot create a file in {folder}: {err.strerror}") from err
    staged = private / "s"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    try:
        old_umask = os.umask(_BIND_UMASK)
        try:
            listener.bind(str(staged))
        finally:
            os.umask(old_umask)
        gid = None
        if group is not None:
            try:
                gid = grp.getgrnam(group).gr_gid
            except KeyError:
                gid = None
                from cellctl.logs import get_logger

                # Only the daemon's own user (and root) can connect: nobody in the groups can.
                owner = _owner(os.geteuid())
                try:
                    own_group = grp.getgrgid(os.getegid()).gr_name
                except KeyError:
                    own_group = f"gid {os.getegid()}"
                get_logger("daemon.socket").warning(
                    "socket group does not exist", socket=str(path), group=group,
                    consequence=f"the socket stays group {own_group}, mode 0660: only "
                                f"{'root' if owner == 'root' else owner + ' and root'} can connect; create the "
                                f"group (groupadd {group}, docs/install.md)")
        try:
            if gid is not None:
                os.chown(staged, -1, gid, follow_symlinks=False)
        except OSError as err:
            from cellctl.logs import get_logger

            get_logger("daemon.socket").warning("cannot set the socket's group", socket=str(path),
                                                 group=group, error=str(err))
        os.chmod(staged, SOCKET_MODE)
        listener.listen(backlog)
        os.rename(staged, path)
    except OSError as err:
        listener.close()
        if err.errno == errno.EADDRINUSE:
            raise ConfigError(f"control socket {path}: address in use") from err
        raise ConfigError(f"control socket {path}: cannot create: {err.strerror}") from err
    finally:
        shutil.rmtree(private, ignore_errors=True)
    return listener
