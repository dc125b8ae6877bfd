"""``cellctl calibrate run`` on the cell: the hand cameras calibrated over a board on the belt.

:class:`CalibrationRuns` (one per cell, :attr:`cellctl.cell.controller.CellController.calibration`)
starts one :class:`CalibrationRun` at a time, in its own thread (``cellctl-calibration``):

1. **plan**: :func:`cellctl.calibration.poses.plan_hand_eye_poses` (the code of
   ``cellctl calibrate plan``) from the current cameras file, the board lying face
   up with its centre at ``board_xyz_mm`` (base frame) turned ``board_yaw_deg``, the
   hand aimed at the centre and at four points around it (:data:`AIMS_MM`), the
   first IK from the arm's current joints; ``poses`` of the planned poses, spread
   evenly over them (every aim and tilt ring keeps a share);
2. **per pose**: the manual joint move (:meth:`cellctl.cell.manual.LinkMotion.move_joints`:
   soft limits, safe volume and homed joints checked over the whole move before
   anything moves; the tool at manual speed), ``settle_s`` at rest, one stereo pair,
   and the flange pose from the forward kinematics of the joints read after the grab
   (the arm at rest: the pose the images were taken at).  The images and the pose go
   to the run's folder as a pairs file of the calibration contract (``pairs.jsonl``,
   ``board.yaml``, ``flange_to_hand.json``): ``cellctl calibrate stereo`` and
   ``hand-eye`` give the same result from them offline.  A pose whose pair cannot be
   grabbed or where the board is not found in both images is dropped with the reason;
3. **calibrate**: ``calibrate stereo`` from the current file, then ``calibrate
   hand-eye`` from its result (the commands' own code), then one joint refinement
   of everything (:func:`cellctl.calibration.hand_eye.refine_jointly`: the views
   are placed by the arm's poses, so they pin down the intrinsics too); the
   candidate ``cameras.yaml`` in the run's folder, its figures (also there, as
   ``result.json``) and the change against the current file (:func:`cellctl.calibration.report.camera_change`).

:meth:`CalibrationRuns.install` puts a finished run's candidate in place of the
current file, once, and only while that file is still the one the run started
from: the current file is first copied to ``<name>.<UTC time>.bak`` beside it, then
the candidate is renamed over it (atomic).  The pick cycle reads cameras.yaml when
the daemon starts: the new calibration applies from the next start.

Rules: Maintenance or Manual mode in a state that allows manual motion (checked at
the start and before every pose), every joint homed, the hand cameras and the
servo link connected, one run at a time.  While a run lasts the controller refuses
the other manual motions and the PackML commands (stop and abort excepted).  An
abort or an E-stop quick-stops the move (the manual motion's rule): the run ends
``failed`` with the reason, nothing is installed.  Progress (one line per step and
per pose) is in :meth:`CalibrationRuns.status`, which the daemon's ``status`` carries.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cellctl.errors import KNOWN_ERRORS, CellError, InputError, SupervisorError
from cellctl.logs import get_logger

log = get_logger("cell.calibration")

#: Progress lines kept per run (the status carries them all).
MAX_EVENTS = 200
#: Real seconds a pose's move may take at most (the motion layer's own timeout, 3 x its
#: duration + 2 s, ends it long before on a running link).
MOVE_WAIT_S = 300.0
#: The arm is at its pose when every joint is this near its goal and this slow (rad, rad/s):
#: the streamed move ends with its last setpoint, the arm a few servo periods later
#: (later still when a loaded machine stalls the simulator).
AT_POSE_RAD = 5e-5
AT_REST_RAD_S = 2e-4
AT_POSE_WAIT_S = 20.0
#: Where the hand aims, off the board's centre in Σ_B (mm): views with the board off the
#: middle of the images separate the principal points from the rig's rotation (on rendered
#: runs of 12 poses the rig's rotation error fell from 0.03-0.13 deg to 0.02-0.07 deg).
AIMS_MM = ((0.0, 0.0), (50.0, 37.5), (-50.0, -37.5), (50.0, -37.5), (-50.0, 37.5))
#: The moves between poses at this fraction of the jog speed: slow enough that a stalled
#: servo cycle on a loaded machine stays inside the following-error window.
MOVE_SPEED_FRACTION = 0.5
#: Grabs of one pose before it is dropped because the arm moved during the grab.
GRAB_TRIES = 3
FINAL = ("done", "failed", "installed")


class RunStopped(SupervisorError):
    """A Stop, Hold or Abort of the machine, or the cell closing, ended the run between poses."""


@dataclass(frozen=True)
class RunRequest:
    """What ``calibrate_run`` asks for (validated by the control API's request)."""

    board: dict[str, Any]
    board_xyz_mm: tuple[float, float, float]
    board_yaw_deg: float = 0.0
    max_tilt_deg: float = 35.0
    poses: int = 12
    settle_s: float = 0.3


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class CalibrationRun:
    """One run (see the module docstring); ``done(ok, reason)`` once when it ends."""

    def __init__(self, run_id: str, request: RunRequest, *, motion: Any, stereo: Any, kin: Any, workspace: Any,
                 cameras_file: Path, folder: Path, require_manual_motion: Callable[[str], None],
                 done: Callable[[bool, str], None]) -> None:
        from cellctl.calibration.board import BoardConfig
        from cellctl.config.cameras import load_cameras
        from cellctl.config.loader import model_from_data

        self.id = run_id
        self.request = request
        self.board = model_from_data(dict(request.board), BoardConfig, source="calibrate_run.board")
        self.motion, self.stereo, self.kin, self.workspace = motion, stereo, kin, workspace
        self.cameras_file = Path(cameras_file)
        self.cameras = load_cameras(self.cameras_file)
        self.cameras_digest = _digest(self.cameras_file)
        self.folder = Path(folder)
        self.require_manual_motion = require_manual_motion
        self._done = done
        self._lock = threading.Lock()
        self.state = "planning"
        self.pose = 0
        self.poses = 0
        self.pairs_captured = 0
        self.error = ""
        self.events: list[str] = []
        self.result: dict[str, Any] | None = None
        self.candidate: Path | None = None
        self.installed: dict[str, Any] | None = None
        self.started = time.monotonic()
        self._cancel = threading.Event()
        self.stop_reason = ""
        self._thread = threading.Thread(target=self._run, name="cellctl-calibration", daemon=True)

    # -- the run's thread --------------------------------------------------------

    def start(self) -> "CalibrationRun":
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self.state not in FINAL

    def stop(self, reason: str) -> None:
        """No next pose (a Stop, Hold or Abort; the cell closing): the run fails with ``reason``.
        The move in progress is the motion layer's to end (an abort quick-stops it)."""
        if not self._cancel.is_set():
            self.stop_reason = reason
            self._cancel.set()

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)

    def _say(self, text: str, **state: Any) -> None:
        with self._lock:
            for key, value in state.items():
                setattr(self, key, value)
            self.events.append(text)
            del self.events[:-MAX_EVENTS]
        log.info("calibration_run", run=self.id, step=text)

    def _run(self) -> None:
        ok, reason = True, ""
        try:
            self._calibrate(self._capture(self._plan()))
        except (*KNOWN_ERRORS, ValueError) as err:
            ok, reason = False, str(err)
        except Exception as err:  # done() must come, whatever broke
            log.error("calibration_run_crashed", run=self.id, error=repr(err))
            ok, reason = False, f"internal error: {type(err).__name__}: {err}"
        if ok:
            self._say(f"done: candidate {self.candidate}; install it with `cellctl calibrate install {self.id}`",
                      state="done")
        else:
            self._say(f"failed: {reason}", state="failed", error=reason)
        try:
            self._done(ok, reason)
        except Exception as err:
            log.error("calibration_done_callback_failed", error=repr(err))

    def _plan(self) -> list:
        from cellctl.calibration.hand_eye import MIN_HAND_EYE_PAIRS
        from cellctl.calibration.poses import board_lying_face_up, plan_hand_eye_poses, spread_evenly

        r = self.request
        self.T_base_board = board_lying_face_up(self.board, r.board_xyz_mm, r.board_yaw_deg)
        near = np.asarray(self.motion.link.positions_rad(), dtype=float)
        planned, left_out = plan_hand_eye_poses(self.kin, self.workspace, self.cameras, self.board,
                                                self.T_base_board, near, max_tilt_deg=r.max_tilt_deg,
                                                aims_mm=AIMS_MM)
        if len(planned) < MIN_HAND_EYE_PAIRS:
            first = f"; first left out: {left_out[0]}" if left_out else ""
            raise InputError(f"calibrate run: {len(planned)} usable pose(s) over the board at "
                             f"{', '.join(f'{v:g}' for v in r.board_xyz_mm)} mm, at least {MIN_HAND_EYE_PAIRS} "
                             f"needed{first}")
        chosen = spread_evenly(planned, r.poses)
        self._say(f"planned {len(planned)} poses ({len(left_out)} candidates left out: out of view, reach or the "
                  f"safe volume), using {len(chosen)}", poses=len(chosen))
        return chosen

    def _capture(self, poses: list) -> list:
        import cv2

        from cellctl.calibration.detection import BoardDetector
        from cellctl.calibration.views import PairDetections

        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "board.yaml").write_text(json.dumps(self.board.model_dump()) + "\n")
        T_flange_hand = self.kin.tool_matrix("hand")
        (self.folder / "flange_to_hand.json").write_text(json.dumps(np.round(T_flange_hand, 9).tolist()) + "\n")
        detector = BoardDetector(self.board)
        found, lines = [], []
        for number, pose in enumerate(poses, start=1):
            label = f"pose {number}/{len(poses)} (tilt {pose.tilt_deg:.0f} deg, turn {pose.turn_deg:+.0f} deg)"
            if self._cancel.is_set():
                raise RunStopped(f"calibrate run stopped before {label}: {self.stop_reason}")
            self.require_manual_motion("calibrate run")
            self._say(f"{label}: moving", state="moving", pose=number)
            self._move(pose, label)
            try:
                left, right, q = self._grab_at_rest(pose, label)
            except RunStopped:
                raise
            except KNOWN_ERRORS as err:
                self._say(f"{label}: dropped: {err}")
                continue
            T_base_flange = self.kin.tool_pose(q, "flange")
            names = (f"pose{number:02d}_left.png", f"pose{number:02d}_right.png")
            for frame, name in zip((left, right), names):
                cv2.imwrite(str(self.folder / name), getattr(frame, "image", frame))
            lines.append(json.dumps({"left": names[0], "right": names[1],
                                     "T_base_flange": np.round(T_base_flange, 9).tolist()}))
            (self.folder / "pairs.jsonl").write_text("\n".join(lines) + "\n")  # a failed run keeps its pairs
            detections = [detector.detect(getattr(frame, "image", frame)) for frame in (left, right)]
            missing = [f"{why} in the {side} image" for side, (d, why) in zip(("left", "right"), detections)
                       if d is None]
            if missing:
                self._say(f"{label}: dropped: {'; '.join(missing)}")
                continue
            found.append(PairDetections(label, detections[0][0], detections[1][0], T_base_flange))
            self._say(f"{label}: pair captured, the board found in both images "
                      f"({len(detections[0][0])} and {len(detections[1][0])} corners)",
                      pairs_captured=len(found))
        return found

    def _grab_at_rest(self, pose, label: str) -> tuple[Any, Any, np.ndarray]:
        """A pair taken with the arm at rest at ``pose``: the joints at the goal and still,
        ``settle_s``, the grab, and the joints read again (the same, or the grab is repeated):
        the flange pose then is the pose the images were taken at."""
        link = self.motion.link
        deadline = time.monotonic() + AT_POSE_WAIT_S
        while True:
            q = np.asarray(link.positions_rad(), dtype=float)
            moving = float(np.max(np.abs(np.asarray(link.velocities_rad_s(), dtype=float))))
            if float(np.max(np.abs(q - pose.joints_rad))) < AT_POSE_RAD and moving < AT_REST_RAD_S:
                break
            if time.monotonic() > deadline:
                raise SupervisorError(f"the arm did not come to rest at the pose within "
                                      f"{AT_POSE_WAIT_S:g} s (off by {np.degrees(np.max(np.abs(q - pose.joints_rad))):.4f} "
                                      f"deg, moving {np.degrees(moving):.4f} deg/s)")
            if self._cancel.wait(0.05):
                raise RunStopped(f"calibrate run stopped at {label}: {self.stop_reason}")
        if self._cancel.wait(self.request.settle_s):
            raise RunStopped(f"calibrate run stopped at {label}: {self.stop_reason}")
        for _ in range(GRAB_TRIES):
            before = np.asarray(link.positions_rad(), dtype=float)
            try:
                left, right = self.stereo.grab_pair()
            except KNOWN_ERRORS as err:
                raise SupervisorError(f"no stereo pair ({err})") from err
            after = np.asarray(link.positions_rad(), dtype=float)
            if float(np.max(np.abs(after - before))) < AT_POSE_RAD:
                return left, right, after
        raise SupervisorError(f"the arm moved during each of {GRAB_TRIES} grabs")

    def _move(self, pose, label: str) -> None:
        ended = threading.Event()
        outcome: dict[str, Any] = {}

        def done(ok: bool, reason: str = "") -> None:
            outcome.update(ok=ok, reason=reason)
            ended.set()

        goal_deg = np.degrees(pose.joints_rad)
        self.motion.move_joints(goal_deg, f"calibrate run: move to {label}", done,
                                max_speed_fraction=MOVE_SPEED_FRACTION)
        if not ended.wait(MOVE_WAIT_S):
            self.motion.abort()
            raise SupervisorError(f"calibrate run: the move to {label} did not end; the arm was stopped")
        if not outcome.get("ok"):
            raise SupervisorError(f"calibrate run: the move to {label} failed: {outcome.get('reason')}")

    def _calibrate(self, pairs: list) -> None:
        from cellctl.calibration.files import write_cameras
        from cellctl.calibration.hand_eye import calibrate_hand_eye, refine_jointly
        from cellctl.calibration.report import camera_change, camera_warnings, hand_motion_warnings
        from cellctl.calibration.stereo import calibrate_stereo
        from cellctl.calibration.views import DropLog

        self._say(f"calibrating from {len(pairs)} pairs: stereo, hand-eye, then both jointly", state="calibrating")
        dropped = DropLog()
        total = self.poses
        stereo = calibrate_stereo(pairs, self.cameras, dropped, total)
        after_stereo = stereo.cameras(self.cameras)
        centre_B = 0.5 * self.board.square_mm * np.array([self.board.squares_x, self.board.squares_y, 0.0])
        hand_eye = calibrate_hand_eye(list(stereo.pairs), after_stereo, self.kin.tool_matrix("hand"), dropped,
                                      total, centre_B)
        new, joint_rms = refine_jointly(hand_eye, after_stereo)
        warnings = []
        sol = stereo.solution
        for side, camera, detections, poses in (
                ("left", self.cameras.left, [p.left for p in stereo.pairs], list(sol.T_L_board)),
                ("right", self.cameras.right, [p.right for p in stereo.pairs],
                 [sol.T_R_L @ T for T in sol.T_L_board])):
            warnings += camera_warnings(side, detections, tuple(camera.image_size), poses)[1]
        warnings += hand_motion_warnings(hand_eye.T_base_hand)[1]
        candidate = self.folder / "cameras.yaml"
        when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        write_cameras(candidate, new, f"Written by 'cellctl calibrate run' ({self.id}) from {len(hand_eye.pairs)} "
                                      f"pairs (stereo RMS {stereo.rms_px:.3f} px, hand-eye RMS "
                                      f"{hand_eye.rms_px:.3f} px, joint RMS {joint_rms:.3f} px), {when}.")
        result = {
            "pairs_used": len(hand_eye.pairs), "pairs_captured": len(pairs), "poses": total,
            "dropped": [d.as_dict() for d in dropped.items],
            "stereo": {"rms_px": stereo.rms_px, "left_rms_px": stereo.left_rms_px,
                       "right_rms_px": stereo.right_rms_px, "baseline_mm": stereo.baseline_mm},
            "hand_eye": {"rms_px": hand_eye.rms_px, "rotation_residual_deg": hand_eye.rotation_residual_deg,
                         "translation_residual_mm": hand_eye.translation_residual_mm,
                         "T_base_board": np.round(hand_eye.solution.T_base_board, 6).tolist()},
            "joint": {"rms_px": joint_rms},
            "warnings": warnings,
            "change": camera_change(self.cameras, new),
            "cameras": new.model_dump(),
        }
        (self.folder / "result.json").write_text(json.dumps(result, indent=1) + "\n")
        with self._lock:
            self.result, self.candidate = result, candidate

    # -- reading -----------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {"run": self.id, "state": self.state, "pose": self.pose, "poses": self.poses,
                    "pairs_captured": self.pairs_captured, "error": self.error, "events": list(self.events),
                    "folder": str(self.folder), "cameras_file": str(self.cameras_file),
                    "candidate": str(self.candidate) if self.candidate else None,
                    "result": self.result, "installed": self.installed,
                    "elapsed_s": round(time.monotonic() - self.started, 1)}


class CalibrationRuns:
    """The cell's calibration runs: start one, read its progress, install its result."""

    def __init__(self, *, motion: Any, stereo: Any, kin: Any, workspace: Any, cameras_file: Path,
                 runs_folder: Path, require_manual_motion: Callable[[str], None]) -> None:
        self.motion, self.stereo, self.kin, self.workspace = motion, stereo, kin, workspace
        self.cameras_file = Path(cameras_file)
        self.runs_folder = Path(runs_folder)
        self.require_manual_motion = require_manual_motion
        self.current: CalibrationRun | None = None
        self._lock = threading.Lock()

    @property
    def running(self) -> bool:
        run = self.current
        return run is not None and run.running

    def start(self, request: RunRequest | dict[str, Any], done: Callable[[bool, str], None]) -> str:
        """Start a run (SupervisorError when one runs or the arm cannot); returns its id."""
        if isinstance(request, dict):
            request = RunRequest(**{**request, "board_xyz_mm": tuple(request["board_xyz_mm"])})
        self.require_manual_motion("calibrate run")
        status = self.motion.status()
        unhomed = [joint for joint, ok in (status.get("homed") or {}).items() if not ok]
        if unhomed or not status.get("homed"):
            raise SupervisorError(f"calibrate run refused: joints not homed ({', '.join(unhomed) or 'no arm'}): "
                                  "`cellctl home --all` first")
        if status.get("motion", "idle") != "idle":
            raise SupervisorError(f"calibrate run refused while the arm moves ({status.get('motion')})")
        with self._lock:
            if self.running:
                raise SupervisorError(f"calibrate run refused: run {self.current.id} is in progress "
                                      f"({self.current.state}); wait for it or `cellctl abort`")
            run_id = "cal-" + datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
            if self.current is not None and self.current.id == run_id:
                run_id += "b"
            try:
                run = CalibrationRun(run_id, request, motion=self.motion, stereo=self.stereo, kin=self.kin,
                                     workspace=self.workspace, cameras_file=self.cameras_file,
                                     folder=self.runs_folder / run_id,
                                     require_manual_motion=self.require_manual_motion, done=done)
            except OSError as err:
                raise SupervisorError(f"calibrate run refused: cannot read {self.cameras_file}: {err}") from err
            self.current = run.start()
        return run_id

    def status(self) -> dict[str, Any] | None:
        run = self.current
        return None if run is None else run.status()

    def install(self, run_id: str) -> dict[str, Any]:
        """The run's candidate in place of the cameras file (see the module docstring);
        returns what was installed, for the reply and the audit record."""
        from cellctl.calibration.files import write_cameras
        from cellctl.config.cameras import load_cameras

        with self._lock:
            run = self.current
            if run is None or run.id != run_id:
                known = f"the last run is {run.id}" if run is not None else "no run since the daemon started"
                raise SupervisorError(f"calibrate install: no run {run_id!r} ({known})")
            if run.state == "installed":
                raise SupervisorError(f"calibrate install: run {run_id} is already installed "
                                      f"(backup {run.installed['backup']})")
            if run.state != "done" or run.candidate is None:
                raise SupervisorError(f"calibrate install: run {run_id} is {run.state}"
                                      + (f" ({run.error})" if run.error else "") + "; only a finished run installs")
            target = self.cameras_file
            try:
                if _digest(target) != run.cameras_digest:
                    raise SupervisorError(f"calibrate install refused: {target} changed since run {run_id} started "
                                          "(its change was computed against the old content): run again")
                stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
                backup = target.with_name(f"{target.name}.{stamp}.bak")
                shutil.copy2(target, backup)
                candidate = load_cameras(run.candidate)
                write_cameras(target, candidate, f"Installed by 'cellctl calibrate install {run_id}' on "
                                                 f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M UTC}; the previous "
                                                 f"file is {backup.name}.")
            except (OSError, CellError) as err:
                if isinstance(err, SupervisorError):
                    raise
                raise SupervisorError(f"calibrate install: {target}: {err}") from err
            change = run.result["change"] if run.result else {}
            installed = {"run": run_id, "cameras_file": str(target), "backup": str(backup),
                         "candidate": str(run.candidate), "change": change,
                         "applies": "from the daemon's next start (the cycle reads cameras.yaml at start-up)"}
            run._say(f"installed as {target}; the previous file kept as {backup}", installed=installed,
                     state="installed")
        log.info("calibration_installed", run=run_id, cameras_file=str(target), backup=str(backup))
        return installed

    def stop(self, reason: str) -> None:
        """A Stop, Hold or Abort of the machine: the running run takes no further pose."""
        run = self.current
        if run is not None and run.running:
            run.stop(reason)

    def close(self, timeout_s: float = 10.0) -> None:
        run = self.current
        if run is not None and run.running:
            run.stop("the cell is closing")
            run.join(timeout_s)
