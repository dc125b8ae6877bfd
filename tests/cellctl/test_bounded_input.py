"""Bounded input: every file the CLI reads has a size limit checked before it
is read.  The commands run as subprocesses under a 1.5 GiB address-space
limit, so a command that tried to read ``/dev/zero`` or a 2 GB file whole
would fail (MemoryError, a traceback) instead of being refused in one line."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CAMERAS = str(REPO / "config" / "cameras.yaml")
ADDRESS_SPACE = 3 * 2**29  # 1.5 GiB: the interpreter with OpenCV needs ~0.5


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def cellctl(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cellctl", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout_s, preexec_fn=_limited)


def _one_line_error(result: subprocess.CompletedProcess, *needles: str) -> str:
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def sparse_2g(tmp_path) -> Path:
    path = tmp_path / "huge.png"
    with open(path, "wb") as out:
        out.truncate(2 * 2**30)  # sparse: no disk used
    return path


def test_config_check_of_dev_zero_is_refused_in_bounded_memory():
    line = _one_line_error(cellctl("config", "check", "/dev/zero", timeout_s=60), "/dev/zero", "more than")
    assert "not a regular file" in line


def test_a_2_gb_config_is_refused_from_its_size(sparse_2g):
    _one_line_error(cellctl("config", "check", str(sparse_2g)), str(sparse_2g), "2147483648 bytes, more than")


def test_a_2_gb_image_is_refused_in_the_projects_words(sparse_2g, tmp_path):
    result = cellctl("model", "build", "--cameras", CAMERAS, "--background", str(sparse_2g),
                     "--image", str(sparse_2g), "--out", str(tmp_path / "m.npz"))
    line = _one_line_error(result, f"background photo {sparse_2g}", "more than the")
    assert "Assertion" not in line and "(-215" not in line


def test_an_image_that_is_not_png_or_jpeg_never_reaches_opencv(tmp_path):
    from cellctl.errors import InputError
    from cellctl.vision.io import read_image

    path = tmp_path / "zeros.png"
    path.write_bytes(bytes(4096))
    with pytest.raises(InputError, match=r"^left image .*zeros.png: not a readable image \(PNG/JPEG expected\)$"):
        read_image(path, "left image")


def test_a_pairs_file_from_a_device_and_a_model_that_unpacks_huge_are_refused(tmp_path):
    pairs = cellctl("recognize", "--cameras", CAMERAS, "--model", str(tmp_path / "absent.npz"),
                    "--pairs", "/dev/zero")
    # The model is checked first: its absence is named.
    _one_line_error(pairs, "absent.npz", "not found")
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("meta.npy", "w", force_zip64=True) as member:
            block = bytes(2**20)
            for _ in range(600):  # 600 MiB of zeros, ~0.6 MB packed
                member.write(block)
    assert bomb.stat().st_size < 2 * 2**20
    _one_line_error(cellctl("recognize", "--cameras", CAMERAS, "--model", str(bomb), "--pairs", "/dev/zero"),
                    f"photo model {bomb}: unpacks to", "more than the")

    from cellctl.errors import InputError
    from cellctl.vision.io import read_pairs

    with pytest.raises(InputError, match=r"pairs file /dev/zero: more than \d+ bytes \(not a regular file\)"):
        read_pairs("/dev/zero")


def test_a_fifo_config_with_no_writer_does_not_hang(tmp_path):
    fifo = tmp_path / "cell.yaml"
    os.mkfifo(fifo)
    _one_line_error(cellctl("config", "check", str(fifo), timeout_s=60), str(fifo))
