"""The memory the servo streamer shares with its owner: a setpoint ring and a status block.

One file (``<socket>.shm``, mode 0600, created by the streamer) mapped by
both processes.  Everything is float64, so one numpy view covers it and
every integer below 2**53 is exact::

    header   HEADER_SLOTS values      (who writes each: see the names below)
    joints   7 × JOINT_FIELDS values  (the streamer: feedback of the last cycle)
    ring     capacity × 7 values      (the owner: setpoints, radians, S1..W2)

Ring (one producer, the owner; one consumer, the streamer's cycle)
    The owner numbers a stream ``write_gen`` and writes its samples in
    order, sample ``k`` (plant time ``k × period_s`` of the stream) into slot
    ``k % capacity``, then raises ``write_count`` to ``k + 1``; ``final`` = 1
    says the last sample is written.  The streamer publishes ``read_pos``
    (the sample index it is at); the owner never writes a slot the streamer
    may still read (``k < read_pos + capacity - 2``).  Samples are written
    before the count that makes them visible (x86-64 and arm64 keep the
    order of these plain stores within one writer for aligned 8-byte
    values; numpy's copy is the data, the count one store after it).

Status (the streamer)
    A sequence lock: ``seq`` is odd while the streamer writes; a reader
    copies the block and takes it when ``seq`` was even and unchanged.

>>> import tempfile, os
>>> path = os.path.join(tempfile.mkdtemp(), "s.shm")
>>> block = SharedBlock.create(path, capacity=16)
>>> block.begin(1)
>>> block.write_samples(1, 0, [[0.1] * 7, [0.2] * 7])
2
>>> int(block.header[H_WRITE_COUNT]), float(block.sample(1)[0])
(2, 0.2)
>>> block.free_slots()   # capacity − 2 − (written − read)
12
>>> reader = SharedBlock.attach(path)
>>> with block.publishing():
...     block.joints[:, J_POSITION] = 1.5
>>> float(reader.status_copy()[1][0, J_POSITION])
1.5
>>> reader.close(); block.close(unlink=True)
"""

from __future__ import annotations

import contextlib
import mmap
import os
import time

import numpy as np

MAGIC = 0x43454C4C53545231  # "CELLSTR1"
VERSION = 1
JOINTS = 7

# Header slots.  Written by the streamer:
H_MAGIC, H_VERSION, H_SEQ, H_CYCLES, H_OVERRUNS = 0, 1, 2, 3, 4
H_RUNNING_GEN = 5      # the stream the cycle plays now (0: none)
H_DONE_GEN = 6         # the last stream that ended (its result: the RPC "stream_result")
H_READ_POS = 7         # the sample index the stream is at
H_STREAMER_PID = 8
H_LINK_OPEN = 9
H_CAPACITY = 10
H_STOPPING = 11        # 1 while the stream brings the arm to a jerk-limited stop
H_MAX_INTERVAL_S = 12  # the longest real interval between two cycles since the last reset
# Written by the owner:
H_WRITE_GEN = 16
H_WRITE_COUNT = 17
H_FINAL = 18
HEADER_SLOTS = 24

# Per-joint fields (the streamer).
(J_POSITION, J_VELOCITY, J_SETPOINT, J_STATUSWORD, J_FAULT_CODE, J_BRAKE, J_CONNECTED, J_MODE,
 J_FOLLOWING_ERROR) = range(9)
JOINT_FIELDS = 12


class SharedBlock:
    """The mapped file; :meth:`create` (the streamer) or :meth:`attach` (the owner)."""

    def __init__(self, path: str, fd: int, size: int) -> None:
        self.path = path
        self._fd = fd
        self._map = mmap.mmap(fd, size)
        values = np.frombuffer(self._map, dtype=np.float64)
        self.header = values[:HEADER_SLOTS]
        joints_end = HEADER_SLOTS + JOINTS * JOINT_FIELDS
        self.joints = values[HEADER_SLOTS:joints_end].reshape(JOINTS, JOINT_FIELDS)
        self.capacity = int(self.header[H_CAPACITY]) or (len(values) - joints_end) // JOINTS
        self.ring = values[joints_end:joints_end + self.capacity * JOINTS].reshape(self.capacity, JOINTS)

    @staticmethod
    def size_for(capacity: int) -> int:
        return 8 * (HEADER_SLOTS + JOINTS * JOINT_FIELDS + capacity * JOINTS)

    @classmethod
    def create(cls, path: str, capacity: int) -> "SharedBlock":
        if capacity < 16:
            raise ValueError(f"ring capacity must be at least 16 samples, got {capacity}")
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        size = cls.size_for(capacity)
        os.ftruncate(fd, size)
        os.fchmod(fd, 0o600)
        block = cls(path, fd, size)
        block.header[H_CAPACITY] = capacity
        block.header[H_VERSION] = VERSION
        block.header[H_MAGIC] = MAGIC
        return block

    @classmethod
    def attach(cls, path: str) -> "SharedBlock":
        fd = os.open(path, os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            probe = np.frombuffer(mmap.mmap(fd, min(size, 8 * HEADER_SLOTS)), dtype=np.float64)
            if size < 8 * HEADER_SLOTS or probe[H_MAGIC] != MAGIC or probe[H_VERSION] != VERSION:
                raise ValueError(f"{path}: not a servo streamer block of version {VERSION}")
            if size != cls.size_for(int(probe[H_CAPACITY])):
                raise ValueError(f"{path}: size {size} does not match its ring capacity {int(probe[H_CAPACITY])}")
            del probe
            return cls(path, fd, size)
        except BaseException:
            os.close(fd)
            raise

    def close(self, *, unlink: bool = False) -> None:
        self.header = self.joints = self.ring = None  # the views must go before the map
        with contextlib.suppress(BufferError, ValueError):
            self._map.close()
        with contextlib.suppress(OSError):
            os.close(self._fd)
        if unlink:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    # ------------------------------------------------------------ the ring
    def begin(self, gen: int) -> None:
        """The owner: a new stream ``gen``, nothing written yet."""
        self.header[H_FINAL] = 0
        self.header[H_WRITE_COUNT] = 0
        self.header[H_WRITE_GEN] = gen

    def free_slots(self) -> int:
        written = int(self.header[H_WRITE_COUNT])
        read = int(self.header[H_READ_POS]) if self.header[H_RUNNING_GEN] == self.header[H_WRITE_GEN] else 0
        return self.capacity - 2 - (written - read)

    def write_samples(self, gen: int, start: int, samples) -> int:
        """The owner: samples ``start…`` of stream ``gen``; returns the new count."""
        samples = np.asarray(samples, dtype=np.float64).reshape(-1, JOINTS)
        for offset, sample in enumerate(samples):
            self.ring[(start + offset) % self.capacity] = sample
        count = start + len(samples)
        if self.header[H_WRITE_GEN] == gen:
            self.header[H_WRITE_COUNT] = count
        return count

    def sample(self, k: int) -> np.ndarray:
        return self.ring[k % self.capacity]

    # ------------------------------------------------------------ the status
    @contextlib.contextmanager
    def publishing(self):
        """The streamer: write the status inside this block (the sequence lock)."""
        self.header[H_SEQ] += 1
        try:
            yield
        finally:
            self.header[H_SEQ] += 1

    def status_copy(self, timeout_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """(header, joints) copies of one consistent publication."""
        deadline = time.monotonic() + timeout_s
        while True:
            before = self.header[H_SEQ]
            header, joints = self.header.copy(), self.joints.copy()
            if before == self.header[H_SEQ] and int(before) % 2 == 0:
                return header, joints
            if time.monotonic() > deadline:
                return header, joints  # a streamer that died mid-write: the last values, stale
            time.sleep(0)
