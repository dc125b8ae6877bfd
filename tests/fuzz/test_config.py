"""Configuration files from a careless editor or a damaged disk.

Parsers: ``cellctl.config.loader.load_yaml`` / ``load_model`` (any YAML),
``cellctl.config.cameras.load_cameras`` (cameras.yaml of the vision
contract) and ``cellctl.config.cell.load_cell_config`` (the cell file and
the files it names).  Inputs: random bytes and text, random YAML documents,
the committed files with textual mutations (cut, insert, overwrite, swap
lines) and with one value replaced by a random one.  The only allowed error
is :class:`~cellctl.errors.ConfigError` with a one-line message that names
the file; the committed files still load (round trip).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from cellctl.config.cameras import CamerasConfig, load_cameras
from cellctl.config.cell import load_cell_config
from cellctl.config.loader import load_model, load_yaml
from cellctl.errors import ConfigError
from tests.conftest import REPO
from tests.fuzz.budget import fuzz_settings

CONFIG = REPO / "config"
CAMERAS_TEXT = (CONFIG / "cameras.yaml").read_text()
CELL_TEXT = (CONFIG / "cell.sim.yaml").read_text()

scalars = (st.none() | st.booleans() | st.integers(-(2**70), 2**70)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                      | st.dictionaries(st.text(max_size=10), inner, max_size=5), max_leaves=20)
yaml_noise = st.text(alphabet="[]{}:,-?&*!|>'\"#%@`\n\t 0123456789.eE+_abcxyzTtNn~\\", max_size=120)


@st.composite
def text_mutations(draw, text: str) -> str:
    """The text after 1-4 edits: cut a range, insert noise, overwrite, swap or repeat lines."""
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["cut", "insert", "overwrite", "swap", "repeat", "truncate"]))
        at = draw(st.integers(0, len(text)))
        if kind == "cut":
            text = text[:at] + text[at + draw(st.integers(1, 40)):]
        elif kind == "insert":
            text = text[:at] + draw(yaml_noise) + text[at:]
        elif kind == "overwrite":
            noise = draw(yaml_noise)
            text = text[:at] + noise + text[at + len(noise):]
        elif kind == "truncate":
            text = text[:at]
        else:
            lines = text.split("\n")
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            if kind == "swap":
                lines[i], lines[j] = lines[j], lines[i]
            else:
                lines.insert(i, lines[j])
            text = "\n".join(lines)
    return text


def _paths(data, prefix=()):
    if isinstance(data, dict):
        for key, value in data.items():
            yield prefix + (key,)
            yield from _paths(value, prefix + (key,))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            yield prefix + (index,)
            yield from _paths(value, prefix + (index,))


@st.composite
def value_mutations(draw, text: str) -> str:
    """The document with one value replaced by a random one (or one key deleted/renamed)."""
    data = yaml.safe_load(text)
    path = draw(st.sampled_from(sorted(_paths(data), key=repr)))
    holder = data
    for part in path[:-1]:
        holder = holder[part]
    kind = draw(st.sampled_from(["replace", "delete", "rename"]))
    if kind == "replace" or isinstance(holder, list):
        holder[path[-1]] = draw(values)
    elif kind == "delete":
        del holder[path[-1]]
    else:
        holder[draw(st.text(min_size=1, max_size=10))] = holder.pop(path[-1])
    return yaml.safe_dump(data, allow_unicode=True)


def _check_one_line(err: ConfigError, path: Path) -> None:
    message = str(err)
    assert "\n" not in message and message.startswith(str(path)), message


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    for name in ("arm.yaml", "cameras.yaml"):
        shutil.copy(CONFIG / name, tmp_path / name)
    return tmp_path


def test_the_committed_files_load(workdir):
    cameras = load_cameras(CONFIG / "cameras.yaml")
    assert cameras == CamerasConfig.model_validate(yaml.safe_load(CAMERAS_TEXT))
    (workdir / "cell.yaml").write_text(CELL_TEXT)
    cell = load_cell_config(workdir / "cell.yaml")
    assert cell.camera_calibration() == cameras


@fuzz_settings(300)
@given(st.binary(max_size=200) | yaml_noise.map(str.encode))
@example(b"a: 2001-13-45\n")  # PyYAML's timestamp constructor raised ValueError
@example(b"a: !!int x\n")  # ... and its int constructor
@example(b"[" * 600)  # nesting deeper than the recursion limit: RecursionError
@example(b"\xff\xfe\x00")  # not UTF-8
def test_any_bytes_are_yaml_or_a_config_error(workdir, data):
    path = workdir / "any.yaml"
    path.write_bytes(data)
    try:
        load_yaml(path)
    except ConfigError as err:
        _check_one_line(err, path)
    try:
        load_model(path, CamerasConfig)
    except ConfigError as err:
        _check_one_line(err, path)
    else:  # random bytes that happen to be a camera file: impossible at this size
        raise AssertionError(f"{data!r} loaded as a camera file")


@fuzz_settings(150)
@given(values)
def test_any_yaml_document_is_a_config_error(workdir, data):
    path = workdir / "cameras.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as caught:
        load_cameras(path)
    _check_one_line(caught.value, path)


@fuzz_settings(150)
@given(text_mutations(CAMERAS_TEXT) | value_mutations(CAMERAS_TEXT))
def test_a_mutated_camera_file_loads_or_names_the_problem(workdir, text):
    path = workdir / "cameras.yaml"
    path.write_text(text)
    try:
        cameras = load_cameras(path)
    except ConfigError as err:
        _check_one_line(err, path)
    else:  # what loads satisfies the contract's checks
        for camera in (cameras.model, cameras.left, cameras.right):
            assert camera.K_array.shape == (3, 3) and camera.K_array[0, 0] > 0 and len(camera.image_size) == 2


@fuzz_settings(100)
@given(text_mutations(CELL_TEXT) | value_mutations(CELL_TEXT))
@example("? '\n\n  '\n: arm.yaml\n")  # a key with line breaks: still a one-line error
def test_a_mutated_cell_file_loads_or_names_the_problem(workdir, text):
    path = workdir / "cell.yaml"
    path.write_text(text)
    try:
        cell = load_cell_config(path)
    except ConfigError as err:
        message = str(err)
        # Errors of the files it names (arm.yaml, cameras.yaml) name those files.
        assert "\n" not in message and message.startswith((str(path), str(workdir))), message
    else:
        assert cell.base_dir == workdir
