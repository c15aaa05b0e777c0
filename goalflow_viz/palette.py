"""One colour per role, for both viewers and their legends: what a colour means on the Viser preview is what it
means in Rerun, so a reviewer with both pages side by side reads the same trajectory.

Roles are named by what they show (`OUTPUT` is the trajectory the planner outputs, whichever of chosen or shadow it
is). Colours are RGB; `ALPHA` holds the translucency Rerun draws a crowded role with (the preview's thin lines
have no alpha). Agent classes, BEV classes and the sample outcomes keep NAVSIM's visualisation palette
(navsim/visualization/config.py) where NAVSIM has one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Role:
    """One thing both viewers draw: its colour and its line in the legends."""

    name: str
    colour: RGB
    legend: str
    alpha: int = 255  # Rerun's alpha for crowded roles; 255 = opaque


OUTPUT = Role("output", (230, 30, 30), "output (what the planner outputs: chosen or shadow)")
CHOSEN = Role("chosen", (255, 150, 0), "chosen (the trajectory scorer's pick)")
SHADOW = Role("shadow", (200, 80, 230), "shadow (goal-free), when on")
SHADOW_SAMPLES = Role("shadow_samples", (200, 80, 230), "goal-free samples the shadow averages", alpha=50)
SAMPLES = Role("samples", (90, 140, 255), "samples (all M)", alpha=80)
REFERENCE = Role("reference", (255, 0, 255), "reference (pinned plan or plan B), unlike every colour above")
HUMAN = Role("human", (0x59, 0xA1, 0x4F), "human (logged) trajectory")
GOAL = Role("goal", (255, 140, 0), "goal used by the plan")
TOP_K = Role("top_k", (255, 230, 0), "top-k vocabulary points averaged into the goal")
EGO = Role("ego", (0xDE, 0x70, 0x61), "ego footprint")
AGENTS = Role("agents", (0x69, 0x9C, 0xDB), "agents (vehicles; other classes in NAVSIM's colours)")
PREDICTED_AGENTS = Role("predicted_agents", (255, 60, 60), "agents the perception head predicts")
DRIVABLE = Role("drivable", (95, 95, 100), "drivable area")
HISTORY = Role("history", (200, 200, 200), "ego history")
DENOISE = Role("denoise", (120, 220, 255), "x_t of every sample at each flow step", alpha=90)

# The geometry behind NAVSIM v2.2's sub-metrics (Rerun only: `/world/metrics_v22`, the HC signal plots).
RED_LIGHT = Role("red_light", (255, 40, 40), "TLC: the red on-route lane connector the output meets")
LK_CORRIDOR = Role("lk_corridor", (0, 220, 200), "LK: the 0.5 m corridor around the PDM-Closed centerline")
METRIC_FAILURE = Role("metric_failure", (255, 255, 80), "where a v2.2 rule failed: LK's 2-s run, DDC's 1-s window")
OFF_ROUTE = Role("off_route", (170, 255, 60), "DDC: ego-centre travel off every on-route lane")
INTERSECTION = Role("intersection", (150, 150, 255), "intersections, where DDC and LK are off")
METRIC_EGO = Role("metric_ego", (245, 245, 245), "the ego box at the step a v2.2 rule failed (TLC, TTC)")
TTC_AGENT = Role("ttc_agent", (255, 0, 120), "TTC: the agent the ego comes within 1 s of")
COMFORT_BOUND = Role("comfort_bound", (255, 70, 70), "HC: a comfort bound")
PREVIOUS_PLAN = Role("previous_plan", (0, 190, 255), "EC: the previous frame's plan over the overlap")
METRIC_ROLES: tuple[Role, ...] = (RED_LIGHT, LK_CORRIDOR, METRIC_FAILURE, OFF_ROUTE, INTERSECTION, METRIC_EGO,
                                  TTC_AGENT, COMFORT_BOUND, PREVIOUS_PLAN)

ROLES: tuple[Role, ...] = (OUTPUT, CHOSEN, SHADOW, SHADOW_SAMPLES, SAMPLES, REFERENCE, HUMAN, GOAL, TOP_K, EGO,
                           AGENTS, PREDICTED_AGENTS, DRIVABLE, HISTORY, DENOISE, *METRIC_ROLES)


def rgba(role: Role) -> tuple[int, int, int, int]:
    """The role's colour with its alpha, as Rerun takes it."""
    return (*role.colour, role.alpha)


# NAVSIM's agent-class colours (vehicles are AGENTS' colour).
AGENT_CLASS_COLOURS: Mapping[str, RGB] = MappingProxyType({
    "vehicle": AGENTS.colour, "pedestrian": (0xB0, 0x7A, 0xA1), "bicycle": (0xE3, 0x8C, 0x47),
    "traffic_cone": (0xED, 0xC9, 0x48), "barrier": (0xED, 0xC9, 0x48), "czone_sign": (0xED, 0xC9, 0x48),
    "generic_object": (0xED, 0xC9, 0x48),
})
# BEV semantic classes (official order, goalflow_core.model.targets.BEV_CLASS_NAMES) and NAVSIM colours.
BEV_CLASSES: tuple[tuple[str, RGB], ...] = (
    ("background", (30, 30, 35)), ("road", (0xD3, 0xD3, 0xD3)), ("walkways", (0xD4, 0xD1, 0x9E)),
    ("centerline", (0x66, 0x66, 0x66)), ("static_objects", (0xED, 0xC9, 0x48)), ("vehicles", AGENTS.colour),
    ("pedestrians", (0xB0, 0x7A, 0xA1)),
)
OUTCOME_COLOURS: Mapping[str, tuple[int, int, int, int]] = MappingProxyType({
    "safe": (80, 200, 120, 160), "collision": (235, 60, 60, 200), "off_road": (255, 160, 40, 200),
    "other_failure": (190, 110, 255, 180),
})
MAP_LINE_COLOUR: RGB = (170, 170, 170)
CENTERLINE_COLOUR: RGB = (0x66, 0x66, 0x66)
CROSSWALK_COLOUR: RGB = (0xB0, 0x7A, 0xA1)
ROUTE_FILL_COLOUR: RGB = (80, 92, 125)
ROUTE_LINE_COLOUR: RGB = (90, 160, 255)
# Goal scores: one colour map in both viewers, low blue to high red (the GoalFlow README's figures).
SCORE_COLOURMAP = "coolwarm"
SCORE_LOWER_PERCENTILE = 1.0  # a log-softmax score has a long negative tail: colour the part that matters


def agent_colour(class_name: str) -> RGB:
    """The colour of one agent class (unknown classes as generic objects)."""
    return AGENT_CLASS_COLOURS.get(class_name, AGENT_CLASS_COLOURS["generic_object"])
