"""Optional Prometheus endpoint on localhost (``--metrics-port``).

Only 127.0.0.1 is bound and only ``GET /metrics`` is served (Prometheus text
format); every other path is 404 and every other method 405, so the endpoint
answers nothing but the scrape.  The listen backlog is :data:`LISTEN_BACKLOG`.
Any local user can still reach 127.0.0.1: docs/install.md, "Metrics", shows
how to restrict the port to the scraper's uid (an nftables ``meta skuid``
rule) or to put it behind a reverse proxy with authentication.
``prometheus_client`` is the ``metrics`` extra; without it the daemon says so.
"""

from __future__ import annotations

import http.server
import socket
import socketserver
import threading
from typing import Any

from cellctl.errors import ConfigError

LISTEN_BACKLOG = 128
MAX_SCRAPES = 8
LOCAL_ADDRESSES = ("127.0.0.1", "::1")


class Metrics:
    """Gauges and histograms of the cell, in their own registry."""

    def __init__(self) -> None:
        try:
            import prometheus_client as prom
        except ModuleNotFoundError as err:
            raise ConfigError("--metrics-port needs prometheus-client: pip install 'cellctl[metrics]'") from err
        self._prom = prom
        self.registry = prom.CollectorRegistry()
        r = self.registry
        self.state = prom.Gauge("cellctl_packml_state", "PackML StateCurrent (ISA-TR88 PackTag number)", registry=r)
        self.unit_mode = prom.Gauge("cellctl_packml_unit_mode", "PackML UnitModeCurrent", registry=r)
        self.transitions = prom.Counter("cellctl_packml_transitions", "PackML state transitions", registry=r)
        self.cycle_time = prom.Histogram("cellctl_cycle_seconds", "Pick-and-place cycle time", registry=r,
                                         buckets=(2, 4, 6, 8, 10, 15, 20, 30, 60))
        self.recognition_time = prom.Histogram("cellctl_recognition_seconds", "Recognition (GA) time",
                                               registry=r, buckets=(0.05, 0.1, 0.2, 0.5, 1, 2, 5))
        self.recognition_fitness = prom.Histogram("cellctl_recognition_fitness", "Best GA fitness",
                                                  registry=r, buckets=(0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000))
        self.items = prom.Counter("cellctl_items", "Items finished by the cycle, by final state", ["state"],
                                  registry=r)
        self.driver_errors = prom.Counter("cellctl_driver_errors", "Driver errors by kind and device",
                                          ["kind", "device"], registry=r)
        self.requests = prom.Counter("cellctl_api_requests", "Control API requests by command and outcome",
                                     ["cmd", "outcome"], registry=r)
        self._server: Any = None
        self._thread: Any = None

    def on_transition(self, transition: Any) -> None:
        self.state.set(int(transition.to_state))
        self.unit_mode.set(int(transition.mode))
        self.transitions.inc()

    def on_cycle_event(self, kind: str, event: dict[str, Any]) -> None:
        """Observer of :class:`cellctl.cell.controller.CellController` (``observers``)."""
        if kind == "item":
            self.cycle_time.observe(event["seconds"])
            self.items.labels(state=event["state"]).inc()
        elif kind == "recognition":
            self.recognition_time.observe(event["seconds"])
            self.recognition_fitness.observe(event["fitness"])
        elif kind == "error":
            self.driver_error(event["error"])

    def request(self, cmd: str, outcome: str) -> None:
        self.requests.labels(cmd=cmd, outcome=outcome).inc()

    def driver_error(self, err: Exception) -> None:
        self.driver_errors.labels(kind=type(err).__name__, device=getattr(err, "device", None) or "?").inc()

    def serve(self, port: int, addr: str = "127.0.0.1") -> int:
        """Start the HTTP endpoint; returns the bound port (0 picks a free one)."""
        if addr not in LOCAL_ADDRESSES:
            raise ConfigError(f"metrics endpoint: {addr} is not a loopback address (127.0.0.1 or ::1)")
        try:
            self._server = _MetricsServer((addr, port), self)
        except OSError as err:
            raise ConfigError(f"--metrics-port {port}: cannot listen on {addr}: {err.strerror}") from err
        self._thread = threading.Thread(target=self._server.serve_forever, name="cellctl-metrics", daemon=True)
        self._thread.start()
        return self._server.server_port

    def text(self) -> str:
        return self._prom.generate_latest(self.registry).decode()

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._thread.join(timeout=5)
            self._server = None


class _Handler(http.server.BaseHTTPRequestHandler):
    """``GET /metrics`` (query string ignored, as Prometheus may send one); nothing else."""

    server: "_MetricsServer"
    timeout = 5.0  # a client that connects and sends nothing frees its thread

    def do_GET(self) -> None:  # noqa: N802  (http.server's name)
        if self.path.split("?", 1)[0] != "/metrics":
            self._plain(404, b"not found: only /metrics is served\n")
            return
        body = self.server.metrics.text().encode()
        self.send_response(200)
        self.send_header("Content-Type", self.server.metrics._prom.CONTENT_TYPE_LATEST)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def do_HEAD(self) -> None:  # noqa: N802
        self._plain(405, b"")

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_HEAD  # noqa: N815

    def _plain(self, code: int, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        if code == 405:
            self.send_header("Allow", "GET")
        self.end_headers()
        if body and self.command != "HEAD":
            self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
        pass  # scrapes are not worth a journal line each


class _MetricsServer(socketserver.ThreadingMixIn, http.server.HTTPServer):
    """At most :data:`MAX_SCRAPES` requests at once (a connection beyond is closed)."""

    daemon_threads = True
    request_queue_size = LISTEN_BACKLOG

    def __init__(self, address: tuple[str, int], metrics: Metrics) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.metrics = metrics
        self._slots = threading.BoundedSemaphore(MAX_SCRAPES)
        super().__init__(address, _Handler)

    def server_bind(self) -> None:
        # HTTPServer.server_bind would look the loopback name up (getfqdn): not needed.
        socketserver.TCPServer.server_bind(self)
        self.server_name, self.server_port = "localhost", self.server_address[1]

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self._slots.acquire(blocking=False):
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()
