"""Reading images and pair lists for the vision commands, with one-line errors."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np

from cellctl.errors import InputError
from cellctl.filelimits import MAX_IMAGE_BYTES, MAX_PAIRS_BYTES, read_bounded

# OpenCV allocates what the header announces (up to 2**30 pixels, 3 GiB) before
# it finds the pixel data missing: a 600-byte JPEG announcing 15000 × 15000
# took 0.7 GB and 2 s (tests/fuzz/test_image_files.py).  The cell's cameras
# are below 20 Mpx; anything above this is refused before decoding.
MAX_IMAGE_PIXELS = 50_000_000
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def png_chunk_overrun(data: bytes) -> str | None:
    """The first PNG chunk whose length runs past the end of ``data``, or None.

    OpenCV 5.1 allocates what a chunk announces: a 393-byte PNG whose IEND
    said 1.3 GB took 1.3 GB and 0.8 s to refuse (tests/fuzz/test_image_files.py).

    >>> png_chunk_overrun(b"\\x89PNG\\r\\n\\x1a\\n" + bytes([0x4F, 0, 0, 0]) + b"IEND")
    'IEND announces 1325400064 bytes, 0 left'
    """
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    at = 8
    while at + 8 <= len(data):
        length, kind = struct.unpack(">I", data[at : at + 4])[0], data[at + 4 : at + 8]
        left = len(data) - at - 12
        if length > max(left, 0):
            name = kind.decode("ascii") if kind.isalpha() else kind.hex()  # chunk types are 4 letters
            return f"{name} announces {length} bytes, {max(left, 0)} left"
        if kind == b"IEND":
            return None
        at += 12 + length
    return None


def announced_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG IHDR or JPEG SOF header; None when not found.

    >>> import cv2, numpy as np
    >>> [announced_size(cv2.imencode(kind, np.zeros((5, 7, 3), np.uint8))[1].tobytes()) for kind in (".png", ".jpg")]
    [(7, 5), (7, 5)]
    >>> announced_size(b"not an image") is None
    True
    """
    data = bytes(data[:65536])  # the header is at the start; do not scan a whole file
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if data[:2] != b"\xff\xd8":
        return None
    at = 2
    while at + 9 <= len(data) and data[at] == 0xFF:
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
        elif marker in _JPEG_SOF:
            height, width = struct.unpack(">HH", data[at + 5 : at + 9])
            return width, height
        elif marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            at += 2
        else:
            at += 2 + struct.unpack(">H", data[at + 2 : at + 4])[0]
    return None


def read_image(path: str | Path, what: str = "image") -> np.ndarray:
    """An 8-bit BGR image (PNG/JPEG as OpenCV reads it); InputError names the file."""
    path = Path(path)
    data = np.frombuffer(read_bounded(path, MAX_IMAGE_BYTES, what=what), dtype=np.uint8)
    if data[:8].tobytes() != b"\x89PNG\r\n\x1a\n" and data[:3].tobytes() != b"\xff\xd8\xff":
        # Only PNG and JPEG reach OpenCV (the vision contract's formats).
        raise InputError(f"{what} {path}: not a readable image (PNG/JPEG expected)")
    size = announced_size(data)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"{what} {path}: header announces {size[0]} x {size[1]} pixels, "
                         f"more than the {MAX_IMAGE_PIXELS} this reads")
    overrun = png_chunk_overrun(data.tobytes())
    if overrun:
        raise InputError(f"{what} {path}: not a readable image (damaged PNG: {overrun})")
    try:
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    except cv2.error as err:  # OpenCV's assertion text stays in the chain, not in the message
        raise InputError(f"{what} {path}: not a readable image (damaged PNG/JPEG data)") from err
    if image is None:
        raise InputError(f"{what} {path}: not a readable image (PNG/JPEG expected)")
    return image


def read_pairs(path: str | Path) -> list[dict]:
    """Lines of a PAIRS.jsonl: ``{"id", "left", "right"}``; a bad line becomes
    ``{"id": ..., "error": ...}`` so that the batch goes on."""
    path = Path(path)
    try:
        text = read_bounded(path, MAX_PAIRS_BYTES, what="pairs file").decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"pairs file {path}: cannot read ({err})") from err
    pairs = []
    base = path.parent
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except json.JSONDecodeError as err:
            pairs.append({"id": f"line {number}", "error": f"{path}:{number}: not valid JSON ({err.msg})"})
            continue
        if not isinstance(entry, dict):
            pairs.append({"id": f"line {number}", "error": f"{path}:{number}: expected a JSON object"})
            continue
        pair_id = entry.get("id", f"line {number}")
        missing = [key for key in ("left", "right") if not isinstance(entry.get(key), str)]
        if missing:
            pairs.append({"id": pair_id, "error": f"{path}:{number}: missing or non-string key(s) {', '.join(missing)}"})
            continue
        pairs.append({"id": pair_id, "left": _resolve(entry["left"], base), "right": _resolve(entry["right"], base)})
    return pairs


def _resolve(name: str, base: Path) -> str:
    """A relative path as given (from the working directory) or, when only
    that exists, relative to the pairs file's folder."""
    path = Path(name)
    if path.is_absolute() or path.exists() or not (base / path).exists():
        return name
    return str(base / path)
