"""The world around the simulated cell, shared by ``cellctl sim run`` and ``cellctl sim soak``.

* :mod:`~sim_backends.harness.processes` -- ``cellctl sim serve`` and ``cellctl
  daemon`` in their own processes (:class:`SimProcess`, :class:`DaemonProcess`).
* :mod:`~sim_backends.harness.configs` -- the run's copy of the cell
  configuration and the daemon's (every address from ``sim serve``'s URLs).
* :mod:`~sim_backends.harness.feeder` -- items onto the belt one at a time,
  each slipping after its model photo (:class:`Feeder`).
* :mod:`~sim_backends.harness.report` -- the plant's ground truth for the
  report: where an item's model frame really is, which plant box a configured
  box is; the ledger read-only.
* :mod:`~sim_backends.harness.faults` -- the fault injector that fires a
  soak's plan (:class:`FaultInjector`).
* :mod:`~sim_backends.harness.operator` -- the operator who reads ``status``
  and acts (:class:`Operator`).

The soak's profiles, its seeded plan and its accounting stay in :mod:`sim_backends.soak`.
"""
