"""The calibration commands' input files and their output ``cameras.yaml``.

Every file is read through :mod:`cellctl.filelimits` (its size checked before
it is read), a malformed line names its line number, and OUT.yaml is written to a temporary file in the same folder
and renamed over the target only when it is complete and validates as a
``cameras.yaml`` — a failed command never leaves one behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from cellctl.config.cameras import CamerasConfig
from cellctl.errors import InputError
from cellctl.filelimits import MAX_CONFIG_BYTES, MAX_PAIRS_BYTES, read_bounded

MAX_PAIRS = 2000
_RIGID_TOL = 1e-4


@dataclass(frozen=True)
class PairEntry:
    label: str                       # "line N" of the pairs file
    left: Path
    right: Path
    T_base_flange: np.ndarray | None


def rigid_matrix(value, what: str) -> np.ndarray:
    """A 4×4 rigid transform from nested lists; InputError says what is wrong."""
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: not a 4x4 matrix of numbers") from err
    if T.shape != (4, 4):
        raise InputError(f"{what}: must be 4x4, got shape {list(T.shape)}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{what}: must hold finite numbers")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise InputError(f"{what}: last row must be [0, 0, 0, 1]")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=_RIGID_TOL) or np.linalg.det(R) < 0:
        raise InputError(f"{what}: rotation is not orthonormal")
    return T


def _resolve(name: str, base: Path) -> Path:
    """A relative image path is looked up next to the pairs file first, then from the working directory."""
    path = Path(name)
    if path.is_absolute() or not (base / path).exists():
        return path
    return base / path


def _json_lines(path: Path, what: str):
    """(label, where, object) for each non-empty line of a bounded JSONL file;
    InputError at the first line that is not a JSON object, or when none is."""
    try:
        text = read_bounded(path, MAX_PAIRS_BYTES, what=what).decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{what} {path}: not UTF-8 text ({err.reason})") from err
    count = 0
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{what} {path} line {number}"
        if count >= MAX_PAIRS:
            raise InputError(f"{where}: more than {MAX_PAIRS} lines")
        try:
            entry = json.loads(line)
        except (json.JSONDecodeError, RecursionError) as err:
            raise InputError(f"{where}: not valid JSON ({getattr(err, 'msg', type(err).__name__)})") from err
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected a JSON object")
        count += 1
        yield f"line {number}", where, entry
    if count == 0:
        raise InputError(f"{what} {path}: no lines in it")


def _image_paths(entry: dict, keys: tuple[str, ...], where: str, base: Path) -> list[Path]:
    missing = [key for key in keys if not isinstance(entry.get(key), str) or not entry[key]]
    if missing:
        raise InputError(f"{where}: missing or non-string key(s) {', '.join(missing)}")
    return [_resolve(entry[key], base) for key in keys]


def read_pairs(path: str | Path, *, with_flange: bool) -> list[PairEntry]:
    """The lines of PAIRS.jsonl: ``{"left", "right"}`` and, for hand–eye,
    ``"T_base_flange"``; the first malformed line is an InputError naming it."""
    path = Path(path)
    entries: list[PairEntry] = []
    for label, where, entry in _json_lines(path, "pairs file"):
        left, right = _image_paths(entry, ("left", "right"), where, path.parent)
        T = None
        if with_flange:
            if "T_base_flange" not in entry:
                raise InputError(f"{where}: missing key T_base_flange")
            T = rigid_matrix(entry["T_base_flange"], f"{where}: T_base_flange")
        entries.append(PairEntry(label, left, right, T))
    return entries


@dataclass(frozen=True)
class ImageEntry:
    label: str
    image: Path
    on_belt: bool


def read_model_images(path: str | Path) -> list[ImageEntry]:
    """The lines of IMAGES.jsonl for the model camera: ``{"image": path, "on_belt": bool}``
    (``on_belt`` optional, false: the board held anywhere in view)."""
    path = Path(path)
    entries: list[ImageEntry] = []
    for label, where, entry in _json_lines(path, "images file"):
        (image,) = _image_paths(entry, ("image",), where, path.parent)
        on_belt = entry.get("on_belt", False)
        if not isinstance(on_belt, bool):
            raise InputError(f"{where}: on_belt must be true or false")
        entries.append(ImageEntry(label, image, on_belt))
    return entries


def read_flange_to_hand(path: str | Path | None) -> np.ndarray:
    """The pose of Σ_H in the flange frame from a JSON file (one 4×4 matrix); identity when None."""
    if path is None:
        return np.eye(4)
    path = Path(path)
    data = read_bounded(path, MAX_CONFIG_BYTES, what="flange-to-hand file")
    try:
        value = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise InputError(f"flange-to-hand file {path}: not UTF-8 text ({err.reason})") from err
    except (json.JSONDecodeError, RecursionError) as err:
        raise InputError(f"flange-to-hand file {path}: not valid JSON ({getattr(err, 'msg', type(err).__name__)})") from err
    return rigid_matrix(value, f"flange-to-hand file {path}")


def write_cameras(path: str | Path, cams: CamerasConfig, header: str) -> None:
    """Write ``cams`` as a complete cameras.yaml, atomically (temporary file, then rename)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"--out {path}: folder {folder} does not exist")
    text = "".join(f"# {line}\n" for line in header.splitlines())
    text += yaml.safe_dump(cams.model_dump(), sort_keys=False, default_flow_style=None, width=200)
    CamerasConfig.model_validate(yaml.safe_load(text))  # what is written reads back as written
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise InputError(f"--out {path}: cannot write ({err.strerror or err})") from err
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; cameras.yaml is read by the daemon's user too
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(f"--out {path}: cannot write ({err.strerror or err})") from err
