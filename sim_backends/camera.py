"""``SimCamera``: the registry's ``sim`` camera backend, a client of the frame server.

Loaded only by its registry string ``sim_backends.camera:SimCamera`` (production
code never imports it).  ``source`` is the frame server's URL as printed by
``cellctl sim serve`` (``http://127.0.0.1:PORT``).  Each request opens its own
loopback connection (HTTP/1.0), so a server that restarts on the same port is
simply reached again; the base class re-opens after NotConnectedError.

Errors: connection refused/reset → NotConnectedError; no reply within
``timeout_s`` → DriverTimeoutError; a reply that is not HTTP, a missing header,
a body that is not a PNG → ProtocolError; an HTTP error status →
DeviceFaultError carrying the server's message.
"""

from __future__ import annotations

import http.client
import json
import math
import socket
from urllib.parse import urlparse

import cv2
import numpy as np

from drivers.errors import DeviceFaultError, DriverError, DriverTimeoutError, NotConnectedError, ProtocolError
from cellctl.vision.io import MAX_IMAGE_PIXELS, announced_size, png_chunk_overrun
from drivers.camera import Camera, Frame, RawFrame


MAX_REPLY_BYTES = 64 << 20  # a stereo pair of 20 Mpx PNGs is far below this


class SimCamera(Camera):
    """One camera of the simulated cell, fetched from the frame server."""

    def __init__(self, name: str, source: str, **options) -> None:
        super().__init__(name, **options)
        url = urlparse(source)
        if url.scheme != "http" or not url.hostname or not url.port:
            raise ValueError(f"{name}: sim camera source must be http://HOST:PORT, got {source!r}")
        self.source = source
        self._host = url.hostname
        self._port = url.port
        self._exposure_s: float | None = None  # None: the server's nominal exposure

    # -- HTTP ------------------------------------------------------------------
    def _request(self, method: str, path: str, timeout_s: float, body: bytes | None = None) -> tuple[http.client.HTTPResponse, bytes]:
        conn = http.client.HTTPConnection(self._host, self._port, timeout=timeout_s)
        try:
            conn.request(method, path, body=body, headers={"Content-Type": "application/json"} if body else {})
            reply = conn.getresponse()
            # Bounded: a Content-Length of 10**12 made read() raise MemoryError, and a
            # reply without one is read until the server closes.
            if reply.length is not None and reply.length > MAX_REPLY_BYTES:
                raise ProtocolError(f"frame server {self.source} announces a {reply.length}-byte reply", device=self.name)
            data = reply.read(MAX_REPLY_BYTES + 1) if reply.length is None else reply.read()
            if len(data) > MAX_REPLY_BYTES:
                raise ProtocolError(f"frame server {self.source} sent more than {MAX_REPLY_BYTES} bytes", device=self.name)
        except (ConnectionRefusedError, ConnectionResetError, BrokenPipeError, http.client.RemoteDisconnected) as err:
            raise NotConnectedError(f"frame server {self.source} not reachable: {err}", device=self.name) from err
        except (socket.timeout, TimeoutError) as err:
            raise DriverTimeoutError(f"frame server {self.source} did not answer within {timeout_s:g} s", device=self.name) from err
        except http.client.HTTPException as err:
            raise ProtocolError(f"frame server {self.source} sent a reply that is not HTTP: {type(err).__name__}", device=self.name) from err
        except OSError as err:
            raise NotConnectedError(f"frame server {self.source}: {err}", device=self.name) from err
        finally:
            conn.close()
        if reply.status != 200:
            try:
                message = json.loads(data).get("error", "")
            except (ValueError, AttributeError):
                message = data[:80].decode("latin-1")
            raise DeviceFaultError(f"frame server answered {reply.status} for {path}: {message}", device=self.name)
        return reply, data

    def _decode(self, data: bytes, what: str) -> np.ndarray:
        size = announced_size(data)
        if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:  # OpenCV would allocate it first
            raise ProtocolError(f"{what}: the frame server's PNG announces {size[0]} x {size[1]} pixels", device=self.name)
        overrun = png_chunk_overrun(data)
        if overrun:  # OpenCV would allocate what the chunk announces
            raise ProtocolError(f"{what}: the frame server's PNG is damaged ({overrun})", device=self.name)
        try:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        except cv2.error as err:
            raise ProtocolError(f"{what}: the frame server's body is not a readable PNG image", device=self.name) from err
        if image is None:
            raise ProtocolError(f"{what}: the frame server's body is not a PNG image ({len(data)} bytes)", device=self.name)
        return image

    @staticmethod
    def _header_float(reply: http.client.HTTPResponse, key: str, device: str) -> float:
        value = reply.getheader(key)
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            number = math.nan
        if not math.isfinite(number):  # 'nan'/'inf' parse as floats but are no timestamp or sequence
            raise ProtocolError(f"frame server reply lacks a numeric {key} header (got {value!r})", device=device)
        return number

    # -- hooks -------------------------------------------------------------------
    def _open(self) -> None:
        _, data = self._request("GET", "/health", self.open_timeout_s)
        try:
            cameras = json.loads(data)["cameras"]
        except (ValueError, KeyError, TypeError) as err:
            raise ProtocolError(f"frame server /health reply is not the expected JSON: {data[:60]!r}", device=self.name) from err
        if not isinstance(cameras, list) or not all(isinstance(name, str) for name in cameras):
            raise ProtocolError(f"frame server /health: 'cameras' is not a list of names: {data[:60]!r}", device=self.name)
        if self.name not in cameras:
            raise DeviceFaultError(f"frame server {self.source} has no camera {self.name!r} (it has {', '.join(cameras)})", device=self.name)

    def _set_exposure(self, exposure_s: float) -> None:
        self._exposure_s = float(exposure_s)  # sent with every request from now on

    def _query(self) -> str:
        return "" if self._exposure_s is None else f"?exposure_s={self._exposure_s:.9g}"

    def _retrieve(self) -> RawFrame:
        reply, data = self._request("GET", f"/frame/{self.name}{self._query()}", self.timeout_s)
        image = self._decode(data, "frame")
        return RawFrame(
            image=image,
            timestamp_s=self._header_float(reply, "X-Timestamp-S", self.name),
            sequence=int(self._header_float(reply, "X-Sequence", self.name)),
            exposure_s=self._header_float(reply, "X-Exposure-S", self.name),
        )

    def _close(self) -> None:
        return None  # no connection is kept between requests

    # -- synchronized pair (used by StereoPair) ------------------------------
    def grab_synchronized_pair(self, other: "SimCamera", timeout_s: float) -> tuple[Frame, Frame]:
        """Both cameras rendered at ONE plant instant by one /pair request (equal timestamps)."""
        if (other._host, other._port) != (self._host, self._port):
            raise DriverError("a synchronized pair needs both cameras on the same frame server", device=self.name)
        with self._lock, other._lock:
            self._ensure_connected()
            other._ensure_connected()
            path = f"/pair?cameras={self.name},{other.name}"
            if self._exposure_s is not None or other._exposure_s is not None:
                path += "&exposure_s=" + ",".join(
                    "" if e is None else f"{e:.9g}" for e in (self._exposure_s, other._exposure_s)
                )
            reply, data = self._call(lambda: self._request("GET", path, timeout_s), timeout_s, "grab pair")
            raws = self._split_pair(reply, data, (self.name, other.name))
            return self._accept(raws[0]), other._accept(raws[1])

    def _split_pair(self, reply: http.client.HTTPResponse, data: bytes, names: tuple[str, str]) -> list[RawFrame]:
        parts_header = reply.getheader("X-Parts") or ""
        sequences_header = reply.getheader("X-Sequence") or ""
        try:
            parts = [(p.split(":")[0], int(p.split(":")[1])) for p in parts_header.split(",")]
            sequences = [int(s) for s in sequences_header.split(",")]
        except (IndexError, ValueError):
            raise ProtocolError(f"pair reply has malformed X-Parts/X-Sequence headers: {parts_header!r}", device=self.name) from None
        if [p[0] for p in parts] != list(names) or len(sequences) != 2 or sum(p[1] for p in parts) != len(data):
            raise ProtocolError(f"pair reply parts {parts_header!r} do not match the cameras or the body length", device=self.name)
        timestamp = self._header_float(reply, "X-Timestamp-S", self.name)
        try:
            exposures = [float(e) for e in (reply.getheader("X-Exposure-S") or "").split(",")]
        except ValueError:
            exposures = []
        if not all(math.isfinite(e) for e in exposures):
            exposures = []
        if len(exposures) != 2:
            raise ProtocolError(f"pair reply has a malformed X-Exposure-S header: {reply.getheader('X-Exposure-S')!r}", device=self.name)
        first = parts[0][1]
        chunks = (data[:first], data[first:])
        return [
            RawFrame(image=self._decode(chunk, f"pair part {name}"), timestamp_s=timestamp, sequence=seq, exposure_s=exposure)
            for chunk, name, seq, exposure in zip(chunks, names, sequences, exposures)
        ]
