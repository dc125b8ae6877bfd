"""The simulated cell's frame server: renders the plant on request, over HTTP.

The controller may run in another process than the simulated devices, so the
simulated cameras are reached like network cameras: a small HTTP/1.0 server on
127.0.0.1 (ephemeral port by default) that renders the plant at one plant
instant with :func:`sim_backends.scene.render`.

Endpoints (all replies close the connection)::

    GET    /health                  {"ok": true, "cameras": [...], "plant_time_s": t}
    GET    /frame/<camera>          image/png of one camera; headers X-Sequence,
           [?exposure_s=E]          X-Timestamp-S (plant s), X-Exposure-S
    GET    /pair?cameras=left,right both rendered at ONE plant instant:
           [&exposure_s=E1,E2]
                                    application/x-cellctl-frames = the PNGs back to
                                    back; X-Parts "left:LEN,right:LEN", X-Sequence
                                    "S1,S2", one X-Timestamp-S
    GET    /faults                  the active faults (JSON list)
    GET    /truth/cameras           the cameras the server renders with (a cameras.yaml as
                                    JSON: the true cameras, ``sim.camera_error``)
    GET    /board                   the calibration board on the belt (null when none)
    GET    /truth                   the plant's ground truth (read-only, for `sim run`):
                                    plant time, every item's pose/state/box, the pads,
                                    the plant's own safety counters
    POST   /items                   put a cloth on the belt: {"cloth": 0-11, "x_mm": ..,
                                    "y_mm": .., "theta_deg": .., "id": ..}
    POST   /items/<id>              move an item on the belt or swap its cloth (a wrong
                                    item): {"x_mm"|"y_mm"|"theta_deg"|"cloth": ..}
    POST   /safety                  the safety inputs and buttons: {"estop_healthy": false,
                                    "door_closed": .., "reset_button": .., "start_button": ..}
    POST   /faults                  inject one: {"kind": "camera_black", "target": "left",
                                    "duration_s": 2.0, ...params}; any kind of
                                    sim_backends.faults.KINDS (the whole cell's faults)
    POST   /board                   lay a ChArUco board face up on the belt: the keys of
                                    board.yaml (calibration contract) and "x_mm", "y_mm" (its
                                    centre, world), "yaw_deg", "thickness_mm"; it stays where
                                    it was laid (the belt does not carry it) and covers
                                    what lies under it
    DELETE /board                   take it away
    DELETE /faults[?kind=K]         clear faults of kind K (all when omitted)
    DELETE /items/<id>              the operator takes the item away (belt, pads or floor):
                                    state removed_by_operator; 404 for an unknown id

Camera poses at the render instant (world frame = PA-10 base, mm):

- ``model``: fixed above the model station, ``belt_distance_mm`` above the
  belt, looking straight down (camera x = world x, y = −world y, z = −world z);
- ``left``/``right``: ``plant.arm.flange_pose_world() · T_flange_hand ·
  T_hand_cam``; without an arm component the hand stays at the nominal
  observation pose above the pick station.

True cameras: the hand cameras render with the cameras file plus the
configured calibration error (:func:`true_cameras`), so that a cell run with
the nominal file shows what an uncalibrated cell does.

Faults (``plant.faults``, target = camera name): ``camera_black`` → an all-zero
image with a new sequence number; ``camera_frozen`` → the previous image again
with the SAME sequence number, as a stuck camera re-delivers its buffer.
Each rendered frame gets its own noise seed, so two frames of a still scene
still differ as a real sensor's do.  The renderer models a fixed exposure
(``CellGeometry.exposure_s``); a requested ``exposure_s`` scales the light
reaching the sensor (lux × exposure_s / nominal), shot noise included.
"""

from __future__ import annotations

import functools
import json
import threading
import time
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable
from urllib.parse import parse_qs, unquote, urlparse

import cv2
import numpy as np

from cellctl.config.cameras import CamerasConfig
from sim_backends.faults import KINDS
from sim_backends.scene import Lighting, PlacedItem, RenderCamera, Scene, render
from sim_backends.scene.board import PlacedBoard, lying_on_belt

HAND_CAMERAS = ("left", "right")
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # speed over size on loopback


@dataclass
class CellGeometry:
    """World geometry the frame server needs (defaults: the shared world geometry)."""

    belt_z_mm: float = -180.0
    belt_centre_x_mm: float = -700.0
    model_station_y_mm: float = -900.0
    pick_station_y_mm: float = 0.0
    observation_distance_mm: float = 685.0  # hand origin to a cloth's top surface along z_H
    nominal_item_thickness_mm: float = 10.0
    exposure_s: float = 0.004  # the renderer's fixed exposure
    lux: float = 700.0
    light_source: str = "fluorescent"


def model_camera_pose(belt_distance_mm: float, geometry: CellGeometry) -> np.ndarray:
    """T_world_cam of the entry camera: straight down over the model station."""
    T = np.diag([1.0, -1.0, -1.0, 1.0])  # camera x = world x, y = -world y, z = -world z
    T[:3, 3] = (geometry.belt_centre_x_mm, geometry.model_station_y_mm, geometry.belt_z_mm + belt_distance_mm)
    return T


def nominal_hand_pose(geometry: CellGeometry) -> np.ndarray:
    """T_world_hand at the nominal observation pose over the pick station."""
    T = np.diag([1.0, -1.0, -1.0, 1.0])  # x_H = world x, y_H = -world y, z_H = -world z
    top_z = geometry.belt_z_mm + geometry.nominal_item_thickness_mm
    T[:3, 3] = (geometry.belt_centre_x_mm, geometry.pick_station_y_mm, top_z + geometry.observation_distance_mm)
    return T


@dataclass
class _Rendered:
    png: bytes
    sequence: int
    timestamp_s: float
    exposure_s: float


class FrameRenderer:
    """Renders named cameras from the plant at one plant instant (thread-safe)."""

    def __init__(
        self,
        plant: Any,
        calibration: CamerasConfig,
        *,
        T_flange_hand: np.ndarray | None = None,
        geometry: CellGeometry | None = None,
        seed: int = 0,
    ) -> None:
        self.plant = plant
        self.calibration = calibration
        self.T_flange_hand = np.eye(4) if T_flange_hand is None else np.asarray(T_flange_hand, dtype=float)
        self.geometry = geometry or CellGeometry()
        self.seed = seed
        self._lock = threading.Lock()
        self._sequence = {name: 0 for name in self.cameras}
        self._last: dict[str, _Rendered] = {}
        self.renders = 0
        #: The calibration board on the belt (``POST /board``), or None.
        self.board: PlacedBoard | None = None
        self.board_request: dict[str, Any] | None = None

    @property
    def cameras(self) -> tuple[str, ...]:
        return ("model", *HAND_CAMERAS)

    # -- the plant at one instant -----------------------------------------
    def _snapshot(self, model_view: bool = False) -> tuple[float, list[Any], np.ndarray, float]:
        """(plant time, placed items, T_world_hand, belt position) read under the plant lock.

        ``model_view``: the model camera renders this instant; each item keeps the
        pose of its FIRST model photo (ground truth of Σ_M for `sim run`)."""
        plant = self.plant
        with plant.lock:
            t = float(plant.time_s)
            belt = getattr(plant, "belt", None)
            belt_position_mm = float(getattr(belt, "position_mm", 0.0))
            items = getattr(plant, "items", None)
            placed = []
            for entry in _items_on_belt(items):
                if model_view and getattr(entry, "model_view", True) is None:
                    entry.model_view = {"x_mm": float(entry.x_mm), "y_mm": float(entry.y_mm),
                                        "theta_deg": float(entry.theta_deg), "t_s": t}
                placed.append(
                    PlacedItem(entry.scene_item, x_mm=float(entry.x_mm), y_mm=float(entry.y_mm), theta_deg=float(entry.theta_deg))
                )
            arm = getattr(plant, "arm", None)
            if arm is not None and hasattr(arm, "flange_pose_world"):
                T_world_hand = np.asarray(arm.flange_pose_world(), dtype=float) @ self.T_flange_hand
            else:
                T_world_hand = nominal_hand_pose(self.geometry)
        return t, placed, T_world_hand, belt_position_mm

    def camera_pose(self, name: str, T_world_hand: np.ndarray) -> tuple[Any, np.ndarray]:
        """(camera config, T_world_cam) of camera ``name``."""
        if name == "model":
            cfg = self.calibration.model
            return cfg, model_camera_pose(cfg.belt_distance_mm, self.geometry)
        cfg = getattr(self.calibration, name)
        return cfg, T_world_hand @ cfg.T_hand_cam_array

    def warm_up(self) -> None:
        """Render each camera once, unseen: the renderer's caches (per-pixel rays,
        the belt texture) fill now, so the first grab meets its timeout too."""
        _, _, T_world_hand, _ = self._snapshot()
        for name in self.cameras:
            cfg, T_world_cam = self.camera_pose(name, T_world_hand)
            render(RenderCamera.from_config(cfg, T_world_cam), Scene(), noise=False)

    # -- rendering -----------------------------------------------------------
    def render(
        self, names: tuple[str, ...] | list[str], exposures_s: list[float | None] | None = None
    ) -> tuple[float, dict[str, _Rendered]]:
        """Render ``names`` at one plant instant; faults applied per camera."""
        unknown = [n for n in names if n not in self._sequence]
        if unknown:
            raise KeyError(unknown[0])
        exposures = list(exposures_s or [None] * len(names))
        if len(exposures) != len(names):
            raise ValueError(f"{len(exposures)} exposure_s values for {len(names)} cameras")
        nominal_s = self.geometry.exposure_s
        with self._lock:
            t, placed, T_world_hand, belt_position_mm = self._snapshot(model_view="model" in names)
            faults = self.plant.faults
            out: dict[str, _Rendered] = {}
            for name, exposure_s in zip(names, exposures):
                exposure_s = nominal_s if exposure_s is None else float(exposure_s)
                last = self._last.get(name)
                if last is not None and faults.active("camera_frozen", target=name) is not None:
                    out[name] = last  # same pixels, same sequence
                    continue
                self._sequence[name] += 1
                sequence = self._sequence[name]
                cfg, T_world_cam = self.camera_pose(name, T_world_hand)
                if faults.active("camera_black", target=name) is not None:
                    image = np.zeros((cfg.height, cfg.width, 3), np.uint8)
                else:
                    # A fresh noise seed per frame: a still scene still gives new frames.
                    scene = Scene(
                        items=placed,
                        lighting=Lighting(
                            lux=min(100000.0, self.geometry.lux * exposure_s / nominal_s),
                            source=self.geometry.light_source,
                        ),
                        seed=(self.seed * 1_000_003 + sequence * 31 + self.cameras.index(name)) % (2**31),
                        belt_position_mm=belt_position_mm,  # the belt's texture moves with it
                        board=self.board,
                    )
                    image = render(RenderCamera.from_config(cfg, T_world_cam), scene)
                ok, png = cv2.imencode(".png", image, PNG_PARAMS)
                if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
                    raise RuntimeError("PNG encoding failed")
                out[name] = self._last[name] = _Rendered(png.tobytes(), sequence, t, exposure_s)
                self.renders += 1
        return t, out


@functools.lru_cache(maxsize=4)
def _cloths(seed: int) -> list[Any]:
    from sim_backends.scene import benchmark_items

    return benchmark_items(seed=seed)  # one set per seed: the renderer's caches stay warm


def true_cameras(sim: Any, nominal: CamerasConfig, config_path: Any = None) -> CamerasConfig:
    """The cameras the frame server renders with, for the ``sim:`` section ``sim``:
    ``sim.true_cameras`` (a cameras.yaml, relative to the config's folder) when set, else
    ``nominal`` with ``sim.camera_error`` (:mod:`sim_backends.scene.camera_error`)."""
    from pathlib import Path

    from cellctl.config.cameras import load_cameras
    from cellctl.errors import ConfigError
    from sim_backends.scene.camera_error import cameras_with_error, error_seed

    if sim.true_cameras:
        if error_seed(sim.camera_error) is not None:
            raise ConfigError("sim.true_cameras and sim.camera_error: give one of them (camera_error: none)")
        path = Path(sim.true_cameras)
        if not path.is_absolute() and config_path is not None:
            path = Path(config_path).resolve().parent / path
        return load_cameras(path)
    return cameras_with_error(nominal, sim.camera_error)


def lay_board(renderer: "FrameRenderer", request: Any) -> dict[str, Any]:
    """``POST /board``: a ChArUco board (the keys of board.yaml) face up on the belt."""
    from pydantic import ValidationError

    from cellctl.calibration.board import BoardConfig
    from cellctl.config.loader import format_validation_error

    if not isinstance(request, dict):
        raise ValueError("expected a JSON object")
    place = {key: request.pop(key) for key in ("x_mm", "y_mm", "yaw_deg", "thickness_mm") if key in request}
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in place.values()):
        raise ValueError(f"x_mm, y_mm, yaw_deg and thickness_mm must be finite numbers, got {place!r}")
    try:
        board = BoardConfig.model_validate(request)
    except ValidationError as err:
        raise ValueError(format_validation_error(err, "board")) from None
    geometry = renderer.geometry
    placed = lying_on_belt(board.cv_board, (float(place.get("x_mm", geometry.belt_centre_x_mm)),
                                            float(place.get("y_mm", geometry.pick_station_y_mm))),
                           geometry.belt_z_mm, yaw_deg=float(place.get("yaw_deg", 0.0)),
                           thickness_mm=float(place.get("thickness_mm", 0.0)))
    with renderer._lock:
        renderer.board = placed
        renderer.board_request = {**board.model_dump(), **place}
    return {"ok": True, "board": renderer.board_request, "T_world_board": placed.T_world_board.tolist()}


def plant_truth(plant: Any) -> dict[str, Any]:
    """The plant's ground truth as JSON (``GET /truth``), read under the plant lock."""
    with plant.lock:
        items = getattr(plant, "items", None)
        entries = []
        for item in (items if items is not None else []):
            entries.append({
                "id": item.id, "state": item.state, "box": item.box, "x_mm": item.x_mm, "y_mm": item.y_mm,
                "z_mm": item.z_mm, "theta_deg": item.theta_deg, "cloth": getattr(item, "cloth", None),
                "history": list(item.history), "grab": getattr(item, "grab", None),
                "model_view": getattr(item, "model_view", None),
            })
        arm = getattr(plant, "arm", None)
        pads = arm.pad_positions_world().tolist() if arm is not None and hasattr(arm, "pad_positions_world") else None
        counters = getattr(plant, "safety_counters", None)
        return {
            "plant_time_s": float(plant.time_s),
            "items": entries,
            "pads_mm": pads,
            "motion_while_estop_open": getattr(counters, "motion_while_estop_open", 0),  # kept for old readers
            "safety": {
                "motion_while_estop_open": getattr(counters, "motion_while_estop_open", 0),
                "position_outside_safe_volume": getattr(counters, "position_outside_safe_volume", 0),
                "events": list(getattr(counters, "events", []))[-TRUTH_EVENTS:],
            },
            # Following-error faults (0x8611) the drives latched from the motion itself.
            "following_error_faults": int(getattr(arm, "following_error_faults", 0)),
        }


TRUTH_EVENTS = 20  # the last safety events in /truth (the plant keeps more)


def remove_item(plant: Any, item_id: str) -> dict[str, Any]:
    """``DELETE /items/<id>``: the operator takes the item away; KeyError if unknown."""
    if not hasattr(plant, "remove_item"):
        raise KeyError(item_id)
    previous = plant.remove_item(item_id)
    return {"ok": True, "id": item_id, "state": "removed_by_operator", "previous_state": previous}


SAFETY_INPUTS = ("estop_healthy", "door_closed", "start_button", "reset_button")


def set_safety(plant: Any, request: Any) -> dict[str, Any]:
    """``POST /safety``: set the E-stop chain, the door switch or a button (True = healthy/closed/pressed)."""
    if not isinstance(request, dict) or not request:
        raise ValueError(f"expected a JSON object with some of {', '.join(SAFETY_INPUTS)}")
    unknown = sorted(set(request) - set(SAFETY_INPUTS))
    if unknown or not all(isinstance(v, bool) for v in request.values()):
        raise ValueError(f"keys must be among {', '.join(SAFETY_INPUTS)} with true/false values, got {request!r}")
    with plant.lock:
        for key, value in request.items():
            setattr(plant.safety, key, value)
        return {"ok": True, **{key: getattr(plant.safety, key) for key in SAFETY_INPUTS}}


def place_item(plant: Any, seed: int, request: Any, item_id: str | None) -> dict[str, Any]:
    """``POST /items`` (a new cloth of Table 1 on the belt) or ``POST /items/<id>``
    (move it, or swap its cloth: a wrong item on the belt)."""
    if not isinstance(request, dict):
        raise ValueError("expected a JSON object")
    cloth = request.get("cloth")
    scene_item = None
    if cloth is not None:
        if not isinstance(cloth, int) or not 0 <= cloth <= 11:
            raise ValueError(f"cloth must be an index 0-11 into Table 1, got {cloth!r}")
        scene_item = _cloths(seed)[cloth]
    items = plant.items
    with plant.lock:
        if item_id is None:
            if scene_item is None:
                raise ValueError("a new item needs its cloth")
            item = items.load(scene_item, x_mm=float(request.get("x_mm", -700.0)), y_mm=float(request.get("y_mm", -1500.0)),
                              theta_deg=float(request.get("theta_deg", 0.0)), item_id=request.get("id"))
        else:
            item = items[item_id]
            if item.state != "on_belt":
                raise ValueError(f"item {item_id} is {item.state}, not on the belt")
            for key in ("x_mm", "y_mm", "theta_deg"):
                if key in request:
                    setattr(item, key, float(request[key]))
            if scene_item is not None:
                item.scene_item = scene_item
        if cloth is not None:
            item.cloth = cloth
        return {"ok": True, "id": item.id}


def _items_on_belt(items: Any) -> list[Any]:
    """The plant's items that lie on the belt (held, boxed, fallen ones are not seen)."""
    if items is None:
        return []
    if hasattr(items, "on_belt"):  # sim_backends.plant.items.Items
        entries = items.on_belt()
    else:
        entries = items.values() if isinstance(items, dict) else items
    found = []
    for entry in entries:
        state = getattr(entry, "state", "on_belt")
        state = getattr(state, "value", state)
        if str(state) == "on_belt" and getattr(entry, "scene_item", None) is not None:
            found.append(entry)
    return found


class FrameServer:
    """HTTP server around a :class:`FrameRenderer` (see the module docstring)."""

    def __init__(self, renderer: FrameRenderer, *, host: str = "127.0.0.1", port: int = 0) -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the simulated frame server binds to 127.0.0.1 only")
        self.renderer = renderer
        handler = _make_handler(renderer)
        self._httpd = ThreadingHTTPServer(("127.0.0.1", port), handler)
        self._httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "FrameServer":
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05}, name="cellctl-sim-frame-server", daemon=True
            )
            self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join(timeout=5.0)
            self._thread = None
        self._httpd.server_close()

    def __enter__(self) -> "FrameServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _make_handler(renderer: FrameRenderer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"
        timeout = 10.0  # a stalled client cannot hold a handler thread for ever
        server_version = "cellctl-sim-frames/1"

        def log_message(self, format: str, *args: Any) -> None:  # quiet: the cell logs via structlog
            return None

        # -- helpers -----------------------------------------------------
        def _send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            for key, value in (headers or {}).items():
                self.send_header(key, value)
            self.end_headers()
            self.wfile.write(body)

        def _json(self, status: int, obj: Any) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _guard(self, fn: Callable[[], None]) -> None:
            try:
                fn()
            except (BrokenPipeError, ConnectionResetError):
                return
            except Exception as err:  # report to the client instead of dropping the socket
                try:
                    self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"{type(err).__name__}: {err}"})
                except OSError:
                    pass

        # -- verbs -------------------------------------------------------
        def do_GET(self) -> None:
            self._guard(self._get)

        def do_POST(self) -> None:
            self._guard(self._post)

        def do_DELETE(self) -> None:
            self._guard(self._delete)

        def _get(self) -> None:
            url = urlparse(self.path)
            parts = [p for p in url.path.split("/") if p]
            if parts == ["health"]:
                self._json(200, {"ok": True, "cameras": list(renderer.cameras), "plant_time_s": renderer.plant.time_s})
            elif len(parts) == 2 and parts[0] == "frame":
                self._frames([parts[1]], url.query, single=True)
            elif parts == ["pair"]:
                names = parse_qs(url.query).get("cameras", ["left,right"])[0].split(",")
                self._frames([n for n in names if n], url.query, single=False)
            elif parts == ["faults"]:
                self._json(200, renderer.plant.faults.snapshot())
            elif parts == ["truth"]:
                self._json(200, plant_truth(renderer.plant))
            elif parts == ["truth", "cameras"]:
                self._json(200, renderer.calibration.model_dump())
            elif parts == ["board"]:
                board = renderer.board
                self._json(200, None if board is None else {**(renderer.board_request or {}),
                                                            "T_world_board": board.T_world_board.tolist()})
            else:
                self._json(404, {"error": f"no such endpoint {url.path}"})

        def _frames(self, names: list[str], query: str, single: bool) -> None:
            if not names:
                self._json(400, {"error": "no camera named"})
                return
            exposures: list[float | None] | None = None
            text = parse_qs(query).get("exposure_s", [None])[0]
            if text is not None:
                try:
                    exposures = [float(v) if v else None for v in text.split(",")]  # empty: nominal
                    if not all(v is None or 0 < v <= 10 for v in exposures):
                        raise ValueError
                except ValueError:
                    self._json(400, {"error": f"exposure_s must be seconds in (0, 10], got {text!r}"})
                    return
            try:
                t, frames = renderer.render(names, exposures)
            except KeyError as err:
                self._json(404, {"error": f"unknown camera {err.args[0]!r}; known: {', '.join(renderer.cameras)}"})
                return
            except ValueError as err:
                self._json(400, {"error": str(err)})
                return
            if single:
                frame = frames[names[0]]
                headers = {"X-Camera": names[0], "X-Sequence": str(frame.sequence), "X-Timestamp-S": repr(frame.timestamp_s)}
                self._send(200, frame.png, "image/png", {**headers, "X-Exposure-S": f"{frame.exposure_s:.9g}"})
                return
            body = b"".join(frames[n].png for n in names)
            headers = {
                "X-Parts": ",".join(f"{n}:{len(frames[n].png)}" for n in names),
                "X-Sequence": ",".join(str(frames[n].sequence) for n in names),
                "X-Timestamp-S": repr(t),
                "X-Exposure-S": ",".join(f"{frames[n].exposure_s:.9g}" for n in names),
            }
            self._send(200, body, "application/x-cellctl-frames", headers)

        def _post(self) -> None:
            parts = [p for p in urlparse(self.path).path.split("/") if p]
            if parts == ["safety"]:
                length = int(self.headers.get("Content-Length") or 0)
                try:
                    request = json.loads(self.rfile.read(length) or b"{}")
                    reply = set_safety(renderer.plant, request)
                except (ValueError, TypeError) as err:
                    self._json(400, {"error": f"safety: {err}"})
                    return
                self._json(200, reply)
                return
            if parts == ["board"]:
                length = int(self.headers.get("Content-Length") or 0)
                try:
                    reply = lay_board(renderer, json.loads(self.rfile.read(length) or b"{}"))
                except (ValueError, TypeError) as err:
                    self._json(400, {"error": f"board: {err}"})
                    return
                self._json(200, reply)
                return
            if parts and parts[0] == "items" and len(parts) <= 2:
                length = int(self.headers.get("Content-Length") or 0)
                try:
                    request = json.loads(self.rfile.read(length) or b"{}")
                    reply = place_item(renderer.plant, renderer.seed, request, parts[1] if len(parts) == 2 else None)
                except (ValueError, TypeError, KeyError, IndexError) as err:
                    self._json(400, {"error": f"items: {err}"})
                    return
                self._json(200, reply)
                return
            if urlparse(self.path).path.rstrip("/") != "/faults":
                self._json(404, {"error": f"no such endpoint {self.path}"})
                return
            length = int(self.headers.get("Content-Length") or 0)
            try:
                request = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(request, dict):
                    raise ValueError("expected a JSON object")
            except ValueError as err:
                self._json(400, {"error": f"body is not a JSON object: {err}"})
                return
            kind = request.pop("kind", None)
            duration_s = request.pop("duration_s", None)
            if kind not in KINDS:
                self._json(400, {"error": f"unknown fault kind {kind!r}; allowed: {', '.join(sorted(KINDS))}"})
                return
            if duration_s is not None and not (isinstance(duration_s, (int, float)) and duration_s > 0):
                self._json(400, {"error": f"duration_s must be a positive number of plant seconds, got {duration_s!r}"})
                return
            renderer.plant.faults.inject(kind, duration_s=duration_s, **request)
            self._json(200, {"ok": True, "active": renderer.plant.faults.snapshot()})

        def _delete(self) -> None:
            url = urlparse(self.path)
            parts = [p for p in url.path.split("/") if p]
            if len(parts) == 2 and parts[0] == "items":
                try:
                    reply = remove_item(renderer.plant, unquote(parts[1]))
                except KeyError:
                    self._json(404, {"error": f"items: no item {parts[1]!r} in the cell"})
                    return
                self._json(200, reply)
                return
            if parts == ["board"]:
                with renderer._lock:
                    renderer.board, renderer.board_request = None, None
                self._json(200, {"ok": True})
                return
            if url.path.rstrip("/") != "/faults":
                self._json(404, {"error": f"no such endpoint {url.path}"})
                return
            kind = parse_qs(url.query).get("kind", [None])[0]
            renderer.plant.faults.clear(kind)
            self._json(200, {"ok": True, "active": renderer.plant.faults.snapshot()})

    return Handler


def start_camera_server(
    plant: Any,
    calibration: CamerasConfig,
    *,
    T_flange_hand: np.ndarray | None = None,
    geometry: CellGeometry | None = None,
    port: int = 0,
    seed: int = 0,
) -> FrameServer:
    """Start the frame server for ``plant``; ``.url`` and ``.close()`` like the other sim services."""
    renderer = FrameRenderer(plant, calibration, T_flange_hand=T_flange_hand, geometry=geometry, seed=seed)
    renderer.warm_up()
    return FrameServer(renderer, port=port).start()


def wait_until_serving(url: str, timeout_s: float = 5.0) -> None:
    """Poll /health until it answers (for tools that start the server in a subprocess)."""
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url + "/health", timeout=1.0) as reply:
                if reply.status == 200:
                    return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
