"""``cellctl sim serve``: every simulated device of the cell in one process.

:func:`start_cell` builds the plant (clock, items, belt, pneumatics, arm) and
starts the services on 127.0.0.1:

=========  ====================================================  ==========================
service    started by                                            url
=========  ====================================================  ==========================
conveyor   ``sim_backends.modbus.start_conveyor_server``          ``tcp://127.0.0.1:PORT``
io         ``sim_backends.modbus.start_io_server``                ``tcp://127.0.0.1:PORT``
servo      ``sim_backends.canopen.start_servo_nodes``             ``slcan:///dev/pts/N``
cameras    :func:`sim_backends.camera_server.start_camera_server` ``http://127.0.0.1:PORT``
=========  ====================================================  ==========================

:func:`serve` prints ONE JSON line naming them (plus ``"pid"``, ``"speed"``,
``"faults_url"`` and ``"missing"`` — services whose module is not in the tree
yet), then runs until SIGTERM or SIGINT and closes everything (exit 0).

Faults: ``sim.faults`` of the config and ``--faults FILE`` are injected at
start-up; at run time POST ``{"kind": ..., "target": ..., "duration_s": ...}``
to ``<cameras>/faults`` (``DELETE <cameras>/faults?kind=K`` clears, ``GET``
lists) — the frame server's fault endpoint acts on the whole plant.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable

import numpy as np
import skimage  # noqa: F401  (the renderer's textures: a missing one fails here, naming the sim extra)

from cellctl.config.cameras import load_cameras
from cellctl.config.loader import load_yaml, model_from_data
from cellctl.errors import ConfigError
from cellctl.logs import get_logger
from drivers.camera.config import CamerasSection
from sim_backends.clock import SimClock
from sim_backends.config import FaultSpec, SimSection, load_faults
from sim_backends.plant import Plant
from sim_backends.realtime import prepare_process

log = get_logger("sim.serve")

# service name -> ("module:function", config section, "module:Model" that validates the section)
SERVICES: dict[str, tuple[str, str, str | None]] = {
    "conveyor": ("sim_backends.modbus:start_conveyor_server", "conveyor", "drivers.conveyor.config:ConveyorConfig"),
    "io": ("sim_backends.modbus:start_io_server", "io", "drivers.io.config:IOConfig"),
    "servo": ("sim_backends.canopen:start_servo_nodes", "servo", "drivers.servo.config:ServoConfig"),
}

# plant component name -> "module:Class" (added when the module exists)
COMPONENTS: dict[str, str] = {
    "items": "sim_backends.plant.items:Items",
    "belt": "sim_backends.plant.belt:Belt",
    "pneumatics": "sim_backends.plant.pneumatics:Pneumatics",
    "arm": "sim_backends.plant.arm:Arm",
}


def _exists(target: str) -> bool:
    """Whether the module of ``"module:attr"`` is in the tree and has ``attr``.

    Only absence is tolerated (a service still being written); a module that
    exists but fails to import raises, so real bugs are never hidden.
    """
    module_name, _, attr = target.partition(":")
    try:
        if importlib.util.find_spec(module_name) is None:
            return False
    except ModuleNotFoundError:
        return False
    return hasattr(importlib.import_module(module_name), attr)


def _load(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


class SimCell:
    """The running simulated cell: ``urls``, ``plant``, ``close()``."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.services: dict[str, Any] = {}
        self.missing: list[str] = []

    @property
    def urls(self) -> dict[str, str]:
        return {name: service.url for name, service in self.services.items()}

    def close(self) -> None:
        """Close the services in reverse start order, then stop the plant."""
        for name in reversed(list(self.services)):
            try:
                self.services[name].close()
            except Exception as err:  # keep closing the rest
                log.error("sim_service_close_failed", service=name, error=f"{type(err).__name__}: {err}")
        self.services.clear()
        self.plant.stop()

    def __enter__(self) -> "SimCell":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_cell_config(path: str | Path) -> dict[str, Any]:
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def _build_plant(sim: SimSection, speed: float, seed: int, servo_config: Any = None, arm_config: Any = None) -> Plant:
    plant = Plant(SimClock(speed=speed), hardware_priority=sim.hardware_priority)
    for name, target in COMPONENTS.items():
        if not _exists(target):
            continue  # TODO(lead): pneumatics is still being written
        cls = _load(target)
        if name == "arm":  # the joints (limits, speeds) of the servo section
            servo = servo_config if servo_config is not None and not isinstance(servo_config, dict) else None
            # and the cell's ArmConfig: its workspace is the safe volume the plant counts against.
            plant.add(name, cls(servo, initial_rad=np.radians(sim.arm_initial_deg), arm_config=arm_config))
        else:
            plant.add(name, cls())
    items = getattr(plant, "items", None)
    if sim.items:
        if items is None:
            raise ConfigError("sim.items: the plant has no items component (sim_backends/plant/items.py)")
        from sim_backends.scene import benchmark_items

        cloths = benchmark_items(seed=seed)
        for spec in sim.items:
            items.load(cloths[spec.cloth], x_mm=spec.x_mm, y_mm=spec.y_mm, theta_deg=spec.theta_deg, item_id=spec.id)
    return plant


def _arm_config(config: dict[str, Any], config_path: str | Path) -> Any:
    """The cell's ArmConfig from ``arm:`` or ``arm_file:`` (as ``CellConfig.arm_config()``)."""
    from cellctl.kinematics.config import ArmConfig, load_arm_config

    if config.get("arm") is not None and config.get("arm_file") is not None:
        raise ConfigError(f"{config_path}: give either arm or arm_file, not both")
    if config.get("arm") is not None:
        return model_from_data(config["arm"], ArmConfig, source=f"{config_path}: arm")
    if config.get("arm_file") is not None:
        path = Path(str(config["arm_file"]))
        return load_arm_config(path if path.is_absolute() else Path(config_path).resolve().parent / path)
    return ArmConfig()


def _section(config: dict[str, Any], key: str, model: str | None, source: str) -> Any:
    data = config.get(key) or {}
    if model is None or not _exists(model):
        return data
    return model_from_data(data, _load(model), source=f"{source}: {key}")


def _servo_section(config: dict[str, Any], source: str, arm_config: Any) -> Any:
    """The servo section with the joints' ranges and speeds of the cell's arm,
    exactly as the controller loads it (:mod:`cellctl.config.servo_joints`): the
    simulated drives enforce the same limits as the link that drives them."""
    from cellctl.config.servo_joints import check_servo_joints, servo_joints_from_arm

    servo = _section(config, "servo", SERVICES["servo"][2], source)
    if isinstance(servo, dict):  # the servo model is not in the tree
        return servo
    if (config.get("servo") or {}).get("joints") is None:
        return servo_joints_from_arm(servo, arm_config, source=f"{source}: servo")
    check_servo_joints(servo, arm_config, source=source, arm_source="the arm")
    return servo


def start_cell(
    config_path: str | Path,
    *,
    speed: float | None = None,
    faults: list[FaultSpec] | None = None,
    services: tuple[str, ...] = ("conveyor", "io", "servo", "cameras"),
) -> SimCell:
    """Start the plant and the ``services`` of the config at ``config_path``."""
    config = load_cell_config(config_path)
    source = str(config_path)
    sim = model_from_data(config.get("sim") or {}, SimSection, source=f"{source}: sim")
    cameras = model_from_data(config.get("cameras") or {}, CamerasSection, source=f"{source}: cameras")
    speed = sim.speed if speed is None else speed
    if not speed > 0:
        raise ConfigError(f"--speed must be positive, got {speed}")

    arm_config = _arm_config(config, config_path)
    servo_config = _servo_section(config, source, arm_config)
    plant = _build_plant(sim, speed, sim.seed, servo_config, arm_config)
    cell = SimCell(plant)
    try:
        for spec in [*sim.faults, *(faults or [])]:
            plant.faults.inject(spec.kind, duration_s=spec.duration_s, **spec.params())
        plant.start()
        for name in services:
            if name == "cameras":
                cell.services["cameras"] = _start_cameras(plant, cameras, sim, config_path)
                continue
            starter, key, model = SERVICES[name]
            if not _exists(starter):
                # TODO(lead): every starter exists once the modbus and canopen
                # engineers land theirs; until then the JSON line lists it as missing.
                cell.missing.append(name)
                continue
            try:
                section = servo_config if name == "servo" else _section(config, key, model, source)
                cell.services[name] = _load(starter)(plant, section)
            except ModuleNotFoundError as err:
                if not (err.name or "").startswith("sim_backends."):
                    raise
                # TODO(lead): a part of that service is not in the tree yet.
                log.warning("sim_service_incomplete", service=name, missing_module=err.name)
                cell.missing.append(name)
    except BaseException:
        cell.close()
        raise
    log.info("sim_cell_started", urls=cell.urls, missing=cell.missing, speed=speed)
    return cell


def _start_cameras(plant: Plant, cameras: CamerasSection, sim: SimSection, config_path: str | Path):
    from sim_backends.camera_server import CellGeometry, start_camera_server, true_cameras

    calibration = true_cameras(sim, load_cameras(cameras.calibration_path(config_path)), config_path)
    geometry = CellGeometry(lux=sim.lighting.lux, light_source=sim.lighting.source, exposure_s=sim.camera_server.exposure_s)
    return start_camera_server(
        plant,
        calibration,
        T_flange_hand=np.asarray(cameras.T_flange_hand, dtype=float),
        geometry=geometry,
        port=sim.camera_server.port,
        seed=sim.seed,
    )


def serve(
    config_path: str | Path,
    *,
    speed: float | None = None,
    faults_path: str | Path | None = None,
    announce: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run the simulated cell until SIGTERM/SIGINT (or ``stop`` is set); returns 0."""
    faults = load_faults(faults_path) if faults_path is not None else []
    stop = stop or threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGTERM, signal.SIGINT):
            previous[signum] = signal.signal(signum, lambda *_: stop.set())
    try:
        with start_cell(config_path, speed=speed, faults=faults) as cell:
            prepare_process(cell.plant.hardware_priority)
            line = {
                **cell.urls,
                "faults_url": cell.urls["cameras"] + "/faults" if "cameras" in cell.urls else None,
                "speed": cell.plant.clock.speed,
                "pid": os.getpid(),
                "missing": cell.missing,
            }
            (announce or _print_line)(json.dumps(line, separators=(",", ":")))
            while not stop.wait(0.2):
                pass
            log.info("sim_cell_stopping")
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0


def _print_line(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()
