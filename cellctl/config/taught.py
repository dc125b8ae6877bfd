"""Taught postures: the site file beside the cell configuration.

``cellctl teach NAME`` stores the arm's current posture under NAME (``home``,
``observation``, …) in ``site.yaml`` in the cell file's folder
(:func:`site_path`); the daemon reads it at start-up and homing drives to the
``home`` posture when there is one.  One posture is its joint angles in
degrees, every joint of the arm, each inside the joint's limits
(:class:`~cellctl.kinematics.config.ArmConfig`)::

    # written by cellctl teach; one entry per posture
    postures:
      home:
        joints_deg: {S1: 160.0, S2: 30.0, S3: 0.0, E1: 70.0, E2: 0.0, W1: 60.0, W2: 0.0}
        taught_at: '2026-12-16T15:20:00Z'

The file is written atomically (a temporary file in the same folder,
``fsync``, ``os.replace``): a power cut leaves the old file or the new one,
never half of one.  A posture that names an unknown joint, lacks one, or lies
outside a limit is a :class:`~cellctl.errors.ConfigError` naming it.

>>> from cellctl.kinematics.config import ArmConfig
>>> arm = ArmConfig()
>>> check_posture("home", dict.fromkeys(arm.joint_names, 0.0) | {"W1": 170.0}, arm)
Traceback (most recent call last):
...
cellctl.errors.ConfigError: posture 'home': W1 = 170.00 deg is outside its limits [-165, 165] deg
"""

from __future__ import annotations

import datetime as dt
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from cellctl.config.loader import model_from_data
from cellctl.errors import ConfigError
from cellctl.filelimits import MAX_CONFIG_BYTES, read_bounded

SITE_FILE = "site.yaml"
# Posture names: short identifiers (the control API's NAME_PATTERN).
POSTURE_PATTERN = r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$"
HOME = "home"


class TaughtPosture(BaseModel):
    model_config = ConfigDict(extra="forbid")

    joints_deg: dict[str, float]
    taught_at: str = ""


class SiteFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    postures: dict[str, TaughtPosture] = Field(default_factory=dict)


def site_path(config: Any) -> Path:
    """The site file of a :class:`~cellctl.config.cell.CellConfig`: ``site.yaml`` beside the cell file."""
    return Path(config.base_dir) / SITE_FILE


def check_posture(name: str, joints_deg: dict[str, float], arm: Any) -> None:
    """ConfigError unless ``joints_deg`` gives every joint of ``arm`` once, finite, inside its limits."""
    import re

    if not re.fullmatch(POSTURE_PATTERN, name):
        raise ConfigError(f"posture name {name!r} is not a name (letters, digits, _ . -, at most 64)")
    unknown = sorted(set(joints_deg) - set(arm.joint_names))
    if unknown:
        raise ConfigError(f"posture {name!r}: unknown joint {unknown[0]!r}; joints are {', '.join(arm.joint_names)}")
    missing = [j for j in arm.joint_names if j not in joints_deg]
    if missing:
        raise ConfigError(f"posture {name!r}: no angle for {', '.join(missing)}")
    for i, joint in enumerate(arm.joint_names):
        value = float(joints_deg[joint])
        low, high = math.degrees(arm.lower_rad[i]), math.degrees(arm.upper_rad[i])
        if not math.isfinite(value) or not low <= value <= high:
            raise ConfigError(f"posture {name!r}: {joint} = {value:.2f} deg is outside its limits "
                              f"[{low:.0f}, {high:.0f}] deg")


def load_postures(path: str | Path, arm: Any) -> dict[str, TaughtPosture]:
    """The taught postures of ``path`` (none when the file does not exist), each checked."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(read_bounded(path, MAX_CONFIG_BYTES, error=ConfigError)) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {str(err).splitlines()[0]}") from err
    site = model_from_data(data, SiteFile, source=str(path))
    for name, posture in site.postures.items():
        try:
            check_posture(name, posture.joints_deg, arm)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from err
    return dict(site.postures)


def posture_rad(postures: dict[str, TaughtPosture], name: str, arm: Any) -> np.ndarray | None:
    """Posture ``name`` as joint angles in radians in the arm's joint order, or None if not taught."""
    posture = postures.get(name)
    if posture is None:
        return None
    return np.radians([posture.joints_deg[j] for j in arm.joint_names])


def teach(path: str | Path, name: str, joints_deg: dict[str, float], arm: Any) -> tuple[TaughtPosture | None,
                                                                                        TaughtPosture]:
    """Store ``joints_deg`` as posture ``name`` in ``path`` (atomically); returns (old, new)."""
    path = Path(path)
    values = {j: round(float(joints_deg[j]), 4) for j in arm.joint_names if j in joints_deg}
    check_posture(name, values | {j: v for j, v in joints_deg.items() if j not in values}, arm)
    postures = load_postures(path, arm)
    old = postures.get(name)
    new = TaughtPosture(joints_deg=values, taught_at=dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))
    postures[name] = new
    text = ("# Taught postures (cellctl teach NAME); written by the cellctl daemon.\n"
            + yaml.safe_dump({"postures": {k: v.model_dump() for k, v in sorted(postures.items())}},
                             sort_keys=False, default_flow_style=None))
    write_atomically(path, text)
    return old, new


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in its folder, fsync'd, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:  # the rename itself survives a power cut once the folder is synced
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
