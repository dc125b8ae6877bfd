"""The one way to build the running cell: :func:`build_cell`.

The daemon (``cellctl daemon``), ``cellctl sim run`` and ``cellctl sim soak``
(which runs the daemon) build their :class:`~cellctl.cell.controller.CellController`
here, so the three can never wire the cell differently.

Which cell (:attr:`CellController.mode`):

* ``dry_run`` -- ``CellOptions(dry_run=True)``: no device at all;
* ``cell`` -- the configuration names the model camera and the hand pair,
  the servo link and the cycle are on: the whole cell with the pick cycle;
* ``devices`` -- otherwise: conveyor, I/O and (``servo=True``) the servo link,
  no cameras and no cycle.

>>> from cellctl.cell.build import CellOptions, build_cell
>>> cell = build_cell(None, CellOptions(dry_run=True))
>>> cell.mode, cell.devices, cell.ledger_path
('dry_run', None, None)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cellctl.cell.controller import CellController
from cellctl.cell.devices import build_devices
from cellctl.config.cell import CellConfig
from cellctl.errors import ConfigError


@dataclass(frozen=True)
class CellOptions:
    """How to run the cell (everything else comes from the cell configuration)."""

    #: No devices: the PackML machine, a joint table and an output table only.
    dry_run: bool = False
    #: Connect the servo link (off: conveyor and I/O only, never the pick cycle).
    servo: bool = True
    #: Run the pick cycle where the cell has the cameras (off: devices only, e.g. commissioning).
    cycle: bool = True
    #: The item ledger (SQLite); None runs without one (not allowed with the pick cycle).
    ledger_path: Path | None = None
    #: Device addresses that replace the file's (the JSON line of ``cellctl sim serve``).
    urls: dict[str, str] = field(default_factory=dict)
    #: A simulated plant's clock rate (``cellctl sim serve --speed K``); 1 on a real cell.
    plant_speed: float = 1.0
    #: Seed of the recognition's GA (reproducible runs).
    seed: int = 0
    #: Fraction of the arm's speed limits (default: the config's cycle.arm_speed_fraction).
    speed_fraction: float | None = None


def config_names_cameras(config: CellConfig | None) -> bool:
    """True when the configuration names the model camera and the hand pair."""
    if config is None:
        return False
    devices = getattr(config.cameras, "devices", None) or {}
    return all(name in devices for name in ("model", "left", "right"))


def build_cell(config: CellConfig | None, options: CellOptions) -> CellController:
    """The cell of ``config`` run as ``options`` say, built but not started (nothing connected)."""
    if options.dry_run:
        return CellController(config, None, cycle=False, ledger_path=options.ledger_path, seed=options.seed)
    if config is None:
        raise ConfigError("the cell needs --config FILE to drive devices (or --dry-run for none)")
    whole = options.cycle and options.servo and config_names_cameras(config)
    if whole and options.ledger_path is None:
        raise ConfigError("the pick cycle needs the item ledger: drop --no-ledger (or run with --no-servo)")
    devices = build_devices(config, options.urls, speed=options.plant_speed, cameras=whole, servo=options.servo)
    try:
        return CellController(config, devices, cycle=whole, ledger_path=options.ledger_path, seed=options.seed,
                              speed_fraction=options.speed_fraction)
    except BaseException:
        devices.close()
        raise


def describe(cell: CellController) -> dict[str, Any]:
    """What ``status`` says about the cell's make-up."""
    return {"dry_run": cell.mode == "dry_run", "cell_mode": cell.mode,
            "devices": list(cell.devices.names) if cell.devices is not None else []}
