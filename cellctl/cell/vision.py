"""The cycle's Vision: the supervisor's :class:`PhotoModelVision`, with a second
GA run (another seed) before an item is declared not found, and θ modulo a
half turn.

The GA (cloth paper, §3) is a random search: on a loaded machine or a dim
scene one run can miss an item that a second run finds; a wrong item fails
both (the ``found`` criterion, not the search, rejects it).

θ is reported in [−90°, 90°): the four pads sit on a square and the item is
dropped into its box, so a pick turned by 180° about Σ_M's origin is the same
pick.  Near-symmetric prints (plain cloth, dots) are recognised turned by
180° now and then; without this the move-on-sensing loop would turn the hand
half a turn, see the print flipped again, and never converge.

Both searches run where the adapter recognises (``worker=True``: the
recognition worker process, with the same seeds), so the pose is the same in
either place.

>>> half_turn(179.0), half_turn(-120.0), half_turn(45.0)
(-1.0, 60.0, 45.0)
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from cellctl.logs import get_logger
from cellctl.supervisor.cycle import Pose
from cellctl.supervisor.vision_adapter import PhotoModelVision

log = get_logger("cell.vision")


def half_turn(theta_deg: float) -> float:
    """θ modulo 180°, in [−90, 90)."""
    return (theta_deg + 90.0) % 180.0 - 90.0


class RetryingVision(PhotoModelVision):
    def __init__(self, *args: Any, searches: int = 2, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.searches = max(1, int(searches))
        self.extra_searches = 0
        self.half_turns = 0

    def recognize(self, item_id: str, left: Any, right: Any) -> Pose:
        base = self.seed
        try:
            for attempt in range(self.searches):
                self.seed = base + 7919 * attempt
                pose = super().recognize(item_id, left, right)
                wrapped = half_turn(pose.theta_deg)
                if wrapped != pose.theta_deg:
                    self.half_turns += 1
                    pose = replace(pose, theta_deg=wrapped)
                if pose.found:
                    return pose
                if attempt + 1 < self.searches:
                    self.extra_searches += 1
                    log.info("recognition_not_found_retry", item=item_id, fitness=round(pose.fitness, 1))
            return pose
        finally:
            self.seed = base
