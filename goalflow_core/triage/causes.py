"""Failure causes of a scored trajectory, and the one rule that names a scene's cause.

The sub-metrics come from NAVSIM's scores (metrics.pdm). A scene's cause is what cost the most score.

NAVSIM v1.x's PDMS: NC, DAC and (v1.0 only) DDC multiply the score, so any of them failing zeroes it or halves
it; TTC, EP and comfort are weighted terms (5, 5 and 2 of 12). The cause is:

1. a failing multiplier: the earliest of NC (at-fault collision), DAC (off-road) and, in v1.0, DDC (driving
   against traffic), as `TrajectoryMetrics.failing_metrics` orders them (earliest step, ties NC, DAC, DDC);
2. else TTC (weight 5), else comfort (weight 2);
3. else progress, when EP is below `PROGRESS_FAILURE_EP` (the plan made less than half of the progress the EP
   reference made, which alone costs at least 2.5 / 12 of the score);
4. else none: the scene passed.

NAVSIM v2.2's EPDMS = NC x DAC x DDC x TLC x (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 (/ 14 without EC). The same
rule with v2.2's terms:

1. a failing multiplier: the earliest of NC, DAC, DDC (a multiplier again in v2.2: driving against traffic) and
   TLC (a red light), ties in that order;
2. else TTC (weight 5), else the earliest failing one of LK (lane departure), HC (history comfort) and EC
   (extended comfort: the plan disagrees with the previous frame's plan), each weighing 2;
3. else progress (EP below the threshold); 4. else none.

v1.1's comfort is not part of the EPDMS (HC and EC replace it), so it never names a v2.2 cause. The rule reads
only the failing list: "comfort" occurs only in v1.x lists and "tlc", "lk", "hc", "ec" only in v2.2 lists.

The first failing sub-metric and its step are kept beside the cause: in a scene that comes within 1 s of a car at
3.4 s and hits it at 3.5 s, TTC fails first but the cause is the collision.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum

PROGRESS_FAILURE_EP = 0.5
VERSION_V2_2 = "v2.2"  # metrics.pdm.VERSION_V2_2 (spelled here: this module stays pure)


class FailureCause(StrEnum):
    """Why a scene lost score (see the module docstring for the rule)."""

    COLLISION = "collision"  # NC < 1: an at-fault collision (static objects give 0.5)
    OFF_ROAD = "off_road"  # DAC = 0: a footprint corner left the drivable area
    WRONG_WAY = "wrong_way"  # DDC < 1 in v1.0 and v2.2, where DDC is a multiplier: driving against traffic
    TTC = "ttc"  # TTC = 0: within 1 s of a collision
    COMFORT = "comfort"  # v1.x: a comfort bound exceeded
    PROGRESS = "progress"  # EP below PROGRESS_FAILURE_EP, nothing else failed
    NONE = "none"  # passed
    RED_LIGHT = "red_light"  # v2.2 TLC = 0: the ego touched an on-route connector while its light was red
    LANE_DEPARTURE = "lane_departure"  # v2.2 LK = 0: 2 s more than 0.5 m off the centerline
    HISTORY_COMFORT = "history_comfort"  # v2.2 HC = 0: a comfort bound exceeded over the logged past + plan
    EXTENDED_COMFORT = "extended_comfort"  # v2.2 EC = 0: the plan's dynamics differ from the previous frame's plan

    @property
    def label(self) -> str:
        return CAUSE_LABELS[self]

    @property
    def metric(self) -> str | None:
        """The sub-metric row key behind the cause ("ep" for progress), None for NONE."""
        return CAUSE_METRICS[self]


CAUSE_LABELS: dict[FailureCause, str] = {
    FailureCause.COLLISION: "at-fault collision",
    FailureCause.OFF_ROAD: "off-road",
    FailureCause.WRONG_WAY: "driving against traffic (DDC)",
    FailureCause.TTC: "time to collision",
    FailureCause.COMFORT: "comfort",
    FailureCause.PROGRESS: "progress",
    FailureCause.NONE: "no failure",
    FailureCause.RED_LIGHT: "red light (TLC)",
    FailureCause.LANE_DEPARTURE: "lane departure (LK)",
    FailureCause.HISTORY_COMFORT: "history comfort (HC)",
    FailureCause.EXTENDED_COMFORT: "extended comfort (EC)",
}
CAUSE_METRICS: dict[FailureCause, str | None] = {
    FailureCause.COLLISION: "nc", FailureCause.OFF_ROAD: "dac", FailureCause.WRONG_WAY: "ddc",
    FailureCause.TTC: "ttc", FailureCause.COMFORT: "comfort", FailureCause.PROGRESS: "ep", FailureCause.NONE: None,
    FailureCause.RED_LIGHT: "tlc", FailureCause.LANE_DEPARTURE: "lk", FailureCause.HISTORY_COMFORT: "hc",
    FailureCause.EXTENDED_COMFORT: "ec",
}
# Report order of each version's causes: by how much a cause costs, passes last.
V1_CAUSE_ORDER: tuple[FailureCause, ...] = (
    FailureCause.COLLISION, FailureCause.OFF_ROAD, FailureCause.WRONG_WAY, FailureCause.TTC, FailureCause.COMFORT,
    FailureCause.PROGRESS, FailureCause.NONE)
V22_CAUSE_ORDER: tuple[FailureCause, ...] = (
    FailureCause.COLLISION, FailureCause.OFF_ROAD, FailureCause.WRONG_WAY, FailureCause.RED_LIGHT, FailureCause.TTC,
    FailureCause.LANE_DEPARTURE, FailureCause.HISTORY_COMFORT, FailureCause.EXTENDED_COMFORT, FailureCause.PROGRESS,
    FailureCause.NONE)
CAUSE_ORDER = V1_CAUSE_ORDER  # the default (v1.1) report's
FAILURE_CAUSES: tuple[FailureCause, ...] = tuple(c for c in FailureCause if c is not FailureCause.NONE)

_MULTIPLIER_CAUSES = {"nc": FailureCause.COLLISION, "dac": FailureCause.OFF_ROAD, "ddc": FailureCause.WRONG_WAY,
                      "tlc": FailureCause.RED_LIGHT}
_TTC = "ttc"
_LIGHT_WEIGHTED_CAUSES = {"comfort": FailureCause.COMFORT, "lk": FailureCause.LANE_DEPARTURE,
                          "hc": FailureCause.HISTORY_COMFORT, "ec": FailureCause.EXTENDED_COMFORT}


def cause_order(version: str) -> tuple[FailureCause, ...]:
    """The causes a triage scored under `version` can name, in report order (passes last)."""
    return V22_CAUSE_ORDER if version == VERSION_V2_2 else V1_CAUSE_ORDER


def classify_failure(failing: Sequence[str], ep: float, progress_threshold: float = PROGRESS_FAILURE_EP
                     ) -> FailureCause:
    """The cause of a trajectory's score loss (v1.x or v2.2: the failing list says which).

    Args:
        failing: the failing sub-metrics' row keys, earliest first, as `TrajectoryMetrics.failing_metrics` lists
            them ("nc", "dac", "ddc", "ttc", "comfort" in v1.x; "nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec"
            in v2.2).
        ep: its ego progress in [0, 1].
        progress_threshold: EP below this is a progress failure when nothing else failed.
    """
    for metric in failing:
        if metric in _MULTIPLIER_CAUSES:
            return _MULTIPLIER_CAUSES[metric]
    if _TTC in failing:
        return FailureCause.TTC
    for metric in failing:  # the weight-2 terms: the earliest
        if metric in _LIGHT_WEIGHTED_CAUSES:
            return _LIGHT_WEIGHTED_CAUSES[metric]
    if ep < progress_threshold:
        return FailureCause.PROGRESS
    return FailureCause.NONE
