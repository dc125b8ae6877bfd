"""The long-running cell controller service (``cellctl daemon``).

* :mod:`~cellctl.daemon.notify` — sd_notify and the heartbeat-gated watchdog.
* :mod:`~cellctl.daemon.protocol` — the request/response models of the API.
* :mod:`~cellctl.daemon.access` — Unix groups → permissions, peer credentials.
* :mod:`~cellctl.daemon.audit` — the fsync'd JSON-lines audit log.
* :mod:`~cellctl.daemon.controller` — the :class:`Controller` protocol the API
  drives, and its thin adapter onto the cell (:mod:`cellctl.cell`).
* :mod:`~cellctl.daemon.attention` — what ``status`` tells the operator to do.
* :mod:`~cellctl.daemon.server` — the Unix-socket control API.
* :mod:`~cellctl.daemon.client` — the client the operator commands use.
* :mod:`~cellctl.daemon.metrics` — the optional Prometheus endpoint.
* :mod:`~cellctl.daemon.service` — signals, lifecycle, the watchdog loop (the cell is built by
  :func:`cellctl.cell.build.build_cell`).
"""
