"""Requests and replies of the control API: newline-delimited JSON on a Unix
socket, one request object per line, one reply object per line.

Every request is a member of one discriminated union keyed by ``cmd``, strict
(no coercion: ``"on": "yes"`` is refused), with no unknown keys and no
non-finite numbers.  Lines longer than :data:`MAX_REQUEST_BYTES` are refused
without parsing.  Like LinuxCNC's command channel, a command that changes the
machine gets a serial number; ``{"cmd": "wait", "serial": N}`` reports its
completion (target state reached, refused, or timed out).

>>> parse_request(b'{"cmd": "start"}').cmd
'start'
>>> parse_request(b'{"cmd": "jog_joint", "joint": "J1", "step_deg": "5"}')
Traceback (most recent call last):
...
cellctl.daemon.protocol.RequestError: invalid request: jog_joint.step_deg: Input should be a valid number (got '5')
>>> parse_request(b'[1, 2]')
Traceback (most recent call last):
...
cellctl.daemon.protocol.RequestError: invalid request: (top level): Input should be an object
>>> parse_request(b'{"cmd": "jog_stop"}').cmd
'jog_stop'
>>> parse_request(b'{"cmd": "resolve_item", "item": "item-0123abcd", "outcome": "placed", "note": "boxed by hand"}').outcome
'placed'
>>> parse_request(b'{"cmd": "resolve_item", "item": "item-1", "outcome": "lost", "note": "x"}')
Traceback (most recent call last):
...
cellctl.daemon.protocol.RequestError: invalid request: resolve_item.outcome: Input should be 'placed' or 'rejected' (got 'lost')
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from cellctl.config.loader import format_validation_error
from cellctl.errors import CellError

MAX_REQUEST_BYTES = 64 * 1024

# PackML commands (ISA-TR88.00.02) that the API passes to the state machine.
PACKML_COMMANDS = ("reset", "start", "stop", "hold", "unhold", "suspend", "unsuspend", "abort", "clear", "complete")
UNIT_MODES = ("production", "maintenance", "manual")

# Joint and output names: short identifiers, never paths or free text.
NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$"
# Ledger item ids ("item-<16 hex>", cellctl.ledger.Ledger): the ledger allows 128 characters.
ITEM_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}$"
MAX_NOTE_CHARS = 500
#: The most state changes and commands one ``events`` request returns (each list).
MAX_EVENTS = 500
# A user name of the cell PC (useradd's default NAME_REGEX, with the trailing $ of machine accounts).
USER_PATTERN = r"^[a-z_][a-z0-9_-]{0,31}\$?$"

# Jog limits at the API edge; the motion layer applies the real joint limits.
MAX_JOG_STEP_DEG = 30.0
MAX_JOG_SPEED_DEG_S = 30.0
MAX_JOG_STEP_MM = 100.0


class RequestError(CellError):
    """A request line that is not valid; the message is the reason sent back."""

    exit_code = 2


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

    #: The operator panel's user (``cellctl hmi``): accepted only from its group, checked against
    #: that user's own groups (cellctl.daemon.access.user_caller).  Not part of ``model_dump()``:
    #: the audit log names the user as ``"USER via hmi"``.
    on_behalf_of: Annotated[str, Field(pattern=USER_PATTERN)] | None = Field(None, exclude=True)


class StatusRequest(_Request):
    cmd: Literal["status"]


class ItemsRequest(_Request):
    cmd: Literal["items"]
    limit: int = Field(100, ge=1, le=10_000)


class ItemRequest(_Request):
    """One ledger item with its history: state changes, steps and recognitions."""

    cmd: Literal["item"]
    item: Annotated[str, Field(pattern=ITEM_PATTERN)]


class EventsRequest(_Request):
    """The machine's last state changes (the ledger's transitions) and the last commands
    the audit log recorded, with who sent them."""

    cmd: Literal["events"]
    limit: int = Field(100, ge=1, le=MAX_EVENTS)


class PictureRequest(_Request):
    """What the cameras saw of an item, drawn for people (cellctl.cell.pictures): ``entry``,
    the model photo with S_in and S_out; ``overlay``, the hand pair with the found model
    (the picture of ``cellctl recognize --overlay``)."""

    cmd: Literal["picture"]
    item: Annotated[str, Field(pattern=ITEM_PATTERN)]
    kind: Literal["entry", "overlay"]


class LogsRequest(_Request):
    cmd: Literal["logs"]
    lines: int = Field(50, ge=1, le=1000)


class EstopRequest(_Request):
    cmd: Literal["estop"]


class IoRequest(_Request):
    cmd: Literal["io"]


class WaitRequest(_Request):
    cmd: Literal["wait"]
    serial: int = Field(ge=1)
    timeout_s: float = Field(10.0, gt=0, le=600)


class PackMLCommandRequest(_Request):
    cmd: Literal[PACKML_COMMANDS]  # type: ignore[valid-type]


class ModeRequest(_Request):
    cmd: Literal["mode"]
    mode: Literal[UNIT_MODES]  # type: ignore[valid-type]


class HomeRequest(_Request):
    cmd: Literal["home"]
    joint: Annotated[str, Field(pattern=NAME_PATTERN)] | None = None  # None: all joints


class JogJointRequest(_Request):
    cmd: Literal["jog_joint"]
    joint: Annotated[str, Field(pattern=NAME_PATTERN)]
    step_deg: float | None = Field(None, ge=-MAX_JOG_STEP_DEG, le=MAX_JOG_STEP_DEG)
    speed_deg_s: float | None = Field(None, ge=-MAX_JOG_SPEED_DEG_S, le=MAX_JOG_SPEED_DEG_S)

    @model_validator(mode="after")
    def _one_of(self) -> "JogJointRequest":
        if (self.step_deg is None) == (self.speed_deg_s is None):
            raise ValueError("give exactly one of step_deg and speed_deg_s")
        return self


class JogCartesianRequest(_Request):
    cmd: Literal["jog_cart"]
    axis: Literal["x", "y", "z", "rz"]
    # mm for x/y/z, degrees for rz.
    step: float
    frame: Literal["hand", "world"] = "world"

    @model_validator(mode="after")
    def _bounded(self) -> "JogCartesianRequest":
        limit = MAX_JOG_STEP_DEG if self.axis == "rz" else MAX_JOG_STEP_MM
        if not abs(self.step) <= limit:
            unit = "deg" if self.axis == "rz" else "mm"
            raise ValueError(f"step must be within ±{limit:g} {unit} for axis {self.axis}")
        return self


class JogStopRequest(_Request):
    """Controlled stop of a continuous jog (always allowed)."""

    cmd: Literal["jog_stop"]


class ResolveItemRequest(_Request):
    """The operator's decision for a ledger item that needs attention."""

    cmd: Literal["resolve_item"]
    item: Annotated[str, Field(pattern=ITEM_PATTERN)]
    outcome: Literal["placed", "rejected"]
    note: Annotated[str, Field(min_length=1, max_length=MAX_NOTE_CHARS)]


class ExchangeBoxesRequest(_Request):
    """The full boxes were shipped and empty ones put in the rack: a new box set."""

    cmd: Literal["exchange_boxes"]
    note: Annotated[str, Field(min_length=1, max_length=MAX_NOTE_CHARS)]


class TeachRequest(_Request):
    """Store the arm's current posture under ``name`` in the site file (cellctl.config.taught)."""

    cmd: Literal["teach"]
    name: Annotated[str, Field(pattern=NAME_PATTERN)]


class CalibrationBoard(_Request):
    """The board of ``board.yaml`` (calibration contract); the cell checks the dictionary."""

    type: Literal["charuco"]
    squares_x: int = Field(ge=3, le=64)
    squares_y: int = Field(ge=3, le=64)
    square_mm: float = Field(gt=0, le=10000)
    marker_mm: float = Field(gt=0, le=10000)
    dictionary: Annotated[str, Field(pattern=r"^DICT_[A-Za-z0-9_]{1,40}$")]


class CalibrateRunRequest(_Request):
    """``cellctl calibrate run``: calibrate the hand cameras over the board lying on the belt
    (cellctl.cell.calibration_run); completes when the run ends."""

    cmd: Literal["calibrate_run"]
    board: CalibrationBoard
    board_xyz_mm: Annotated[list[float], Field(min_length=3, max_length=3)]
    board_yaw_deg: float = Field(0.0, ge=-360, le=360)
    max_tilt_deg: float = Field(35.0, ge=0, le=60)
    poses: int = Field(12, ge=4, le=60)
    settle_s: float = Field(0.3, ge=0, le=10)

    @model_validator(mode="after")
    def _near(self) -> "CalibrateRunRequest":
        if not all(abs(v) <= 10_000 for v in self.board_xyz_mm):
            raise ValueError("board_xyz_mm must be within ±10000 mm")
        return self


class CalibrateInstallRequest(_Request):
    """Install a finished calibration run's cameras.yaml (the old file kept as a backup)."""

    cmd: Literal["calibrate_install"]
    run: Annotated[str, Field(pattern=NAME_PATTERN)]


class LoginRequest(_Request):
    """A login at the operator panel, for the audit log (``ok`` false: a failed one)."""

    cmd: Literal["login"]
    user: Annotated[str, Field(min_length=1, max_length=64)]
    remote: Annotated[str, Field(max_length=128)] = ""
    ok: bool


class ForceOutputRequest(_Request):
    cmd: Literal["force_output"]
    name: Annotated[str, Field(pattern=NAME_PATTERN)]
    on: bool


Request = Annotated[
    Union[
        StatusRequest,
        ItemsRequest,
        ItemRequest,
        EventsRequest,
        PictureRequest,
        LogsRequest,
        EstopRequest,
        IoRequest,
        WaitRequest,
        PackMLCommandRequest,
        ModeRequest,
        HomeRequest,
        JogJointRequest,
        JogCartesianRequest,
        JogStopRequest,
        ForceOutputRequest,
        ResolveItemRequest,
        ExchangeBoxesRequest,
        TeachRequest,
        CalibrateRunRequest,
        CalibrateInstallRequest,
        LoginRequest,
    ],
    Field(discriminator="cmd"),
]

_ADAPTER: TypeAdapter[Any] = TypeAdapter(Request)


def parse_request(line: bytes | str) -> Any:
    """One request line → its model; anything else raises :class:`RequestError`."""
    if isinstance(line, str):
        line = line.encode("utf-8", "surrogatepass")
    if len(line) > MAX_REQUEST_BYTES:
        raise RequestError(f"request too large: {len(line)} bytes, limit {MAX_REQUEST_BYTES}")
    try:
        return _ADAPTER.validate_json(line)
    except ValidationError as err:
        raise RequestError("invalid request: " + _reason(err)) from err
    except (ValueError, RecursionError) as err:  # pragma: no cover - pydantic-core wraps these
        raise RequestError(f"invalid request: {err}") from err


def _reason(err: ValidationError) -> str:
    first = err.errors(include_url=False)[0]
    if first["type"] == "json_invalid":
        return "not valid JSON: " + str(first.get("ctx", {}).get("error", first["msg"]))
    if first["type"] in ("model_attributes_type", "dict_type"):
        return "(top level): Input should be an object"
    if first["type"] == "union_tag_invalid":
        return f"unknown cmd {first['input'].get('cmd')!r}" if isinstance(first.get("input"), dict) else first["msg"]
    if first["type"] == "union_tag_not_found":
        return "missing cmd"
    return format_validation_error(err, "request").removeprefix("request: ")


def reply_ok(**fields: Any) -> dict[str, Any]:
    return {"ok": True, **fields}


def reply_error(code: str, reason: str, **fields: Any) -> dict[str, Any]:
    """``code`` is one of: invalid, too_large, denied, refused, unavailable, timeout, internal."""
    return {"ok": False, "code": code, "error": reason, **fields}


def is_finite_json(value: Any) -> bool:
    """True when ``value`` holds no NaN/inf (replies must be strict JSON)."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(is_finite_json(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(is_finite_json(v) for v in value)
    return True
