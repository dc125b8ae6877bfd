"""Who may do what: Unix groups → permission levels, from peer credentials.

Three groups, each including the rights of the ones below it:

============================  ==========================================================
``cellctl-view``      (VIEW)     status, items, item, events, picture, logs, io (read), wait,
                                 **E-stop**, **jog stop**
                                 — stopping is always allowed to anyone who may connect
``cellctl-operator``  (OPERATOR) + reset, start, stop, hold, unhold, suspend, unsuspend,
                                 abort, clear, complete, mode production, resolve an item
``cellctl-maint``     (MAINT)    + mode maintenance / manual, home, jog, force outputs, teach,
                                 calibrate run / install
============================  ==========================================================

root (uid 0) may do everything.  The operator panel (``cellctl hmi``) runs as a
user in :data:`HMI_GROUP`; only such a caller (or root) may send a request
``on_behalf_of`` a user of the cell PC, which is then checked against *that
user's* own groups (:func:`user_caller`), so the panel never grants more than
the user has.  A caller in none of the groups gets no
connection: the daemon sends one refusal line with the reason and closes.
The caller is identified by the socket's ``SO_PEERCRED`` (uid, gid, pid, set by
the kernel at ``connect()``, so it cannot be forged by the client) and its
groups by the user database (``os.getgrouplist``), looked up per connection so
that a group change applies to the next connection.

>>> required_level(parse_request(b'{"cmd": "estop"}')).name
'VIEW'
>>> required_level(parse_request(b'{"cmd": "jog_stop"}')).name
'VIEW'
>>> required_level(parse_request(b'{"cmd": "mode", "mode": "production"}')).name
'OPERATOR'
>>> required_level(parse_request(b'{"cmd": "mode", "mode": "manual"}')).name
'MAINT'
>>> level_from_groups({"users", "cellctl-operator"}).name
'OPERATOR'
"""

from __future__ import annotations

import enum
import grp
import os
import pwd
import socket
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field

from cellctl.daemon.protocol import parse_request  # noqa: F401  (doctests)


class Level(enum.IntEnum):
    NONE = 0
    VIEW = 1
    OPERATOR = 2
    MAINT = 3


# Default group names; the unit's install guide creates them (docs/install.md).
GROUPS: dict[Level, str] = {
    Level.VIEW: "cellctl-view",
    Level.OPERATOR: "cellctl-operator",
    Level.MAINT: "cellctl-maint",
}

#: The group of the operator panel's system user (``cellctl hmi``): only its callers may act on
#: behalf of a user (``on_behalf_of``) and record panel logins.
HMI_GROUP = "cellctl-hmi"

# cmd → level needed; "mode" depends on the target mode (see required_level).
COMMAND_LEVEL: dict[str, Level] = {
    "status": Level.VIEW,
    "items": Level.VIEW,
    "item": Level.VIEW,
    "events": Level.VIEW,
    "picture": Level.VIEW,
    "logs": Level.VIEW,
    "io": Level.VIEW,
    "wait": Level.VIEW,
    "estop": Level.VIEW,
    "jog_stop": Level.VIEW,  # ending a jog is stopping: always allowed
    "reset": Level.OPERATOR,
    "start": Level.OPERATOR,
    "stop": Level.OPERATOR,
    "hold": Level.OPERATOR,
    "unhold": Level.OPERATOR,
    "suspend": Level.OPERATOR,
    "unsuspend": Level.OPERATOR,
    "abort": Level.OPERATOR,
    "clear": Level.OPERATOR,
    "complete": Level.OPERATOR,
    "resolve_item": Level.OPERATOR,
    "exchange_boxes": Level.OPERATOR,
    "home": Level.MAINT,
    "jog_joint": Level.MAINT,
    "jog_cart": Level.MAINT,
    "force_output": Level.MAINT,
    "teach": Level.MAINT,
    "calibrate_run": Level.MAINT,
    "calibrate_install": Level.MAINT,
    "login": Level.VIEW,  # a panel login for the audit log; HMI_GROUP only (the server checks)
}
MODE_LEVEL: dict[str, Level] = {"production": Level.OPERATOR, "maintenance": Level.MAINT, "manual": Level.MAINT}


def required_level(request) -> Level:
    if request.cmd == "mode":
        return MODE_LEVEL[request.mode]
    return COMMAND_LEVEL[request.cmd]


def level_from_groups(groups: Iterable[str], groups_by_level: dict[Level, str] | None = None) -> Level:
    """The highest level whose group is in ``groups``."""
    names = set(groups)
    table = groups_by_level or GROUPS
    best = Level.NONE
    for level, group in table.items():
        if group in names and level > best:
            best = level
    return best


@dataclass(frozen=True)
class Caller:
    uid: int
    gid: int
    pid: int
    user: str
    groups: frozenset[str] = field(default_factory=frozenset)
    level: Level = Level.NONE

    @property
    def is_root(self) -> bool:
        return self.uid == 0

    def may(self, level: Level) -> bool:
        return self.is_root or self.level >= level

    def describe(self) -> str:
        return f"{self.user} (uid {self.uid}, pid {self.pid})"


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """``(pid, uid, gid)`` of the process at the other end (SO_PEERCRED, struct ucred)."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return pid, uid, gid


def may_act_for_others(caller: Caller) -> bool:
    """True for root and the operator panel's group (:data:`HMI_GROUP`)."""
    return caller.is_root or HMI_GROUP in caller.groups


def user_caller(user: str, pid: int, groups_by_level: dict[Level, str] | None = None, *,
                via: str = "") -> Caller:
    """The cell PC's user ``user`` with *its own* groups and level, acting through process
    ``pid`` (``via``: the channel, named in the audit log as ``"USER via hmi"``).
    Raises KeyError when there is no such user."""
    entry = pwd.getpwnam(user)
    gids = set(os.getgrouplist(entry.pw_name, entry.pw_gid))
    names = _group_names(gids)
    uid = entry.pw_uid
    level = Level.MAINT if uid == 0 else level_from_groups(names, groups_by_level)
    return Caller(uid=uid, gid=entry.pw_gid, pid=pid, user=f"{user} via {via}" if via else user,
                  groups=frozenset(names), level=level)


def _group_names(gids: Iterable[int]) -> set[str]:
    names = set()
    for group_id in gids:
        try:
            names.add(grp.getgrgid(group_id).gr_name)
        except KeyError:
            continue
    return names


def identify(sock: socket.socket, groups_by_level: dict[Level, str] | None = None) -> Caller:
    """The caller behind ``sock`` with its groups and permission level."""
    pid, uid, gid = peer_credentials(sock)
    try:
        entry = pwd.getpwuid(uid)
    except KeyError:
        # A uid with no passwd entry has only its primary gid.
        user, gids = f"uid{uid}", [gid]
    else:
        user = entry.pw_name
        gids = set(os.getgrouplist(user, entry.pw_gid)) | {gid}
    names = _group_names(gids)
    level = Level.MAINT if uid == 0 else level_from_groups(names, groups_by_level)
    return Caller(uid=uid, gid=gid, pid=pid, user=user, groups=frozenset(names), level=level)
