"""The running cell and its one owner.

* :mod:`~cellctl.cell.build` -- :func:`build_cell`, the one way to build the
  cell (the daemon, ``cellctl sim run`` and ``cellctl sim soak`` use it).
* :mod:`~cellctl.cell.controller` -- :class:`CellController`, which owns the
  ledger, the devices, the interlocks, the PackML machine with its
  acting-state actions, the pick cycle and manual motion.
* :mod:`~cellctl.cell.devices` -- :class:`CellDevices` and
  :func:`build_devices` through ``drivers.registry.resolve``.
* :mod:`~cellctl.cell.manual` -- manual motion (homing, jogging).
* :mod:`~cellctl.cell.settings` -- the one cycle configuration
  (``cellctl.config.cell.CycleConfig``) turned into the supervisor's
  ``CycleSettings``; box assignment.
* :mod:`~cellctl.cell.arm` -- :class:`MotionArm`, the cycle's ``Arm``.
"""
