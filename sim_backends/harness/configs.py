"""The configuration copies a simulated run needs: the run's (empty belt, its seed and
folders, relaxed link timeouts) and the daemon's (every address from ``sim serve``)."""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path
from typing import Any

from cellctl.config.loader import load_yaml
from cellctl.errors import ConfigError

RELAXED_TIMEOUTS = {
    "io": {"timeout_s": 1.0, "watchdog_s": 3.0, "keepalive_period_s": 0.3},
    "conveyor": {"timeout_s": 1.5, "comm_timeout_s": 2.0},
    "servo": {"heartbeat_timeout_s": 2.0, "sdo_timeout_s": 1.0, "connect_timeout_s": 10.0,
              "following_error_window_rad": 0.2},
}


#: The spawned streamer's SCHED_FIFO priority: CPUSchedulingPriority of systemd/cellctl-streamer.service.
STREAMER_PRIORITY = 80


def streamer_socket(folder: Path) -> Path:
    """The servo streamer's socket for a run in ``folder``: under the system's temporary
    folder, since an AF_UNIX path has at most 107 bytes and run folders can be longer."""
    digest = hashlib.sha256(str(Path(folder).resolve()).encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"cellctl-streamer-{digest}" / "servo.sock"


def run_config(options: Any, folder: Path) -> Path:
    """A copy of the cell config for this run: no start-up items, the run's seed,
    illuminance and ledger/photo folders; relative paths made absolute.

    ``options``: a :class:`sim_backends.run.RunOptions` (``config``, ``seed``,
    ``speed``, ``lux``, ``relaxed_timeouts``, ``servo_streamer``).  With
    ``servo_streamer`` (the default) the cell drives the arm through the servo
    streamer process (``servo.backend: streamer``), which the cell's link
    starts on the simulated bus and ends at close (``streamer.spawn``)."""
    source = Path(options.config)
    data = load_yaml(source)
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level")
    base = source.resolve().parent
    sim = dict(data.get("sim") or {})
    sim["items"] = []
    sim["seed"] = options.seed
    sim["speed"] = options.speed
    if options.lux is not None:
        sim["lighting"] = {**(sim.get("lighting") or {}), "lux": float(options.lux)}
    data["sim"] = sim
    cameras = dict(data.get("cameras") or {})
    if "calibration" in cameras and not Path(cameras["calibration"]).is_absolute():
        cameras["calibration"] = str(base / cameras["calibration"])
    data["cameras"] = cameras
    if data.get("arm_file") and not Path(data["arm_file"]).is_absolute():
        data["arm_file"] = str(base / data["arm_file"])
    if options.relaxed_timeouts:
        # A shared 2-core CI machine stalls either process for tenths of a second:
        # the link timeouts of a real cell would abort the run for nothing.
        # The drives' window (0x6065) is widened too: the simulated drives share one
        # process and interpreter with the camera renderer of `sim serve`, so a
        # rendered frame can hold them up for tens of milliseconds, which a real
        # drive never is.
        for key, values in RELAXED_TIMEOUTS.items():
            data[key] = {**(data.get(key) or {}), **values}
    if getattr(options, "servo_streamer", True):
        servo = dict(data.get("servo") or {})
        servo["backend"] = "streamer"
        # SCHED_FIFO as systemd/cellctl-streamer.service grants it on the cell PC, where this
        # process may (root, or RLIMIT_RTPRIO); elsewhere the streamer stays SCHED_OTHER and says so.
        servo["streamer"] = {**(servo.get("streamer") or {}), "spawn": True,
                             "socket": str(streamer_socket(folder)),
                             "realtime_priority": STREAMER_PRIORITY}
        data["servo"] = servo
    # The simulated drives and plant stand for hardware: real-time threads where this process may.
    data["sim"] = {**(data.get("sim") or {}), "hardware_priority": STREAMER_PRIORITY}
    cycle = dict(data.get("cycle") or {})
    cycle["ledger"] = str(folder / "ledger.sqlite3")
    cycle["photo_dir"] = str(folder / "photos")
    data["cycle"] = cycle
    import yaml

    path = folder / "cell.run.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def own_cameras_file(config_path: Path, folder: Path, camera_error: str | int = "none") -> None:
    """A run config's cameras file copied into ``folder`` (``calibrate run`` installs into
    that copy, never into the file it came from) and its ``sim.camera_error`` (the simulated
    cameras' calibration error, :mod:`sim_backends.scene.camera_error`) set."""
    import shutil

    import yaml

    from sim_backends.scene.camera_error import error_seed

    data = load_yaml(config_path)
    cameras = dict(data.get("cameras") or {})
    if "calibration" in cameras:
        source = Path(cameras["calibration"])
        if not source.is_absolute():
            source = Path(config_path).resolve().parent / source
        copy = Path(folder) / "cameras.yaml"
        if source.resolve() != copy.resolve():
            shutil.copyfile(source, copy)
        cameras["calibration"] = str(copy)
        data["cameras"] = cameras
    if error_seed(camera_error) is not None:
        data["sim"] = {**(data.get("sim") or {}), "camera_error": camera_error}
    Path(config_path).write_text(yaml.safe_dump(data, sort_keys=False))


def daemon_config(run_config_path: Path, urls: dict[str, Any], folder: Path) -> Path:
    """A copy of a run config (:func:`run_config`) for ``cellctl daemon``: every
    device address taken from the ``urls`` of ``cellctl sim serve``, so the
    daemon, in its own process, reaches the simulated devices over the real
    protocols (Modbus TCP, SLCAN on a pty, the frame server over HTTP)."""
    import yaml

    data = load_yaml(run_config_path)
    data["conveyor"] = {**data.get("conveyor", {}), "url": urls["conveyor"]}
    data["io"] = {**data.get("io", {}), "url": urls["io"]}
    interface, _, channel = str(urls["servo"]).partition("://")
    data["servo"] = {**data.get("servo", {}), "interface": interface, "channel": channel}
    cameras = dict(data.get("cameras") or {})
    cameras["devices"] = {name: {**device, "source": urls["cameras"]} if device.get("backend") == "sim" else device
                          for name, device in (cameras.get("devices") or {}).items()}
    data["cameras"] = cameras
    path = folder / "cell.daemon.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def absolute_encoder_cell(folder: Path, config_dir: Path, *, jog_keepalive_timeout_s: float | None = None) -> Path:
    """``config_dir``/cell.sim.yaml with an arm file whose joints all have absolute
    encoders (homing is a short move, no switch search), written under ``folder``.

    ``jog_keepalive_timeout_s`` widens the jog deadman: a loaded 2-core machine can
    starve the CLI's 0.1 s keep-alives past the default 200 ms."""
    import yaml

    cell = yaml.safe_load((config_dir / "cell.sim.yaml").read_text())
    arm = yaml.safe_load((config_dir / cell["arm_file"]).read_text())
    for joint in arm["joints"]:
        joint.update(absolute_encoder=True, home_timeout_s=10.0)
    if jog_keepalive_timeout_s is not None:
        arm["jog"] = {**(arm.get("jog") or {}), "keepalive_timeout_s": jog_keepalive_timeout_s}
    arm_path = folder / "arm.absolute.yaml"
    arm_path.write_text(yaml.safe_dump(arm, sort_keys=False))
    cell["arm_file"] = str(arm_path)
    cell["cameras"]["calibration"] = str(config_dir / cell["cameras"]["calibration"])
    path = folder / "cell.absolute.yaml"
    path.write_text(yaml.safe_dump(cell, sort_keys=False))
    return path
