"""Failure causes of a scored trajectory, and the one rule that names a scene's cause.

The sub-metrics come from NAVSIM's PDM score (metrics.pdm): NC, DAC and (v1.0 only) DDC multiply the score, so
any of them failing zeroes it or halves it; TTC, EP and comfort are weighted terms (5, 5 and 2 of 12). A scene's
cause is therefore what cost the most score:

1. a failing multiplier: the earliest of NC (at-fault collision), DAC (off-road) and, in v1.0, DDC (driving
   against traffic), as `TrajectoryMetrics.failing_metrics` orders them (earliest step, ties NC, DAC, DDC);
2. else TTC (weight 5), else comfort (weight 2);
3. else progress, when EP is below `PROGRESS_FAILURE_EP` (the plan made less than half of the progress the EP
   reference made, which alone costs at least 2.5 / 12 of the score);
4. else none: the scene passed.

The first failing sub-metric and its step are kept beside the cause: in a scene that comes within 1 s of a car at
3.4 s and hits it at 3.5 s, TTC fails first but the cause is the collision.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum

PROGRESS_FAILURE_EP = 0.5


class FailureCause(StrEnum):
    """Why a scene lost score (see the module docstring for the rule)."""

    COLLISION = "collision"  # NC < 1: an at-fault collision (static objects give 0.5)
    OFF_ROAD = "off_road"  # DAC = 0: a footprint corner left the drivable area
    WRONG_WAY = "wrong_way"  # DDC < 1 in v1.0, where DDC is a multiplier: driving against traffic
    TTC = "ttc"  # TTC = 0: within 1 s of a collision
    COMFORT = "comfort"  # a comfort bound exceeded
    PROGRESS = "progress"  # EP below PROGRESS_FAILURE_EP, nothing else failed
    NONE = "none"  # passed

    @property
    def label(self) -> str:
        return CAUSE_LABELS[self]


CAUSE_LABELS: dict[FailureCause, str] = {
    FailureCause.COLLISION: "at-fault collision",
    FailureCause.OFF_ROAD: "off-road",
    FailureCause.WRONG_WAY: "driving against traffic (v1.0 DDC)",
    FailureCause.TTC: "time to collision",
    FailureCause.COMFORT: "comfort",
    FailureCause.PROGRESS: "progress",
    FailureCause.NONE: "no failure",
}
# Report order: by how much a cause costs, passes last.
CAUSE_ORDER: tuple[FailureCause, ...] = tuple(FailureCause)
FAILURE_CAUSES: tuple[FailureCause, ...] = tuple(c for c in FailureCause if c is not FailureCause.NONE)

_MULTIPLIER_CAUSES = {"nc": FailureCause.COLLISION, "dac": FailureCause.OFF_ROAD, "ddc": FailureCause.WRONG_WAY}
_WEIGHTED_CAUSES = (("ttc", FailureCause.TTC), ("comfort", FailureCause.COMFORT))


def classify_failure(failing: Sequence[str], ep: float, progress_threshold: float = PROGRESS_FAILURE_EP
                     ) -> FailureCause:
    """The cause of a trajectory's score loss.

    Args:
        failing: the failing sub-metrics' row keys ("nc", "dac", "ddc", "ttc", "comfort"), earliest first, as
            `TrajectoryMetrics.failing_metrics` lists them.
        ep: its ego progress in [0, 1].
        progress_threshold: EP below this is a progress failure when nothing else failed.
    """
    for metric in failing:
        if metric in _MULTIPLIER_CAUSES:
            return _MULTIPLIER_CAUSES[metric]
    for metric, cause in _WEIGHTED_CAUSES:
        if metric in failing:
            return cause
    if ep < progress_threshold:
        return FailureCause.PROGRESS
    return FailureCause.NONE
