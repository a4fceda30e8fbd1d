"""Pure numpy/scipy core of the NSB formation controller (no messaging, no file I/O)."""

from .controller import ControlInput, Diagnostics, control_step, control_step_one
from .fuzzy import FuzzySystem, RuleBase, memberships
from .kinematics import (
    integrate_unicycle,
    twist_to_wheels,
    wheels_to_twist,
    wrap_angle,
)
from .metrics import per_robot_table1, team_table1
from .params import COMPOSITIONS, GAIN_MODES, ControllerParams, RobotParams
from .scenarios import PAPER_TABLE1, READINGS, SCENARIOS, TABLE1_KEYS, Scenario, get_scenario
from .sensing import closest_robot, pairwise_distances
from .shapes import (
    ShapeSchedule,
    ShapeState,
    SlotSet,
    min_slot_spacing,
    shape_state,
    signed_power,
    slot_angles,
    slots,
)

__all__ = [
    "COMPOSITIONS",
    "GAIN_MODES",
    "PAPER_TABLE1",
    "READINGS",
    "SCENARIOS",
    "TABLE1_KEYS",
    "ControlInput",
    "ControllerParams",
    "Diagnostics",
    "FuzzySystem",
    "RobotParams",
    "RuleBase",
    "Scenario",
    "ShapeSchedule",
    "ShapeState",
    "SlotSet",
    "closest_robot",
    "control_step",
    "control_step_one",
    "get_scenario",
    "integrate_unicycle",
    "memberships",
    "min_slot_spacing",
    "pairwise_distances",
    "per_robot_table1",
    "shape_state",
    "signed_power",
    "slot_angles",
    "slots",
    "team_table1",
    "twist_to_wheels",
    "wheels_to_twist",
    "wrap_angle",
]
