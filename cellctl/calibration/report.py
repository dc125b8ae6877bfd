"""What a person needs to judge a calibration: coverage, tilt variety, warnings, a picture.

- **Coverage**: each image is cut into a COVERAGE_GRID × COVERAGE_GRID grid; a
  cell is covered when a corner of a used view fell in it.  Distortion is
  fitted from where the corners were, so empty cells, above all the image's
  corners, leave k1, k2, k3 and the principal point unsupported there.
- **Tilt variety**: the focal length is only separated from the board's
  distance by views tilted away from the camera (Zhang 2000); tilts about one
  axis alone leave the other focal length and principal point coordinate weak.
  Each view's tilt is the rotation taking the optical axis onto the board's
  normal, as a 2-D vector (about the image x and y axes).
- **Hand motion** (hand–eye): AX = XB needs rotations about at least two
  non-parallel axes (Tsai & Lenz 1989).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from cellctl.calibration.detection import BoardDetection
from cellctl.calibration.geometry import invert

COVERAGE_GRID = 4
MIN_COVERAGE = 0.75       # of the grid cells
MIN_MAX_TILT_DEG = 20.0   # the most tilted view
MIN_TILT_SPREAD_DEG = 8.0  # RMS tilt about the weaker of the two image axes
MIN_HAND_ROTATION_DEG = 10.0
MIN_SECOND_AXIS_DEG = 5.0

_CORNER_CELLS = {"top-left": (0, 0), "top-right": (0, -1), "bottom-left": (-1, 0), "bottom-right": (-1, -1)}


def coverage_grid(detections: list[BoardDetection], image_size: tuple[int, int]) -> np.ndarray:
    """(grid, grid) corner counts per cell (row = image v)."""
    width, height = image_size
    counts = np.zeros((COVERAGE_GRID, COVERAGE_GRID), int)
    for d in detections:
        col = np.clip((d.image_points[:, 0] / width * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
        row = np.clip((d.image_points[:, 1] / height * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
        np.add.at(counts, (row, col), 1)
    return counts


def tilt_vectors_deg(T_cam_board: list[np.ndarray]) -> np.ndarray:
    """(n, 2) tilt of each view's board (degrees about the camera's x and y axes)."""
    tilts = []
    for T in T_cam_board:
        normal = T[:3, 2] * np.sign(T[2, 2] or 1.0)      # the board normal, pointing away from the camera
        axis = np.cross([0.0, 0.0, 1.0], normal)
        angle = math.degrees(math.atan2(np.linalg.norm(axis), normal[2]))
        axis_2d = axis[:2] / (np.linalg.norm(axis[:2]) or 1.0)
        tilts.append(axis_2d * angle)
    return np.array(tilts)


def camera_warnings(name: str, detections: list[BoardDetection], image_size: tuple[int, int],
                    T_cam_board: list[np.ndarray]) -> tuple[dict, list[str]]:
    """The coverage and tilt figures of one camera, and warnings saying what views to add."""
    counts = coverage_grid(detections, image_size)
    covered = float(np.mean(counts > 0))
    empty_corners = [label for label, (r, c) in _CORNER_CELLS.items() if counts[r, c] == 0]
    tilts = tilt_vectors_deg(T_cam_board)
    magnitudes = np.linalg.norm(tilts, axis=1)
    max_tilt = float(magnitudes.max()) if len(tilts) else 0.0
    spread = np.sqrt(np.linalg.eigvalsh(tilts.T @ tilts / max(len(tilts), 1))) if len(tilts) else np.zeros(2)
    weak_axis_deg = float(spread.min())
    warnings = []
    if empty_corners:
        warnings.append(f"{name} camera: no corners in the {', '.join(empty_corners)} corner of the image: "
                        f"fill the corners of the image")
    elif covered < MIN_COVERAGE:
        warnings.append(f"{name} camera: corners cover {covered:.0%} of the image's {COVERAGE_GRID}x{COVERAGE_GRID} "
                        f"cells (want {MIN_COVERAGE:.0%}): fill the corners of the image")
    if max_tilt < MIN_MAX_TILT_DEG:
        warnings.append(f"{name} camera: the most tilted view is {max_tilt:.0f} deg off facing the camera "
                        f"(want {MIN_MAX_TILT_DEG:.0f}-40 deg): tilt the board more")
    elif weak_axis_deg < MIN_TILT_SPREAD_DEG:
        warnings.append(f"{name} camera: the board was tilted about one axis only (RMS {weak_axis_deg:.1f} deg "
                        f"about the other, want {MIN_TILT_SPREAD_DEG:.0f}): tilt the board more, "
                        f"about both image axes")
    figures = {"coverage": round(covered, 3), "max_tilt_deg": round(max_tilt, 1),
               "tilt_rms_weak_axis_deg": round(weak_axis_deg, 1)}
    return figures, warnings


def hand_motion_warnings(T_base_hand: np.ndarray) -> tuple[dict, list[str]]:
    """How much, and about how many axes, the hand turned between pairs."""
    from scipy.spatial.transform import Rotation

    relative = [invert(T_base_hand[0]) @ T for T in T_base_hand[1:]]
    vectors = np.degrees(Rotation.from_matrix(np.array([T[:3, :3] for T in relative])).as_rotvec())
    largest = float(np.linalg.norm(vectors, axis=1).max()) if len(vectors) else 0.0
    singular = np.linalg.svd(vectors, compute_uv=False) / math.sqrt(max(len(vectors), 1)) if len(vectors) else [0, 0]
    second = float(singular[1]) if len(singular) > 1 else 0.0
    warnings = []
    if largest < MIN_HAND_ROTATION_DEG:
        warnings.append(f"hand: the largest rotation between pairs is {largest:.1f} deg "
                        f"(want {MIN_HAND_ROTATION_DEG:.0f}+): tilt the hand more between pairs")
    elif second < MIN_SECOND_AXIS_DEG:
        warnings.append(f"hand: the hand turned about one axis only (RMS {second:.1f} deg about a second, "
                        f"want {MIN_SECOND_AXIS_DEG:.0f}): tilt the hand about two different axes")
    return {"max_rotation_deg": round(largest, 1), "second_axis_rms_deg": round(second, 1)}, warnings


def coverage_picture(cameras: list[tuple[str, tuple[int, int], list[BoardDetection]]]) -> np.ndarray:
    """Where the corners fell: one panel per camera, side by side, a colour per
    view, the coverage grid drawn over it."""
    panels = []
    for name, (width, height), detections in cameras:
        panel = np.full((height, width, 3), 40, np.uint8)
        counts = coverage_grid(detections, (width, height))
        for r in range(COVERAGE_GRID):
            for c in range(COVERAGE_GRID):
                if counts[r, c] == 0:
                    x0, y0 = c * width // COVERAGE_GRID, r * height // COVERAGE_GRID
                    x1, y1 = (c + 1) * width // COVERAGE_GRID, (r + 1) * height // COVERAGE_GRID
                    panel[y0:y1, x0:x1] = (30, 30, 90)   # an empty cell, dark red
        for k in range(1, COVERAGE_GRID):
            cv2.line(panel, (k * width // COVERAGE_GRID, 0), (k * width // COVERAGE_GRID, height - 1), (90, 90, 90), 1)
            cv2.line(panel, (0, k * height // COVERAGE_GRID), (width - 1, k * height // COVERAGE_GRID), (90, 90, 90), 1)
        for i, d in enumerate(detections):
            hue = int(180 * i / max(len(detections), 1))
            colour = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0].tolist()
            for u, v in d.image_points:
                cv2.circle(panel, (int(round(u)), int(round(v))), 2, colour, -1, cv2.LINE_AA)
        cv2.putText(panel, f"{name}: {len(detections)} views, {np.mean(counts > 0):.0%} of cells",
                    (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.rectangle(panel, (0, 0), (width - 1, height - 1), (200, 200, 200), 1)
        panels.append(panel)
    height = max(p.shape[0] for p in panels)
    padded = [cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 4, cv2.BORDER_CONSTANT, value=(0, 0, 0)) for p in panels]
    return np.hstack(padded)


def camera_change(old, new) -> dict:
    """What a new cameras.yaml changes in the hand cameras against ``old`` (both
    :class:`~cellctl.config.cameras.CamerasConfig`): per camera fx, fy, cx, cy (old, new,
    change; the focal lengths also in %), the pose on the hand (rotation ° and translation mm
    of T_hand_cam_old⁻¹ · T_hand_cam_new), and the rig: the baseline and the right camera's
    pose relative to the left.

    >>> from cellctl.config.cameras import load_cameras
    >>> cams = load_cameras("config/cameras.yaml")
    >>> change = camera_change(cams, cams)
    >>> change["left"]["fx"], change["rig"]["rotation_deg"]
    ({'old': 820.0, 'new': 820.0, 'change': 0.0, 'change_pct': 0.0}, 0.0)
    """
    from cellctl.calibration.geometry import rotation_angle_deg

    def pose_change(T_old: np.ndarray, T_new: np.ndarray) -> dict:
        D = invert(T_old) @ T_new
        return {"rotation_deg": round(rotation_angle_deg(D[:3, :3]), 4),
                "translation_mm": round(float(np.linalg.norm(T_new[:3, 3] - T_old[:3, 3])), 4)}

    out: dict = {}
    for side in ("left", "right"):
        a, b = getattr(old, side), getattr(new, side)
        entry = {}
        for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            before, after = float(a.K_array[i, j]), float(b.K_array[i, j])
            entry[name] = {"old": round(before, 4), "new": round(after, 4), "change": round(after - before, 4)}
            if name in ("fx", "fy"):
                entry[name]["change_pct"] = round(100.0 * (after / before - 1.0), 4)
        entry["T_hand_cam"] = pose_change(a.T_hand_cam_array, b.T_hand_cam_array)
        out[side] = entry
    rig_old = invert(old.left.T_hand_cam_array) @ old.right.T_hand_cam_array
    rig_new = invert(new.left.T_hand_cam_array) @ new.right.T_hand_cam_array
    out["rig"] = {**pose_change(rig_old, rig_new),
                  "baseline_mm": {"old": round(float(np.linalg.norm(rig_old[:3, 3])), 4),
                                  "new": round(float(np.linalg.norm(rig_new[:3, 3])), 4)}}
    return out


def calibration_errors(truth, cams) -> dict:
    """How far ``cams`` lies from ``truth`` (both CamerasConfig): the worst focal length
    error of both cameras (%), the worst principal point error (px), and the rig's and the
    left camera's pose on the hand (rotation °, translation mm)."""
    change = camera_change(truth, cams)
    sides = (change["left"], change["right"])
    return {"focal_pct": max(abs(s[k]["change_pct"]) for s in sides for k in ("fx", "fy")),
            "pp_px": max(abs(s[k]["change"]) for s in sides for k in ("cx", "cy")),
            "rig_deg": change["rig"]["rotation_deg"], "rig_mm": change["rig"]["translation_mm"],
            "hand_deg": change["left"]["T_hand_cam"]["rotation_deg"],
            "hand_mm": change["left"]["T_hand_cam"]["translation_mm"]}
