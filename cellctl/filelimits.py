"""How much of a file cellctl reads: a size limit per kind of file, checked
before reading, and a bounded read for what has no size (a device, a pipe).

Every file the CLI or the daemon reads goes through :func:`read_bounded`
(or :func:`check_size` where a library reads the file itself), so that
``/dev/zero``, a FIFO or a 2 GB sparse file given as a configuration, image,
model or pairs file is refused with one line, in bounded memory and time.

=====================  ===========================  ==================================
kind                   limit                        why
=====================  ===========================  ==================================
configuration (YAML)   :data:`MAX_CONFIG_BYTES`     a cell file is a few kB
image (PNG/JPEG)       :data:`MAX_IMAGE_BYTES`      a 50 Mpx PNG (``MAX_IMAGE_PIXELS``)
photo model (.npz)     :data:`MAX_MODEL_BYTES`      a model is ~1 MB; unpacked
                       :data:`MAX_MODEL_UNPACKED_BYTES`
pairs file (JSONL)     :data:`MAX_PAIRS_BYTES`      100 000 pairs of long paths
=====================  ===========================  ==================================

>>> read_bounded("/dev/zero", 1000, what="config")
Traceback (most recent call last):
...
cellctl.errors.InputError: config /dev/zero: more than 1000 bytes (not a regular file); refused
"""

from __future__ import annotations

import fcntl
import os
import stat
from pathlib import Path

from cellctl.errors import CellError, InputError

MAX_CONFIG_BYTES = 1 * 2**20
MAX_IMAGE_BYTES = 256 * 2**20
MAX_MODEL_BYTES = 64 * 2**20
MAX_MODEL_UNPACKED_BYTES = 512 * 2**20
MAX_PAIRS_BYTES = 16 * 2**20
_CHUNK = 1 << 20


def _label(what: str, path: Path) -> str:
    return f"{what} {path}" if what else str(path)


def check_size(path: str | Path, limit: int, *, what: str = "", error: type[CellError] = InputError) -> int:
    """The size of regular file ``path``; ``error`` when it is over ``limit``,
    missing, or not a regular file."""
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError as err:
        raise error(f"{_label(what, path)}: file not found") from err
    except OSError as err:
        raise error(f"{_label(what, path)}: cannot read ({err.strerror or err})") from err
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{_label(what, path)}: not a regular file")
    if info.st_size > limit:
        raise error(f"{_label(what, path)}: {info.st_size} bytes, more than the {limit} this reads; refused")
    return info.st_size


def read_bounded(path: str | Path, limit: int, *, what: str = "", error: type[CellError] = InputError) -> bytes:
    """The bytes of ``path``, at most ``limit``: a regular file over it is
    refused from its size before a byte is read; a device or a pipe is read
    up to ``limit`` + 1 bytes and refused when there are more."""
    path = Path(path)
    label = _label(what, path)
    try:
        # O_NONBLOCK: opening a FIFO nobody writes to must not hang (cleared below).
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except FileNotFoundError as err:
        raise error(f"{label}: file not found") from err
    except OSError as err:
        raise error(f"{label}: cannot read ({err.strerror or err})") from err
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise error(f"{label}: cannot read (Is a directory)")
        regular = stat.S_ISREG(info.st_mode)
        if regular and info.st_size > limit:
            raise error(f"{label}: {info.st_size} bytes, more than the {limit} this reads; refused")
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        chunks, total = [], 0
        while total <= limit:
            chunk = os.read(fd, min(_CHUNK, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > limit:
            kind = "grew while read" if regular else "not a regular file"
            raise error(f"{label}: more than {limit} bytes ({kind}); refused")
        return b"".join(chunks)
    except OSError as err:
        raise error(f"{label}: cannot read ({err.strerror or err})") from err
    finally:
        os.close(fd)
