"""``backend: streamer``: the servo link as seen by the owner of a servo streamer process.

:class:`StreamerServoLink` has the interface of
:class:`~drivers.servo.link.ServoLink` (states, positions, enable, home,
quick stop, streams), but the bus is owned by the streamer process
(:mod:`drivers.servo.streamer.server`); this side never sends a frame.

Feedback (:meth:`states`, :meth:`positions_rad`, …) is read from the shared
block the streamer publishes after every cycle: no request per call.  A
streamer whose cycle count stops advancing for ``heartbeat_timeout_s`` reads
as every joint disconnected.

Streams run ahead of time.  :meth:`start_stream` calls the source here, in a
feeder thread, as ``source(k, k × period_s)`` for k = 0, 1, … and writes the
samples into the shared ring, keeping ``lookahead_s`` real seconds written
ahead of what the streamer plays (``interactive=True``: the short
``interactive_lookahead_s``, for jogging, so a released deadman reaches the
arm quickly).  The streamer plays them on its own clock; if this process
stalls longer than the look-ahead, or dies, the streamer brings the arm to a
jerk-limited stop by itself and the stream ends with
:class:`~drivers.servo.streamer.playback.StreamStarvedError`.  The following
error is checked by the streamer, against ``following_error_max_rad`` (given
at :meth:`start_stream`; at most the drive's window, 0x6065).
:meth:`decelerate_stream` is the controlled stop of a running stream.

Life cycle: the constructor opens nothing.  :meth:`connect` attaches to the
streamer at ``streamer.socket`` (starting it first when ``streamer.spawn``
and none answers); :meth:`close` detaches, and with ``streamer.spawn`` ends
the streamer (the one it started, or the one it took over from a killed
owner).  ``lookahead`` (class attribute) tells motion code that the source
is called ahead of the motion, not once per cycle.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import uuid
from multiprocessing.connection import Client
from typing import Iterable

import numpy as np

from drivers.errors import CommandRefusedError, DriverError, MotionAbortedError, NotConnectedError
from drivers.logs import get_logger
from drivers.servo import cia402
from drivers.servo.config import ServoConfig
from drivers.servo.link import JointState, _ScaledClock
from drivers.servo.streamer import shared
from drivers.servo.streamer.server import decode_error, key_path, lock_held

_FEED_BATCH = 16


class StreamerServoLink:
    """The owner's side of the servo streamer; see the module docstring."""

    lookahead = True

    def __init__(self, config: ServoConfig | None = None, *, clock=None) -> None:
        self.config = config or ServoConfig()
        self.settings = self.config.streamer
        self.clock = clock or _ScaledClock(self.config.clock_speed)
        self.joint_names = [joint.name for joint in self.config.joints]
        self.device = f"servo[streamer {self.settings.socket}]"
        self.log = get_logger(__name__, socket=self.settings.socket)
        self._counts_per_rad = np.array([joint.scale.counts_per_rad for joint in self.config.joints])
        self._token = uuid.uuid4().hex
        self._key: bytes | None = None
        self._local = threading.local()
        self._connections: list = []
        self._connections_lock = threading.Lock()
        self.block: shared.SharedBlock | None = None
        self._spawned: subprocess.Popen | None = None
        self._spawn_log = None
        self._gen = 0
        self._feeder: threading.Thread | None = None
        self._feeder_stop = threading.Event()
        self._stream_gen = 0
        self._feed_error: Exception | None = None
        self._stream_error: Exception | None = None
        self._last_cycles = -1.0
        self._cycles_seen_at = 0.0
        self.streamer_info: dict = {}

    # ------------------------------------------------------------- life cycle
    def connect(self, timeout_s: float | None = None) -> None:
        if self.block is not None:
            return
        deadline = time.monotonic() + (timeout_s or self.settings.attach_timeout_s)
        spawns = 0
        while True:
            try:
                with open(key_path(self.settings.socket), "rb") as file:
                    self._key = file.read()
                self._connection()  # attaches
                break
            except (OSError, EOFError, NotConnectedError) as err:
                # With spawn: start one when none runs.  A streamer that holds the lock but
                # does not answer is starting or ending: wait, and start one once it is gone.
                ours_running = self._spawned is not None and self._spawned.poll() is None
                if (self.settings.spawn and not ours_running and not lock_held(self.settings.socket)
                        and not self._answers()):
                    if spawns == 3:
                        raise NotConnectedError(f"the servo streamer exited before it answered, three times; see "
                                                f"{self._spawn_log_path()}", device=self.device) from err
                    self._close_spawn_log()
                    self._spawn()
                    spawns += 1
                elif time.monotonic() > deadline:
                    raise NotConnectedError(f"no servo streamer answers on {self.settings.socket}: {err}",
                                            device=self.device) from err
                time.sleep(0.05)
        self.block = shared.SharedBlock.attach(self.streamer_info["block"])
        self._gen = int(self.block.header[shared.H_WRITE_GEN])
        self.log.info("attached to the servo streamer", pid=self.streamer_info["pid"],
                      **self.streamer_info.get("realtime", {}))

    def close(self) -> None:
        self._stop_feeder()
        # With spawn the streamer lives as long as its owner: the one that started it,
        # or the one that took it over after that owner was killed.
        ended = False
        if self.settings.spawn and self.block is not None:
            try:
                self._call("shutdown")
                ended = True
            except DriverError:
                pass
        with self._connections_lock:
            for connection in self._connections:
                try:
                    connection.close()
                except OSError:
                    pass
            self._connections.clear()
        self._local = threading.local()
        if self.block is not None:
            self.block.close()
            self.block = None
        if self._spawned is not None:
            try:
                self._spawned.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self._spawned.kill()
                self._spawned.wait(timeout=5.0)
            self._spawned = None
        elif ended:  # a streamer another owner started: gone once its socket is
            deadline = time.monotonic() + 10.0
            while os.path.exists(self.settings.socket) and time.monotonic() < deadline:
                time.sleep(0.02)
        self._close_spawn_log()

    def _close_spawn_log(self) -> None:
        if self._spawn_log is not None:
            self._spawn_log.close()
            self._spawn_log = None

    def __enter__(self) -> "StreamerServoLink":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _answers(self) -> bool:
        from drivers.servo.streamer.server import _answers

        return _answers(self.settings.socket)

    def _spawn_log_path(self) -> str:
        return self.settings.socket + ".log"

    def _spawn(self) -> None:
        config = self.config.model_copy(update={"backend": self.settings.bus_backend,
                                               "clock_speed": float(getattr(self.clock, "speed", 1.0) or 1.0)})
        try:
            os.makedirs(os.path.dirname(os.path.abspath(self.settings.socket)), mode=0o700, exist_ok=True)
            self._spawn_log = open(self._spawn_log_path(), "ab")
            self._spawned = subprocess.Popen(
                [sys.executable, "-m", "drivers.servo.streamer", "--config-json", "-", "--exit-when-orphaned"],
                stdin=subprocess.PIPE, stdout=self._spawn_log, stderr=subprocess.STDOUT, start_new_session=True)
            self._spawned.stdin.write(config.model_dump_json().encode())
            self._spawned.stdin.close()
        except OSError as err:
            raise NotConnectedError(f"cannot start the servo streamer for {self.settings.socket}: {err}",
                                    device=self.device) from err

    # --------------------------------------------------------------- requests
    def _connection(self):
        connection = getattr(self._local, "connection", None)
        if connection is None:
            if self._key is None:
                raise NotConnectedError("not attached to the servo streamer", device=self.device)
            try:
                connection = Client(self.settings.socket, family="AF_UNIX", authkey=self._key)
            except (OSError, EOFError) as err:
                raise NotConnectedError(f"servo streamer at {self.settings.socket}: {err}", device=self.device) from err
            except Exception as err:  # AuthenticationError: a key that is not the streamer's
                raise NotConnectedError(f"servo streamer at {self.settings.socket} refused the key: {err}",
                                        device=self.device) from err
            # Every connection proves the owner's token first (the streamer counts them per owner).
            try:
                connection.send(("attach", (self._token, os.getpid()), {}))
                self.streamer_info = self._reply(connection, "attach")
            except BaseException:
                connection.close()
                raise
            self._local.connection = connection
            with self._connections_lock:
                self._connections.append(connection)
        return connection

    def _call(self, name: str, *args, **kwargs):
        connection = self._connection()
        try:
            connection.send((name, args, kwargs))
        except (OSError, EOFError) as err:
            self._local.connection = None
            raise NotConnectedError(f"servo streamer gone ({name}): {err}", device=self.device) from err
        return self._reply(connection, name)

    def _reply(self, connection, name: str):
        try:
            status, value = connection.recv()
        except (OSError, EOFError) as err:
            self._local.connection = None
            raise NotConnectedError(f"servo streamer gone ({name}): {err}", device=self.device) from err
        if status == "ok":
            return value
        raise decode_error(value)

    # ------------------------------------------------------------- feedback
    def _status(self) -> tuple[np.ndarray, np.ndarray]:
        if self.block is None:
            raise NotConnectedError("not attached to the servo streamer", device=self.device)
        return self.block.status_copy()

    def _alive(self, header: np.ndarray) -> bool:
        now = time.monotonic()
        cycles = header[shared.H_CYCLES]
        if cycles != self._last_cycles:
            self._last_cycles, self._cycles_seen_at = cycles, now
            return header[shared.H_LINK_OPEN] == 1
        return header[shared.H_LINK_OPEN] == 1 and now - self._cycles_seen_at < self.config.heartbeat_timeout_s

    def states(self) -> dict[str, JointState]:
        header, joints = self._status()
        alive = self._alive(header)
        states = {}
        for j, name in enumerate(self.joint_names):
            statusword = int(joints[j, shared.J_STATUSWORD])
            states[name] = JointState(
                name=name, node=self.config.joints[j].node, power_state=cia402.decode_state(statusword),
                fault_code=int(joints[j, shared.J_FAULT_CODE]), brake_engaged=bool(joints[j, shared.J_BRAKE]),
                homed=bool(statusword & cia402.STATUS_POSITION_VALID),
                sto_active=bool(statusword & cia402.STATUS_STO_ACTIVE),
                connected=alive and bool(joints[j, shared.J_CONNECTED]), mode=int(joints[j, shared.J_MODE]))
        return states

    def _field(self, field: int, *, require_connected: bool = True) -> np.ndarray:
        header, joints = self._status()
        if require_connected:
            if not self._alive(header):
                raise NotConnectedError("the servo streamer's cycle has stopped", device=self.device)
            lost = [self.joint_names[j] for j in range(len(self.joint_names)) if not joints[j, shared.J_CONNECTED]]
            if lost:
                raise NotConnectedError(f"no heartbeat/feedback from joint(s) {', '.join(lost)}", device=self.device)
        return joints[:, field].copy()

    def positions_rad(self) -> np.ndarray:
        return self._field(shared.J_POSITION)

    def velocities_rad_s(self) -> np.ndarray:
        return self._field(shared.J_VELOCITY)

    def setpoints_rad(self) -> np.ndarray:
        """The targets sent in the streamer's last cycle (rad)."""
        return self._field(shared.J_SETPOINT, require_connected=False)

    @property
    def cycles(self) -> int:
        return int(self._status()[0][shared.H_CYCLES])

    @property
    def overruns(self) -> int:
        return int(self._status()[0][shared.H_OVERRUNS])

    # ------------------------------------------------------ commands (RPC)
    def enable(self, joints: Iterable[str] | None = None, timeout_s: float = 2.0) -> None:
        self._call("enable", list(joints) if joints is not None else None, timeout_s=timeout_s)

    def disable(self, joints: Iterable[str] | None = None, timeout_s: float = 2.0) -> None:
        self._stop_feeder()
        self._call("disable", list(joints) if joints is not None else None, timeout_s=timeout_s)

    def fault_reset(self, joints: Iterable[str] | None = None, timeout_s: float = 1.0) -> None:
        self._call("fault_reset", list(joints) if joints is not None else None, timeout_s=timeout_s)

    def home(self, joint: str, **kwargs) -> None:
        self._call("home", joint, **kwargs)

    def read_object(self, joint: str, index: int, subindex: int = 0, timeout_s: float = 0.5) -> bytes:
        return self._call("read_object", joint, index, subindex, timeout_s=timeout_s)

    def request_quick_stop(self) -> None:
        """Never raises: a streamer that cannot be reached does not confirm
        (:meth:`unconfirmed_stops` names every joint), and the drives stop on
        the lost master heartbeat (0x1016) by themselves."""
        self._feeder_stop.set()
        try:
            self._call("request_quick_stop")
        except DriverError as err:
            self.log.error("quick stop request not delivered to the servo streamer", error=str(err))

    def unconfirmed_stops(self) -> list[str]:
        try:
            return self._call("unconfirmed_stops")
        except NotConnectedError:
            return list(self.joint_names)

    def stop_confirmed(self) -> bool:
        return not self.unconfirmed_stops()

    def quick_stop(self, timeout_s: float | None = None) -> None:
        self._feeder_stop.set()
        try:
            self._call("quick_stop", timeout_s)
        except NotConnectedError as err:
            from drivers.errors import StopNotConfirmedError

            raise StopNotConfirmedError(self.joint_names, timeout_s or self.config.quick_stop_confirm_s,
                                        device=self.device) from err

    def timing(self, reset: bool = False) -> dict:
        """The streamer's cycle intervals (real seconds) since the last reset."""
        return self._call("timing", reset=reset)

    # --------------------------------------------------------------- streams
    def start_stream(self, source, *, following_error_max_rad=None, interactive: bool = False) -> None:
        if not callable(source):
            raise TypeError("source must be callable as source(cycle_index, t_s)")
        if self.stream_running:
            raise CommandRefusedError("a stream is already running; stop_stream() first")
        block = self.block
        if block is None:
            raise NotConnectedError("not attached to the servo streamer", device=self.device)
        self._stop_feeder()
        # A stream of the previous owner (killed mid-motion) may still be braking: let it end.
        deadline = time.monotonic() + 3.0
        while block.header[shared.H_RUNNING_GEN] != 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        self._gen = max(self._gen, int(block.header[shared.H_WRITE_GEN])) + 1
        gen = self._gen
        speed = float(getattr(self.clock, "speed", 1.0) or 1.0)
        lookahead_s = self.settings.interactive_lookahead_s if interactive else self.settings.lookahead_s
        ahead = max(4, min(block.capacity - 4, int(lookahead_s * speed / self.config.period_s)))
        feed = _Feed(source, self.config.period_s, self.setpoints_rad())
        block.begin(gen)
        self._stream_error = None
        self._feed_error = None
        count = feed.fill(block, gen, 0, ahead)
        self._feeder_stop.clear()
        self._stream_gen = gen
        try:
            self._call("start_stream", gen, following_error_max_rad=None if following_error_max_rad is None
                       else [float(x) for x in np.broadcast_to(following_error_max_rad, (7,))])
        except BaseException:
            self._stream_gen = 0
            raise
        if not feed.done:
            self._feeder = threading.Thread(target=self._feed, args=(feed, gen, count, ahead),
                                            name="servo-streamer-feed", daemon=True)
            self._feeder.start()

    def _feed(self, feed: "_Feed", gen: int, count: int, ahead: int) -> None:
        block = self.block
        idle_s = max(self.config.min_real_period_s,
                     self.config.period_s / float(getattr(self.clock, "speed", 1.0) or 1.0))
        while not self._feeder_stop.is_set() and not feed.done:
            header = block.header
            if header[shared.H_DONE_GEN] >= gen:
                return  # the streamer ended it (a stop, a fault)
            played = int(header[shared.H_READ_POS]) if header[shared.H_RUNNING_GEN] == gen else 0
            room = min(played + ahead - count, block.free_slots())
            if room <= 0:
                self._feeder_stop.wait(idle_s)
                continue
            try:
                count = feed.fill(block, gen, count, min(room, _FEED_BATCH))
            except Exception as err:  # the source failed: end the stream under control
                self._feed_error = MotionAbortedError(f"stream source raised {err!r} at sample {count}")
                try:
                    self._call("decelerate_stream")
                except DriverError:
                    pass
                return

    def _stop_feeder(self) -> None:
        self._feeder_stop.set()
        feeder = self._feeder
        if feeder is not None and feeder is not threading.current_thread():
            feeder.join(timeout=2.0)
        self._feeder = None

    def stop_stream(self) -> None:
        """End the stream now; the streamer holds the last setpoint."""
        self._stop_feeder()
        if self._stream_gen:
            try:
                self._call("stop_stream")
            finally:
                self._collect(self._stream_gen)

    def decelerate_stream(self) -> None:
        """Stop the running stream under control (jerk-limited, from its current state)."""
        self._feeder_stop.set()
        if self._stream_gen:
            self._call("decelerate_stream")

    @property
    def stream_running(self) -> bool:
        gen = self._stream_gen
        if not gen or self.block is None:
            return False
        if self.block.header[shared.H_DONE_GEN] >= gen:
            self._collect(gen)
            return False
        return True

    def wait_stream(self, timeout_s: float) -> bool:
        """Wait until the stream ends; True if it ended, False on timeout."""
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        deadline = time.monotonic() + timeout_s
        while self.stream_running:
            if time.monotonic() > deadline:
                return False
            header = self.block.header
            if not self._alive(header):
                self._collect(self._stream_gen, NotConnectedError("the servo streamer's cycle stopped during the "
                                                                   "stream", device=self.device))
                return True
            time.sleep(0.002)
        return True

    def _collect(self, gen: int, error: Exception | None = None) -> None:
        """The ended stream's result into :attr:`stream_error` (once)."""
        if gen != self._stream_gen:
            return
        self._stream_gen = 0
        self._stop_feeder()
        if error is None:
            try:
                encoded = self._call("stream_result", gen)
            except DriverError as err:
                encoded, error = None, err
            if encoded is not None:
                error = decode_error(encoded)
        self._stream_error = self._feed_error or error

    @property
    def stream_error(self) -> Exception | None:
        """Why the last stream ended early (None: it ran to its end, or still runs)."""
        self.stream_running  # collects the result of a stream that has ended
        return self._stream_error


class _Feed:
    """Calls the source ahead of time and writes its samples (the stream contract of drivers.servo.cycle)."""

    def __init__(self, source, period_s: float, hold: np.ndarray) -> None:
        self.source = source
        self.period_s = period_s
        self.last = np.asarray(hold, dtype=float)
        self.done = False
        self.k = 0

    def fill(self, block: shared.SharedBlock, gen: int, count: int, n: int) -> int:
        samples = []
        for _ in range(n):
            try:
                value = self.source(self.k, self.k * self.period_s)
            except StopIteration:
                self.done = True
                break
            self.k += 1
            if value is not None:
                target = np.asarray(value, dtype=float).reshape(-1)
                if target.shape != (7,) or not np.all(np.isfinite(target)):
                    raise MotionAbortedError(f"stream setpoint must be 7 finite joint angles, got {value!r}")
                self.last = target
            samples.append(self.last)
        if samples:
            count = block.write_samples(gen, count, samples)
        if self.done:
            block.header[shared.H_FINAL] = 1
        return count
