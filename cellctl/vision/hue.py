"""Hue as an angle: OpenCV's 8-bit hue (0–179, degrees / 2) and circular statistics in degrees."""

from __future__ import annotations

import numpy as np


def hue_degrees(hsv: np.ndarray) -> np.ndarray:
    """OpenCV 8-bit hue (0–179) → degrees (0–358) as float32."""
    return hsv[..., 0].astype(np.float32) * 2.0


def circular_difference_deg(a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
    """|a − b| on the hue circle, in [0, 180].

    >>> float(circular_difference_deg(np.float32(350.0), 10.0))
    20.0
    """
    d = np.abs(np.asarray(a, dtype=np.float32) - np.float32(b)) % 360.0
    return np.minimum(d, 360.0 - d)


def circular_mean_deg(hue_deg: np.ndarray) -> float:
    """Mean of angles (degrees): atan2 of the mean unit vector.

    >>> round(circular_mean_deg(np.array([350.0, 10.0])), 6) % 360
    0.0
    """
    rad = np.radians(np.asarray(hue_deg, dtype=np.float64))
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)
