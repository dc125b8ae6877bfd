"""Pictures for people: the found model over both images, and fitness plots
like Figs. 13–14 of the cloth paper (OpenCV drawing only, no matplotlib)."""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.vision.fitness import ImageFeatures, StereoScorer
from cellctl.vision.poses import pose4_to_matrix, wrap_deg
from cellctl.vision.refine import scaled_matrices


def overlay(scorer: StereoScorer, left: np.ndarray, right: np.ndarray, pose, scale: float, found: bool) -> np.ndarray:
    """Both images side by side with S_in (dots), S_out (small dots) and the outline projected."""
    T = scaled_matrices(np.array([[pose[0], pose[1], pose[2], pose[3], 1.0]]), pose[2] / scale)[0]
    colour_in = (0, 255, 255) if found else (0, 0, 255)
    panels = []
    outline = scorer.model.outline_mm.astype(np.float32)
    for image, camera, T_cam_hand in zip((left, right), scorer.cameras, scorer.T_cam_hand):
        canvas = image.copy()
        T_cam = np.matmul(T_cam_hand, T)
        uv, visible = camera.project(scorer.points, T_cam)
        for k, ((u, v), ok) in enumerate(zip(uv[0], visible[0])):
            if ok and k % 3 == 0:
                inner = k < scorer.n_inner
                cv2.circle(canvas, (int(round(u)), int(round(v))), 1 if inner else 0, colour_in if inner else (255, 0, 255), -1)
        ring, _ = camera.project(outline, T_cam)
        cv2.polylines(canvas, [np.round(ring[0]).astype(np.int32)], True, colour_in, 1, cv2.LINE_AA)
        panels.append(canvas)
    height = max(p.shape[0] for p in panels)
    panels = [cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 0, cv2.BORDER_CONSTANT) for p in panels]
    out = np.hstack(panels)
    text = f"x {pose[0]:.1f}  y {pose[1]:.1f}  z {pose[2]:.1f} mm  theta {pose[3]:.1f} deg  {'found' if found else 'NOT found'}"
    cv2.rectangle(out, (0, 0), (out.shape[1], 32), (0, 0, 0), -1)
    cv2.putText(out, text, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def model_photo(photo: np.ndarray, model) -> np.ndarray:
    """The entry camera's photo with the photo model drawn on it: S_in (dots), S_out
    (small magenta dots) and Σ_M's origin (a cross), in the colours of :func:`overlay`."""
    canvas = photo.copy()
    for dots, colour, radius in ((model.inner, (0, 255, 255), 1), (model.outer, (255, 0, 255), 0)):
        for u, v in np.round(dots.uv).astype(np.int32):
            cv2.circle(canvas, (int(u), int(v)), radius, colour, -1)
    origin = (int(round(model.origin_px[0])), int(round(model.origin_px[1])))
    cv2.drawMarker(canvas, origin, (0, 255, 0), cv2.MARKER_CROSS, 24, 2)
    text = f"S_in {len(model.inner)} dots  S_out {len(model.outer)} dots  origin ({origin[0]}, {origin[1]}) px"
    cv2.rectangle(canvas, (0, 0), (canvas.shape[1], 32), (0, 0, 0), -1)
    cv2.putText(canvas, text, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def fitness_maps(scorer: StereoScorer, features: tuple[ImageFeatures, ImageFeatures], pose, *,
                 span_mm: float = 40.0, steps: int = 81) -> dict:
    """Eq. 5 on an x–y grid around ``pose`` (z, θ fixed) and over θ ∈ (−180, 180] (x, y, z fixed)."""
    offsets = np.linspace(-span_mm, span_mm, steps)
    xx, yy = np.meshgrid(pose[0] + offsets, pose[1] + offsets)
    grid = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, pose[2]), np.full(xx.size, pose[3])])
    xy = np.concatenate([scorer.hue_fitness(pose4_to_matrix(chunk), features) for chunk in np.array_split(grid, 27)])
    thetas = np.linspace(-179.5, 180.0, 720)
    around = np.column_stack([np.full(720, pose[0]), np.full(720, pose[1]), np.full(720, pose[2]), thetas])
    theta_fitness = scorer.hue_fitness(pose4_to_matrix(around), features)
    return {"x_mm": pose[0] + offsets, "y_mm": pose[1] + offsets, "xy": xy.reshape(steps, steps),
            "theta_deg": thetas, "theta": theta_fitness}


def plot_fitness(maps: dict, pose, title: str = "") -> np.ndarray:
    """An x–y heat map (Fig. 13 style) and a θ curve (Fig. 14 style) side by side, 1100×520 px."""
    panel = np.full((520, 1100, 3), 255, np.uint8)
    xy = maps["xy"]
    low, high = float(xy.min()), float(xy.max())
    norm = ((xy - low) / max(high - low, 1e-9) * 255).astype(np.uint8)
    heat = cv2.applyColorMap(cv2.resize(norm, (400, 400), interpolation=cv2.INTER_NEAREST), cv2.COLORMAP_JET)
    panel[60:460, 70:470] = heat
    x, y = maps["x_mm"], maps["y_mm"]
    font = cv2.FONT_HERSHEY_SIMPLEX
    black = (0, 0, 0)
    cv2.putText(panel, f"F(x, y) at z={pose[2]:.1f} mm, theta={pose[3]:.1f} deg", (70, 45), font, 0.5, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"x {x[0]:.0f}..{x[-1]:.0f} mm", (200, 485), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"y {y[0]:.0f}", (5, 70), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"y {y[-1]:.0f}", (5, 460), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"F {low:.0f}..{high:.0f}", (330, 485), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.drawMarker(panel, (270, 260), (255, 255, 255), cv2.MARKER_CROSS, 14, 2)
    # θ curve
    left, top, width, height = 560, 60, 500, 400
    cv2.rectangle(panel, (left, top), (left + width, top + height), black, 1)
    f = maps["theta"]
    fl, fh = float(f.min()), float(f.max())
    px = left + (maps["theta_deg"] + 180.0) / 360.0 * width
    py = top + height - (f - fl) / max(fh - fl, 1e-9) * height
    cv2.polylines(panel, [np.column_stack([px, py]).round().astype(np.int32)], False, (200, 0, 0), 1, cv2.LINE_AA)
    marker = left + (wrap_deg(pose[3]) + 180.0) / 360.0 * width
    cv2.line(panel, (int(marker), top), (int(marker), top + height), (0, 0, 255), 1)
    cv2.putText(panel, "F(theta) at the found x, y, z", (left, 45), font, 0.5, black, 1, cv2.LINE_AA)
    cv2.putText(panel, "-180", (left - 15, top + height + 25), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, "180 deg", (left + width - 30, top + height + 25), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"{fh:.0f}", (left - 45, top + 10), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.putText(panel, f"{fl:.0f}", (left - 45, top + height), font, 0.45, black, 1, cv2.LINE_AA)
    if title:
        cv2.putText(panel, title, (70, 20), font, 0.5, black, 1, cv2.LINE_AA)
    return panel
