"""Who is logged in at the panel: the cell PC's own users, sessions, CSRF tokens.

- An :class:`Authenticator` checks a user name and password; :class:`PamAuthenticator`
  asks PAM (``python-pam``, service ``login`` by default).  Checking *another*
  user's password through ``pam_unix`` needs root or the ``shadow`` group (its
  helper ``unix_chkpwd`` checks only the caller's own password otherwise), so the
  panel's system user is put in ``shadow`` (docs/hmi.md).
- A :class:`Session` carries the user, the level its own groups give
  (:func:`cellctl.daemon.access.user_caller`: for showing buttons only -- the daemon
  checks every action itself) and a CSRF token.  Sessions end after
  ``idle_s`` without a request and ``max_s`` after the login, whichever first.
- :class:`LoginGuard` slows a password guesser down: after
  :data:`FAILURES_BEFORE_LOCK` failures for one user name or one remote address within
  :data:`FAILURE_WINDOW_S`, further attempts are refused for :data:`LOCK_S`
  without asking PAM.

>>> store = SessionStore(idle_s=60, max_s=600, clock=lambda: 0.0)
>>> session = store.create("alice", Level.OPERATOR)
>>> store.get(session.token).user, store.valid_csrf(session, session.csrf), store.valid_csrf(session, "x")
('alice', True, False)
>>> store.clock = lambda: 61.0
>>> store.get(session.token) is None
True

A session in use still ends ``max_s`` after its login:

>>> session = store.create("bob", Level.VIEW)          # at t = 61
>>> for t in range(100, 1000, 50):
...     store.clock = lambda t=t: float(t)
...     alive = store.get(session.token) is not None
...     if not alive: print("ended at", t); break
ended at 700
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

from cellctl.daemon.access import Level

#: Session lifetimes (s): idle, and from the login on.
IDLE_S = 15 * 60.0
MAX_S = 8 * 3600.0
#: At most this many live sessions (the oldest is ended for a new one): bounded memory.
MAX_SESSIONS = 256
FAILURES_BEFORE_LOCK = 5
FAILURE_WINDOW_S = 300.0
LOCK_S = 60.0
MAX_PASSWORD_CHARS = 512


class Authenticator(Protocol):
    """Checks a user's password; True only for a correct one."""

    def authenticate(self, user: str, password: str) -> bool: ...


class PamAuthenticator:
    """The cell PC's users through PAM (``python-pam``)."""

    def __init__(self, service: str = "login") -> None:
        import pam  # python-pam (the ``hmi`` extra)

        self.service = service
        self._pam = pam

    def authenticate(self, user: str, password: str) -> bool:
        # A fresh pam.pam() per call: python-pam keeps the last code and reason on the object.
        return bool(self._pam.pam().authenticate(user, password, service=self.service))


@dataclass
class Session:
    token: str
    user: str
    level: Level
    csrf: str
    created: float
    last_seen: float


@dataclass
class SessionStore:
    """Live sessions by their cookie token (thread-safe)."""

    idle_s: float = IDLE_S
    max_s: float = MAX_S
    clock: Callable[[], float] = time.monotonic
    _sessions: dict[str, Session] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def create(self, user: str, level: Level) -> Session:
        now = self.clock()
        session = Session(token=secrets.token_urlsafe(32), user=user, level=level, csrf=secrets.token_urlsafe(32),
                          created=now, last_seen=now)
        with self._lock:
            self._drop_expired(now)
            while len(self._sessions) >= MAX_SESSIONS:
                oldest = min(self._sessions.values(), key=lambda s: s.last_seen)
                del self._sessions[oldest.token]
            self._sessions[session.token] = session
        return session

    def get(self, token: str | None) -> Session | None:
        """The live session of ``token`` (its idle time restarts), or None."""
        if not token:
            return None
        now = self.clock()
        with self._lock:
            session = self._sessions.get(token)
            if session is None:
                return None
            if self._expired(session, now):
                del self._sessions[token]
                return None
            session.last_seen = now
            return session

    def end(self, token: str | None) -> None:
        with self._lock:
            self._sessions.pop(token or "", None)

    @staticmethod
    def valid_csrf(session: Session, token: str | None) -> bool:
        return bool(token) and hmac.compare_digest(session.csrf.encode(), str(token).encode())

    def _expired(self, session: Session, now: float) -> bool:
        return now - session.last_seen > self.idle_s or now - session.created > self.max_s

    def _drop_expired(self, now: float) -> None:
        for token in [t for t, s in self._sessions.items() if self._expired(s, now)]:
            del self._sessions[token]


class LoginGuard:
    """Failed logins per user name and per remote address (see the module docstring).

    >>> guard = LoginGuard(clock=lambda: 0.0)
    >>> for _ in range(FAILURES_BEFORE_LOCK): guard.failed("bob", "10.0.0.9")
    >>> guard.locked("bob", "127.0.0.1") > 0, guard.locked("carol", "10.0.0.9") > 0, guard.locked("carol", "::1")
    (True, True, 0.0)
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic, max_keys: int = 4096) -> None:
        self.clock = clock
        self.max_keys = max_keys
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def failed(self, user: str, remote: str) -> None:
        now = self.clock()
        with self._lock:
            if len(self._failures) >= self.max_keys:  # bounded memory: forget the quietest
                self._failures.pop(min(self._failures, key=lambda k: self._failures[k][-1]))
            for key in (f"user:{user}", f"remote:{remote}"):
                times = self._failures.setdefault(key, deque(maxlen=FAILURES_BEFORE_LOCK))
                times.append(now)

    def locked(self, user: str, remote: str) -> float:
        """Seconds until ``user`` from ``remote`` may try again (0.0: now)."""
        now = self.clock()
        wait = 0.0
        with self._lock:
            for key in (f"user:{user}", f"remote:{remote}"):
                times = self._failures.get(key)
                if times and len(times) >= FAILURES_BEFORE_LOCK and now - times[0] <= FAILURE_WINDOW_S:
                    wait = max(wait, times[-1] + LOCK_S - now)
        return max(0.0, wait)

    def succeeded(self, user: str) -> None:
        with self._lock:
            self._failures.pop(f"user:{user}", None)
