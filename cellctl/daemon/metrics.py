"""Optional Prometheus endpoint on localhost (``--metrics-port``).

Only 127.0.0.1 is bound: the unit allows AF_INET for this endpoint only, and
a scraper on another host goes through a reverse proxy or node exporter.
``prometheus_client`` is the ``metrics`` extra; without it the daemon says so.
"""

from __future__ import annotations

from typing import Any

from cellctl.errors import ConfigError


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
        try:
            self._server, self._thread = self._prom.start_http_server(port, addr=addr, registry=self.registry)
        except OSError as err:
            raise ConfigError(f"--metrics-port {port}: cannot listen on {addr}: {err.strerror}") from err
        return self._server.server_port

    def text(self) -> str:
        return self._prom.generate_latest(self.registry).decode()

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._thread.join(timeout=5)
            self._server = None
