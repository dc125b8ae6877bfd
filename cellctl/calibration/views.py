"""The pairs a calibration works on, and the rule that drops outlier views.

A view whose reprojection RMS after the joint refinement is more than
``OUTLIER_FACTOR`` times the median of all views (and above
``OUTLIER_FLOOR_PX``) is dropped with its RMS as the reason, and the
refinement runs again without it — a view that does not fit the others (a
mis-read corner, a blurred or not simultaneous pair, a wrong flange pose)
would otherwise pull every parameter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellctl.calibration.detection import BoardDetection
from cellctl.errors import InputError

OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.5
MAX_OUTLIER_ROUNDS = 3


@dataclass(frozen=True)
class PairDetections:
    """The board found in both images of one pair (``label`` names its line)."""

    label: str
    left: BoardDetection
    right: BoardDetection
    T_base_flange: np.ndarray | None = None


@dataclass
class Dropped:
    label: str
    reason: str

    def as_dict(self) -> dict:
        return {"pair": self.label, "reason": self.reason}


@dataclass
class DropLog:
    """The pairs left out and why, in the order they were dropped."""

    items: list[Dropped] = field(default_factory=list)

    def add(self, label: str, reason: str) -> None:
        self.items.append(Dropped(label, reason))

    def __len__(self) -> int:
        return len(self.items)

    def summary(self, limit: int = 3) -> str:
        shown = "; ".join(f"{d.label}: {d.reason}" for d in self.items[:limit])
        more = f"; and {len(self.items) - limit} more" if len(self.items) > limit else ""
        return shown + more


class ReprojectionRMS:
    """RMS figures of a result whose ``solution`` has ``residuals_left`` and ``residuals_right`` (N, 2) px."""

    solution: object

    @staticmethod
    def _rms(*residuals: np.ndarray) -> float:
        both = np.concatenate(residuals)
        return float(np.sqrt(np.mean((both ** 2).sum(axis=1))))

    @property
    def left_rms_px(self) -> float:
        return self._rms(self.solution.residuals_left)

    @property
    def right_rms_px(self) -> float:
        return self._rms(self.solution.residuals_right)

    @property
    def rms_px(self) -> float:
        """Over the corners of both cameras."""
        return self._rms(self.solution.residuals_left, self.solution.residuals_right)


def outliers(rms: dict[str, np.ndarray]) -> list[tuple[int, str]]:
    """Indices of outlier views with the reason, by the rule of this module;
    ``rms`` holds each image's RMS per view, by camera name."""
    names = list(rms)
    stacked = np.array([rms[name] for name in names])
    worst = stacked.max(axis=0)
    median = float(np.median(worst))
    limit = max(OUTLIER_FACTOR * median, OUTLIER_FLOOR_PX)
    found = []
    for i in np.flatnonzero(worst > limit):
        side = names[int(np.argmax(stacked[:, i]))]
        found.append((int(i), f"outlier: reprojection RMS {worst[i]:.2f} px in the {side} image "
                               f"(limit {limit:.2f} px, {OUTLIER_FACTOR:g} x the median {median:.2f} px)"))
    return found


def refine_without_outliers(command: str, pairs: list, minimum: int, total: int, dropped: DropLog, refine):
    """Solve, drop the outlier views, solve again (at most MAX_OUTLIER_ROUNDS times).

    ``refine(kept, previous)`` solves over ``pairs[i] for i in kept`` and
    returns (solution, {camera name: RMS per kept view}); ``previous`` is None
    the first time, then (the last solution, the positions in it of the views
    still kept), for the next start.  Returns (kept, solution, RMS by camera).
    """
    kept = list(range(len(pairs)))
    previous = None
    for round_ in range(MAX_OUTLIER_ROUNDS + 1):
        solution, rms = refine(kept, previous)
        bad = outliers(rms) if round_ < MAX_OUTLIER_ROUNDS else []
        if not bad:
            break
        for position, reason in bad:
            dropped.add(pairs[kept[position]].label, reason)
        bad_positions = {position for position, _ in bad}
        positions = [j for j in range(len(kept)) if j not in bad_positions]
        kept = [kept[j] for j in positions]
        previous = (solution, positions)
        require_pairs(command, len(kept), minimum, total, dropped)
    return kept, solution, rms


def require_pairs(command: str, usable: int, minimum: int, total: int, dropped: DropLog) -> None:
    """InputError naming the minimum when fewer than ``minimum`` pairs are usable."""
    if usable >= minimum:
        return
    why = f"; dropped {len(dropped)}: {dropped.summary()}" if len(dropped) else ""
    raise InputError(f"calibrate {command}: {usable} usable pair(s) of {total}, at least {minimum} needed{why}")


def read_view(path, what: str, camera):
    """One image (read bounded by cellctl.vision.io), checked against ``camera.image_size``."""
    from cellctl.vision.io import read_image

    image = read_image(path, what)
    height, width = image.shape[:2]
    if [width, height] != list(camera.image_size):
        raise InputError(f"{what} {path} is {width} x {height} pixels, "
                         f"cameras file says {camera.image_size[0]} x {camera.image_size[1]}")
    return image


def detect_pairs(entries, detector, cams, dropped: DropLog) -> list[PairDetections]:
    """Read each pair's two images (one pair in memory at a time), check their
    size against ``cams`` and find the board; a pair where it is not found in
    both images goes to ``dropped``.  A missing or unreadable image, or one of
    the wrong size, is an InputError (bad input, not a bad view)."""
    found: list[PairDetections] = []
    for entry in entries:
        detections = []
        for side, path, camera in (("left", entry.left, cams.left), ("right", entry.right, cams.right)):
            detection, reason = detector.detect(read_view(path, f"{entry.label}: {side} image", camera))
            detections.append((side, detection, reason))
        missing = [f"{reason} in the {side} image" for side, detection, reason in detections if detection is None]
        if missing:
            dropped.add(entry.label, "; ".join(missing))
            continue
        found.append(PairDetections(entry.label, detections[0][1], detections[1][1], entry.T_base_flange))
    return found
