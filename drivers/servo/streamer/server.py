"""The servo streamer: the process that owns the bus (SYNC, RPDO set-points, TPDO feedback).

It runs the configured bus backend (``streamer.bus_backend``, the CANopen
link of :mod:`drivers.servo.canopen_link`) and nothing else: the cell
controller, the recognizer, the socket API and the ledger live in another
process (the owner), which reaches it through

* a control socket (``streamer.socket``, AF_UNIX, mode 0600, HMAC challenge
  with the key in ``<socket>.key``, mode 0600: :mod:`multiprocessing.connection`
  framing, so no request is unpickled before the peer proved the key) for the
  commands: enable, home, quick stop, start a stream, …;
* the shared block (``<socket>.shm``, :mod:`drivers.servo.streamer.shared`):
  the setpoint ring the owner fills ahead of time, and the feedback the
  streamer publishes after every cycle.

Ownership
    One owner at a time.  An owner attaches with a token; a second live owner
    is refused.  When the owner's connections close (the daemon stopped or
    was killed) a running stream is decelerated at once (jerk-limited) and the
    arm held still in CSP; a new owner (the restarted daemon) attaches and
    takes over.  After ``streamer.orphan_hold_s`` without an owner the drives
    are disabled (the brakes hold); a streamer that its owner spawned
    (``--exit-when-orphaned``) then exits.

The hot path (the link's cycle thread) does not log; garbage collection is
frozen at start and disabled while a stream plays; the memory is locked
(``mlockall``) and the scheduling set to ``SCHED_FIFO`` at
``streamer.realtime_priority`` when the system grants them (the systemd unit
does: ``LimitMEMLOCK=``, ``LimitRTPRIO=``, ``CPUSchedulingPolicy=``), and
:meth:`StreamerServer.realtime` says what was granted.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import ctypes.util
import gc
import os
import secrets
import socket
import sys
import threading
import time
from multiprocessing.connection import Connection, Listener

import numpy as np

from drivers import errors
from drivers.errors import CommandRefusedError, DriverError
from drivers.logs import get_logger
from drivers.registry import resolve
from drivers.servo.config import ServoConfig
from drivers.servo.streamer import shared
from drivers.servo.streamer.playback import RingPlayback
from drivers.servo.streamer.stopping import StopLimits

#: Link methods an owner may call, with the streamer's checks in front.
LINK_METHODS = frozenset({"enable", "disable", "fault_reset", "home", "request_quick_stop", "unconfirmed_stops",
                          "quick_stop", "read_object"})
TIMING_SAMPLES = 1 << 16
TIMING_REPORT_S = 60.0
SWITCH_INTERVAL_S = 0.0005  # how often the cycle's timing goes into the log


def key_path(socket_path: str) -> str:
    return socket_path + ".key"


def lock_path(socket_path: str) -> str:
    """Held (flock) by the one streamer of ``socket_path`` for its whole life."""
    return socket_path + ".lock"


def lock_held(socket_path: str) -> bool:
    """Whether a streamer holds the lock of ``socket_path`` (it may not answer yet)."""
    try:
        fd = os.open(lock_path(socket_path), os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def block_path(socket_path: str) -> str:
    return socket_path + ".shm"


def encode_error(err: BaseException) -> tuple:
    """An exception as plain values for the owner (:func:`decode_error` rebuilds it)."""
    if isinstance(err, errors.StopNotConfirmedError):
        return ("StopNotConfirmedError", str(err), list(err.devices), err.deadline_s, err.device)
    name = type(err).__name__ if isinstance(err, DriverError) else "DriverError"
    return (name, str(err) if isinstance(err, DriverError) else f"{type(err).__name__}: {err}", None, None, None)


def decode_error(encoded) -> DriverError:
    from drivers.servo.streamer import playback

    name, message, devices, deadline_s, device = encoded
    if name == "StopNotConfirmedError":
        return errors.StopNotConfirmedError(devices, deadline_s, device=device)
    cls = getattr(errors, name, None) or getattr(playback, name, None)
    if not (isinstance(cls, type) and issubclass(cls, DriverError)):
        cls = DriverError
    return cls(message)


class _Owner:
    def __init__(self, token: str, pid: int) -> None:
        self.token = token
        self.pid = pid
        self.connections = 0


class StreamerServer:
    """The streamer; :meth:`start`, :meth:`serve` (until :meth:`shutdown`), :meth:`close`."""

    def __init__(self, config: ServoConfig, *, exit_when_orphaned: bool = False) -> None:
        self.config = config
        self.settings = config.streamer
        self.socket_path = self.settings.socket
        self.exit_when_orphaned = exit_when_orphaned
        self.log = get_logger(__name__, socket=self.socket_path)
        self.link = None
        self.block: shared.SharedBlock | None = None
        self._listener: Listener | None = None
        self._lock_fd: int | None = None
        self._lock = threading.RLock()
        self._owner: _Owner | None = None
        self._orphan_since: float | None = time.monotonic()
        self._playback: RingPlayback | None = None
        self._results: dict[int, tuple | None] = {}
        self._done = threading.Event()
        self._threads: list[threading.Thread] = []
        self._intervals = np.zeros(TIMING_SAMPLES)
        self._interval_count = 0
        self._last_cycle = 0.0
        self.realtime: dict[str, str] = {}
        joints = config.joints
        self.limits = StopLimits(np.array([j.max_velocity_rad_s for j in joints]),
                                 np.array([j.max_acceleration_rad_s2 for j in joints]),
                                 np.array([j.max_jerk_rad_s3 for j in joints]))

    # ------------------------------------------------------------ life cycle
    def start(self) -> None:
        """Lock memory, set the scheduling, open the bus, then the socket."""
        self.realtime = self._go_realtime()
        # The cycle thread shares the interpreter with the bus reader threads: hand the
        # GIL over every 0.5 ms instead of 5 ms, so a due cycle waits less for it.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        folder = os.path.dirname(os.path.abspath(self.socket_path))
        os.makedirs(folder, mode=0o750, exist_ok=True)
        # One streamer per socket, so never two masters on one bus: the lock is taken
        # before the bus is opened and held until the process ends.
        fd = os.open(lock_path(self.socket_path), os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise CommandRefusedError(f"another servo streamer runs for {self.socket_path} "
                                      f"(it holds {lock_path(self.socket_path)})") from None
        self._lock_fd = fd
        if _answers(self.socket_path):
            raise CommandRefusedError(f"a servo streamer already answers on {self.socket_path}")
        capacity = max(256, int(self.settings.ring_seconds / self.config.period_s))
        self.block = shared.SharedBlock.create(block_path(self.socket_path), capacity)
        self.block.header[shared.H_STREAMER_PID] = os.getpid()
        backend = resolve("servo", self.settings.bus_backend)
        self.link = _publishing(backend)(self.config)
        self.link.after_cycle = self._after_cycle
        self.link.connect()
        self.block.header[shared.H_LINK_OPEN] = 1
        key = secrets.token_bytes(32)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(key_path(self.socket_path))
        fd = os.open(key_path(self.socket_path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as file:
            file.write(key)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.socket_path)
        old_umask = os.umask(0o177)
        try:
            self._listener = Listener(self.socket_path, family="AF_UNIX", authkey=key)
        finally:
            os.umask(old_umask)
        gc.collect()
        gc.freeze()  # what exists now is never scanned again
        self._spawn(self._accept, "streamer-accept")
        self.log.info("servo streamer up", url=self.config.url(), period_s=self.config.period_s,
                      capacity=capacity, **self.realtime)

    def serve(self) -> None:
        """Until :meth:`shutdown`: the orphan hold, and idle garbage collection."""
        last_collect = last_report = time.monotonic()
        reported = self._interval_count
        while not self._done.wait(0.2):
            now = time.monotonic()
            if now - last_report > TIMING_REPORT_S:  # off the hot path: the cycle's timing into the log
                reported = self._report_timing(reported)
                last_report = now
            with self._lock:
                orphaned = self._owner is None and self._orphan_since is not None
                if orphaned and now - self._orphan_since > self.settings.orphan_hold_s:
                    self._orphan_since = None  # once
                    self._hold_unowned()
            if self._playback is None and now - last_collect > 5.0:
                gc.collect(1)
                last_collect = now
            if self.exit_when_orphaned and orphaned and self._orphan_since is None:
                self.log.info("no owner came back; exiting")
                return

    def shutdown(self) -> None:
        self._done.set()

    def close(self) -> None:
        self._done.set()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
        if self.link is not None:
            with contextlib.suppress(DriverError):
                if self._playback is not None:
                    self._playback.decelerate()
                    self.link.wait_stream(2.0)
                self.link.close()
        for thread in self._threads:
            thread.join(timeout=2.0)
        for path in (self.socket_path, key_path(self.socket_path)):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
        if self.block is not None:
            self.block.header[shared.H_LINK_OPEN] = 0
            self.block.close(unlink=True)
            self.block = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # the lock goes with it; the file stays (unlinking it would race)
            self._lock_fd = None

    # ------------------------------------------------------------- realtime
    def _go_realtime(self) -> dict[str, str]:
        granted = {}
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if self.settings.lock_memory:
            mcl_current, mcl_future = 1, 2
            if libc.mlockall(mcl_current | mcl_future) == 0:
                granted["memory"] = "locked"
            else:
                granted["memory"] = f"not locked ({os.strerror(ctypes.get_errno())})"
        priority = self.settings.realtime_priority
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                granted["scheduling"] = f"SCHED_FIFO {priority}"
            except OSError as err:
                granted["scheduling"] = f"SCHED_OTHER (SCHED_FIFO refused: {err.strerror})"
        else:
            granted["scheduling"] = "SCHED_OTHER"
        return granted

    # ------------------------------------------------------------ the cycle
    def _after_cycle(self, link) -> None:
        """On the cycle thread, after every cycle: publish the feedback; no logging here."""
        now = time.monotonic()
        if self._last_cycle:
            self._intervals[self._interval_count % TIMING_SAMPLES] = now - self._last_cycle
            self._interval_count += 1
        self._last_cycle = now
        self._publish(link)

    def _publish(self, link) -> None:
        """The feedback into the shared block (the cycle thread, or a request that changed it)."""
        block = self.block
        playback = self._playback
        with link._lock, block.publishing():
            joints = block.joints
            joints[:, shared.J_POSITION] = link._position_counts
            joints[:, shared.J_POSITION] /= link._counts_per_rad
            joints[:, shared.J_VELOCITY] = link._velocity_counts
            joints[:, shared.J_VELOCITY] /= link._counts_per_rad
            joints[:, shared.J_SETPOINT] = link._setpoint_counts
            joints[:, shared.J_SETPOINT] /= link._counts_per_rad
            joints[:, shared.J_STATUSWORD] = link._statusword
            joints[:, shared.J_FAULT_CODE] = link._error_code
            joints[:, shared.J_BRAKE] = link._brake
            joints[:, shared.J_MODE] = link._mode_display
            for j in range(shared.JOINTS):
                joints[j, shared.J_CONNECTED] = link._connected[j] and link._feedback_seen[j]
            header = block.header
            header[shared.H_CYCLES] = link.cycles
            header[shared.H_OVERRUNS] = link.overruns
            if playback is not None:
                joints[:, shared.J_FOLLOWING_ERROR] = playback.max_following_error_rad
                self._finish_if_ended(playback)

    def _finish_if_ended(self, playback: RingPlayback) -> None:
        """Once the link's stream is no longer ``playback``: its result, and ``H_DONE_GEN``."""
        link = self.link
        with link._lock:
            if self._playback is not playback or link._source is playback:
                return
            self._playback = None
            failure = playback.failure or link.stream_error
            self._results[playback.gen] = encode_error(failure) if failure is not None else None
            header = self.block.header
            header[shared.H_RUNNING_GEN] = 0
            header[shared.H_STOPPING] = 0
            header[shared.H_DONE_GEN] = playback.gen
            gc.enable()

    # -------------------------------------------------------------- requests
    def _accept(self) -> None:
        while not self._done.is_set():
            try:
                connection = self._listener.accept()
            except (OSError, EOFError):
                if self._done.is_set():
                    return
                continue
            except Exception as err:  # a peer without the key (AuthenticationError) or garbage
                self.log.warning("refused a control connection", error=str(err))
                continue
            self._spawn(lambda c=connection: self._serve_connection(c), "streamer-connection")

    def _serve_connection(self, connection: Connection) -> None:
        owner: _Owner | None = None
        try:
            while not self._done.is_set():
                if not connection.poll(0.2):
                    continue
                request = connection.recv()
                if not (isinstance(request, tuple) and len(request) == 3 and isinstance(request[0], str)
                        and isinstance(request[1], tuple) and isinstance(request[2], dict)):
                    connection.send(("err", encode_error(CommandRefusedError("malformed request"))))
                    continue
                name, args, kwargs = request
                try:
                    if name == "attach":
                        owner = self._attach(*args, **kwargs)
                        result = self._describe()
                    elif owner is None or owner is not self._owner:
                        raise CommandRefusedError("attach first (or another owner has taken the streamer)")
                    else:
                        result = self._call(name, args, kwargs)
                    connection.send(("ok", result))
                except Exception as err:  # every failure goes back to the owner, as a driver error
                    connection.send(("err", encode_error(err)))
        except (EOFError, OSError):
            pass
        finally:
            with contextlib.suppress(OSError):
                connection.close()
            if owner is not None:
                self._detach(owner)

    def _attach(self, token: str, pid: int) -> _Owner:
        with self._lock:
            if self._owner is not None and self._owner.token != token:
                raise CommandRefusedError(f"the servo streamer is owned by pid {self._owner.pid}; "
                                          "one owner at a time")
            if self._owner is None:
                self._owner = _Owner(token, pid)
                self._orphan_since = None
                self.log.info("owner attached", pid=pid)
            self._owner.connections += 1
            return self._owner

    def _detach(self, owner: _Owner) -> None:
        with self._lock:
            owner.connections -= 1
            if owner is not self._owner or owner.connections > 0:
                return
            self._owner = None
            self._orphan_since = time.monotonic()
            playback = self._playback
        if playback is not None:
            playback.decelerate()  # nobody watches this motion any more: stop it, jerk-limited
        self.log.warning("owner gone; holding the arm", pid=owner.pid, stream="decelerating" if playback else "none")

    def _describe(self) -> dict:
        return {"block": block_path(self.socket_path), "pid": os.getpid(), "period_s": self.config.period_s,
                "url": self.config.url(), "realtime": self.realtime}

    def _call(self, name: str, args: tuple, kwargs: dict):
        link = self.link
        if name in LINK_METHODS:
            playback = self._playback
            try:
                return getattr(link, name)(*args, **kwargs)
            finally:
                if playback is not None:  # a quick stop or a disable ends the stream at once
                    self._finish_if_ended(playback)
                self._publish(link)  # the owner reads the state the command left, not the last cycle's
        if name == "start_stream":
            return self._start_stream(*args, **kwargs)
        if name == "stop_stream":
            playback = self._playback
            link.stop_stream()
            if playback is not None:
                self._finish_if_ended(playback)
            return None
        if name == "decelerate_stream":
            playback = self._playback
            if playback is not None:
                playback.decelerate()
            return playback is not None
        if name == "stream_result":
            (gen,) = args
            return self._results.pop(gen, None)
        if name == "timing":
            return self._timing(**kwargs)
        if name == "shutdown":
            self._done.set()
            return None
        raise CommandRefusedError(f"unknown streamer request {name!r}")

    def _start_stream(self, gen: int, following_error_max_rad=None) -> None:
        block = self.block
        if int(block.header[shared.H_WRITE_GEN]) != gen:
            raise CommandRefusedError(f"stream {gen} is not the one in the ring ({int(block.header[shared.H_WRITE_GEN])})")
        # Without a bound from the owner only the drives' own window (0x6065) applies.
        bound = np.full(shared.JOINTS, np.inf)
        if following_error_max_rad is not None:
            bound = np.asarray(following_error_max_rad, dtype=float).reshape(shared.JOINTS)
        playback = RingPlayback(self.link, block, gen, period_s=self.config.period_s,
                                following_error_max_rad=bound, limits=self.limits)
        with self._lock:
            if self._playback is not None:
                raise CommandRefusedError("a stream is already running")
            block.header[shared.H_READ_POS] = 0
            block.header[shared.H_STOPPING] = 0
            gc.disable()
            self._playback = playback
            try:
                self.link.start_stream(playback)
            except BaseException:
                self._playback = None
                gc.enable()
                raise
            block.header[shared.H_RUNNING_GEN] = gen

    def _report_timing(self, since: int) -> int:
        """Log the cycle intervals since sample ``since`` (a warning when one exceeded two periods)."""
        count = self._interval_count
        n = min(count - since, TIMING_SAMPLES)
        if n <= 0:
            return count
        indexes = np.arange(count - n, count) % TIMING_SAMPLES
        ms = self._intervals[indexes] * 1000.0
        fields = dict(cycles=int(n), p50_ms=round(float(np.median(ms)), 2),
                      p99_ms=round(float(np.percentile(ms, 99)), 2), max_ms=round(float(ms.max()), 2),
                      overruns=self.link.overruns)
        if ms.max() > 2000.0 * self.config.period_s:
            self.log.warning("servo cycle late", **fields)
        else:
            self.log.info("servo cycle timing", **fields)
        return count

    def _timing(self, reset: bool = False) -> dict:
        count = min(self._interval_count, TIMING_SAMPLES)
        intervals = self._intervals[:count].copy()
        if reset:
            self._interval_count = 0
            self._last_cycle = 0.0
        return {"intervals_s": intervals, "overruns": self.link.overruns, "cycles": self.link.cycles}

    def _hold_unowned(self) -> None:
        """No owner for ``orphan_hold_s``: disable the drives, the brakes hold."""
        try:
            self.link.disable(timeout_s=2.0)
            self.log.warning("no owner; drives disabled, brakes engaged", after_s=self.settings.orphan_hold_s)
        except DriverError as err:
            self.log.error("no owner; disabling the drives failed", error=str(err))

    def _spawn(self, target, name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]  # owners come and go for months
        thread.start()


def _publishing(backend: type) -> type:
    """``backend`` whose cycle ends by calling ``after_cycle(link)`` (the publication)."""

    class PublishingLink(backend):
        after_cycle = None

        def _cycle(self) -> None:
            super()._cycle()
            hook = self.after_cycle
            if hook is not None:
                hook(self)

    PublishingLink.__name__ = f"Publishing{backend.__name__}"
    return PublishingLink


def _answers(path: str) -> bool:
    """Whether something listens on the AF_UNIX socket ``path``."""
    if not os.path.exists(path):
        return False
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(0.5)
        probe.connect(path)
        return True
    except OSError:
        return False
    finally:
        probe.close()
