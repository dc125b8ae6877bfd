"""Calibration commands of the contract (``shared/spec/calibration-contract.md``):

``cellctl calibrate stereo`` (both hand cameras' intrinsics and their relative
pose) and ``cellctl calibrate hand-eye`` (the pair's pose on the hand), from
images of a ChArUco board; besides the contract, ``calibrate model`` (the entry
camera and ``belt_distance_mm``), ``calibrate plan`` (arm poses for
hand-eye over a board on the belt), and ``calibrate run`` / ``calibrate install``
(both calibrations on the running cell, through the daemon:
:mod:`cellctl.cell.calibration_run`).  With ``--json`` the last stdout line is one JSON
object and the human report goes to stderr.  Bad input raises
InputError/ConfigError, which ``cellctl.cli.main`` prints as one line with exit
code 2; OUT.yaml is written only when the command succeeds.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import typer

from cellctl.cli.common import console, emit_json, err_console, write_image
from cellctl.cli.ops import SocketOption
from cellctl.errors import InputError

calibrate_app = typer.Typer(
    help="Calibrate the cameras (the hand pair, the entry camera) from images of a ChArUco board.",
    no_args_is_help=True,
)

_BOARD = typer.Option(..., "--board", help="board.yaml (ChArUco board of the calibration contract).")
_CAMERAS = typer.Option(..., "--cameras", help="cameras.yaml to start from.")
_OUT = typer.Option(..., "--out", help="cameras.yaml to write (only on success).")
_JSON = typer.Option(False, "--json", help="Last stdout line: one JSON object.")
_COVERAGE = typer.Option(None, "--coverage", help="Write a PNG of where the corners fell in each image.")


def _rounded(values, digits: int = 6) -> list:
    import numpy as np

    return np.round(np.asarray(values, float), digits).tolist()


def _report(json_out: bool):
    """Where the human report goes: stdout, or stderr when stdout carries the JSON."""
    return err_console if json_out else console


def _say(out, text: str) -> None:
    out.print(text, markup=False, soft_wrap=True)


def _views_table(out, title: str, labels: list[str], columns: dict[str, list], dropped) -> None:
    """One row per view: its reprojection RMS in each camera's image; then the dropped views."""
    from rich.table import Table

    table = Table(title=title)
    for column in ("view", *(f"{name} RMS px" for name in columns)):
        table.add_column(column, justify="right")
    for row, label in enumerate(labels):
        table.add_row(label, *(f"{values[row]:.3f}" for values in columns.values()))
    out.print(table)
    for item in dropped.items:
        _say(out, f"dropped {item.label}: {item.reason}")


def _finish(out, warnings: list[str], path: Path) -> None:
    for warning in warnings:
        _say(out, f"warning: {warning}")
    _say(out, f"wrote {path}")


def _rms_text(result) -> str:
    return f"RMS {result.rms_px:.3f} px (left {result.left_rms_px:.3f}, right {result.right_rms_px:.3f})"


def _used_text(result, dropped) -> str:
    return f"{len(result.pairs)} pairs used, {len(dropped)} dropped"


def _common_json(result, dropped) -> dict:
    return {"rms_px": result.rms_px, "left_rms_px": result.left_rms_px, "right_rms_px": result.right_rms_px,
            "pairs_used": len(result.pairs), "pairs_dropped": len(dropped),
            "dropped": [d.as_dict() for d in dropped.items]}


def _views_json(result) -> list[dict]:
    return [{"pair": p.label, "left_rms_px": float(left), "right_rms_px": float(right)}
            for p, left, right in zip(result.pairs, result.left_view_rms, result.right_view_rms)]


def _prepare(board: Path, pairs: Path, cameras: Path, with_flange: bool):
    from cellctl.calibration.board import load_board
    from cellctl.config.cameras import load_cameras
    from cellctl.calibration.detection import BoardDetector
    from cellctl.calibration.files import read_pairs
    from cellctl.calibration.views import DropLog, detect_pairs

    board_cfg = load_board(board)
    cams = load_cameras(cameras)
    entries = read_pairs(pairs, with_flange=with_flange)
    dropped = DropLog()
    found = detect_pairs(entries, BoardDetector(board_cfg), cams, dropped)
    return board_cfg, cams, entries, found, dropped


def _coverage(cams, found, T_L_board, T_R_board):
    from cellctl.calibration.report import camera_warnings

    figures, warnings = {}, []
    for name, camera, detections, poses in (("left", cams.left, [p.left for p in found], T_L_board),
                                            ("right", cams.right, [p.right for p in found], T_R_board)):
        figures[name], more = camera_warnings(name, detections, tuple(camera.image_size), list(poses))
        warnings += more
    return figures, warnings


def _write_coverage(path: Optional[Path], cams, found) -> None:
    if path is None:
        return
    from cellctl.calibration.report import coverage_picture

    picture = coverage_picture([("left", tuple(cams.left.image_size), [p.left for p in found]),
                                ("right", tuple(cams.right.image_size), [p.right for p in found])])
    write_image(path, picture)


def _header(command: str, pairs: Path, used: int, rms: float) -> str:
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"Written by 'cellctl calibrate {command}' from {pairs} ({used} pairs, RMS {rms:.3f} px), {when}."


@calibrate_app.command("stereo")
def stereo(
    board: Path = _BOARD,
    pairs: Path = typer.Option(..., "--pairs", help='JSONL, one {"left", "right"} per line.'),
    cameras: Path = _CAMERAS,
    out: Path = _OUT,
    json_out: bool = _JSON,
    coverage: Optional[Path] = _COVERAGE,
) -> None:
    """Both cameras' K and dist and the right camera's pose relative to the left."""
    import numpy as np

    from cellctl.calibration.files import write_cameras
    from cellctl.calibration.geometry import INTRINSIC_NAMES
    from cellctl.calibration.stereo import calibrate_stereo

    out_console = _report(json_out)
    _, cams, entries, found, dropped = _prepare(board, pairs, cameras, with_flange=False)
    result = calibrate_stereo(found, cams, dropped, len(entries))
    sol = result.solution
    T_R_board = [sol.T_R_L @ T for T in sol.T_L_board]
    figures, warnings = _coverage(cams, result.pairs, sol.T_L_board, T_R_board)
    new = result.cameras(cams)
    _write_coverage(coverage, cams, result.pairs)
    write_cameras(out, new, _header("stereo", pairs, len(result.pairs), result.rms_px))

    _views_table(out_console, "stereo calibration: reprojection per pair", [p.label for p in result.pairs],
                 {"left": result.left_view_rms, "right": result.right_view_rms}, dropped)
    for name, intr, std in (("left", sol.intrinsics_left, sol.std_left), ("right", sol.intrinsics_right, sol.std_right)):
        _say(out_console, f"{name}: fx {intr[0]:.2f} ± {std[0]:.2f}, fy {intr[1]:.2f} ± {std[1]:.2f}, "
             f"cx {intr[2]:.2f} ± {std[2]:.2f}, cy {intr[3]:.2f} ± {std[3]:.2f} px; "
             f"dist {', '.join(f'{v:.5f}' for v in intr[4:])}")
    _say(out_console, f"{_rms_text(result)}; baseline {result.baseline_mm:.2f} mm; per-view rig spread "
         f"{result.rig_rotation_spread_deg:.3f} deg, {result.rig_translation_spread_mm:.2f} mm; "
         f"{_used_text(result, dropped)}")
    _finish(out_console, warnings, out)
    if json_out:
        emit_json({
            **_common_json(result, dropped), "baseline_mm": result.baseline_mm,
            "left": {"K": new.left.K, "dist": new.left.dist, "std": dict(zip(INTRINSIC_NAMES, _rounded(sol.std_left)))},
            "right": {"K": new.right.K, "dist": new.right.dist,
                      "std": dict(zip(INTRINSIC_NAMES, _rounded(sol.std_right)))},
            "T_L_R": _rounded(result.T_L_R, 9),
            "rig_rotation_spread_deg": result.rig_rotation_spread_deg,
            "rig_translation_spread_mm": result.rig_translation_spread_mm,
            "views": _views_json(result),
            "coverage": figures, "warnings": warnings, "out": str(out),
            "rig_rotation_std_deg": float(np.degrees(np.linalg.norm(sol.std_rig[:3]))),
        })


@calibrate_app.command("hand-eye")
def hand_eye(
    board: Path = _BOARD,
    pairs: Path = typer.Option(..., "--pairs", help='JSONL, one {"left", "right", "T_base_flange"} per line.'),
    cameras: Path = _CAMERAS,
    out: Path = _OUT,
    flange_to_hand: Optional[Path] = typer.Option(None, "--flange-to-hand",
                                                  help="JSON 4x4: the pose of the hand frame in the flange frame."),
    json_out: bool = _JSON,
    coverage: Optional[Path] = _COVERAGE,
) -> None:
    """Both cameras' T_hand_cam (the pair kept rigid) and the board's pose in the base frame."""
    import numpy as np

    from cellctl.calibration.files import read_flange_to_hand, write_cameras
    from cellctl.calibration.hand_eye import calibrate_hand_eye
    from cellctl.calibration.report import hand_motion_warnings

    out_console = _report(json_out)
    T_flange_hand = read_flange_to_hand(flange_to_hand)
    board_cfg, cams, entries, found, dropped = _prepare(board, pairs, cameras, with_flange=True)
    centre_B = np.array([0.5 * board_cfg.squares_x * board_cfg.square_mm,
                         0.5 * board_cfg.squares_y * board_cfg.square_mm, 0.0])
    result = calibrate_hand_eye(found, cams, T_flange_hand, dropped, len(entries), centre_B)
    sol = result.solution
    T_R_L = np.linalg.inv(result.T_L_R)
    # The intrinsics are held here: image coverage is reported, only the hand's motion is warned about.
    figures, _ = _coverage(cams, result.pairs, result.T_L_board, [T_R_L @ T for T in result.T_L_board])
    figures["hand"], warnings = hand_motion_warnings(result.T_base_hand)
    new = result.cameras(cams)
    _write_coverage(coverage, cams, result.pairs)
    write_cameras(out, new, _header("hand-eye", pairs, len(result.pairs), result.rms_px))

    _views_table(out_console, "hand-eye calibration: reprojection per pair", [p.label for p in result.pairs],
                 {"left": result.left_view_rms, "right": result.right_view_rms}, dropped)
    t = sol.T_hand_L[:3, 3]
    _say(out_console, f"T_hand_cam left: t = ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm "
         f"± ({', '.join(f'{v:.2f}' for v in sol.std_hand_L[3:])}) mm, rotation ± "
         f"{np.degrees(np.linalg.norm(sol.std_hand_L[:3])):.4f} deg")
    _say(out_console, f"{_rms_text(result)}; board pose spread {result.rotation_residual_deg:.3f} deg, "
         f"{result.translation_residual_mm:.2f} mm; {_used_text(result, dropped)}")
    _finish(out_console, warnings, out)
    if json_out:
        emit_json({
            "rotation_residual_deg": result.rotation_residual_deg,
            "translation_residual_mm": result.translation_residual_mm,
            **_common_json(result, dropped), "T_base_board": _rounded(sol.T_base_board, 9),
            "T_hand_cam_left": new.left.T_hand_cam, "T_hand_cam_right": new.right.T_hand_cam,
            "views": _views_json(result),
            "coverage": figures, "warnings": warnings, "out": str(out),
        })


@calibrate_app.command("model")
def model_camera(
    board: Path = _BOARD,
    images: Path = typer.Option(..., "--images", help='JSONL, one {"image": path, "on_belt": bool} per line.'),
    cameras: Path = _CAMERAS,
    out: Path = _OUT,
    board_thickness_mm: float = typer.Option(0.0, "--board-thickness-mm",
                                             help="Thickness of the board lying on the belt (its face is that high)."),
    json_out: bool = _JSON,
    coverage: Optional[Path] = _COVERAGE,
) -> None:
    """The entry camera's K and dist, and belt_distance_mm from views with the board lying on the belt."""
    import math

    from cellctl.calibration.board import load_board
    from cellctl.config.cameras import load_cameras
    from cellctl.calibration.detection import BoardDetector
    from cellctl.calibration.files import read_model_images, write_cameras
    from cellctl.calibration.model_camera import MAX_AXIS_TILT_DEG, ModelView, calibrate_model_camera
    from cellctl.calibration.report import camera_warnings, coverage_picture
    from cellctl.calibration.views import DropLog, read_view

    out_console = _report(json_out)
    if not (math.isfinite(board_thickness_mm) and 0.0 <= board_thickness_mm < 100.0):
        raise InputError(f"--board-thickness-mm must be in [0, 100), got {board_thickness_mm}")
    detector = BoardDetector(load_board(board))
    cams = load_cameras(cameras)
    entries = read_model_images(images)
    dropped, views = DropLog(), []
    for entry in entries:
        detection, reason = detector.detect(read_view(entry.image, f"{entry.label}: image", cams.model))
        if detection is None:
            dropped.add(entry.label, reason)
        else:
            views.append(ModelView(entry.label, detection, entry.on_belt))
    result = calibrate_model_camera(views, cams, dropped, len(entries), board_thickness_mm)
    size = tuple(cams.model.image_size)
    figures, warnings = camera_warnings("model", [v.detection for v in result.views], size,
                                        list(result.solution.T_cam_board))
    if result.belt_distance_mm is None:
        warnings.append("no view with the board on the belt: belt_distance_mm kept from the cameras file; "
                        "add views with \"on_belt\": true")
    elif result.axis_tilt_deg > MAX_AXIS_TILT_DEG:
        warnings.append(f"the model camera's optical axis is {result.axis_tilt_deg:.2f} deg off the belt normal "
                        f"(the vision contract assumes 0, at most {MAX_AXIS_TILT_DEG:g}): level the camera")
    new = result.cameras(cams)
    if coverage is not None:
        write_image(coverage, coverage_picture([("model", size, [v.detection for v in result.views])]))
    write_cameras(out, new, _header("model", images, len(result.views), result.rms_px))

    _views_table(out_console, "model camera calibration: reprojection per view", [v.label for v in result.views],
                 {"model": result.view_rms}, dropped)
    intr = result.solution.intrinsics
    _say(out_console, f"model: fx {intr[0]:.2f}, fy {intr[1]:.2f}, cx {intr[2]:.2f}, cy {intr[3]:.2f} px; "
         f"dist {', '.join(f'{v:.5f}' for v in intr[4:])}; RMS {result.rms_px:.3f} px")
    if result.belt_distance_mm is not None:
        _say(out_console, f"belt_distance_mm {result.belt_distance_mm:.2f} (spread {result.belt_distance_spread_mm:.2f} "
             f"mm over {sum(v.on_belt for v in result.views)} on-belt views), optical axis "
             f"{result.axis_tilt_deg:.2f} deg off the belt normal, {result.belt_mm_per_px:.4f} mm/px on the belt")
    _finish(out_console, warnings, out)
    if json_out:
        emit_json({
            "rms_px": result.rms_px, "views_used": len(result.views), "views_dropped": len(dropped),
            "dropped": [d.as_dict() for d in dropped.items],
            "K": new.model.K, "dist": new.model.dist, "belt_distance_mm": new.model.belt_distance_mm,
            "belt_distance_measured": result.belt_distance_mm is not None,
            "belt_distance_spread_mm": result.belt_distance_spread_mm, "axis_tilt_deg": result.axis_tilt_deg,
            "views": [{"view": v.label, "rms_px": float(r), "on_belt": v.on_belt}
                      for v, r in zip(result.views, result.view_rms)],
            "coverage": figures, "warnings": warnings, "out": str(out),
        })


@calibrate_app.command("plan")
def plan(
    board: Path = _BOARD,
    cameras: Path = _CAMERAS,
    board_xyz: str = typer.Option(..., "--board-xyz", help="Centre of the board's face lying on the belt, base frame mm: x,y,z."),
    board_yaw_deg: float = typer.Option(0.0, "--board-yaw-deg", help="Angle of the board's x axis from base x, about base z."),
    near_joints: str = typer.Option("0,-26.5,0,-66.2,-180,87.4,0", "--near-joints",
                                    help="Seven joint angles (deg) the first IK starts from (the observation posture)."),
    max_tilt_deg: float = typer.Option(35.0, "--max-tilt-deg", help="Largest tilt of the hand off the board's normal."),
    arm_config: Optional[Path] = typer.Option(None, "--arm-config", help="Arm file (config/arm.yaml layout)."),
    out: Path = typer.Option(..., "--out", help="JSONL to write: one planned pose per line."),
    json_out: bool = _JSON,
) -> None:
    """Arm poses for calibrate hand-eye over a board on the belt: reachable, safe, the board in both images."""
    import json
    import math

    import numpy as np

    from cellctl.calibration.board import load_board
    from cellctl.config.cameras import load_cameras
    from cellctl.calibration.poses import board_lying_face_up, plan_hand_eye_poses
    from cellctl.calibration.report import hand_motion_warnings
    from cellctl.cli.common import parse_floats
    from cellctl.kinematics.config import load_arm_config
    from cellctl.kinematics.ik import Pa10Kinematics
    from cellctl.motion.workspace import Workspace

    out_console = _report(json_out)

    def numbers(text: str, count: int, name: str) -> np.ndarray:
        try:
            return np.array(parse_floats(text, count, name))
        except typer.BadParameter as err:   # one line, like every other bad input here
            raise InputError(err.message) from err

    centre = numbers(board_xyz, 3, "--board-xyz")
    if not (math.isfinite(board_yaw_deg) and math.isfinite(max_tilt_deg) and 0.0 <= max_tilt_deg <= 60.0):
        raise InputError(f"--max-tilt-deg must be in [0, 60] and --board-yaw-deg finite, got {max_tilt_deg}, "
                         f"{board_yaw_deg}")
    board_cfg = load_board(board)
    cams = load_cameras(cameras)
    kin = Pa10Kinematics(load_arm_config(arm_config))
    near = np.radians(numbers(near_joints, 7, "--near-joints"))
    if not kin.within_limits(near):
        raise InputError("--near-joints: outside the joint limits")
    T_base_board = board_lying_face_up(board_cfg, centre, board_yaw_deg)
    poses, left_out = plan_hand_eye_poses(kin, Workspace(kin), cams, board_cfg, T_base_board, near,
                                          max_tilt_deg=max_tilt_deg)
    from cellctl.calibration.hand_eye import MIN_HAND_EYE_PAIRS

    if len(poses) < MIN_HAND_EYE_PAIRS:
        raise InputError(f"calibrate plan: {len(poses)} usable pose(s), at least {MIN_HAND_EYE_PAIRS} needed"
                         + (f"; first left out: {left_out[0]}" if left_out else ""))
    figures, warnings = hand_motion_warnings(np.array([p.T_base_hand for p in poses]))
    lines = [json.dumps({"pose": i + 1, "joints_deg": np.round(np.degrees(p.joints_rad), 6).tolist(),
                         "T_base_flange": _rounded(p.T_base_flange, 9), "tilt_deg": p.tilt_deg, "turn_deg": p.turn_deg})
             for i, p in enumerate(poses)]
    try:
        out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as err:
        raise InputError(f"--out {out}: cannot write ({err.strerror or err})") from err
    for reason in left_out:
        _say(out_console, f"left out {reason}")
    _say(out_console, f"{len(poses)} poses planned, {len(left_out)} left out; the hand turns up to "
         f"{figures['max_rotation_deg']:.1f} deg, {figures['second_axis_rms_deg']:.1f} deg RMS about a second axis")
    _finish(out_console, warnings, out)
    if json_out:
        emit_json({"poses": len(poses), "left_out": left_out, "T_base_board": _rounded(T_base_board, 9),
                   "hand": figures, "warnings": warnings, "out": str(out)})


# How often the CLI reads the run's progress (the daemon's status), s.
POLL_S = 0.5


def _change_table(out, change: dict) -> None:
    from rich.table import Table

    table = Table(title="change against the current cameras file")
    for column in ("", "old", "new", "change"):
        table.add_column(column, justify="right")
    for side in ("left", "right"):
        entry = change[side]
        for name in ("fx", "fy", "cx", "cy"):
            v = entry[name]
            pct = f" ({v['change_pct']:+.3f} %)" if "change_pct" in v else ""
            table.add_row(f"{side} {name} px", f"{v['old']:.2f}", f"{v['new']:.2f}", f"{v['change']:+.2f}{pct}")
        pose = entry["T_hand_cam"]
        table.add_row(f"{side} T_hand_cam", "", "", f"{pose['rotation_deg']:.3f} deg, {pose['translation_mm']:.2f} mm")
    rig = change["rig"]
    table.add_row("rig T_L_R", "", "", f"{rig['rotation_deg']:.3f} deg, {rig['translation_mm']:.2f} mm")
    table.add_row("baseline mm", f"{rig['baseline_mm']['old']:.2f}", f"{rig['baseline_mm']['new']:.2f}",
                  f"{rig['baseline_mm']['new'] - rig['baseline_mm']['old']:+.2f}")
    out.print(table)


@calibrate_app.command("run")
def run_on_cell(
    board: Path = _BOARD,
    board_xyz: str = typer.Option(..., "--board-xyz", help="Centre of the board lying on the belt, base frame mm: x,y,z."),
    board_yaw_deg: float = typer.Option(0.0, "--board-yaw-deg", help="Angle of the board's x axis from base x, about base z."),
    max_tilt_deg: float = typer.Option(35.0, "--max-tilt-deg", help="Largest tilt of the hand off the board's normal."),
    poses: int = typer.Option(12, "--poses", help="How many of the planned poses to take (spread over them), 4-60."),
    settle_s: float = typer.Option(0.3, "--settle-s", help="Seconds at rest before each pair is taken."),
    yes: bool = typer.Option(False, "--yes", help="Install the result without asking."),
    timeout_s: float = typer.Option(1800.0, "--timeout", help="Seconds to wait for the run's result."),
    json_out: bool = _JSON,
    socket: Optional[str] = SocketOption,
) -> None:
    """Calibrate the hand cameras on the cell (Maintenance mode, group cellctl-maint).

    The daemon moves the arm over the board lying on the belt, takes a pair and the flange pose at each
    planned pose, runs stereo, hand-eye and a joint refinement, shows the change against the current
    file, and installs the new cameras.yaml when you confirm (--yes or the prompt; the old one kept).
    """
    import math
    import sys
    import time

    from cellctl.calibration.board import load_board
    from cellctl.cell.calibration_run import FINAL
    from cellctl.cli.common import parse_floats
    from cellctl.daemon.client import CommandFailedError, ControlClient, socket_path

    out = _report(json_out)
    try:
        centre = parse_floats(board_xyz, 3, "--board-xyz")
    except typer.BadParameter as err:
        raise InputError(err.message) from err
    if not (4 <= poses <= 60):
        raise InputError(f"--poses must be in [4, 60], got {poses}")
    if not all(math.isfinite(v) for v in (board_yaw_deg, max_tilt_deg, settle_s, timeout_s)) \
            or not 0 <= max_tilt_deg <= 60 or not 0 <= settle_s <= 10 or timeout_s <= 0:
        raise InputError("--max-tilt-deg must be in [0, 60], --settle-s in [0, 10], --timeout positive and "
                         "--board-yaw-deg finite")
    board_cfg = load_board(board)
    request = {"cmd": "calibrate_run", "board": board_cfg.model_dump(), "board_xyz_mm": centre,
               "board_yaw_deg": board_yaw_deg, "max_tilt_deg": max_tilt_deg, "poses": poses, "settle_s": settle_s}
    with ControlClient(socket_path(socket)) as client:
        reply = client.call(request)
        run_id = reply.get("run")
        _say(out, f"calibrate run {run_id}: serial {reply.get('serial')} accepted")
        seen, deadline = 0, time.monotonic() + timeout_s
        while True:
            calibration = client.call({"cmd": "status"})["status"].get("calibration") or {}
            if calibration.get("run") != run_id:
                raise CommandFailedError(f"calibrate run {run_id}: the daemon reports no such run "
                                         f"(it restarted?): {calibration.get('run')}")
            events = calibration.get("events") or []
            for line in events[seen:]:
                _say(out, line)
            seen = len(events)
            if calibration.get("state") in FINAL:
                break
            if time.monotonic() > deadline:
                raise CommandFailedError(f"calibrate run {run_id}: no result after {timeout_s:g} s "
                                         f"({calibration.get('state')}); `cellctl status --json` shows it")
            time.sleep(POLL_S)
        if calibration["state"] == "failed":
            raise CommandFailedError(f"calibrate run {run_id} failed: {calibration.get('error')}")
        result = calibration["result"]
        stereo, hand_eye = result["stereo"], result["hand_eye"]
        _say(out, f"stereo RMS {stereo['rms_px']:.3f} px (left {stereo['left_rms_px']:.3f}, right "
             f"{stereo['right_rms_px']:.3f}); baseline {stereo['baseline_mm']:.2f} mm; hand-eye RMS "
             f"{hand_eye['rms_px']:.3f} px, board pose spread {hand_eye['rotation_residual_deg']:.3f} deg, "
             f"{hand_eye['translation_residual_mm']:.2f} mm; {result['pairs_used']} pairs used of "
             f"{result['poses']} poses")
        for item in result["dropped"]:
            _say(out, f"dropped {item['pair']}: {item['reason']}")
        for warning in result["warnings"]:
            _say(out, f"warning: {warning}")
        _change_table(out, result["change"])
        _say(out, f"candidate: {calibration['candidate']} (images and pairs.jsonl in {calibration['folder']})")
        install = yes
        if not yes and not json_out and sys.stdin.isatty():
            install = typer.confirm(f"Install it as {calibration['cameras_file']} (the old file is kept)?",
                                    default=False)
        installed = None
        if install:
            installed = client.call({"cmd": "calibrate_install", "run": run_id})["installed"]
            _say(out, f"installed {installed['cameras_file']}; the previous file kept as {installed['backup']}; "
                 f"it applies {installed['applies']}")
        else:
            _say(out, f"not installed; install it later with `cellctl calibrate install {run_id}`")
    if json_out:
        emit_json({"run": run_id, "state": "installed" if installed else "done", "result": result,
                   "candidate": calibration["candidate"], "folder": calibration["folder"],
                   "cameras_file": calibration["cameras_file"], "installed": installed})


@calibrate_app.command("install")
def install_run(
    run: str = typer.Argument(..., metavar="RUN", help="The run's id (cal-...), as `calibrate run` printed it."),
    json_out: bool = _JSON,
    socket: Optional[str] = SocketOption,
) -> None:
    """Install the cameras.yaml of a finished `calibrate run` (the old file kept as a backup, audited)."""
    from cellctl.daemon.client import ControlClient, socket_path

    with ControlClient(socket_path(socket)) as client:
        installed = client.call({"cmd": "calibrate_install", "run": run})["installed"]
    if json_out:
        emit_json(installed)
        return
    _say(console, f"installed {installed['cameras_file']}; the previous file kept as {installed['backup']}; "
         f"it applies {installed['applies']}")


def register(app: typer.Typer) -> None:
    app.add_typer(calibrate_app, name="calibrate")
